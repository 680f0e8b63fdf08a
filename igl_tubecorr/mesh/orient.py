"""Outward orientation of a consistently oriented surface with boundary."""

from __future__ import annotations

import numpy as np

from igl_tubecorr.mesh._topology import Topology


def signed_volume(V, F, topo=None):
    """Signed volume enclosed by the mesh with every boundary loop closed by a fan.

    Each boundary loop is closed by triangles to its centroid, oriented
    consistently with the mesh (the boundary half-edge ``a -> b`` of a face
    gets the cap triangle ``(c, b, a)``), so the result is the volume of a
    closed surface: positive when the normals point outward, i.e. away from
    a tube's axis, whatever the tube's shape. Needs a consistently oriented,
    edge-manifold mesh (pinched loops are split at the pinch).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    float
        ``(1/6) sum det[v0, v1, v2]`` over faces and cap triangles.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    center = V[np.unique(F)].mean(axis=0)
    X = V - center  # better conditioned
    vol = np.einsum("ij,ij->i", X[F[:, 0]], np.cross(X[F[:, 1]], X[F[:, 2]])).sum()
    if topo is None:
        topo = Topology(F, len(V))
    for loop in topo.boundary_cycles():
        c = X[loop].mean(axis=0)
        a, b = X[loop], X[np.roll(loop, -1)]  # half-edges a -> b follow the faces
        vol += np.einsum("j,ij->i", c, np.cross(b, a)).sum()
    return float(vol / 6.0)


def orient_outward(V, F, topo=None):
    """Flip all faces if :func:`signed_volume` is negative.

    Returns
    -------
    F : (m, 3) int64
        A new array (columns 1 and 2 swapped when flipped).
    flipped : bool
    """
    F = np.asarray(F, dtype=np.int64)
    if signed_volume(V, F, topo) < 0:
        return np.ascontiguousarray(F[:, [0, 2, 1]]), True
    return np.array(F, dtype=np.int64, order="C", copy=True), False
