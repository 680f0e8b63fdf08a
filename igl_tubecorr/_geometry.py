"""Small geometric helpers shared by several stages: the one home of each.

Angles (``TWO_PI``, :func:`wrap_angle`, :func:`angle_diff`), the ``(V, F)``
coercion :func:`as_mesh`, barycentric coordinates, barycentric vertex areas
and the weighted Kabsch fit.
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
    (``det R = +1``, never a reflection) and translations ``t``.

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
