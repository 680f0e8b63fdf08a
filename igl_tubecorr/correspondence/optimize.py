"""The L-BFGS driver of both optimization stages and its stopping rules.

:func:`minimize` runs L-BFGS-B (the paper's L-BFGS, ref. [46]) on an
:class:`~igl_tubecorr.correspondence.objective.Objective`, preconditioned
and with the stops of :data:`STOP_REASONS`; :func:`population_gtol` scales
the gradient tolerance with the population, :func:`warn_unconverged` turns a
stage's stop into a :class:`~igl_tubecorr.errors.ConvergenceWarning`. It
imports no stage: :mod:`~igl_tubecorr.correspondence.rigid` and
:mod:`~igl_tubecorr.correspondence.nonrigid` build on it.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from scipy.optimize import minimize as sp_minimize
from tqdm import tqdm

from igl_tubecorr import _threads
from igl_tubecorr.errors import ConvergenceWarning

__all__ = ["STOP_REASONS", "minimize", "population_gtol", "warn_unconverged"]


_STOP_TEXT = {
    "maxiter": "stopped at its iteration cap ({maxiter}) before converging",
    "time_limit": "stopped by the time limit before converging",
    "line_search": "stopped: the line search found no decrease (objective flat to rounding)",
}


def warn_unconverged(stage, record):
    """Issue a :class:`~igl_tubecorr.errors.ConvergenceWarning` when ``record`` did not converge.

    ``record`` is a stage record with ``stop`` (and ``maxiter``,
    ``max_gradient``, ``gtol`` where known). Returns the message, or None.
    """
    stop = record.get("stop")
    if stop in (None, "gtol", "flat"):
        return None
    text = _STOP_TEXT.get(stop, f"stopped ({stop})").format(maxiter=record.get("maxiter", "?"))
    msg = f"{stage} {text}"
    if record.get("max_gradient") is not None and record.get("gtol") is not None:
        msg += (f"; largest gradient component {record['max_gradient']:.3g} against the "
                f"tolerance {record['gtol']:.3g}")
    if stop == "maxiter":
        msg += "; raise the cap with --maxiter (maxiter=) or accept the result as it is"
    warnings.warn(msg, ConvergenceWarning, stacklevel=2)
    return msg


#: the population size at which a gradient tolerance means what the paper's does (its
#: phantom populations have 30 shapes)
GTOL_REFERENCE_SHAPES = 30


def population_gtol(gtol, n_shapes):
    """The gradient tolerance for ``n_shapes`` shapes: ``gtol * min(1, 30 / n_shapes)``.

    Each shape's share of the MDL's gradient falls like ``1 / n_s`` (a shape moves
    the covariance by ``1 / n_s`` of its own contribution), so a fixed tolerance on
    the largest component is met at the start of every level for large populations
    (measured: 100 or more beams stopped every level after 2 evaluations, at the
    rigid MDL). Above the paper's population size (30) the tolerance is therefore
    tightened by ``30 / n_s``, the same strictness per shape; below it the paper's
    tolerance is kept (loosening it there stopped 5 colons early: MDL 19.31 against
    18.59).
    """
    return float(gtol) * min(1.0, GTOL_REFERENCE_SHAPES / max(1, int(n_shapes)))


#: why a minimization stopped (``info["stop"]``); the first two are convergence
STOP_REASONS = ("gtol", "flat", "maxiter", "time_limit", "line_search")
#: restarts of L-BFGS after a failed line search before ``"line_search"`` stops it
_MAX_RESTARTS = 5


def minimize(objective, x0, *, gtol, maxiter, ftol=1e-10, maxcor=20, progress=False, desc="",
             blas_threads=1, precondition=True, flat_window=20, flat_rtol=1e-5,
             deadline=None):
    """L-BFGS-B on an :class:`Objective` (the paper's L-BFGS, ref. [46]).

    **Preconditioning**. With ``precondition=True`` the problem is
    solved in the variables ``y = x / d`` with ``d`` from
    :meth:`Objective.motion_scales`: every pose block gets the unit that moves
    its shape's landmarks as much as the average reparametrization parameter
    does. Without it the MDL's curvature along the poses is 10^2-10^4 times
    that along rho (a rigid motion moves all of a shape's landmarks, one knot
    only its patch), L-BFGS zig-zags across that valley, and on the phantoms
    every nonrigid level ran to its iteration cap; with it levels 1 and 2 of
    8 disks reach the gradient tolerance in 250 and 122 iterations (without
    it they stop at caps 400 and 200, with a higher final MDL).

    **Stopping**, each recorded in ``info["stop"]``:

    - ``"gtol"``: the paper's test, the largest component of the projected
      gradient in the preconditioned variables is at most ``gtol`` (the
      reparametrization parameters keep their unit, one knot spacing, so the
      tolerance means what the paper's does);
    - ``"flat"``: the objective fell by less than ``flat_rtol * max(1, |f|)``
      over the last ``flat_window`` iterations (where the MDL flattens, e.g.
      on a plateau of equal eigenvalues, before the gradient test holds);
    - ``"line_search"``: the line search found no decrease even right after
      a restart of L-BFGS's memory, or failed more than ``_MAX_RESTARTS``
      times (scipy's one-step relative test ``ftol`` counts as such a
      failure: it follows failed line searches far more often than a flat
      objective);
    - ``"maxiter"``: the safety cap; ``"time_limit"``: ``deadline`` (a
      ``time.perf_counter()`` value) passed.

    ``info["converged"]`` is true for ``"gtol"`` and ``"flat"``. ``ftol``
    is scipy's one-step relative test (kept tiny so that ``"flat"`` decides).
    ``blas_threads`` limits the BLAS thread pool during the run (default 1,
    see :func:`igl_tubecorr._threads.blas_threads`; None leaves it alone).

    Returns ``(x, info)`` with ``info = {"f", "mu", "iterations", "evaluations",
    "rejected_folds", "message", "stop", "converged", "max_gradient"}``.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    d = objective.motion_scales(x0) if precondition else np.ones_like(x0)

    def fun(y):
        f, g = objective(d * y)
        return f, d * g

    bar = None
    if progress:
        bar = tqdm(total=maxiter, desc=desc, leave=False)
    history = []
    state = {"stop": None, "nit": 0}

    def cb(intermediate_result):
        state["nit"] += 1
        f = float(intermediate_result.fun)
        history.append(f)
        if bar is not None:
            bar.update(1)
            if objective.last is not None:
                bar.set_postfix(mu=f"{objective.last[3]:.4g}")
        if len(history) > flat_window and (
                history[-flat_window - 1] - f <= flat_rtol * max(1.0, abs(f))):
            state["stop"] = "flat"
            raise StopIteration
        if deadline is not None and time.perf_counter() > deadline:
            state["stop"] = "time_limit"
            raise StopIteration

    y = x0 / d
    message = ""
    restarts = 0
    with _threads.blas_threads(blas_threads):
        try:
            while state["stop"] is None:
                left = int(maxiter) - state["nit"]
                if left <= 0:
                    state["stop"] = "maxiter"
                    break
                nit_before = state["nit"]
                res = sp_minimize(fun, y, jac=True, method="L-BFGS-B", callback=cb,
                                  options={"gtol": gtol, "ftol": ftol, "maxiter": left,
                                           "maxcor": maxcor})
                message = str(res.message)
                if np.isfinite(res.fun):
                    y = np.asarray(res.x, dtype=np.float64)
                elif objective.last is not None:
                    y = objective.last[0] / d
                if state["stop"] is not None:  # "flat" or "time_limit", from the callback
                    break
                if res.status == 0 and "GRADIENT" in message.upper():
                    state["stop"] = "gtol"
                elif res.status == 1:
                    state["stop"] = "maxiter"
                elif state["nit"] == nit_before or restarts >= _MAX_RESTARTS:
                    state["stop"] = "line_search"
                else:
                    # the line search failed, or took a step of no relative decrease
                    # (scipy's one-step ftol test, which follows failed line searches
                    # far more often than true flatness): restart L-BFGS's memory here
                    restarts += 1
        finally:
            if bar is not None:
                bar.close()
        x = d * y
        f, g = objective(x)
    info = {
        "f": float(f),
        "mu": float(objective.last[3]),
        "iterations": int(state["nit"]),
        "evaluations": int(objective.n_evals),
        "rejected_folds": int(objective.n_folds),
        "message": message,
        "stop": state["stop"],
        "converged": state["stop"] in ("gtol", "flat"),
        "max_gradient": float(np.max(np.abs(d * g))) if len(g) else 0.0,
        "restarts": int(restarts),
    }
    return x, info
