"""Seam-aware point location in the unrolled cylinder parametrization.

A parametrized tube is a triangulation of the strip ``[0, 2pi) x [0, h]``
whose left and right sides are glued. To find which triangle holds a
parameter point ``(u0, u1)``:

1. every face is unrolled (:func:`~igl_tubecorr.parametrization._common.face_u`:
   corner 0 in ``[0, 2pi)``, the other corners within ``pi`` of it);
2. faces reaching beyond ``u0 = 2pi`` get a copy shifted by ``-2pi``, faces
   reaching below ``u0 = 0`` a copy shifted by ``+2pi``, so the planar
   triangulation covers the whole strip ``[0, 2pi] x [0, h]``;
3. queries are wrapped to ``u0`` in ``[0, 2pi)`` and located with libigl's
   AABB tree (``igl.AABB.squared_distance`` on the triangles placed in the
   plane ``z = 0``): a point inside a triangle is at distance 0 from it.

Points that fall outside every triangle (``u1`` below 0 or above ``h``, or
``u1`` exactly 0 or ``h`` where the boundary polygon is not straight, or a
numerical gap) are *snapped* to the closest point of the closest triangle,
with barycentric coordinates clamped to ``[0, 1]``. So every query gets a
point on the surface; the snapping distance is returned by
:meth:`Locator.locate` with ``return_distance=True``.

libigl's 2D AABB binding (``igl.AABB`` on ``(n, 2)`` vertices with
``igl.in_element``) returned wrong elements and crashed in 2.6.3 here, hence
the 3D tree on ``z = 0``, which also gives the closest triangle for free.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict

import igl
import numpy as np

from igl_tubecorr._geometry import TWO_PI, wrap_angle
from igl_tubecorr.errors import ParametrizationError
from igl_tubecorr.parametrization._common import as_u, face_u


class Locator:
    """Point-location structure for one parametrized mesh (built once, queried often).

    Parameters
    ----------
    F : (n_f, 3) int
    u : (n_v, 2) float
        Per-vertex cylinder parameters (``u0`` taken modulo ``2pi``).

    Examples
    --------
    >>> from igl_tubecorr.correspondence.template import cylinder_template
    >>> U, F = cylinder_template(n_around=8, n_along=3)
    >>> face, bary = Locator(F, U).locate([[0.1, 1.0]])
    >>> face.shape, bary.shape
    ((1,), (1, 3))
    """

    def __init__(self, F, u):
        F = np.ascontiguousarray(F, dtype=np.int64)
        u = as_u(u)
        if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
            raise ParametrizationError(
                f"F must be a non-empty (m, 3) triangle list; found {F.shape}"
            )
        if F.max() >= len(u):
            raise ParametrizationError(f"F indexes vertex {F.max()} but u has {len(u)} rows")
        Fu = face_u(F, u)
        lo = Fu[:, :, 0].min(axis=1)
        hi = Fu[:, :, 0].max(axis=1)
        face_id = [np.arange(len(F))]
        tris = [Fu]
        for mask, shift in ((hi > TWO_PI, -TWO_PI), (lo < 0.0, TWO_PI)):
            idx = np.flatnonzero(mask)
            T = Fu[idx].copy()
            T[:, :, 0] += shift
            face_id.append(idx)
            tris.append(T)
        self.face_id = np.concatenate(face_id)
        T = np.concatenate(tris)  # (n_t, 3, 2)
        self._T = T
        self._P = np.zeros((3 * len(T), 3))
        self._P[:, :2] = T.reshape(-1, 2)
        self._E = np.arange(3 * len(T), dtype=np.int64).reshape(-1, 3)
        self._tree = igl.AABB()
        self._tree.init(self._P, self._E)

    def locate(self, Uq, *, return_distance=False):
        """Face and barycentric coordinates of each query.

        Parameters
        ----------
        Uq : (n_q, 2) float
            Query parameters; ``u0`` is wrapped to ``[0, 2pi)``.
        return_distance : bool, default=False
            Also return the parameter-space distance from each query to its
            triangle (0 inside, > 0 for snapped points).

        Returns
        -------
        face : (n_q,) int64
            Index into ``F``.
        bary : (n_q, 3) float64
            Barycentric coordinates with respect to ``F[face]``'s corners, in
            ``[0, 1]`` and summing to 1.
        dist : (n_q,) float64, only if ``return_distance``
        """
        Uq = np.ascontiguousarray(Uq, dtype=np.float64)
        if Uq.ndim != 2 or Uq.shape[1] != 2:
            raise ParametrizationError(f"query parameters must be (n, 2); found shape {Uq.shape}")
        if not np.all(np.isfinite(Uq)):
            raise ParametrizationError("query parameters contain NaN or infinite values")
        Q = np.zeros((len(Uq), 3))
        Q[:, 0] = wrap_angle(Uq[:, 0])
        Q[:, 1] = Uq[:, 1]
        if len(Q) == 0:
            empty = (np.zeros(0, np.int64), np.zeros((0, 3)))
            return (*empty, np.zeros(0)) if return_distance else empty
        sqd, tri, C = self._tree.squared_distance(self._P, self._E, Q)
        tri = np.asarray(tri, dtype=np.int64)
        bary = _barycentric(self._T[tri], C[:, :2])
        face = self.face_id[tri]
        if return_distance:
            return face, bary, np.sqrt(np.maximum(sqd, 0.0))
        return face, bary


_CACHE_SIZE = 8
_cache: OrderedDict = OrderedDict()
_cache_lock = threading.Lock()


def cached_locator(F, u):
    """A :class:`Locator` for ``(F, u)``, reused across calls with equal contents."""
    F = np.ascontiguousarray(F, dtype=np.int64)
    u = np.ascontiguousarray(u, dtype=np.float64)
    h = hashlib.blake2b(digest_size=16)
    h.update(np.asarray(F.shape, dtype=np.int64).tobytes())
    h.update(F.tobytes())
    h.update(np.asarray(u.shape, dtype=np.int64).tobytes())
    h.update(u.tobytes())
    key = h.digest()
    with _cache_lock:
        loc = _cache.get(key)
        if loc is not None:
            _cache.move_to_end(key)
            return loc
    loc = Locator(F, u)
    with _cache_lock:
        _cache[key] = loc
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return loc


def _barycentric(T, P):
    """Barycentric coordinates of points ``P (n, 2)`` in triangles ``T (n, 3, 2)``, clamped."""
    a = T[:, 1] - T[:, 0]
    b = T[:, 2] - T[:, 0]
    p = P - T[:, 0]
    det = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    safe = np.where(np.abs(det) > 0, det, 1.0)
    l1 = (p[:, 0] * b[:, 1] - p[:, 1] * b[:, 0]) / safe
    l2 = (a[:, 0] * p[:, 1] - a[:, 1] * p[:, 0]) / safe
    bary = np.stack([1.0 - l1 - l2, l1, l2], axis=1)
    bary[det == 0] = 1.0 / 3.0
    np.clip(bary, 0.0, 1.0, out=bary)
    bary /= bary.sum(axis=1, keepdims=True)
    return bary


def locate(F, u, Uq, *, height=TWO_PI):
    """Seam-aware location of parameter points in a parametrized mesh.

    Parameters
    ----------
    F : (n_f, 3) int
    u : (n_v, 2) float
        Per-vertex ``(u0, u1)`` of a bijective cylinder parametrization.
    Uq : (n_q, 2) float
        Query parameters; ``u0`` is wrapped to ``[0, 2pi)``. Queries outside
        every triangle are snapped to the closest triangle (see the module
        docstring).
    height : float, default=2pi
        Height ``h`` of the cylinder (accepted for the contract; the location
        itself only needs ``u``).

    Returns
    -------
    face : (n_q,) int64
    bary : (n_q, 3) float64
        ``sum_k bary[:, k] * u[F[face, k]]`` (unrolled) equals the wrapped query
        for every query inside the parametrized domain.

    Notes
    -----
    The :class:`Locator` of the last few ``(F, u)`` pairs is cached (keyed by
    a hash of their contents), so repeated queries on the same mesh do not
    rebuild the tree.
    """
    del height
    return cached_locator(F, u).locate(Uq)


def sample_surface(V, F, u, Uq, *, height=TWO_PI):
    """Surface points ``x(Uq)`` of the piecewise-linear parametrization (paper §3.1).

    Parameters
    ----------
    V : (n_v, 3) float
    F : (n_f, 3) int
    u : (n_v, 2) float
    Uq : (n_q, 2) float
    height : float, default=2pi

    Returns
    -------
    (n_q, 3) float64
        Barycentric interpolation of ``V`` in the triangle holding each query.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    face, bary = locate(F, u, Uq, height=height)
    return interpolate(V, F, face, bary)


def interpolate(X, F, face, bary):
    """Barycentric interpolation of per-vertex data ``X (n_v, ...)`` at ``(face, bary)``."""
    X = np.asarray(X, dtype=np.float64)
    corners = X[F[face]]  # (n_q, 3, ...)
    w = bary.reshape(bary.shape + (1,) * (X.ndim - 1))
    return np.ascontiguousarray((corners * w).sum(axis=1))
