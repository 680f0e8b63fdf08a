"""Small geometric helpers shared by several stages: the one home of each.

Angles (``TWO_PI``, :func:`wrap_angle`, :func:`angle_diff`), the ``(V, F)``
coercion :func:`as_mesh`, barycentric coordinates, barycentric vertex areas,
and rigid alignment: the Kabsch fit (:func:`kabsch`), rotations from
rotation vectors (:func:`rodrigues`), principal frames
(:func:`principal_frame`, :func:`stable_frame`) and the symmetric
point-to-plane ICP of sampled surfaces (:class:`SampledSurface`,
:func:`icp`). They live here, below every subpackage, so that the mesh,
correspondence and evaluation stages and the plots use one copy.
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr.errors import InvalidGeometryError

TWO_PI = 2.0 * np.pi


def wrap_angle(a):
    """Angles wrapped to ``[0, 2pi)`` (never ``2pi`` through round-off), float64.

    Examples
    --------
    >>> float(wrap_angle(-0.5)) == TWO_PI - 0.5, float(wrap_angle(TWO_PI))
    (True, 0.0)
    """
    w = np.mod(np.asarray(a, dtype=np.float64), TWO_PI)
    return np.where(w >= TWO_PI, w - TWO_PI, w)


def angle_diff(a, b=0.0):
    """``a - b`` wrapped to ``(-pi, pi]`` by a whole number of turns, float64.

    For ``|a - b| < pi`` this is ``a - b`` exactly; the tie at ``-pi`` maps
    to ``pi``.

    Examples
    --------
    >>> angle_diff(0.1, TWO_PI - 0.1).round(12).tolist(), float(angle_diff(-np.pi))
    (0.2, 3.141592653589793)
    """
    d = np.asarray(a, dtype=np.float64) - b
    d = d - TWO_PI * np.round(d / TWO_PI)
    return np.where(d <= -np.pi, d + TWO_PI, d)


def as_mesh(V, F, *, what="mesh", error=InvalidGeometryError, finite=True):
    """Coerce ``(V, F)`` to float64 ``(n, 3)`` / int64 ``(m, 3)`` C-contiguous arrays.

    Raises ``error`` (default :class:`~igl_tubecorr.errors.InvalidGeometryError`)
    with a message starting with ``what`` when the shapes are wrong, there are
    no faces, a face index is out of range or (with ``finite``) a coordinate
    is NaN or infinite.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise error(f"{what}: V must be a non-empty (n, 3) array of vertex positions; "
                    f"found shape {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise error(f"{what}: F must be a non-empty (m, 3) triangle list; found shape {F.shape}")
    if F.min() < 0 or F.max() >= len(V):
        raise error(
            f"{what}: face indices must lie in [0, {len(V) - 1}]; found [{F.min()}, {F.max()}]"
        )
    if finite and not np.all(np.isfinite(V)):
        raise error(f"{what}: V contains NaN or infinite coordinates")
    return V, F


def perpendicular(a):
    """Unit vector orthogonal to the unit vector ``a``: the coordinate axis least
    aligned with it, made orthogonal to it (deterministic, frame-fixed)."""
    e = np.eye(3)[int(np.argmin(np.abs(a)))]
    e = e - (e @ a) * a
    return e / np.linalg.norm(e)


def face_areas(V, F):
    """Triangle areas, ``(n_f,)``."""
    e1 = V[F[:, 1]] - V[F[:, 0]]
    e2 = V[F[:, 2]] - V[F[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def vertex_areas(V, F):
    """Barycentric vertex areas (a third of the adjacent faces' areas), ``(n_v,)``.

    A vertex-weighted mean ``sum_k w_k f_k / sum_k w_k`` with these weights is
    the piecewise-linear approximation of the surface mean of ``f``. The
    contributions are summed corner by corner (all first corners, then the
    second, then the third), so the result does not depend on the caller.
    """
    F = np.asarray(F)
    a = face_areas(V, F) / 3.0
    return np.bincount(F.T.ravel(), weights=np.tile(a, 3), minlength=len(V))


def kabsch(S, T, w=None):
    """Weighted least-squares rigid motion taking points ``S`` onto ``T``.

    Minimizes ``sum_k w_k |R S_k + t - T_k|^2`` over rotations ``R``
    (``det R = +1``, never a reflection) and translations ``t``. One
    unweighted problem (``S``, ``T`` of shape ``(n, 3)``, no ``w``) is solved
    from the centred cross-covariance ``T_c^T S_c`` directly; the rigid
    stage's Procrustes sweep depends on those exact bits.

    Parameters
    ----------
    S, T : (n, 3) or (b, n, 3)
        Source and target points (a batch of ``b`` independent problems).
    w : (n,) or (b, n), optional
        Non-negative weights (default uniform).

    Returns
    -------
    R : (3, 3) or (b, 3, 3)
    t : (3,) or (b, 3)
    """
    S = np.asarray(S, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    single = S.ndim == 2
    if single and w is None:
        cs, ct = S.mean(axis=0), T.mean(axis=0)
        Uu, _, Vt = np.linalg.svd((T - ct).T @ (S - cs))
        R = Uu @ np.diag([1.0, 1.0, np.sign(np.linalg.det(Uu @ Vt))]) @ Vt
        return R, ct - R @ cs
    if single:
        S, T = S[None], T[None]
        if w is not None:
            w = np.asarray(w, dtype=np.float64)[None]
    if w is None:
        w = np.ones(S.shape[:2])
    w = np.broadcast_to(w, S.shape[:2])
    w = w / w.sum(axis=1, keepdims=True)
    cs = np.einsum("bn,bnd->bd", w, S)
    ct = np.einsum("bn,bnd->bd", w, T)
    H = np.einsum("bn,bni,bnj->bij", w, S - cs[:, None], T - ct[:, None])
    Uh, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("bij,bjk->bik", Uh, Vt)))
    d[d == 0] = 1.0
    D = np.zeros((len(S), 3, 3))
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("bji,bjk,blk->bil", Vt, D, Uh)  # V D U^T
    t = ct - np.einsum("bij,bj->bi", R, cs)
    if single:
        return R[0], t[0]
    return R, t


def barycentric(P, A, B, C):
    """Barycentric coordinates of points ``P`` in triangles ``(A, B, C)``, ``(n, 3)``.

    Meant for closest points (which lie on their triangle): the coordinates are
    clipped to the triangle and renormalized; a degenerate triangle gives the
    weights of its first corner.

    Examples
    --------
    >>> import numpy as np
    >>> A, B, C = np.eye(3)[None, 0], np.eye(3)[None, 1], np.eye(3)[None, 2]
    >>> barycentric((A + B + C) / 3, A, B, C).round(6).tolist()
    [[0.333333, 0.333333, 0.333333]]
    """
    v0, v1, v2 = B - A, C - A, P - A
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-300
    den = np.where(ok, den, 1.0)
    v = np.where(ok, (d11 * d20 - d01 * d21) / den, 0.0)
    w = np.where(ok, (d00 * d21 - d01 * d20) / den, 0.0)
    bary = np.clip(np.column_stack([1.0 - v - w, v, w]), 0.0, 1.0)
    return bary / bary.sum(axis=1, keepdims=True)


# ------------------------------------------------------------ rigid alignment
#: relative gap of the two minor principal extents for the minor axes to be defined
MINOR_GAP = 0.005


def rodrigues(w):
    """Rotation matrix ``(3, 3)`` of the rotation vector ``w`` (axis times angle).

    Examples
    --------
    >>> rodrigues(np.array([0.0, 0.0, np.pi / 2])).round(12).tolist()[0]
    [0.0, -1.0, 0.0]
    """
    th = float(np.linalg.norm(w))
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def principal_frame(X, w=None, *, center=None):
    """Centre, principal axes and extents of the weighted points ``X``.

    The covariance is ``sum_k w_k (X_k - c)(X_k - c)^T / sum_k w_k`` about
    ``center`` (default the weighted mean). For a surface, pass its face
    centroids with the face areas (:func:`face_areas`), or its vertices with
    :func:`vertex_areas`, so that a region meshed more densely does not pull
    the axes towards it.

    Parameters
    ----------
    X : (n, 3)
    w : (n,), optional
        Non-negative weights (default uniform).
    center : (3,), optional

    Returns
    -------
    c : (3,)
    E : (3, 3)
        The axes as columns, by decreasing extent, ``det E = +1``.
    ext : (3,)
        The standard deviations along them (decreasing).

    Examples
    --------
    >>> X = np.array([[-2.0, 0, 0], [2, 0, 0], [0, -1, 0], [0, 1, 0]])
    >>> c, E, ext = principal_frame(X)
    >>> np.abs(E[:, 0]).tolist(), ext.round(6).tolist()
    ([1.0, 0.0, 0.0], [1.414214, 0.707107, 0.0])
    """
    X = np.asarray(X, dtype=np.float64)
    w = np.ones(len(X)) if w is None else np.asarray(w, dtype=np.float64)
    c = (w[:, None] * X).sum(axis=0) / w.sum() if center is None else center
    D = X - c
    C = (w[:, None] * D).T @ D / w.sum()
    lam, E = np.linalg.eigh(C)
    order = np.argsort(lam)[::-1]
    E = E[:, order]
    if np.linalg.det(E) < 0:
        E[:, 2] *= -1
    return c, E, np.sqrt(np.clip(lam[order], 0, None))


def stable_frame(E, ext):
    """The principal frame ``E`` (columns, det +1), its minor axes made stable.

    When the two minor extents are within :data:`MINOR_GAP` of each other (a
    nearly axisymmetric shape) the minor eigenvectors are decided by noise: a
    remeshed copy gets others (the disk phantoms: extents 0.05 % apart, the
    copy's second axis 50 degrees off). They are then taken from the file
    frame: the second axis is the file axis least aligned with the major one,
    made orthogonal to it (:func:`perpendicular`). Such a shape's angle about
    its long axis is then the same for a remeshed copy in the same pose.
    Returns ``E`` itself when its minor axes are defined.
    """
    if ext[1] - ext[2] >= MINOR_GAP * max(ext[1], 1e-300):
        return E
    a = E[:, 0]
    e1 = perpendicular(a)
    return np.column_stack([a, e1, np.cross(a, e1)])


def median_edge(V, F):
    """Median length of the triangles' edges (each interior edge counted twice)."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    return float(np.median(np.linalg.norm(V[F] - V[np.roll(F, 1, axis=1)], axis=2)))


class SampledSurface:
    """A surface prepared for rigid alignment (:func:`icp`).

    Attributes
    ----------
    V, F : the mesh (float64, int64)
    P : (n_samples, 3) area-uniform random samples (``rng``)
    w : (n_samples,) or None, sample weights (None: uniform)
    Pn : (n_samples, 3) or None, unit normals at the samples of a quadrature
        (:meth:`quadrature`): the planes of the target's own samples in
        :func:`icp`
    c, E, ext : the area-weighted principal frame (:func:`principal_frame`
        of the face centroids, :func:`stable_frame`); ``file_frame`` says
        whether its minor axes come from the file frame
    area, edge : total area and median edge length
    normals : (n_f, 3) unit face normals
    tree : libigl AABB tree of ``(V, F)``, built once
    """

    def __init__(self, V, F, n_samples, rng):
        # libigl is imported where it is used: it costs about 1.5 s (python -X importtime)
        # and most importers of this module need only the numpy helpers
        import igl

        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        a, b, c = self.V[self.F[:, 0]], self.V[self.F[:, 1]], self.V[self.F[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        self.area = float(area.sum())
        k = rng.choice(len(self.F), size=int(n_samples), p=area / area.sum())
        r1, r2 = rng.random(len(k)), rng.random(len(k))
        s = np.sqrt(r1)
        self.P = ((1 - s)[:, None] * a[k] + (s * (1 - r2))[:, None] * b[k]
                  + (s * r2)[:, None] * c[k])
        self.w, self.Pn, self.vn = None, None, None
        self.c, E, self.ext = principal_frame((a + b + c) / 3, area)
        self.E = stable_frame(E, self.ext)
        self.file_frame = self.E is not E
        self.edge = median_edge(self.V, self.F)
        n = np.cross(b - a, c - a)
        self.normals = n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
        self.tree = igl.AABB()
        self.tree.init(self.V, self.F)

    def coarse(self, k):
        """The same surface with only its first ``k`` samples (a random subset)."""
        c = object.__new__(SampledSurface)
        c.__dict__.update(self.__dict__)
        c.P = self.P[: int(k)]
        return c

    def quadrature(self, max_points=None):
        """The same surface with a midpoint quadrature as samples, weighted by area.

        Random samples make the alignment of two triangulations of one surface
        differ by their sampling noise (about 0.01 rad about the long axis of
        a nearly round bone with 1000 samples, measured); the midpoint rule
        over all faces is a quadrature of the same surface integral for any
        triangulation, so the final poses of the twins agree to its O(h^2).

        With more than ``max_points`` faces the faces are lumped into the
        cells of a grid of about ``max_points`` cells over the surface (cell
        edge ``sqrt(area / max_points)``): each cell's sample is its faces'
        area-weighted centroid and normal, its weight their area, a coarser
        quadrature of the same integral (and as independent of the
        triangulation), so the cost no longer grows with the mesh.
        """
        import igl

        q = object.__new__(SampledSurface)
        q.__dict__.update(self.__dict__)
        area = face_areas(self.V, self.F)
        P = np.ascontiguousarray(self.V[self.F].mean(axis=1))
        # the planes of point-to-plane: normals interpolated from the vertices, which
        # approximate the smooth surface's to O(h^2) (the faces' own only to O(h), and
        # multiplied by residuals of millimetres that noise decides the weak rotations)
        q.vn = np.ascontiguousarray(igl.per_vertex_normals(
            self.V, self.F, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_AREA))
        if max_points is None or len(self.F) <= int(max_points):
            q.P, q.w = P, area / area.mean()
            q.Pn = q.plane_normals(np.arange(len(self.F)), P)
            return q
        # the vertex normals interpolated at the centroids (their mean), lumped by area
        Pn = q.vn[self.F].sum(axis=1)
        cell = np.sqrt(self.area / float(max_points))
        k = np.floor((P - P.min(axis=0)) / cell).astype(np.int64)
        m = k.max(axis=0) + 1
        _, inv = np.unique(k[:, 0] + m[0] * (k[:, 1] + m[1] * k[:, 2]), return_inverse=True)
        inv = inv.reshape(-1)
        W = np.bincount(inv, weights=area)
        q.P = np.ascontiguousarray(np.column_stack(
            [np.bincount(inv, weights=area * P[:, k]) for k in range(3)]) / W[:, None])
        n = np.column_stack([np.bincount(inv, weights=area * Pn[:, k]) for k in range(3)])
        ln = np.linalg.norm(n, axis=1)
        ok = ln > 1e-12 * W
        q.P, W, n, ln = q.P[ok], W[ok], n[ok], ln[ok]
        q.Pn = np.ascontiguousarray(n / ln[:, None])
        q.w = W / W.mean()
        return q

    def plane_normals(self, f, C):
        """Normals at closest points ``C`` on faces ``f`` (interpolated if ``vn``)."""
        if self.vn is None:
            return self.normals[f]
        import igl

        T = self.F[f]
        bc = igl.barycentric_coordinates(np.ascontiguousarray(C), self.V[T[:, 0]],
                                         self.V[T[:, 1]], self.V[T[:, 2]])
        n = np.einsum("ik,ikj->ij", bc, self.vn[T])
        ln = np.linalg.norm(n, axis=1)
        # a degenerate face (no barycentric coordinates) or cancelling vertex normals:
        # the face's own normal
        bad = ~np.isfinite(ln) | (ln < 1e-6)
        n[bad] = self.normals[f[bad]]
        ln[bad] = 1.0
        return n / ln[:, None]

    def closest(self, Q):
        """Squared distances, faces and closest points of ``Q`` on this surface (own frame)."""
        return self.tree.squared_distance(self.V, self.F, np.ascontiguousarray(Q))


def sample_weights(s):
    """Per-point weights of a sampled surface ``s`` (ones when it carries none)."""
    return np.ones(len(s.P)) if s.w is None else s.w


def icp(src, tgt, R, t, sc=1.0, *, iters=30, tol=1e-4, scale=True, last=False, freeze=None,
        step_tol=None):
    """Symmetric point-to-plane ICP of ``src`` onto ``tgt`` from ``x -> sc R x + t``.

    ``src`` and ``tgt`` are :class:`SampledSurface`. Both one-sided
    closest-point sets are used (``src`` samples to ``tgt`` and ``tgt``
    samples to ``src``), each pair weighted by its plane distance along the
    closest face's normal (Gauss-Newton on the linearized motion). With
    ``scale`` the motion is a similarity ``x -> s R x + t``: shapes of
    different sizes (a long and a short bone) then overlap at both ends,
    where the end features are, instead of the short one sitting inside the
    long one. Returns ``(R, t, s, rms)``, ``rms`` the RMS of the two
    one-sided closest-point distances at the returned similarity: the iterate
    of least ``rms`` or, with ``last``, the last one (the Gauss-Newton fixed
    point of the point-to-plane objective; ``rms`` measures point to point, and
    its least iterate can be an early one). ``freeze`` (a unit axis, common
    frame): no rotation about it (a stiff penalty on that component).
    ``step_tol``: stop after a step that turns by less than it (radians) and
    moves and scales by less than it relative to the target samples' RMS
    radius (the Gauss-Newton fixed point is then reached).
    """
    prev = np.inf
    best = (np.inf, R, t, sc)
    w1, w2 = sample_weights(src), sample_weights(tgt)
    sw = np.sqrt(np.concatenate([w1, w2]))
    for _ in range(iters):
        X = sc * src.P @ R.T + t
        d1, f1, C1 = tgt.closest(X)
        Y = (tgt.P - t) @ R / sc        # tgt samples in src's frame
        d2, f2, C2 = src.closest(Y)
        rms = float(np.sqrt(0.5 * (np.average(d1, weights=w1) + np.average(d2, weights=w2))))
        if rms < best[0]:
            best = (rms, R, t, sc)
        if prev - rms <= tol * max(rms, 1e-300):
            break
        prev = rms
        # pairs (x, y, n): moving point x (common frame) should reach the plane (y, n)
        x = np.concatenate([X, sc * C2 @ R.T + t])
        y = np.concatenate([C1, tgt.P])
        if tgt.Pn is not None:
            # the target's own normals at its samples for the second term too: the
            # planes are then the same for every shape aligned to this target (the
            # twins' surfaces only enter through their closest points)
            n2 = tgt.Pn
        else:
            n2 = src.plane_normals(f2, C2) @ R.T
        nrm = np.concatenate([tgt.plane_normals(f1, C1), n2])
        o = y.mean(axis=0)
        xc = x - o
        cols = [np.cross(xc, nrm), nrm]
        if scale:
            cols.append(np.einsum("ij,ij->i", xc, nrm)[:, None])
        A = np.hstack(cols) * sw[:, None]
        r = np.einsum("ij,ij->i", y - x, nrm) * sw
        ok = np.isfinite(A).all(axis=1) & np.isfinite(r)
        A, r = A[ok], r[ok]
        k = A.shape[1]
        AtA = A.T @ A + 1e-12 * np.eye(k)
        if freeze is not None:
            AtA[:3, :3] += 1e6 * np.trace(AtA[:3, :3]) * np.outer(freeze, freeze)
        sol, *_ = np.linalg.lstsq(AtA, A.T @ r, rcond=None)
        Q = rodrigues(sol[:3])
        g = 1.0 + (float(sol[6]) if scale else 0.0)
        g = min(max(g, 0.5), 2.0)
        # x -> g Q (x - o) + o + tau
        R = Q @ R
        sc = sc * g
        t = g * Q @ (t - o) + o + sol[3:6]
        if step_tol is not None:
            size = np.sqrt(np.mean(np.sum((tgt.P - o) ** 2, axis=1)))
            if (np.linalg.norm(sol[:3]) < step_tol and abs(g - 1.0) < step_tol
                    and np.linalg.norm(sol[3:6]) < step_tol * size):
                break
    if last:
        return R, t, sc, best[0]
    rms, R, t, sc = best
    return R, t, sc, rms


def symmetric_rms(src, tgt, R, t, sc):
    """The symmetric RMS closest-point distance of :func:`icp` at one similarity."""
    X = sc * src.P @ R.T + t
    d1, _, _ = tgt.closest(X)
    Y = (tgt.P - t) @ R / sc
    d2, _, _ = src.closest(Y)
    return float(np.sqrt(0.5 * (np.average(d1, weights=src.w)
                                + np.average(d2, weights=tgt.w))))


def axial_stiffness(src, tgt, R, t, sc, axis):
    """How well the symmetric point-to-plane objective of two quadratures
    (:meth:`SampledSurface.quadrature`) fixes the rotation about ``axis``: its
    Gauss-Newton curvature about the axis over the mean curvature about three
    orthogonal axes (through the target samples' centroid), at one similarity."""
    X = sc * src.P @ R.T + t
    _, f1, C1 = tgt.closest(X)
    Y = (tgt.P - t) @ R / sc
    _, _, C2 = src.closest(Y)
    x = np.concatenate([X, sc * C2 @ R.T + t])
    y = np.concatenate([C1, tgt.P])
    nrm = np.concatenate([tgt.plane_normals(f1, C1), tgt.Pn])
    w = np.concatenate([src.w, tgt.w])
    J = np.cross(x - y.mean(axis=0), nrm)
    H = (w[:, None] * J).T @ J
    return float(axis @ H @ axis / (np.trace(H) / 3))
