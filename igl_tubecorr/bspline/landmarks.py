"""Deterministic, uniformly distributed parameter sets on ``C_h``.

The sample set ``U^{m_p}`` of the surface fit (paper §3.2) and the landmark
sets ``U^{n_p^L}`` of the shape model (§6).
"""

from __future__ import annotations

import functools

import numpy as np

from igl_tubecorr._geometry import TWO_PI
from igl_tubecorr._tol import tol
from igl_tubecorr.errors import OptionError

__all__ = ["uniform_parameters", "landmark_count", "lattice_generator"]


def landmark_count(level, base=250):
    """Number of landmarks of resolution level ``L``: ``n_p^L = base * 4**(L-1)`` (§6).

    Examples
    --------
    >>> [landmark_count(L) for L in (1, 2, 3)]
    [250, 1000, 4000]
    """
    if int(level) != level or level < 1:
        raise OptionError(f"level must be an integer >= 1; got {level!r}")
    if int(base) != base or base < 1:
        raise OptionError(f"base must be a positive integer; got {base!r}")
    return int(base) * 4 ** (int(level) - 1)


def _shortest_vectors(n, height):
    """Length of the shortest vector of the lattice of every generator ``g = 1..n-1``.

    The rank-1 lattice of generator ``g`` is spanned by
    ``v1 = (2pi g / n, h / n)`` and ``v2 = (2pi, 0)`` (u0 periodic); its
    shortest vector is found by Lagrange-Gauss reduction, vectorised over g.
    """
    g = np.arange(1, n, dtype=np.float64)
    frac = g / n - np.round(g / n)
    a = np.column_stack([TWO_PI * frac, np.full(g.size, height / n)])
    b = np.column_stack([np.full(g.size, TWO_PI), np.zeros(g.size)])
    for _ in range(200):
        na = np.einsum("ij,ij->i", a, a)
        nb = np.einsum("ij,ij->i", b, b)
        swap = nb < na
        a[swap], b[swap] = b[swap].copy(), a[swap].copy()
        na = np.minimum(na, nb)
        mu = np.round(np.einsum("ij,ij->i", a, b) / na)
        if not np.any(mu):
            break
        b -= mu[:, None] * a
    return np.sqrt(np.einsum("ij,ij->i", a, a))


@functools.lru_cache(maxsize=64)
def lattice_generator(n, height):
    """Generator ``g`` of the rank-1 lattice used by :func:`uniform_parameters`.

    The smallest ``g`` in ``1..n//2`` whose lattice has the largest shortest
    vector (the most even, near-hexagonal packing on the ``2pi x h`` domain).
    """
    if n <= 2:
        return 1
    d = _shortest_vectors(n, height)[: n // 2]
    return int(np.argmax(d >= d.max() * (1 - tol.lattice_tie))) + 1


def uniform_parameters(n, height=TWO_PI):
    """``n`` deterministic, uniformly distributed parameters on ``C_h``.

    A rank-1 lattice ``u_k = (2pi frac(k g / n), h (k + 1/2) / n)``,
    ``k = 0..n-1``, whose generator ``g`` maximises the smallest distance
    between points on the cylinder (periodic in ``u0``), so the points are
    spread evenly and near-hexagonally for any aspect ratio ``h / 2pi``.
    Every axial coordinate is distinct and ``u1`` stays strictly inside
    ``(0, h)`` with a margin of half a row (``h / 2n``). The same ``(n, h)``
    always gives the same set.

    Parameters
    ----------
    n : int
        Number of points (>= 1).
    height : float, default=2pi

    Returns
    -------
    (n, 2) ndarray, float64
        ``u0`` in ``[0, 2pi)``, ``u1`` in ``(0, h)``.

    Examples
    --------
    >>> U = uniform_parameters(250)
    >>> U.shape, bool(U[:, 1].min() > 0), bool(U[:, 0].max() < 2 * np.pi)
    ((250, 2), True, True)
    """
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise OptionError(f"n must be a positive integer; got {n!r}")
    if not (np.isfinite(height) and height > 0):
        raise OptionError(f"height must be a positive finite number; got {height!r}")
    n, height = int(n), float(height)
    g = lattice_generator(n, height)
    k = np.arange(n, dtype=np.int64)
    u0 = TWO_PI * ((k * g) % n) / n
    u1 = height * (k + 0.5) / n
    return np.ascontiguousarray(np.column_stack([u0, u1]), dtype=np.float64)
