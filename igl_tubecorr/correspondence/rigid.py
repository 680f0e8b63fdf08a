"""Rigid correspondence (paper §5, Fig. 1a).

Three steps, each started from the previous one:

1. principal-axes pose (§5.1) with the end choice of every shape
   (:func:`principal_axes_init`), or the poses and ends chosen on the whole
   shapes (:mod:`~igl_tubecorr.correspondence.ends`), each ``phi`` then
   started at the geometric angle (``_canonical_phi``), not at the origin
   vertex;
2. parameter-space rotations ``phi_i`` with the pose fixed (eq. 26): a coarse
   search over angles (``mu`` is multimodal in ``phi``) followed by L-BFGS on
   the description length (:func:`align_rotations`), after a
   generalized-Procrustes sweep that re-chooses every shape's ``phi``, end
   choice and pose together against the population mean
   (:func:`procrustes_refine`; not in the paper, see there);
3. full rigid L-BFGS over quaternions, translations and ``phi`` with the
   quaternion penalty (eq. 27).
"""

from __future__ import annotations

import logging
import time

import igl
import numpy as np

from igl_tubecorr._geometry import (
    TWO_PI,
    kabsch,
    perpendicular,
    principal_frame,
    vertex_areas,
    wrap_angle,
)
from igl_tubecorr.correspondence.chain import population_landmarks, shape_landmarks
from igl_tubecorr.correspondence.objective import Objective
from igl_tubecorr.correspondence.optimize import minimize, population_gtol, warn_unconverged
from igl_tubecorr.correspondence.options import RigidOptions
from igl_tubecorr.correspondence.surfaces import (
    DEFAULT_FIT_SAMPLES,
    check_shapes,
    fit_surfaces,
    landmark_params,
)
from igl_tubecorr.correspondence.transforms import PROPER_SIGNS, ShapeState, matrix_to_quat
from igl_tubecorr.errors import OptionError, TubecorrError
from igl_tubecorr.model.mdl import mdl_gradient, mesh_population_size, resolve_lambda_c

log = logging.getLogger(__name__)

__all__ = [
    "rigid_correspondence",
    "run_rigid",
    "principal_axes_init",
    "align_rotations",
    "procrustes_refine",
]


def _principal_axes(V, F):
    """Vertex mean ``c`` and principal axes ``E`` (columns, descending, det +1), extents.

    The covariance is area-weighted (each vertex carries a third of its faces'
    area) so that it does not depend on how densely a region is meshed; the
    centre is the plain vertex mean (§5.1).
    """
    V = np.asarray(V, dtype=np.float64)
    return principal_frame(V, vertex_areas(V, np.asarray(F, dtype=np.int64)),
                           center=V.mean(axis=0))


def _end_centroids(surface, height, n=64):
    """Centroids of the surface's two parameter ends ``x~(., 0)``, ``x~(., h)``, ``(2, 3)``."""
    u0 = np.arange(n) * TWO_PI / n
    lo = surface.evaluate(np.column_stack([u0, np.zeros(n)])).mean(axis=0)
    hi = surface.evaluate(np.column_stack([u0, np.full(n, height)])).mean(axis=0)
    return np.stack([lo, hi])


def principal_axes_init(shapes, surfaces, U, *, reference=None, minor_axes_swap=True,
                        poses=None, fixed=None):
    """Principal-axes pose and end choice of every shape (§5.1, eq. 22).

    For every shape the four proper sign choices of its principal axes are
    scored by the squared closest-point distance of its surface samples
    ``x~_i(U)`` to the reference mesh (eq. 22, one libigl AABB tree); the end choice
    (``swap``) is then the one whose parametrization ends ``x~(., 0)`` and
    ``x~(., h)`` land nearest the reference's ends in the model frame, so
    that no shape is matched end to end reversed (METHOD_NOTES); as swapping
    every shape together changes nothing, the majority keeps its own ends
    (fewest swaps). The pose is
    chosen by geometry and the ends by the parametrization: the swap does not
    move the surface, only which of its ends is ``u1 = 0``.

    Parameters
    ----------
    shapes : list of ParamShape
    surfaces : list of surfaces (``evaluate``)
    U : (n, 2) sample parameters for eq. (22)
    reference : int or None
        Index of the reference shape; default the shape whose principal
        extents are nearest the population median (a typical member).
    minor_axes_swap : bool, default=True
        Also try the four rotations with the second and third principal axes
        exchanged (8 candidates instead of the paper's 4): when a tube's
        cross-section is nearly round or its two widths vary independently
        across the population, the order of the minor axes is arbitrary and
        the paper's 4 candidates cannot undo a quarter turn about the axis.
        Eq. (22) still decides, so this never picks a worse-fitting pose.

    poses, fixed : lists (one per shape) or None
        Start poses ``(R, t)`` (file frame -> a common frame) and end choices
        made before this stage, on the whole shapes
        (:func:`igl_tubecorr.correspondence.ends.orient_population`): the
        states take these poses (the common frame centred at the mean of the
        shapes' centres) and ``swap=False`` for the ``fixed`` shapes (their
        parametrizations already start at the chosen end); the others get the
        end whose parametrization ends land nearest the fixed shapes' mean
        ends. Eq. (22) is not evaluated then.

    Returns
    -------
    states : list of ShapeState (``t = 0``: centred at the origin, ``phi = 0``)
    info : dict (reference index, per-shape eq. 22 errors)
    """
    h = check_shapes(shapes)
    if poses is not None:
        return _given_poses_init(shapes, surfaces, h, poses, fixed, reference)
    axes = [_principal_axes(s.V, s.F) for s in shapes]
    ext = np.array([a[2] for a in axes])
    if reference is None:
        med = np.median(ext, axis=0)
        reference = int(np.argmin(np.linalg.norm(ext - med, axis=1)))
    r = int(reference)
    ends = [_end_centroids(s, h) for s in surfaces]

    # reference: the sign choice that points its parametrization axis (end 0 ->
    # end 1) along the positive principal axis it is most aligned with
    c_r, E_r, _ = axes[r]
    a_p = E_r.T @ (ends[r][1] - ends[r][0])
    k = int(np.argmax(np.abs(a_p)))
    s_r = next(s for s in PROPER_SIGNS if s[k] * a_p[k] >= 0)
    R_r = s_r[:, None] * E_r.T
    V_ref = np.ascontiguousarray((np.asarray(shapes[r].V) - c_r) @ R_r.T)
    F_ref = np.ascontiguousarray(shapes[r].F, dtype=np.int64)
    ends_ref = (ends[r] - c_r) @ R_r.T
    # one AABB tree of the reference for every query (point_mesh_squared_distance
    # would rebuild it for each of the 8 candidates of every shape)
    tree = igl.AABB()
    tree.init(V_ref, F_ref)

    states, errors = [], []
    for i, surf in enumerate(surfaces):
        c, E, _ = axes[i]
        if i == r:
            R, err = R_r, 0.0
        else:
            P = np.asarray(surf.evaluate(U), dtype=np.float64) - c
            best = None
            cands = [sg[:, None] * E.T for sg in PROPER_SIGNS]
            if minor_axes_swap:
                # the two minor axes exchanged (third negated to stay proper)
                Ep = np.column_stack([E[:, 0], E[:, 2], -E[:, 1]])
                cands += [sg[:, None] * Ep.T for sg in PROPER_SIGNS]
            for Rc in cands:
                d2, _, _ = tree.squared_distance(V_ref, F_ref, np.ascontiguousarray(P @ Rc.T))
                e = float(np.mean(d2))
                if best is None or e < best[0]:
                    best = (e, Rc)
            err, R = best
        e_m = (ends[i] - c) @ R.T
        keep = np.sum((e_m - ends_ref) ** 2)
        flip = np.sum((e_m[::-1] - ends_ref) ** 2)
        swap = bool(flip < keep)
        states.append(
            ShapeState(swap=swap, center=c, q=matrix_to_quat(R), t=np.zeros(3), phi=0.0, height=h)
        )
        errors.append(err)
    # swapping every shape together is a global gauge (same MDL): keep the
    # parametrization's own end rule for the majority of the shapes
    if 2 * sum(st.swap for st in states) > len(states):
        for st in states:
            st.swap = not st.swap
    return states, {"reference": r, "init_errors": errors}


def _given_poses_init(shapes, surfaces, h, poses, fixed, reference):
    """:func:`principal_axes_init` from poses and end choices made on the whole shapes."""
    n = len(shapes)
    fixed = [bool(f) for f in (fixed if fixed is not None else [True] * n)]
    if len(poses) != n or len(fixed) != n:
        raise TubecorrError(f"need one start pose and end flag per shape ({n}); got "
                            f"{len(poses)} and {len(fixed)}")
    cs = [np.asarray(s.V, dtype=np.float64).mean(axis=0) for s in shapes]
    Rs = [np.asarray(R, dtype=np.float64) for R, _ in poses]
    moved = [R @ c + np.asarray(t, dtype=np.float64) for (R, t), c in zip(poses, cs, strict=True)]
    m = np.mean(moved, axis=0)
    states = [ShapeState(swap=False, center=c, q=matrix_to_quat(R), t=x - m, phi=0.0, height=h)
              for c, R, x in zip(cs, Rs, moved, strict=True)]
    ends_m = [st.to_model(_end_centroids(surf, h)) for st, surf in
              zip(states, surfaces, strict=True)]
    ref_ends = np.mean([e for e, f in zip(ends_m, fixed, strict=True) if f], axis=0)
    for st, e, f in zip(states, ends_m, fixed, strict=True):
        if not f:
            st.swap = bool(np.sum((e[::-1] - ref_ends) ** 2) < np.sum((e - ref_ends) ** 2))
    axis = ref_ends[1] - ref_ends[0]
    for st, surf in zip(states, surfaces, strict=True):
        st.phi = _canonical_phi(st, surf, h, axis)
    r = int(reference) if reference is not None else int(np.flatnonzero(fixed)[0])
    return states, {"reference": r, "init_errors": [None] * n, "given_poses": True,
                    "fixed_ends": fixed}


def _canonical_phi(state, surface, h, axis, n=64, rings=(0.25, 0.5, 0.75)):
    """The parameter rotation putting common angle ``a`` at model-frame angle ``a``.

    With start poses from the whole shapes (:mod:`~igl_tubecorr.correspondence.ends`)
    every shape is already in the common frame, but ``u0 = 0`` of its own
    parametrization is wherever its origin vertex happened to be (a vertex of
    the start loop: another triangulation of the same surface puts it
    elsewhere). Starting every ``phi`` at 0 would make the coarse ``phi``
    search and L-BFGS start from triangulation-dependent angles, and on the
    nearly flat MDL in ``phi`` of nearly round shapes they stop at different
    angles: a remeshed twin then corresponds to its original with a tangential
    slip (0.4 mm on the bone phantoms, measured). So the start ``phi`` is
    geometric: on the rings ``u1 = rings * h`` the angle ``theta`` of each
    point about ``axis`` (the mean end-to-end direction) in a fixed plane
    frame is compared with the common angle ``a``; ``theta = s (a + phi) +
    c`` with ``s = +-1`` the sense of ``u0`` about the axis, and ``phi = -s c``
    makes ``theta = s a`` for every shape alike.
    """
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    e1 = perpendicular(a)
    e2 = np.cross(a, e1)
    alpha = np.arange(n) * TWO_PI / n
    probe = state.copy()
    probe.phi = 0.0
    z = []
    for f in rings:
        U = np.column_stack([alpha, np.full(n, f * h)])
        X = probe.to_model(np.asarray(surface.evaluate(probe.param_map(U)), dtype=np.float64))
        X = X - X.mean(axis=0)
        z.append(np.exp(1j * np.arctan2(X @ e2, X @ e1)))
    z = np.concatenate(z)
    al = np.tile(alpha, len(rings))
    # the sense of u0 about the axis: the one that makes theta - s a nearly constant
    best = max((1.0, -1.0), key=lambda s: abs(np.mean(z * np.exp(-1j * s * al))))
    c = float(np.angle(np.mean(z * np.exp(-1j * best * al))))
    return float(wrap_angle(-best * c))


def align_rotations(surfaces, states, U, *, n_angles=36, rounds=2, reference=0):
    """Coarse search of the parameter rotations ``phi_i`` (initialization of eq. 26).

    ``mu`` is multimodal in ``phi``, so each ``phi_i`` is first chosen among
    ``n_angles`` equally spaced angles by the least squared distance of the
    shape's model-frame samples ``x_i(U + (phi, 0))`` to a target: the
    shape ``reference`` (its ``phi`` kept) in the first round,
    the population mean in the later rounds (a generalized-Procrustes sweep in
    parameter space). Returns new states; the mean ``phi`` over shapes is then
    moved back to that of the input (the parameter-space gauge).
    """
    n_s = len(states)
    angles = np.arange(n_angles) * TWO_PI / n_angles
    n = len(U)
    # samples of every shape at every trial angle: (n_s, n_angles, n, 3)
    Ua = np.concatenate([np.column_stack([U[:, 0] + a, U[:, 1]]) for a in angles])
    cand = []
    for surf, st in zip(surfaces, states, strict=True):
        s0 = st.copy()
        s0.rho = None
        cand.append(shape_landmarks(surf, s0, Ua).reshape(n_angles, n, 3))
    # cand[i][a] is shape i at phi_i + angles[a]
    pick = np.zeros(n_s, dtype=np.int64)
    ref = int(reference)
    target = cand[ref][0]
    for rnd in range(rounds):
        for i in range(n_s):
            if rnd == 0 and i == ref:
                continue
            err = np.sum((cand[i] - target[None]) ** 2, axis=(1, 2))
            pick[i] = int(np.argmin(err))
        target = np.mean([cand[i][pick[i]] for i in range(n_s)], axis=0)
    out = []
    for st, p in zip(states, pick, strict=True):
        s = st.copy()
        s.phi = float(st.phi + angles[p])
        out.append(s)
    # gauge: keep the circular mean of phi where it was
    shift = np.angle(np.mean(np.exp(1j * np.array([s.phi for s in out])))) - np.angle(
        np.mean(np.exp(1j * np.array([s.phi for s in states])))
    )
    for s in out:
        s.phi = float(wrap_angle(s.phi - shift))
    return out


#: Procrustes candidates within this fraction of the least residual count as a tie
PROCRUSTES_TIE = 0.01


def procrustes_refine(surfaces, states, U, *, n_angles=36, rounds=3, swaps=True):
    """Re-choose every shape's discrete correspondence against the population mean.

    A generalized-Procrustes sweep over the discrete choices: for each shape,
    every trial parameter rotation ``phi_i + 2 pi k / n_angles`` (and, with
    ``swaps``, both end choices) gives landmarks ``x_i(U)`` in correspondence
    with the current mean ``M``; the best rigid pose of each candidate is the
    orthogonal Procrustes (Kabsch) fit to ``M``, and the candidate with the
    least residual is kept, pose included. The mean is recomputed after each
    sweep. Unlike :func:`principal_axes_init` (closest points, pose fixed by
    the principal axes) and :func:`align_rotations` (``phi`` with the pose
    fixed), the pose and ``phi`` are chosen together, so a shape whose
    principal axes are rotated about the tube axis (e.g. a bent tube whose
    minor axes are nearly equal) is not stuck in the narrow valley where a
    spatial rotation trades against ``phi`` (eq. 27).

    Returns new states and the number of shapes whose choice changed in the
    last sweep. The circular mean of ``phi`` is kept (parameter-space gauge).
    """
    angles = np.arange(n_angles) * TWO_PI / n_angles
    n = len(U)
    Ua = np.concatenate([np.column_stack([U[:, 0] + a, U[:, 1]]) for a in angles])
    phi0 = np.array([st.phi for st in states])
    states = [st.copy() for st in states]
    # input-frame candidate landmarks: cand[i][(swap, angle)] -> (n, 3)
    free = [bool(swaps)] * len(states) if np.ndim(swaps) == 0 else [bool(f) for f in swaps]
    cands = []
    for surf, st, fr in zip(surfaces, states, free, strict=True):
        c = []
        for sw in ([st.swap, not st.swap] if fr else [st.swap]):
            s0 = st.copy()
            s0.rho, s0.swap = None, sw
            P = np.asarray(surf.evaluate(s0.param_map(Ua)), dtype=np.float64)
            c.append((sw, P.reshape(n_angles, n, 3)))
        cands.append(c)
    changed = 0
    for _ in range(int(rounds)):
        M = np.mean([shape_landmarks(surf, st, U) for surf, st in
                     zip(surfaces, states, strict=True)], axis=0)
        Mc = M - M.mean(axis=0)
        changed = 0
        for i, st in enumerate(states):
            trials = []
            for sw, P in cands[i]:
                for a in range(n_angles):
                    R, _ = kabsch(P[a], M)
                    e = float(np.sum(((P[a] - P[a].mean(axis=0)) @ R.T - Mc) ** 2))
                    trials.append((e, sw, a, R, P[a].mean(axis=0)))
            # the end choice of the least residual; within it, angles tied with the best
            # (within PROCRUSTES_TIE) go to the least change: on a shape whose residual is
            # flat in phi (axisymmetric: the pose turns with phi) the choice is noise,
            # and a remeshed twin took another angle than its original (1.8 mm apart)
            top = min(trials, key=lambda tr: tr[0])
            near = [tr for tr in trials
                    if tr[1] == top[1] and tr[0] <= top[0] * (1 + PROCRUSTES_TIE)]
            best = min(near, key=lambda tr: (min(tr[2], n_angles - tr[2]), tr[0]))
            _, sw, a, R, pm = best
            if sw != st.swap or a != 0:
                changed += 1
            st.swap = sw
            st.phi = float(st.phi + angles[a])
            st.q = matrix_to_quat(R)
            st.t = M.mean(axis=0) - R @ (pm - st.center)
            # later sweeps re-index the candidates from the new phi
            cands[i] = [(w, np.roll(Pw, -a, axis=0)) for w, Pw in cands[i]]
    shift = np.angle(np.mean(np.exp(1j * np.array([s.phi for s in states])))) - np.angle(
        np.mean(np.exp(1j * phi0))
    )
    for s in states:
        s.phi = float(wrap_angle(s.phi - shift))
    return states, changed


def rigid_correspondence(
    shapes,
    *,
    lambda_c=None,
    n_landmarks=4000,
    grid=None,
    gtol=0.01,
    alpha_tau=1e6,
    progress=False,
    n_init=1000,
    n_angles=36,
    maxiter=500,
    reference=None,
    n_samples=DEFAULT_FIT_SAMPLES,
    minor_axes_swap=True,
    coarse_first=True,
    procrustes=True,
):
    """Rigid MDL correspondence of a population of tubes (§5, eqs. 22–27).

    Parameters
    ----------
    shapes : list of ParamShape
        Parametrized tubes, all with the same ``height``; a shape that carries
        no ``surface`` is fitted here (``bspline.fit_mesh`` at ``grid``).
    lambda_c : float or None
        Cut-off variance of eq. (15), squared input units. Default
        ``model.default_lambda_c(size)`` with ``size`` the population's
        area-weighted RMS radius (:func:`igl_tubecorr.model.mdl.mesh_population_size`);
        it is fixed for the whole run and returned in ``info["lambda_c"]``.
    n_landmarks : int, default=4000
        Landmarks ``U`` of eqs. (26)–(27) (``bspline.uniform_parameters``).
    grid : CylinderGrid or (m0, m1) or None
        Surface grid for shapes without a fitted surface; default
        ``32 x (32 h / 2pi + 1)`` (§5).
    gtol : float, default=0.01
        Gradient tolerance (§7.3), scipy's ``gtol`` (largest component of
        the scaled gradient).
    alpha_tau : float, default=1e6
        Weight of the quaternion penalty ``(1 - |q|)^2`` (eq. 27).
    progress : bool
        tqdm bars on stderr.
    n_init : int, default=1000
        Samples for eq. (22) and the coarse ``phi`` search.
    n_angles : int, default=36
        Angles tried per shape in the coarse ``phi`` search.
    maxiter : int, default=500
        Iteration cap of each L-BFGS run.
    reference : int or None
        Reference shape of §5.1 (default: the most typical one).
    n_samples : int, default=10000
        Mesh samples per surface fit (§7.3).
    minor_axes_swap : bool, default=True
        See :func:`principal_axes_init`.
    coarse_first : bool, default=True
        Run eq. (27) on the ``n_init`` landmarks before the ``n_landmarks``
        ones (same objective, cheaper steps for the bulk of the iterations).
    procrustes : bool, default=True
        After the coarse ``phi`` search, run :func:`procrustes_refine` on the
        ``n_init`` landmarks and keep its states when they lower the MDL on
        the ``n_landmarks`` landmarks (they did on 30 bent elliptic tubes,
        21.7 -> 11.8; without it eq. 27 stopped at its iteration caps at
        15.9, with ~10 shapes about 1 rad off in ``phi`` and pose about the
        tube axis).

    The options are checked by :class:`~igl_tubecorr.correspondence.options.RigidOptions`;
    the surfaces are fitted, ``lambda_c`` resolved and :func:`run_rigid` does
    the work (the pipeline calls it directly, on its own fits and ``lambda_c``).

    Returns
    -------
    states : list of ShapeState (unit quaternions, ``rho = None``)
    info : dict
        ``lambda_c``, ``size``, ``reference``, ``mdl`` (``initial``: principal
        axes; ``phi_search``; ``procrustes``: after the Procrustes sweep,
        when kept; ``phi``: after eq. 26; ``rigid``: after eq. 27,
        all on the same ``n_landmarks`` landmarks), ``iterations``,
        ``timings`` (seconds), ``swaps``, ``initial_states`` (the
        principal-axes states of Fig. 1a, as ``ShapeState.to_dict()``).
    """
    options = RigidOptions(gtol=gtol, alpha_tau=alpha_tau, n_init=n_init, n_angles=n_angles,
                           maxiter=maxiter, reference=reference,
                           minor_axes_swap=minor_axes_swap, coarse_first=coarse_first,
                           procrustes=procrustes)
    check_shapes(shapes)
    if int(n_landmarks) < 2:
        raise OptionError(f"need n_landmarks >= 2; got {n_landmarks}")
    t = time.perf_counter()
    surfaces = fit_surfaces(shapes, grid, n_samples=n_samples)
    t_fit = time.perf_counter() - t
    size = mesh_population_size(shapes)
    lc = resolve_lambda_c(lambda_c, size)
    states, info = run_rigid(shapes, surfaces, lambda_c=lc, scale=size,
                             n_landmarks=n_landmarks, options=options, progress=progress)
    info["timings"] = {"fit": t_fit, **info["timings"]}
    return states, info


def run_rigid(shapes, surfaces, *, lambda_c, scale, n_landmarks, options, progress=False,
              start_poses=None, fixed_ends=None):
    """The rigid stage on fitted surfaces with a resolved ``lambda_c`` (§5, Fig. 1a).

    Parameters
    ----------
    shapes : list of ParamShape
        The meshes (principal axes, eq. 22).
    surfaces : list of BSplineSurface
        Their fits ``x~_i`` (:func:`~igl_tubecorr.correspondence.surfaces.fit_surfaces`).
    lambda_c : float
        Cut-off variance (:func:`igl_tubecorr.model.mdl.resolve_lambda_c`).
    scale : float
        Population size (:func:`igl_tubecorr.model.mdl.mesh_population_size`),
        the unit of the optimizer's translations.
    n_landmarks : int
    options : RigidOptions
    progress : bool
    start_poses, fixed_ends : lists or None
        Start poses and decided ends from the whole shapes
        (:func:`principal_axes_init`'s ``poses``/``fixed``): the shapes with a
        fixed end are never swapped by this stage (neither by the Procrustes
        sweep).

    Returns
    -------
    states, info : as :func:`rigid_correspondence` (``info["timings"]`` without ``fit``).
    """
    t_start = time.perf_counter()
    h = check_shapes(shapes)
    o = options
    lc, size = float(lambda_c), float(scale)
    gtol = population_gtol(o.gtol, len(shapes))  # the paper's 0.01 up to 30 shapes
    timings = {}
    U = landmark_params(n_landmarks, h)
    U0 = landmark_params(o.n_init, h)

    def mdl(states):
        return float(mdl_gradient(population_landmarks(surfaces, states, U), lc)[0])

    t = time.perf_counter()
    states, info0 = principal_axes_init(
        shapes, surfaces, U0, reference=o.reference, minor_axes_swap=o.minor_axes_swap,
        poses=start_poses, fixed=fixed_ends,
    )
    free_ends = True if start_poses is None else [not f for f in info0["fixed_ends"]]
    timings["principal_axes"] = time.perf_counter() - t
    initial_states = [st.to_dict() for st in states]
    mdls = {"initial": mdl(states)}

    t = time.perf_counter()
    states = align_rotations(
        surfaces, states, U0, n_angles=o.n_angles, reference=info0["reference"]
    )
    mdls["phi_search"] = mdl(states)
    if o.procrustes:
        cand, n_changed = procrustes_refine(surfaces, states, U0, n_angles=o.n_angles,
                                            swaps=free_ends)
        mu_c = mdl(cand)
        if mu_c < mdls["phi_search"]:
            states = cand
            mdls["procrustes"] = mu_c
        log.info("Procrustes sweep: MDL %.4f -> %.4f (%d shapes changed, %s)",
                 mdls["phi_search"], mu_c, n_changed,
                 "kept" if mu_c < mdls["phi_search"] else "discarded")
    obj = Objective(surfaces, states, U, lambda_c=lc, scale=size, free=("phi",))
    x, it_phi = minimize(obj, obj.pack(), gtol=gtol, maxiter=o.maxiter, progress=progress,
                         desc="rigid: phi (eq. 26)")
    states = obj.unpack(x)
    mdls["phi"] = it_phi["mu"]
    timings["phi"] = time.perf_counter() - t

    t = time.perf_counter()
    it_coarse = None
    if o.coarse_first and o.n_init < n_landmarks:
        # eq. (27) on the n_init landmarks first (a quarter of the cost per
        # step), then polished on the full set: the long, narrow valley where
        # a spatial rotation about the tube axis trades against phi is
        # crossed on the cheap landmarks
        obj = Objective(surfaces, states, U0, lambda_c=lc, scale=size,
                        free=("q", "t", "phi"), alpha_tau=o.alpha_tau)
        x, it_coarse = minimize(obj, obj.pack(), gtol=gtol, maxiter=o.maxiter,
                                progress=progress, desc="rigid: pose + phi, coarse")
        states = [s.normalized() for s in obj.unpack(x)]
        mdls["rigid_coarse"] = mdl(states)
    obj = Objective(surfaces, states, U, lambda_c=lc, scale=size, free=("q", "t", "phi"),
                    alpha_tau=o.alpha_tau)
    x, it_full = minimize(obj, obj.pack(), gtol=gtol, maxiter=o.maxiter, progress=progress,
                          desc="rigid: pose + phi (eq. 27)")
    states = [s.normalized() for s in obj.unpack(x)]
    for s in states:
        s.phi = float(wrap_angle(s.phi))
    for name, it in (("phi (eq. 26)", it_phi), ("pose + phi (eq. 27)", it_full)):
        it.update(gtol=gtol, maxiter=o.maxiter)
        warn_unconverged(f"rigid stage, {name},", it)
    mdls["rigid"] = mdl(states)
    timings["full"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_start
    log.info("rigid MDL: %s", mdls)
    info = {
        "lambda_c": lc,
        "size": size,
        "n_landmarks": int(n_landmarks),
        "reference": info0["reference"],
        "init_errors": info0["init_errors"],
        "swaps": [bool(s.swap) for s in states],
        "initial_states": initial_states,
        "mdl": mdls,
        "iterations": {"phi": it_phi, "full": it_full}
        | ({} if it_coarse is None else {"full_coarse": it_coarse}),
        "timings": timings,
    }
    return states, info
