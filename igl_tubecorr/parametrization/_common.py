"""Helpers shared by the parametrization methods (harmonic and progressive).

Everything here is about the *unrolled* cylinder: per-vertex ``u`` is
``(n_v, 2)`` with ``u0`` wrapped to ``[0, 2pi)``; a face is unrolled by
shifting its corners' ``u0`` by multiples of ``2pi`` so that the three are
within ``pi`` of its first corner (the seam convention of ARCHITECTURE.md).
"""

from __future__ import annotations

import igl
import numpy as np

from igl_tubecorr._geometry import TWO_PI, wrap_angle
from igl_tubecorr._geometry import as_mesh as _as_mesh
from igl_tubecorr._tol import tol
from igl_tubecorr.errors import ParametrizationError
from igl_tubecorr.mesh import tube_boundary_loops


def as_mesh(V, F):
    """:func:`igl_tubecorr._geometry.as_mesh` raising
    :class:`~igl_tubecorr.errors.ParametrizationError` (coordinates are checked
    by the tube check, not here)."""
    return _as_mesh(V, F, what="parametrization", error=ParametrizationError, finite=False)


def as_u(u, n_v=None):
    """Coerce per-vertex parameters to float64 ``(n_v, 2)``."""
    u = np.ascontiguousarray(u, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != 2:
        raise ParametrizationError(f"u must be (n_v, 2) cylinder parameters; found shape {u.shape}")
    if n_v is not None and len(u) != n_v:
        raise ParametrizationError(f"u has {len(u)} rows but the mesh has {n_v} vertices")
    if not np.all(np.isfinite(u)):
        raise ParametrizationError("u contains NaN or infinite values")
    return u


def face_u(F, u):
    """Per-face unrolled corners.

    Parameters
    ----------
    F : (n_f, 3) int
    u : (n_v, 2) float
        Per-vertex ``(u0, u1)``, ``u0`` taken modulo ``2pi``.

    Returns
    -------
    (n_f, 3, 2) float
        Corner parameters of each face; corner 0 has ``u0`` in ``[0, 2pi)``,
        corners 1 and 2 are shifted by a multiple of ``2pi`` to lie within
        ``pi`` of corner 0 (so a face crossing the seam has some ``u0`` outside
        ``[0, 2pi)``).
    """
    Fu = u[F].copy()
    u0 = Fu[:, :, 0]
    u0[:, 0] = wrap_angle(u0[:, 0])
    d = u0[:, 1:] - u0[:, :1]
    u0[:, 1:] -= TWO_PI * np.round(d / TWO_PI)
    return Fu


def signed_areas(Fu):
    """Signed areas ``(n_f,)`` of unrolled faces ``(n_f, 3, 2)`` (positive: counter-clockwise)."""
    a = Fu[:, 1] - Fu[:, 0]
    b = Fu[:, 2] - Fu[:, 0]
    return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


def flipped_faces(F, u):
    """Boolean mask ``(n_f,)`` of faces whose unrolled signed area is ``<= tol.flip_area``.

    Seam-aware (through :func:`face_u`). Degenerate (zero-area) images count as
    flipped, since they break bijectivity just as much.
    """
    return signed_areas(face_u(F, u)) <= tol.flip_area


def loop_vector_area(V, loop):
    """Vector area ``(3,)`` of a closed polygon ``V[loop]`` (half the sum of cross products).

    Its norm is the area the loop encloses when the loop is planar; it does
    not depend on how finely the loop is sampled, so it is a stable size of a
    tube's opening.
    """
    P = V[loop]
    P = P - P.mean(axis=0)
    return 0.5 * np.cross(P, np.roll(P, -1, axis=0)).sum(axis=0)


def edges_of(F):
    """Unique undirected edges ``(n_e, 2)`` (sorted pairs) of a triangle list."""
    n = int(F.max()) + 1
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.unique(np.minimum(E[:, 0], E[:, 1]) * n + np.maximum(E[:, 0], E[:, 1]))
    return np.column_stack([key // n, key % n])


def tube_loops(V, F):
    """The two boundary loops ``(start, end)``: ``start`` gets ``u1 = 0``.

    Rule: ``start`` is the loop with the larger vector area
    (:func:`~igl_tubecorr.parametrization._common.loop_vector_area`), the
    wider opening; a tie (relative difference below ``tol.end_tie``) goes to the loop
    holding the smaller vertex index. Each loop is ordered as the faces
    traverse it, from its smallest vertex index
    (:func:`igl_tubecorr.mesh.tube_boundary_loops`, which raises
    :class:`~igl_tubecorr.errors.NotATubeError` unless there are exactly two).
    Invariant under rigid motion and uniform scaling.

    Returns
    -------
    start, end : (k,) int64
    """
    loops = tube_boundary_loops(V, F)
    a = [np.linalg.norm(loop_vector_area(V, loop)) for loop in loops]
    if abs(a[0] - a[1]) <= tol.end_tie * max(a[0], a[1]):
        order = np.argsort([loop.min() for loop in loops])
    else:
        order = np.argsort([-a[0], -a[1]])
    return loops[order[0]], loops[order[1]]


def origin_vertex(V, F, start):
    """The start-loop vertex where ``u0 = 0``: farthest from the area centroid of the surface.

    Ties (equal distance to ``tol.origin_tie`` relative) go to the smaller vertex index.
    """
    A = igl.doublearea(V, F)
    c = (A[:, None] * V[F].mean(axis=1)).sum(axis=0) / A.sum()
    d = np.linalg.norm(V[start] - c, axis=1)
    near = start[d >= d.max() * (1 - tol.origin_tie)]
    return int(near.min())
