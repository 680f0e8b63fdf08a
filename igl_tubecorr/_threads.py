"""The BLAS thread limiter (threadpoolctl, a hard dependency).

The library's dense linear algebra is many tiny products (Gauss-Newton normal
equations of ~35 unknowns, 3x3 rotations, an ``n_s x n_s`` Gram matrix,
L-BFGS's ``n x maxcor`` updates): a multi-threaded BLAS spends more time
waking and spinning its threads than computing, and on a shared machine the
spinning threads compete with the real work. Measured: one 30-shape model fit
took 0.55-1.5 s CPU with the default OpenBLAS pool and 0.15 s with one thread;
the three nonrigid levels on 15 disks went from 27.1 s to 13.1 s CPU (wall
57.6 s -> 33.0 s) with the same iterates.
"""

from __future__ import annotations

import contextlib
import functools


def blas_threads(n):
    """Context limiting the BLAS thread pool to ``n`` threads (``None``: leave it alone)."""
    if n is None:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits  # a few ms: only when used

    return threadpool_limits(limits=int(n), user_api="blas")


def single_threaded_blas(fn):
    """Decorator: run ``fn`` under :func:`blas_threads` ``(1)``."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with blas_threads(1):
            return fn(*args, **kwargs)

    return wrapper
