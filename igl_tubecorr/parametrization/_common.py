"""Helpers shared by the parametrization methods (harmonic and progressive).

Everything here is about the *unrolled* cylinder: per-vertex ``u`` is
``(n_v, 2)`` with ``u0`` wrapped to ``[0, 2pi)``; a face is unrolled by
shifting its corners' ``u0`` by multiples of ``2pi`` so that the three are
within ``pi`` of its first corner (the seam convention of ARCHITECTURE.md).
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr._geometry import TWO_PI, angle_diff, wrap_angle
from igl_tubecorr._geometry import as_mesh as _as_mesh
from igl_tubecorr._tol import tol
from igl_tubecorr.errors import ParametrizationError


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


def oriented_loops(F, loops):
    """Orient each boundary loop like the boundary half-edges of the faces.

    A boundary edge appears in exactly one face; the loop is returned in the
    order in which that face traverses it (so the surface lies to the left
    of the loop, seen from the outward normal).
    """
    H = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    out = []
    for loop in loops:
        loop = np.asarray(loop, dtype=np.int64)
        if len(loop) >= 2 and not np.any((H[:, 0] == loop[0]) & (H[:, 1] == loop[1])):
            loop = loop[::-1].copy()
        out.append(loop)
    return out


def unwrap_along(u0):
    """Unwrap a cyclic sequence of angles: consecutive differences wrapped to ``(-pi, pi]``."""
    d = angle_diff(np.diff(u0))
    return np.concatenate([[u0[0]], u0[0] + np.cumsum(d)])
