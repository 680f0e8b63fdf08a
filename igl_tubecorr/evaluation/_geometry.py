"""Geometric helpers of the evaluation: surface sampling, rigid poses, Procrustes.

Everything here is vectorized over points and, where it helps, over many
rigid fits at once (batched weighted Kabsch), because the specificity
measure needs thousands of rigid fits.
"""

from __future__ import annotations

import igl
import numpy as np

from igl_tubecorr._geometry import (  # noqa: F401  (re-exported)
    as_mesh,
    barycentric,
    face_areas,
    kabsch,
    vertex_areas,
)
from igl_tubecorr._threads import single_threaded_blas  # noqa: F401  (re-exported)
from igl_tubecorr.errors import InvalidGeometryError, TubecorrError


def sample_surface_uniform(V, F, n, rng):
    """``n`` points uniformly distributed by area on ``(V, F)`` (seeded), ``(n, 3)``."""
    rng = np.random.default_rng(rng)
    a = face_areas(V, F)
    total = a.sum()
    if not np.isfinite(total) or total <= 0:
        raise InvalidGeometryError("mesh has zero total area; cannot sample its surface")
    cdf = np.cumsum(a) / total
    fid = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(F) - 1)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.column_stack([1.0 - s, s * (1.0 - r2), s * r2])
    return np.einsum("nk,nkd->nd", w, V[F[fid]])


class MeshTarget:
    """An input mesh prepared for repeated distance queries.

    The libigl AABB tree is built once; ``points`` are ``n_points`` area-uniform
    samples of the surface (seeded), used for the distance *from* the mesh.
    """

    def __init__(self, V, F, *, n_points=2000, rng=0):
        self.V, self.F = as_mesh(V, F, what="input mesh")
        self.tree = igl.AABB()
        self.tree.init(self.V, self.F)
        self.points = sample_surface_uniform(self.V, self.F, int(n_points), rng)

    def screen_distance(self, Q):
        """Distances ``(n,)`` of ``Q`` to the nearest of :attr:`points` (a cheap upper
        bound of the distance to the surface, for ranking meshes; scipy cKDTree)."""
        if getattr(self, "_kd", None) is None:
            from scipy.spatial import cKDTree

            self._kd = cKDTree(self.points)
        return self._kd.query(np.ascontiguousarray(Q))[0]

    def closest(self, Q):
        """Squared distances ``(n,)`` and closest points ``(n, 3)`` of ``Q`` on the mesh."""
        sqd, _, C = self.tree.squared_distance(self.V, self.F, np.ascontiguousarray(Q))
        return sqd, C


def to_matrix(R, t):
    """4x4 homogeneous matrix (or ``(b, 4, 4)``) from ``R`` and ``t``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    M = np.zeros(R.shape[:-2] + (4, 4))
    M[..., :3, :3] = R
    M[..., :3, 3] = t
    M[..., 3, 3] = 1.0
    return M


def apply(M, X):
    """Apply a 4x4 transform ``M`` to points ``X`` ``(n, 3)``."""
    M = np.asarray(M, dtype=np.float64)
    return X @ M[:3, :3].T + M[:3, 3]


def invert(M):
    """Inverse of a rigid 4x4 transform."""
    M = np.asarray(M, dtype=np.float64)
    R, t = M[:3, :3], M[:3, 3]
    return to_matrix(R.T, -R.T @ t)


def check_poses(poses, n):
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    if poses.shape != (n, 4, 4):
        raise TubecorrError(f"poses must be an ({n}, 4, 4) array; found {poses.shape}")
    return poses


def to_model_frame(meshes, poses):
    """Input meshes mapped into the model frame, ``[(V', F), ...]``.

    ``poses (n_s, 4, 4)`` map the model frame to each input's frame (the
    result's poses), so each mesh is moved by the inverse of its pose.
    """
    meshes = list(meshes)
    poses = check_poses(poses, len(meshes))
    return [(apply(invert(P), np.asarray(V, dtype=np.float64)), F)
            for (V, F), P in zip(meshes, poses, strict=True)]


def generalized_procrustes(X, *, reference=None, max_iter=100, tol=1e-10):
    """Rigid generalized Procrustes alignment (no scaling) of a population.

    Each shape is rotated and translated to the evolving mean until the mean
    stops changing; the mean is then placed onto ``reference`` (an ``(n_p, 3)``
    shape in the wanted frame, e.g. the mean of another correspondence of the
    same meshes) by one more rigid fit, or centred at the origin if none.

    Parameters
    ----------
    X : (n_s, n_p, 3)
    reference : (n_p, 3), optional

    Returns
    -------
    aligned : (n_s, n_p, 3)
    transforms : (n_s, 4, 4)
        Input frame -> aligned frame, ``aligned[i] = apply(transforms[i], X[i])``.
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    ns = len(X)
    mean = X[0] - X[0].mean(axis=0)
    R = np.broadcast_to(np.eye(3), (ns, 3, 3)).copy()
    t = np.zeros((ns, 3))
    for _ in range(max_iter):
        R, t = kabsch(X, np.broadcast_to(mean, X.shape))
        Y = np.einsum("bij,bnj->bni", R, X) + t[:, None]
        new = Y.mean(axis=0)
        Rm, tm = kabsch(new, mean)  # keep the mean from drifting
        new = new @ Rm.T + tm
        change = np.sqrt(np.mean(np.sum((new - mean) ** 2, axis=1)))
        mean = new
        scale = np.sqrt(np.mean(np.sum(mean**2, axis=1))) + 1e-300
        if change <= tol * scale:
            break
    R, t = kabsch(X, np.broadcast_to(mean, X.shape))
    if reference is not None:
        Y = np.einsum("bij,bnj->bni", R, X) + t[:, None]
        Rr, tr = kabsch(Y.mean(axis=0), np.asarray(reference, dtype=np.float64))
    else:
        Rr, tr = np.eye(3), -np.einsum("bij,bnj->bni", R, X).mean(axis=(0, 1)) - t.mean(axis=0)
    R = np.einsum("ij,bjk->bik", Rr, R)
    t = t @ Rr.T + tr
    M = to_matrix(R, t)
    aligned = np.einsum("bij,bnj->bni", R, X) + t[:, None]
    return aligned, M
