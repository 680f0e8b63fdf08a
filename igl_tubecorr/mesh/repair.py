"""Repair of degenerate meshes: zero-length edges merged, needle faces flipped away.

:func:`repair_mesh` is used by :func:`igl_tubecorr.mesh.load_mesh` (``repair=True``)
and by the surface that :func:`igl_tubecorr.mesh.fix_topology` rebuilds by
marching cubes; it depends on nothing above :mod:`igl_tubecorr.mesh._topology`.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from igl_tubecorr._tol import tol
from igl_tubecorr.mesh._topology import remove_unreferenced
from igl_tubecorr.mesh.check import degenerate_faces, duplicate_faces

__all__ = ["repair_mesh"]


def _collapse_short_edges(V, F):
    """Merge the endpoints of edges shorter than ``tol.merge * diag`` (zero-length edges).

    Each group of vertices joined by such edges is represented by its lowest
    index, so no vertex moves and the representatives keep their order.

    Returns
    -------
    F2 : (m, 3) int64
        Faces re-indexed (faces on a collapsed edge now repeat a vertex).
    n_merged : int
        Vertices merged into another.
    """
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    he = he[he[:, 0] != he[:, 1]]
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    short = np.linalg.norm(V[he[:, 0]] - V[he[:, 1]], axis=1) <= tol.merge * diag
    if not short.any():
        return F, 0
    n = len(V)
    e = he[short]
    graph = sp.coo_matrix((np.ones(len(e), dtype=np.int8), (e[:, 0], e[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    rep = np.full(label.max() + 1, n, dtype=np.int64)
    np.minimum.at(rep, label, np.arange(n))
    rep = rep[label]
    return rep[F], int(np.count_nonzero(rep != np.arange(n)))


def _flip_needles(V, F, needles):
    """Remove zero-area faces with distinct vertices by flipping their longest edge.

    A needle ``(a, b, c)`` whose vertex ``b`` lies on its longest edge
    ``c -> a`` and the face ``(a, c, d)`` across that edge become
    ``(a, b, d)`` and ``(b, c, d)``: same boundary, no hole, orientation of
    the needle kept. Skipped where the edge is not shared by exactly two
    faces or ``b - d`` is already an edge. Returns ``(F2, n_flipped)``.
    """
    F = F.copy()
    edge_faces = {}
    for f, (x, y, z) in enumerate(F.tolist()):
        for u, v in ((x, y), (y, z), (z, x)):
            edge_faces.setdefault((min(u, v), max(u, v)), []).append(f)
    n_flipped = 0
    for f in np.flatnonzero(needles).tolist():
        face = F[f]
        X = V[face]
        lengths = np.linalg.norm(X[[1, 2, 0]] - X, axis=1)  # edge k: face[k] -> face[k+1]
        k = int(np.argmax(lengths))
        a, b, c = (int(x) for x in np.roll(face, -(k + 1)))
        on_edge = edge_faces.get((min(a, c), max(a, c)), [])
        if len(on_edge) != 2:
            continue
        g = on_edge[0] if on_edge[1] == f else on_edge[1]
        d = [int(x) for x in F[g] if x != a and x != c]
        if len(d) != 1 or d[0] == b or (min(b, d[0]), max(b, d[0])) in edge_faces:
            continue
        d = d[0]
        F[f] = (a, b, d)
        F[g] = (b, c, d)
        del edge_faces[(min(a, c), max(a, c))]
        edge_faces[(min(b, d), max(b, d))] = [f, g]
        for u, v, old, new in ((b, c, f, g), (d, a, g, f)):
            lst = edge_faces[(min(u, v), max(u, v))]
            lst[lst.index(old)] = new
        n_flipped += 1
    return F, n_flipped


def repair_mesh(V, F):
    """Fix degenerate faces, remove duplicate faces, then unreferenced vertices.

    1. edges shorter than ``tol.merge`` times the bounding-box diagonal
       (coincident vertices joined by an edge) are collapsed: their vertices
       merge into the lowest index, nothing moves;
    2. zero-area faces with three distinct vertices (needles, one vertex on
       the opposite edge) are removed by flipping that edge with the
       neighbouring face, which leaves no hole;
    3. the remaining degenerate faces (now repeating a vertex, or not
       flippable) and, of several faces on the same three vertices, all but
       the first are removed;
    4. unreferenced vertices are dropped; the kept vertices keep their
       relative order.

    Returns
    -------
    V2 : (n2, 3) float64
    F2 : (m2, 3) int64
    counts : dict
        ``degenerate_faces`` (found), ``collapsed_vertices`` (merged by step
        1), ``flipped_edges`` (step 2), ``duplicate_faces`` (removed),
        ``unreferenced_vertices`` (removed, not counting merged ones).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    deg0 = degenerate_faces(V, F)
    n_flipped = n_merged = 0
    if deg0.any():
        F, n_merged = _collapse_short_edges(V, F)
        rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
        F = F[~rep]
        for _ in range(3):  # a flip can make a new needle next to it
            needles = degenerate_faces(V, F)
            if not needles.any():
                break
            F, k = _flip_needles(V, F, needles)
            n_flipped += k
            if k == 0:
                break
    deg = degenerate_faces(V, F)
    F1 = F[~deg]
    dup = duplicate_faces(F1)
    F2 = F1[~dup]
    V2, F2, keep = remove_unreferenced(V, F2)
    counts = {
        "degenerate_faces": int(deg0.sum()),
        "collapsed_vertices": int(n_merged),
        "flipped_edges": int(n_flipped),
        "duplicate_faces": int(dup.sum()),
        "unreferenced_vertices": int(len(V) - len(keep) - n_merged),
    }
    return V2, F2, counts
