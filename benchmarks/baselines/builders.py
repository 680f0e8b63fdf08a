"""Correspondence builders that users would pick instead of ours (issue 8).

Every builder returns, for one input mesh, the points of a common template
on that mesh: an ``(n_t, 3)`` array whose row ``k`` is "the same point" on
every shape according to that method. The population is then aligned by
generalized Procrustes and measured exactly like our own correspondence.

- :func:`parametrization_points` -- the cylindrical parametrization alone:
  the template's parameters sampled on the mesh (no MDL, no rigid search).
- :func:`register_template` -- a template mesh registered onto the mesh,
  after a rigid initialization (:func:`rigid_init`: principal axes, every
  proper sign choice and a few turns about the long axis, each refined by
  rigid ICP), by one of

  * ``"nricp"``: optimal-step nonrigid ICP of Amberg et al. 2007,
    :func:`trimesh.registration.nricp_amberg`;
  * ``"cpd"``: coherent point drift, Myronenko & Song 2010
    (:class:`pycpd.DeformableRegistration`);
  * ``"gias3"``: gias3's iterative radial-basis-function registration
    (:func:`gias3.registration.RBF.rbfRegIterative`).

  The registered template vertices are finally projected onto the mesh
  (closest point, libigl), so that, like the parametrization-based methods,
  every corresponded point lies on its input surface and no method is
  charged for an off-surface offset.

Choices where the packages leave the user to decide are written in each
function's docstring; all are fixed here, not tuned per population.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from scipy.spatial import cKDTree

from igl_tubecorr.errors import OptionError

log = logging.getLogger(__name__)

#: template registration methods of :func:`register_template`
METHODS = ("nricp", "cpd", "gias3")


# --------------------------------------------------------------- helpers
def as_points(P, what="points"):
    P = np.ascontiguousarray(P, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0 or not np.all(np.isfinite(P)):
        raise OptionError(f"{what} must be a finite, non-empty (n, 3) array; found {P.shape}")
    return P


def subsample(P, n, rng):
    """At most ``n`` rows of ``P`` (seeded, without replacement, in order)."""
    if len(P) <= n:
        return P
    idx = np.sort(np.random.default_rng(rng).choice(len(P), size=n, replace=False))
    return P[idx]


def project_to_mesh(P, V, F):
    """Closest points of ``P (n, 3)`` on the mesh ``(V, F)`` (libigl AABB), ``(n, 3)``."""
    import igl

    _, _, C = igl.point_mesh_squared_distance(
        np.ascontiguousarray(P, dtype=np.float64), np.ascontiguousarray(V, dtype=np.float64),
        np.ascontiguousarray(F, dtype=np.int64))
    return np.ascontiguousarray(C, dtype=np.float64)


def kabsch(S, T):
    """Rotation ``R`` and translation ``t`` minimizing ``|R S + t - T|^2`` (no reflection)."""
    cs, ct = S.mean(axis=0), T.mean(axis=0)
    H = (S - cs).T @ (T - ct)
    U, _, Wt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Wt.T @ U.T)) or 1.0
    R = Wt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, ct - R @ cs


def principal_frame(P):
    """Centroid ``(3,)`` and principal axes (columns, largest variance first, det +1)."""
    c = P.mean(axis=0)
    w, E = np.linalg.eigh(np.cov((P - c).T))
    E = E[:, np.argsort(w)[::-1]]
    if np.linalg.det(E) < 0:
        E[:, 2] = -E[:, 2]
    return c, E


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


class _Closest:
    """Closest points on a target: its surface (libigl AABB) or, without faces, its points."""

    def __init__(self, T, F=None):
        self.T = T
        self.tree = cKDTree(T)
        self.F = None if F is None else np.ascontiguousarray(F, dtype=np.int64)
        if self.F is not None:
            import igl

            self.aabb = igl.AABB()
            self.aabb.init(T, self.F)

    def __call__(self, Y):
        if self.F is None:
            d, idx = self.tree.query(Y)
            return d, self.T[idx]
        d2, _, C = self.aabb.squared_distance(self.T, self.F, np.ascontiguousarray(Y))
        return np.sqrt(d2), C


def rigid_icp(S, closest, R, t, *, n_iter=30, tol=1e-7):
    """Rigid ICP of points ``S`` onto a target (``closest``: a :class:`_Closest`).

    Returns ``(R, t, d)``, ``d`` the symmetric mean distance at the final
    pose (source -> target surface, and target vertices -> nearest source point).
    """
    prev = np.inf
    for _ in range(n_iter):
        Y = S @ R.T + t
        dist, C = closest(Y)
        R, t = kabsch(S, C)
        err = dist.mean()
        if prev - err <= tol * (1.0 + err):
            break
        prev = err
    Y = S @ R.T + t
    d1 = closest(Y)[0].mean()
    d2 = cKDTree(Y).query(closest.T)[0].mean()
    return R, t, 0.5 * (d1 + d2)


def rigid_init(template_V, V, F=None, *, n_points=600, n_turns=4, n_iter=30, rng=0):
    """Rigid pose taking the template into the frame of a target mesh.

    Principal axes of both are matched for each of the 4 proper sign choices
    and ``n_turns`` rotations about the long axis (tubes are often
    near-round, so the minor axes are ambiguous); each start is refined by
    rigid ICP (``n_points`` subsampled template points to their closest
    points on the target surface, or on its vertices if ``F`` is None) and
    the pose with the lowest symmetric mean distance wins. This is what a
    careful user does before a nonrigid registration, which needs a close
    start. A shape with a rigid symmetry that swaps its ends (a straight or
    circular-arc tube of constant section) can come out end-swapped: no
    rigid criterion can tell.

    Parameters
    ----------
    template_V : (n_t, 3)
    V : (n_v, 3), F : (m, 3) or None
        The target mesh (or, without ``F``, a point set).

    Returns
    -------
    R : (3, 3), t : (3,)
        ``template_V @ R.T + t`` lies on the target.
    """
    S = subsample(as_points(template_V, "template vertices"), n_points, rng)
    T = as_points(V, "target vertices")
    cs, Es = principal_frame(S)
    ct, Et = principal_frame(T)
    closest = _Closest(T, F)
    best = (np.inf, None, None)
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        flip = np.diag([sx, sy, sx * sy]).astype(np.float64)
        for k in range(n_turns):
            R0 = Et @ flip @ _rot_x(2 * np.pi * k / n_turns) @ Es.T
            t0 = ct - R0 @ cs
            R, t, d = rigid_icp(S, closest, R0, t0, n_iter=n_iter)
            if d < best[0]:
                best = (d, R, t)
    return best[1], best[2]


# --------------------------------------------------- the parametrization
def parametrization_points(V, F, template_u, *, height=2 * np.pi, method="harmonic"):
    """The template's parameters sampled on a mesh through its own parametrization.

    The "parametrization alone" baseline: each mesh is mapped to the cylinder
    (:func:`igl_tubecorr.parametrization.parametrize`, its deterministic end
    and origin rules, no search over end swaps or rotations), and point ``k``
    is the mesh point at parameter ``template_u[k]``.

    Returns
    -------
    (n_t, 3) float64, points on the mesh, in the mesh's frame.
    """
    from igl_tubecorr.parametrization import parametrize, sample_surface

    par = parametrize(V, F, method=method, height=height)
    Fp = par.F if getattr(par, "F", None) is not None else F
    return np.ascontiguousarray(
        sample_surface(V, Fp, par.u, np.asarray(template_u, dtype=np.float64), height=height),
        dtype=np.float64)


# ------------------------------------------------------- nonrigid methods
def nricp(template_V, template_F, V, F, *, steps=None, distance_threshold=0.1):
    """Optimal-step nonrigid ICP (Amberg et al. 2007) of a template onto a mesh.

    :func:`trimesh.registration.nricp_amberg` with its own stiffness schedule
    (``steps=None``: stiffness 0.01 -> 0.03 with landmark and normal terms
    fading out, then 0.01 without, at most 10 iterations per step), its
    closest-point matching on the target faces, and its distance threshold
    (``0.1`` of the template's scale, since it normalizes by the source's
    bounding box). The template must already be rigidly placed on the target.

    Returns
    -------
    (n_t, 3) float64, registered template vertices.
    """
    import trimesh
    from trimesh.registration import nricp_amberg

    # nricp_amberg normalizes (mutates) both meshes: give it copies
    src = trimesh.Trimesh(np.array(template_V, dtype=np.float64),
                          np.array(template_F, dtype=np.int64), process=False)
    tgt = trimesh.Trimesh(np.array(V, dtype=np.float64), np.array(F, dtype=np.int64),
                          process=False)
    out = nricp_amberg(src, tgt, steps=steps, distance_threshold=distance_threshold)
    return np.ascontiguousarray(out, dtype=np.float64)


def _gaussian(A, B, beta):
    d2 = np.sum(A * A, axis=1)[:, None] + np.sum(B * B, axis=1)[None, :] - 2.0 * A @ B.T
    return np.exp(-np.maximum(d2, 0.0) / (2.0 * beta * beta))


def cpd(template_V, V, *, n_source=600, n_target=1500, alpha=2.0, beta=2.0, w=0.0,
        max_iterations=60, tolerance=1e-4, rng=0):
    """Coherent point drift (Myronenko & Song 2010) of a template onto a point set.

    Both point sets are first normalized (centred on the target's centroid,
    divided by the target's RMS radius), as the CPD paper prescribes, so
    that pycpd's defaults ``alpha = beta = 2`` mean the same on every
    population. pycpd solves a dense ``M x M`` system per iteration, so the
    drift is estimated on ``n_source`` template vertices (seeded subset) and
    ``n_target`` target vertices; the displacement field of CPD,
    ``v(z) = sum_k G(z, y_k) w_k`` with the Gaussian kernel ``G`` of width
    ``beta``, is defined everywhere and is evaluated at all template vertices.

    Returns
    -------
    (n_t, 3) float64, displaced template vertices.
    """
    from pycpd import DeformableRegistration

    Y_all = as_points(template_V, "template vertices")
    X = subsample(as_points(V, "target vertices"), n_target, rng)
    c = X.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((X - c) ** 2, axis=1))))
    Xn = (X - c) / s
    Yn_all = (Y_all - c) / s
    Yn = subsample(Yn_all, n_source, np.random.default_rng(rng).integers(2**31))
    reg = DeformableRegistration(X=Xn, Y=Yn, alpha=alpha, beta=beta, w=w,
                                 max_iterations=int(max_iterations), tolerance=tolerance)
    reg.register()
    out = Yn_all + _gaussian(Yn_all, Yn, beta) @ reg.W
    return np.ascontiguousarray(out * s + c, dtype=np.float64)


def gias3_rbf(template_V, V, *, n_target=2000, max_it=20, max_knots=200, max_knots_per_it=20,
              min_knot_dist=None, rng=0):
    """gias3's iterative RBF registration of a template onto a point set.

    :func:`gias3.registration.RBF.rbfRegIterative` with its default
    non-uniform Gaussian basis and alternating (``"alt"``) closest-point
    directions; knots are added greedily where the error is largest, at least
    ``min_knot_dist`` apart (default 10 % of the target's RMS radius, i.e. the
    package's fixed 5 mm default for a 50 mm shape, but scaled to the
    population), at most ``max_knots`` in total and ``max_knots_per_it`` per
    iteration, ``max_it`` iterations. The target is ``n_target`` of its
    vertices (seeded subset).

    Returns
    -------
    (n_t, 3) float64, registered template vertices.
    """
    from gias3.registration import RBF

    Y = as_points(template_V, "template vertices")
    X = subsample(as_points(V, "target vertices"), n_target, rng)
    r = float(np.sqrt(np.mean(np.sum((X - X.mean(axis=0)) ** 2, axis=1))))
    if min_knot_dist is None:
        min_knot_dist = 0.1 * r
    out, _, _, _ = RBF.rbfRegIterative(
        Y, X, dist_mode="alt", max_it=int(max_it), max_knots=int(max_knots),
        max_knots_per_it=int(max_knots_per_it), min_knot_dist=float(min_knot_dist),
        verbose=False)
    return np.ascontiguousarray(out, dtype=np.float64)


def register_template(method, template_V, template_F, V, F, *, project=True, rng=0,
                      **options):
    """Rigidly place the template on a mesh, register it nonrigidly, project.

    Parameters
    ----------
    method : {"nricp", "cpd", "gias3"}
    template_V : (n_t, 3), template_F : (n_f, 3)
        The template mesh (any pose).
    V : (n_v, 3), F : (m, 3)
        The target mesh.
    project : bool, default=True
        Move each registered vertex to its closest point on the target.
    **options
        Options of :func:`nricp`, :func:`cpd` or :func:`gias3_rbf`.

    Returns
    -------
    points : (n_t, 3) float64, in the target's frame
    info : dict
        ``seconds`` (rigid, nonrigid), ``rms_to_surface`` before projection.
    """
    if method not in METHODS:
        raise OptionError(f"unknown template registration {method!r}; choose from {METHODS}")
    template_V = as_points(template_V, "template vertices")
    V = as_points(V, "target vertices")
    t0 = time.perf_counter()
    R, t = rigid_init(template_V, V, F, rng=rng)
    T0 = template_V @ R.T + t
    t1 = time.perf_counter()
    if method == "nricp":
        P = nricp(T0, template_F, V, F, **options)
    elif method == "cpd":
        P = cpd(T0, V, rng=rng, **options)
    else:
        P = gias3_rbf(T0, V, rng=rng, **options)
    t2 = time.perf_counter()
    C = project_to_mesh(P, V, F)
    rms = float(np.sqrt(np.mean(np.sum((C - P) ** 2, axis=1))))
    info = {"seconds_rigid": t1 - t0, "seconds_nonrigid": t2 - t1, "rms_to_surface": rms}
    return (C if project else P), info
