"""Multiresolution nonrigid correspondence (paper §6, Fig. 1b, eq. 29).

Level ``L = 1..levels`` optimizes, for every shape, the pose ``(q, t)`` and
the B-spline reparametrization ``rho^L`` (eq. 30) of the objective

``mu(X(U^L)) + alpha_tau / n_s sum_i (1 - |q_i|)^2 + alpha_rho / n_s sum_i eta(rho_i)``  (29)

with ``n_p^L = n_p0 * g^(L-1)`` landmarks ``U^L`` (``g = n_p_growth``, default 4;
``bspline.uniform_parameters``)
and L-BFGS-B at gradient tolerance ``gtol0 * 2^-L``; level ``L + 1`` starts
from level ``L`` by exact refinement of every ``rho`` (``rho.refine()``).

Choices where the paper is loose (documented in :func:`nonrigid_correspondence`):

- grid schedule: the paper's ``3 * 2^(L-1) x floor(h/2pi 3 * 2^(L-1))`` cannot
  be refined exactly; we double the *intervals* (ARCHITECTURE.md):
  ``m0 -> 2 m0``, ``m1 -> 2 m1 - 1``, starting from ``rho_grid0``
  (default ``4 x (round(4 h / 2pi) + 1)``, §7.3's coarsest 4 x 4);
- surfaces: one accurate fit ``x~_i`` (the rigid stage's, default 32 x 33)
  serves every level instead of re-fitting coarse surfaces ``x~_i^L``: the
  correspondence is then measured on the true shapes at every level (a
  coarse surface would let rho match smoothed features that the fine level
  must undo), and the coarse-to-fine effect that the paper wants comes from
  the coarse rho grids and the few landmarks. ``surface_grid0`` turns the
  paper's per-level re-fit on (on the 8-shape disks phantom, re-fitting from
  8 x 9 reached a final MDL of 5.45 with caps 400/150/100 against 5.11 for the
  single fit with 600/300/150: comparable, not a clear win either way);
- ``phi`` is held fixed: rho's constant ``u0`` displacement is the same
  parameter-space rotation (redundant), and the population's mean ``u0``
  shift (a global gauge: rotating every shape's parameters together leaves
  ``mu`` unchanged) is pinned by the small penalty ``gauge_weight * g^2``;
- the regularizer: eq. (34), optionally weighted along the tube by how round
  the population's sections are (``round_gains``,
  :mod:`~igl_tubecorr.correspondence.roundness`): on round sections the MDL
  slides the landmarks around and along the surface at no geometric cost;
- one-to-one: every evaluation checks each rho's Jacobian determinant on a
  dense grid and at the landmarks (``is_one_to_one``); a folding step gets a
  large value so that the line search backtracks.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from igl_tubecorr._geometry import TWO_PI
from igl_tubecorr.bspline import CylinderGrid, Reparametrization, fit_surface
from igl_tubecorr.correspondence.chain import population_landmarks
from igl_tubecorr.correspondence.objective import Objective
from igl_tubecorr.correspondence.optimize import minimize, population_gtol, warn_unconverged
from igl_tubecorr.correspondence.options import NonrigidOptions
from igl_tubecorr.correspondence.roundness import roundness_regularizer
from igl_tubecorr.correspondence.surfaces import (
    DEFAULT_FIT_SAMPLES,
    check_shapes,
    fit_surfaces,
    landmark_params,
)
from igl_tubecorr.errors import OptionError, TubecorrError
from igl_tubecorr.model.mdl import mdl_gradient, mesh_population_size, resolve_lambda_c

log = logging.getLogger(__name__)

__all__ = ["nonrigid_correspondence", "run_level", "rho_grid_for_level"]


def rho_grid_for_level(level, height, rho_grid0=None):
    """Reparametrization grid of level ``L`` (1-based): ``rho_grid0`` refined ``L-1`` times.

    ``rho_grid0`` is ``(m0, m1)``; default ``(4, round(4 h / 2pi) + 1)``.
    """
    if rho_grid0 is None:
        rho_grid0 = (4, max(2, int(round(4 * height / TWO_PI))) + 1)
    m0, m1 = int(rho_grid0[0]), int(rho_grid0[1])
    for _ in range(int(level) - 1):
        m0, m1 = 2 * m0, 2 * m1 - 1
    return CylinderGrid(m0, m1, float(height))


def _rho_at(state, grid):
    """The state's rho brought to ``grid`` (identity if none, refined if coarser)."""
    rho = state.rho
    if rho is None:
        return Reparametrization(grid)
    while rho.grid.m0 < grid.m0:
        rho = rho.refine()
    if (rho.grid.m0, rho.grid.m1) != (grid.m0, grid.m1):
        raise TubecorrError(
            f"the states' reparametrization grid {rho.grid.m0}x{rho.grid.m1} does not "
            f"refine to level grid {grid.m0}x{grid.m1}; pass the rho_grid0 the run used"
        )
    return rho


def _refit(surfaces, grid, n=6000):
    """Coarse re-fit of every surface on ``grid`` from samples of the accurate one."""
    U = landmark_params(n, grid.height)
    return [fit_surface(U, np.asarray(s.evaluate(U)), grid) for s in surfaces]


def run_level(surfaces, states, level, *, height, lambda_c, scale, options, progress=False,
              deadline=None):
    """One level ``L`` of the nonrigid stage (eq. 29) from the states of level ``L - 1``.

    Every state's ``rho`` is brought to the level's grid
    (:func:`rho_grid_for_level`; the identity for rigid states, exactly
    refined from a coarser level), then the poses and rhos are optimized on
    ``n_p0 * n_p_growth^(L-1)`` landmarks at gradient tolerance ``gtol0 * 2^-L``
    (up to 30 shapes, tighter above: :func:`~igl_tubecorr.correspondence.optimize.population_gtol`).

    Parameters
    ----------
    surfaces : list of BSplineSurface
        The shapes' fits ``x~_i``, all of one cylinder height.
    states : list of ShapeState
        The start (not modified).
    level : int
        ``L >= 1``.
    height : float
        The cylinder height ``h``.
    lambda_c : float
        Cut-off variance (:func:`igl_tubecorr.model.mdl.resolve_lambda_c`).
    scale : float
        Population size (:func:`igl_tubecorr.model.mdl.mesh_population_size`).
    options : NonrigidOptions
    progress : bool
    deadline : float or None
        A ``time.perf_counter()`` value after which the level stops
        (``--time-limit``); the record's ``stop`` is then ``"time_limit"``.

    Returns
    -------
    states : list of ShapeState (unit quaternions, rho of level ``L``)
    record : dict
        ``level``, ``rho_grid``, ``n_landmarks``, ``mdl_before`` / ``mdl_after``
        (on the level's landmarks), ``objective``, ``iterations``,
        ``evaluations``, ``rejected_folds``, ``message``, ``stop`` (why it
        stopped, :data:`~igl_tubecorr.correspondence.optimize.STOP_REASONS`),
        ``converged``, ``gtol``, ``max_gradient``, ``maxiter``, ``restarts``,
        ``min_jacobian_det`` (guard density) and ``min_jacobian_det_dense``,
        ``regularizer`` (the gains and the roundness they met,
        :func:`~igl_tubecorr.correspondence.roundness.roundness_regularizer`),
        ``seconds``.
    """
    o = options
    L = int(level)
    t0 = time.perf_counter()
    h = float(height)
    g = rho_grid_for_level(L, h, o.rho_grid0)
    states = [s.copy() for s in states]
    for s in states:
        s.rho = _rho_at(s, g)
    U = landmark_params(o.n_p0 * o.n_p_growth ** (L - 1), h)
    level_surfaces = surfaces
    if o.surface_grid0 is not None:
        m0, m1 = o.surface_grid0
        for _ in range(L - 1):
            m0, m1 = 2 * m0, 2 * m1 - 1
        level_surfaces = _refit(surfaces, CylinderGrid(m0, m1, h))
    fold_samples = o.fold_samples
    H, round_info = roundness_regularizer(g, surfaces, states, o.round_gains)
    obj = Objective(
        level_surfaces,
        states,
        U,
        lambda_c=lambda_c,
        scale=scale,
        free=("q", "t", "theta"),
        alpha_tau=o.alpha_tau,
        alpha_rho=o.alpha_rho,
        H=H,
        gauge_weight=o.gauge_weight,
        fold_check=lambda r, U=U: r.is_one_to_one(fold_samples, U=U),
        fold_samples=fold_samples,
        fold_barrier=(o.barrier_weight, o.barrier_delta) if o.barrier_weight > 0 else None,
    )
    x0 = obj.pack()
    mu0 = obj.mu(x0)
    gtol = population_gtol(o.gtol0 * 2.0 ** (-L), len(states))
    x, it = minimize(
        obj, x0, gtol=gtol, maxiter=o.cap(L), progress=progress,
        desc=f"nonrigid level {L}", maxcor=o.maxcor, deadline=deadline,
        flat_window=o.flat_window, flat_rtol=o.flat_rtol,
    )
    states = [s.normalized() for s in obj.unpack(x)]
    rec = {
        "level": L,
        "rho_grid": [g.m0, g.m1],
        "n_landmarks": len(U),
        "mdl_before": float(mu0),
        "mdl_after": float(obj.mu(x)),
        "objective": it["f"],
        "iterations": it["iterations"],
        "evaluations": it["evaluations"],
        "rejected_folds": it["rejected_folds"],
        "message": it["message"],
        "stop": it["stop"],
        "converged": it["converged"],
        "gtol": gtol,
        "max_gradient": it["max_gradient"],
        "maxiter": o.cap(L),
        "restarts": it["restarts"],
        "min_jacobian_det": float(min(s.rho.min_jacobian_det(fold_samples) for s in states)),
        # a denser look than the guard's, for the record
        "min_jacobian_det_dense": float(min(s.rho.min_jacobian_det(8) for s in states)),
        "regularizer": round_info,
        "seconds": time.perf_counter() - t0,
    }
    log.info("nonrigid level %d: %s", L, rec)
    warn_unconverged(f"nonrigid level {L}", rec)
    return states, rec


def nonrigid_correspondence(
    shapes,
    states,
    *,
    levels=3,
    lambda_c,
    alpha_rho=0.2,
    alpha_tau=1e6,
    n_p0=250,
    gtol0=0.01,
    progress=False,
    callback=None,
    rho_grid0=None,
    surface_grid0=None,
    grid=None,
    start_level=1,
    maxiter=(400, 200, 100),
    gauge_weight=1.0,
    fold_samples=3,
    n_eval=4000,
    n_samples=DEFAULT_FIT_SAMPLES,
    maxcor=20,
    round_gains=NonrigidOptions.round_gains,
):
    """Multiresolution nonrigid MDL correspondence (§6, eq. 29): :func:`run_level` per level.

    Parameters
    ----------
    shapes : list of ParamShape
        The population (shapes without a ``surface`` are fitted at ``grid``).
    states : list of ShapeState
        Start (the rigid correspondence, or a checkpoint of a previous level).
    levels : int, default=3
        Last level ``L``.
    lambda_c : float or None
        Cut-off variance (use the rigid stage's ``info["lambda_c"]``); None:
        :func:`igl_tubecorr.model.mdl.resolve_lambda_c`'s default.
    alpha_rho : float, default=0.2
        Weight of the Dirichlet regularizer (eqs. 29, 34).
    alpha_tau : float, default=1e6
        Weight of the quaternion penalty (eq. 27).
    n_p0 : int, default=250
        Landmarks of level 1; level ``L`` has ``n_p0 * 4^(L-1)``.
    gtol0 : float, default=0.01
        Level ``L`` stops at scipy ``gtol = gtol0 * 2^-L`` (§7.3).
    progress : bool
        tqdm bars on stderr.
    callback : callable or None
        ``callback(level, states, info)`` after each level (checkpoints).
    rho_grid0 : (m0, m1) or None
        Level-1 reparametrization grid; default ``(4, round(4 h/2pi) + 1)``.
    surface_grid0 : (m0, m1) or None
        When given, re-fit each shape's surface per level on this grid
        refined ``L-1`` times (the paper's ``x~_i^L``); default None keeps
        the one accurate fit at every level (see the module docstring).
    grid : CylinderGrid or (m0, m1) or None
        Accurate surface grid for shapes without a fitted surface.
    start_level : int, default=1
        First level to run (resume: states hold rho of level
        ``start_level - 1``, refined here).
    maxiter : int or sequence of int, default=(400, 200, 100)
        Iteration cap per level (the last entry repeats for further levels).
        The coarse levels are cheap and carry the large moves (a feature
        sliding along the tube), so they get the larger budgets; in our
        runs the levels rarely reach the paper's gradient tolerance before
        the cap.
    gauge_weight : float, default=1.0
        Weight of the penalty on the population's mean ``u0`` shift.
    fold_samples : int, default=3
        Samples per knot interval of the one-to-one check.
    maxcor : int, default=20
        L-BFGS memory (corrections kept).
    round_gains : (float, float), default=(0, 0)
        Extra weight of the regularizer on round sections, for rho's angular
        and axial displacement
        (:mod:`~igl_tubecorr.correspondence.roundness`); ``(0, 0)`` is the
        paper's eq. (34).
    n_eval : int, default=4000
        Landmarks of the level-independent MDL reported in ``info``
        (``info["mdl"]``), so levels compare on one landmark set.

    The options are checked by
    :class:`~igl_tubecorr.correspondence.options.NonrigidOptions`.

    Returns
    -------
    states : list of ShapeState (unit quaternions, rho of the last level)
    info : dict
        ``lambda_c``, per-level records (``levels``: the records of
        :func:`run_level`), ``mdl`` (``start`` and each level ``level_L`` on
        ``n_eval`` common landmarks), ``timings``.
    """
    t_start = time.perf_counter()
    h = check_shapes(shapes)
    if len(states) != len(shapes):
        raise TubecorrError(f"got {len(shapes)} shapes and {len(states)} states")
    levels, start_level = int(levels), int(start_level)
    if levels < 1 or not 1 <= start_level <= levels + 1:
        raise OptionError(
            f"need levels >= 1 and 1 <= start_level <= levels + 1; got {levels}, {start_level}"
        )
    options = NonrigidOptions(
        alpha_rho=alpha_rho, alpha_tau=alpha_tau, n_p0=n_p0, gtol0=gtol0, rho_grid0=rho_grid0,
        surface_grid0=surface_grid0, maxiter=maxiter, gauge_weight=gauge_weight,
        fold_samples=fold_samples, maxcor=maxcor, round_gains=round_gains)
    if int(n_eval) != n_eval or n_eval < 2:
        raise OptionError(f"n_eval must be a whole number >= 2; got {n_eval!r}")
    surfaces = fit_surfaces(shapes, grid, n_samples=n_samples)
    size = mesh_population_size(shapes)
    lc = resolve_lambda_c(lambda_c, size)
    U_eval = landmark_params(n_eval, h)

    def mdl(st):
        return float(mdl_gradient(population_landmarks(surfaces, st, U_eval), lc)[0])

    states = [s.copy() for s in states]
    info = {"lambda_c": lc, "levels": [], "mdl": {"start": mdl(states)}, "timings": {}}
    for L in range(start_level, levels + 1):
        states, rec = run_level(surfaces, states, L, height=h, lambda_c=lc, scale=size,
                                options=options,
                                progress=progress)
        info["mdl"][f"level_{L}"] = mdl(states)
        info["levels"].append(rec)
        info["timings"][f"level_{L}"] = rec["seconds"]
        if callback is not None:
            callback(L, [s.copy() for s in states], rec)
    info["timings"]["total"] = time.perf_counter() - t_start
    return states, info
