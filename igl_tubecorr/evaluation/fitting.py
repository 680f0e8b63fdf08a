"""Fitting a shape model to a surface: rigid pose and mode coefficients (eq. 38).

The fit minimizes a symmetric closest-point energy between the model surface
(the model's points on the common triangulation) and the target mesh,

    E(R, t, b) = 1/2 mean_k w_k |R x_k(b) + t - c_k|^2
               + 1/2 mean_j |R y_j(b) + t - p_j|^2,

where ``x_k(b) = mean_k + sum_i b_i modes_ik`` are the model's vertices,
``c_k`` their closest points on the mesh (weights ``w_k`` the vertex areas,
so the first term is a surface mean), ``p_j`` area-uniform sample points of
the mesh and ``y_j(b)`` their closest points on the posed model surface
(kept at fixed barycentric coordinates, so ``y_j`` is linear in ``b``).
The paper (§7.2) alternates a least-squares rigid pose and least-squares
model parameters; we do exactly that on this energy, re-finding the closest
points before each step: a weighted Kabsch step for ``(R, t)`` and a linear
least-squares step for ``b`` (optionally bounded to ``+-bound`` standard
deviations). The second term is the distance the measures report (from the
mesh to the model), the first keeps the model from sliding off parts of the
mesh it does not cover.
"""

from __future__ import annotations

import itertools
import logging

import igl
import numpy as np

from igl_tubecorr._geometry import as_mesh, barycentric, face_areas
from igl_tubecorr._threads import single_threaded_blas
from igl_tubecorr._tol import tol
from igl_tubecorr.errors import OptionError, TubecorrError
from igl_tubecorr.evaluation._geometry import MeshTarget, to_matrix

log = logging.getLogger(__name__)


def _rotation(w):
    """Rotation matrix ``exp([w]_x)`` (Rodrigues), ``w (3,)``."""
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        return np.eye(3) + K
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def _face_normals(V, F):
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def spatial_order(Q, *, cells=32):
    """A permutation of the points ``Q (n, 3)`` that visits them cell by cell of a
    ``cells^3`` grid over their bounding box.

    libigl's AABB queries are per point, so their results do not depend on the
    order, but coherent queries reuse the tree's cached nodes: on a colon mesh
    (17k faces, 200k query points) sorted queries took 0.40 s CPU against 0.90 s
    in random order, with bitwise identical results.
    """
    Q = np.asarray(Q, dtype=np.float64)
    if len(Q) < 2:
        return np.arange(len(Q))
    lo = Q.min(axis=0)
    ext = max(float(np.ptp(Q, axis=0).max()), 1e-300)
    k = np.minimum(((Q - lo) * (cells / ext)).astype(np.int64), cells - 1)
    return np.lexsort((k[:, 2], k[:, 1], k[:, 0]))


def closest_on(target, Q):
    """``target.closest(Q)`` (squared distances, closest points), queried in
    :func:`spatial_order`; the same values, in ``Q``'s order."""
    o = spatial_order(Q)
    sqd_s, C_s = target.closest(np.ascontiguousarray(Q[o]))
    sqd = np.empty_like(sqd_s)
    C = np.empty_like(C_s)
    sqd[o] = sqd_s
    C[o] = C_s
    return sqd, C


#: weight of the point-to-point residuals next to the point-to-plane ones
_P2P = 0.1


class _FitSetup:
    """What the fits of one target on one triangulation share over every ``m`` and both
    measures (R and G): the target's iteration points in a coherent query order and its
    face normals, the model's vertex subset and the faces around it."""

    def __init__(self, faces, n_t, target, n_fit=800):
        P_all = target.points
        self.P = P_all[: int(n_fit)] if n_fit else P_all  # the points are in random order
        # the mesh's points queried in a coherent order (see spatial_order), results unsorted
        self.oP = spatial_order(self.P)
        self.P_sorted = np.ascontiguousarray(self.P[self.oP])
        self.sub = (np.unique(np.linspace(0, n_t - 1, min(int(n_fit), n_t)).astype(np.int64))
                    if n_fit and n_fit < n_t else np.arange(n_t))
        self.fn_mesh = _face_normals(target.V, target.F)
        # the vertex areas at the subset, from the faces around it only
        self.F_sub = faces[np.isin(faces, self.sub).any(axis=1)]
        col = np.full(n_t, len(self.sub))
        col[self.sub] = np.arange(len(self.sub))
        self.corner_sub = col[self.F_sub]
        self.key = (id(faces), int(n_t), id(target), int(n_fit or 0))
        self._held = (faces, target)  # the ids of the key stay theirs while this lives


def _fit(mean, modes, sd, faces, target, *, pose=None, b=None, n_iter=8, bound=None,
         rtol=1e-3, fit_shape=True, n_fit=800, setup=None, start=None, with_state=False):
    """Fit pose and coefficients; return ``(b, pose 4x4, points, error)``.

    ``mean (n_t, 3)``, ``modes (m, n_t, 3)``, ``sd (m,)`` the coefficient
    standard deviations, ``target`` a :class:`MeshTarget`. ``pose`` maps the
    model frame to the target's frame. ``error`` is the mean distance from the
    target's sample points to the fitted surface.

    The iterations use ``n_fit`` of the target's sample points and about as
    many model vertices (an even subset of the vertex indices); the reported
    error uses all of the target's sample points.

    ``setup`` (a :class:`_FitSetup` of the same target, triangulation and
    ``n_fit``) and ``start`` (the state a fit with ``with_state=True`` returned
    as its fifth value, when ``pose`` and ``b``, padded with zeros, are that
    fit's result on the same mean and modes) save their recomputation: a fit
    over the modes ``1..m+1`` warm-started from the one over ``1..m`` begins
    where that one ended, the same surface at the same pose.
    """
    m = len(modes) if fit_shape else 0
    mk = len(modes)
    b = np.zeros(mk) if b is None else np.array(b, dtype=np.float64)[:mk]
    if len(b) < mk:
        b = np.concatenate([b, np.zeros(mk - len(b))])
    R = np.eye(3) if pose is None else np.asarray(pose)[:3, :3].copy()
    t = np.zeros(3) if pose is None else np.asarray(pose)[:3, 3].copy()
    n_t = len(mean)
    if setup is None or setup.key != (id(faces), int(n_t), id(target), int(n_fit or 0)):
        setup = _FitSetup(faces, n_t, target, n_fit)
    P_all = target.points
    P, oP, P_sorted, sub = setup.P, setup.oP, setup.P_sorted, setup.sub
    nP = len(P)
    Phi = np.asarray(modes, dtype=np.float64).reshape(mk, -1, 3)
    sd = np.asarray(sd, dtype=np.float64)
    # modes without variance (a rank-deficient population) cannot be fitted: keep them at 0
    live = sd[:m] > tol.zero_mode * max(float(sd.max(initial=0.0)), 1e-300)
    m = int(np.argmin(live)) if not np.all(live) else m
    fn_mesh = setup.fn_mesh
    # the fitted modes per sd unit, vertex-major (n_t, m, 3), and at the vertex subset
    PhiT = np.ascontiguousarray((Phi[:m] * sd[:m, None, None]).transpose(1, 0, 2))
    PhiT_sub = PhiT[sub]
    n_iter = max(1, int(n_iter))
    F_sub, corner_sub = setup.F_sub, setup.corner_sub

    def areas_at_sub(X):
        a = face_areas(X, F_sub) / 3.0
        return np.bincount(corner_sub.T.ravel(), weights=np.tile(a, 3),
                           minlength=len(sub) + 1)[:-1]

    def shape_of(b):
        return mean + np.einsum("m,mkd->kd", b, Phi) if mk else mean.copy()

    def evaluate(R, t, b, P=P):
        """Mean distance mesh -> model (reported), the symmetric energy (accepted on)."""
        X = shape_of(b)
        Y = X @ R.T + t
        tree = igl.AABB()  # kept for the final error on all of the mesh's points
        tree.init(Y, faces)
        sqd_s, fid_s, C_s = tree.squared_distance(Y, faces, P_sorted)  # mesh samples -> model
        sqd, fid, C = np.empty_like(sqd_s), np.empty_like(fid_s), np.empty_like(C_s)
        sqd[oP], fid[oP], C[oP] = sqd_s, fid_s, C_s
        tri = Y[faces[fid]]
        bary = barycentric(C, tri[:, 0], tri[:, 1], tri[:, 2])
        Ys = np.ascontiguousarray(Y[sub])
        sqd1, fid1, C1 = target.tree.squared_distance(target.V, target.F, Ys)  # model -> mesh
        wv = areas_at_sub(X)
        energy = float(np.mean(sqd) + np.sum(wv * sqd1) / wv.sum())
        return float(np.mean(np.sqrt(sqd))), energy, (X, Y, fid, bary, fid1, C1, wv, tree, sqd)

    def linearize(R, t, X, Y, fid, bary, fid1, C1, wv, *_):
        """Weighted Jacobian (per sd unit for b) and residuals at the current state."""
        tri = faces[fid]
        w = np.concatenate([wv / wv.sum(), np.full(nP, 1.0 / nP)])
        Q = np.concatenate([Y[sub], np.einsum("jc,jcd->jd", bary, Y[tri])])  # posed points
        T = np.concatenate([C1, P])
        N = np.concatenate([fn_mesh[fid1], _face_normals(Y, tri)])
        # where the closest point is on an edge or a boundary (offset not along
        # the face normal), use the offset direction: the residual is then the
        # distance itself and a model overhanging a mesh boundary is pulled back
        D = Q - T
        dn = np.linalg.norm(D, axis=1)
        off = (dn > 1e-12 * (1.0 + np.abs(Q).max())) & (
            np.abs(np.einsum("kd,kd->k", N, D)) < 0.99 * dn)
        N[off] = D[off] / dn[off, None]
        c0 = np.sum(w[:, None] * Q, axis=0)
        A = Q - c0
        cols = [np.cross(A, N), N]  # d/d omega, d/d t of n . (q - target)
        if m:
            # modes at the posed points, per sd unit, (nq, m, 3): the vertex rows are fixed,
            # the mesh-sample rows interpolate the closest faces (a batched 1x3 @ 3x3m product)
            Pb = np.matmul(bary[:, None, :], PhiT[tri].reshape(nP, 3, -1))
            PhiQ = np.concatenate([PhiT_sub, Pb.reshape(nP, m, 3)])
            RPhi = (PhiQ.reshape(-1, 3) @ R.T).reshape(PhiQ.shape)  # posed
            cols.append(np.matmul(RPhi, N[:, :, None])[:, :, 0])
        J_pl = np.concatenate(cols, axis=1)
        r_pl = np.einsum("kd,kd->k", N, D)
        # point-to-point rows (3 per point), lightly weighted
        nq = len(Q)
        Jp = np.zeros((nq, 3, 6 + m))
        Jp[:, 0, 1], Jp[:, 0, 2] = A[:, 2], -A[:, 1]  # d(omega x a)/d omega = -[a]_x
        Jp[:, 1, 0], Jp[:, 1, 2] = -A[:, 2], A[:, 0]
        Jp[:, 2, 0], Jp[:, 2, 1] = A[:, 1], -A[:, 0]
        Jp[:, :, 3:6] = np.eye(3)
        if m:
            Jp[:, :, 6:] = RPhi.transpose(0, 2, 1)
        sw = np.sqrt(w)
        J = np.concatenate([J_pl * sw[:, None],
                            (Jp * (_P2P * sw)[:, None, None]).reshape(-1, 6 + m)])
        r = np.concatenate([r_pl * sw, (D * (_P2P * sw)[:, None]).ravel()])
        # column scaling (the normal equations in units of the columns' norms)
        H = J.T @ J
        scale = np.maximum(np.sqrt(np.diag(H)), 1e-300)
        return H / np.outer(scale, scale), (J.T @ r) / scale, scale, c0

    err, energy, geo = evaluate(R, t, b) if start is None else start
    lin = linearize(R, t, *geo)
    lam = 1e-4
    for _ in range(n_iter):
        H, g, scale, c0 = lin
        Hd = H + lam * np.eye(len(H))
        st = -np.linalg.solve(Hd, g)
        step = st / scale
        Rw = _rotation(step[:3])
        R2 = Rw @ R
        t2 = Rw @ (t - c0) + c0 + step[3:6]
        b2 = b.copy()
        if m:
            beta = b[:m] / sd[:m] + step[6:]
            if bound is not None:
                beta = np.clip(beta, -float(bound), float(bound))
            b2[:m] = beta * sd[:m]
        err2, energy2, geo2 = evaluate(R2, t2, b2)
        log.debug("fit: energy %.6g -> %.6g (lam %.1e, err %.4g)", energy, energy2, lam, err2)
        if energy2 < energy:
            gain = energy - energy2
            R, t, b, err, energy, geo = R2, t2, b2, err2, energy2, geo2
            lam = max(lam / 3.0, 1e-9)
            if gain <= rtol * max(energy, 1e-300) and lam < 1e-2:
                break
            lin = linearize(R, t, *geo)
        else:
            # the linearized residuals' decrease for this step: a larger damping only
            # shortens it, so when even this is below rtol no accepted step would gain
            # more than the convergence test above allows
            if -(2.0 * (g @ st) + st @ H @ st) <= rtol * max(energy, 1e-300):
                break
            lam *= 10.0
            if lam > 1e6:
                break
    if len(P) < len(P_all):
        # the accepted state's tree and distances of P = P_all[:nP], the rest queried
        rest = P_all[nP:]
        o = spatial_order(rest)
        sqd_rest = np.empty(len(rest))
        sqd_rest[o] = geo[7].squared_distance(geo[1], faces, np.ascontiguousarray(rest[o]))[0]
        err_all = float(np.mean(np.sqrt(np.concatenate([geo[8], sqd_rest]))))
    else:
        err_all = err
    if with_state:
        return b, to_matrix(R, t), geo[1], err_all, (err, energy, geo)
    return b, to_matrix(R, t), geo[1], err_all


def _model_arrays(model, n_modes):
    mean = np.asarray(model.mean_, dtype=np.float64)
    k = len(model.variances_)
    m = k if n_modes is None else int(n_modes)
    if m < 0 or m > k:
        raise OptionError(f"n_modes must be in [0, {k}] (the model's modes); got {n_modes}")
    modes = np.asarray(model.modes_[:m], dtype=np.float64)
    sd = np.sqrt(np.asarray(model.eigenvalues_[:m], dtype=np.float64))
    return mean, modes, sd


def _initial_poses(mean, V):
    """Candidate model->mesh poses: centroids matched, and the model's principal
    axes put onto the mesh's in each of the 24 proper ways (any order and sign:
    the order of the axes of a short, wide tube can differ from the model's),
    plus the identity rotation."""
    cm, cv = mean.mean(axis=0), V.mean(axis=0)
    _, _, Wm = np.linalg.svd(mean - cm, full_matrices=False)
    _, _, Wv = np.linalg.svd(V - cv, full_matrices=False)
    out = [to_matrix(np.eye(3), cv - cm)]
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            Pm = np.zeros((3, 3))
            Pm[np.arange(3), perm] = signs
            R = Wv.T @ Pm @ Wm  # model axes -> mesh axes
            if np.linalg.det(R) > 0:
                out.append(to_matrix(R, cv - R @ cm))
    return out


@single_threaded_blas
def fit_mesh_to_model(model, faces, V, F, *, n_modes=None, pose=None, bound=None,
                      n_iter=20, n_points=4000, n_starts=2, rng=0):
    """Fit a shape model to a new, unseen mesh: rigid pose and mode coefficients.

    The same alternating least-squares fit as the reconstruction measure
    (eq. 38). Without an initial ``pose``, the fit is started from the
    centroid match and the 24 proper principal-axes alignments (and the
    identity rotation), a short fit (6 iterations) each; the ``n_starts``
    best are refined and the lowest final error wins. A nearly symmetric
    model (e.g. a flip of the ends undone by a bend mode) can fit equally well
    in two poses; then either may be returned.

    Parameters
    ----------
    model : ShapeModel
        A fitted :class:`igl_tubecorr.model.ShapeModel` on the common
        triangulation's vertices.
    faces : (n_f, 3) int
        The common triangulation.
    V, F : (n, 3), (m, 3)
        The mesh, in any frame.
    n_modes : int, optional
        Number of modes used (default all).
    pose : (4, 4), optional
        Initial model-frame -> mesh-frame transform.
    bound : float, optional
        Bound the coefficients to ``+-bound`` standard deviations (e.g. 3).
    n_iter : int, default=20
    n_starts : int, default=2
        Starting poses fitted fully when ``pose`` is not given.
    n_points : int, default=4000
        Area-uniform sample points on the mesh (the error is their mean
        distance to the fitted model surface).
    rng : int, default=0
        Seed of the sample points.

    Returns
    -------
    b : (n_modes,) coefficients (``b / sqrt(model.eigenvalues_[:n_modes])`` are
        in standard deviations)
    pose : (4, 4) model frame -> mesh frame
    fitted_points : (n_t, 3) the fitted model surface, in the mesh's frame
    error : float, mean distance from the mesh to the fitted surface
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    V, F = as_mesh(V, F)
    mean, modes, sd = _model_arrays(model, n_modes)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.max() >= len(mean):
        raise TubecorrError(
            f"faces must be an (n_f, 3) triangulation of the model's {len(mean)} points; "
            f"found shape {faces.shape}"
        )
    target = MeshTarget(V, F, n_points=n_points, rng=rng)
    if pose is None:
        # a shape model can be nearly symmetric under an end-to-end flip combined with
        # a mode (e.g. a bend), so the pose alone does not rank the starts: every start
        # gets a short full fit, the ``n_starts`` best are refined
        cands = [_fit(mean, modes, sd, faces, target, pose=p0, n_iter=6, bound=bound)
                 for p0 in _initial_poses(mean, V)]
        order = np.argsort([c[3] for c in cands])[: max(1, int(n_starts))]
        best = None
        for i in order:
            cand = _fit(mean, modes, sd, faces, target, pose=cands[i][1], b=cands[i][0],
                        n_iter=n_iter, bound=bound)
            log.info("start %d: short-fit error %.4g, fitted error %.4g", i, cands[i][3],
                     cand[3])
            if best is None or cand[3] < best[3]:
                best = cand
        return best
    return _fit(mean, modes, sd, faces, target, pose=pose, n_iter=n_iter, bound=bound)
