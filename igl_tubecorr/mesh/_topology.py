"""Vectorized combinatorics of a triangle mesh (edges, fans, loops, components).

Everything here works on the face array alone, in ``O(m log m)`` numpy /
scipy.sparse operations, so meshes of a few hundred thousand faces are
handled in well under a second. The checks of :mod:`igl_tubecorr.mesh.check`
and the cap clean-up of :mod:`igl_tubecorr.mesh.puncturing` are built on it.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


class Topology:
    """Edge / fan structure of a triangle mesh ``F`` over ``n_vertices`` vertices.

    Half-edge ``3 f + j`` of face ``f`` runs from ``F[f, j]`` to
    ``F[f, (j + 1) % 3]``; corner ``3 f + j`` is vertex ``F[f, j]`` in face
    ``f``.

    Attributes
    ----------
    he : (3m, 2) int64
        Directed half-edges in face order.
    edge_of_he : (3m,) int64
        Index of the undirected edge of each half-edge.
    edges : (n_e, 2) int64
        Undirected edges (sorted vertex pairs).
    edge_count : (n_e,) int64
        Number of faces on each edge (1 boundary, 2 interior, >2 non-manifold).
    fan : (3m,) int64
        Fan (corner component) label of each corner: two corners of one vertex
        share a label when they are joined through manifold edges around it.
    """

    def __init__(self, F, n_vertices):
        F = np.asarray(F, dtype=np.int64)
        self.F = F
        self.n_vertices = int(n_vertices)
        m = len(F)
        self.n_faces = m
        he = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
        self.he = he
        lo, hi = np.minimum(he[:, 0], he[:, 1]), np.maximum(he[:, 0], he[:, 1])
        n = max(self.n_vertices, 1)
        keys, inv, count = np.unique(lo * n + hi, return_inverse=True, return_counts=True)
        self.edges = np.column_stack([keys // n, keys % n]).astype(np.int64)
        self.edge_of_he = inv.reshape(-1).astype(np.int64)
        self.edge_count = count.astype(np.int64)
        self._fan = None
        self._pairs = None
        self._fans_per_vertex = None

    # ------------------------------------------------------------------ edges
    @property
    def n_edges(self):
        return len(self.edges)

    @property
    def boundary_he(self):
        """Indices of the half-edges whose edge lies on one face only."""
        return np.flatnonzero(self.edge_count[self.edge_of_he] == 1)

    def interior_pairs(self):
        """``(p, q)``: the two half-edges of every edge shared by exactly two faces."""
        if self._pairs is None:
            on2 = np.flatnonzero(self.edge_count[self.edge_of_he] == 2)
            order = on2[np.argsort(self.edge_of_he[on2], kind="stable")]
            self._pairs = (order[0::2], order[1::2])
        return self._pairs

    def n_inconsistent_edges(self):
        """Interior edges whose two faces traverse them in the same direction."""
        p, q = self.interior_pairs()
        return int(np.count_nonzero(self.he[p, 0] == self.he[q, 0]))

    # ------------------------------------------------------------------- fans
    @property
    def fan(self):
        if self._fan is None:
            p, q = self.interior_pairs()
            cs_p = 3 * (p // 3) + p % 3
            ce_p = 3 * (p // 3) + (p + 1) % 3
            cs_q = 3 * (q // 3) + q % 3
            ce_q = 3 * (q // 3) + (q + 1) % 3
            same = self.he[p, 0] == self.he[q, 0]  # inconsistent orientation
            a = np.concatenate([cs_p, ce_p])
            b = np.concatenate([np.where(same, cs_q, ce_q), np.where(same, ce_q, cs_q)])
            n = 3 * self.n_faces
            graph = sp.coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n))
            self._fan = connected_components(graph, directed=False)[1].astype(np.int64)
        return self._fan

    def fans_per_vertex(self):
        """Number of fans (corner components) around each vertex, ``(n_vertices,)``."""
        if self._fans_per_vertex is None:
            corner_vertex = self.F.reshape(-1)
            n = max(3 * self.n_faces, 1)
            pairs = np.unique(corner_vertex * n + self.fan)
            self._fans_per_vertex = np.bincount(pairs // n, minlength=self.n_vertices)
        return self._fans_per_vertex

    def boundary_edges_per_vertex(self):
        bv = self.he[self.boundary_he].reshape(-1)
        return np.bincount(bv, minlength=self.n_vertices)

    def nonmanifold_vertices(self):
        """``(pinched, other)``: boolean masks of the non-manifold vertices.

        A vertex is non-manifold when its faces form more than one fan. It is
        a *pinched boundary* vertex when every one of its fans is open (each
        contributes two boundary edges): a boundary vertex on two loops, or
        where one loop touches itself. Vertices on non-manifold edges are
        left out (those are reported as non-manifold edges).
        """
        k = self.fans_per_vertex()
        nb = self.boundary_edges_per_vertex()
        on_nm_edge = np.zeros(self.n_vertices, dtype=bool)
        on_nm_edge[self.edges[self.edge_count > 2].reshape(-1)] = True
        bad = (k > 1) & ~on_nm_edge
        pinched = bad & (nb == 2 * k)
        return pinched, bad & ~pinched

    # ------------------------------------------------------------------ loops
    def boundary_cycles(self):
        """Boundary loops as cycles of boundary half-edges, split at pinches.

        At a pinched vertex the incoming boundary half-edge of a fan is
        continued by the outgoing one of the same fan, as if the vertex were
        split. Needs a consistently oriented, edge-manifold mesh.

        Returns
        -------
        list of (k,) int64 arrays
            Vertex sequences, each following the faces' orientation.
        """
        bhe = self.boundary_he
        if len(bhe) == 0:
            return []
        # corner of the end vertex (incoming) and of the start vertex (outgoing)
        end_corner = 3 * (bhe // 3) + (bhe + 1) % 3
        start_corner = bhe
        key_in = self.fan[end_corner]
        key_out = self.fan[start_corner]
        order_out = np.argsort(key_out, kind="stable")
        pos = np.searchsorted(key_out[order_out], key_in)
        pos = np.clip(pos, 0, len(bhe) - 1)
        nxt = order_out[pos]
        ok = key_out[nxt] == key_in
        n = len(bhe)
        graph = sp.coo_matrix(
            (np.ones(int(ok.sum()), dtype=np.int8), (np.arange(n)[ok], nxt[ok])), shape=(n, n)
        )
        n_c, label = connected_components(graph, directed=False)
        by_label = np.argsort(label, kind="stable")
        bounds = np.searchsorted(label[by_label], np.arange(n_c + 1))
        start_vertex = self.he[bhe, 0]
        cycles = []
        for c in range(n_c):
            members = by_label[bounds[c] : bounds[c + 1]]
            start = members[np.argmin(start_vertex[members])]
            seq = [start]
            cur = nxt[start]
            while ok[seq[-1]] and cur != start and len(seq) < len(members):
                seq.append(cur)
                cur = nxt[cur]
            cycles.append(start_vertex[np.asarray(seq)].astype(np.int64))
        return cycles


def face_components(F, n_vertices=None, topo=None):
    """Edge-connected face components, ``(n_components, labels (m,))``.

    Labels are renumbered so that component 0 has the most faces (ties: the
    component holding the lowest face index comes first).
    """
    F = np.asarray(F, dtype=np.int64)
    if len(F) == 0:
        return 0, np.zeros(0, dtype=np.int64)
    if topo is None:
        topo = Topology(F, int(F.max()) + 1 if n_vertices is None else n_vertices)
    p, q = topo.interior_pairs()
    m = len(F)
    # non-manifold edges also connect their faces (all to the first one)
    nm = np.flatnonzero(topo.edge_count[topo.edge_of_he] > 2)
    nm = nm[np.argsort(topo.edge_of_he[nm], kind="stable")]
    first = np.zeros(topo.n_edges, dtype=np.int64)
    first[topo.edge_of_he[nm[::-1]]] = nm[::-1]
    a = np.concatenate([p // 3, nm // 3])
    b = np.concatenate([q // 3, first[topo.edge_of_he[nm]] // 3])
    graph = sp.coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(m, m))
    n_c, label = connected_components(graph, directed=False)
    size = np.bincount(label, minlength=n_c)
    first_face = np.full(n_c, m, dtype=np.int64)
    np.minimum.at(first_face, label, np.arange(m))
    order = np.lexsort((first_face, -size))
    rank = np.empty(n_c, dtype=np.int64)
    rank[order] = np.arange(n_c)
    return int(n_c), rank[label]


def remove_unreferenced(V, F):
    """Drop vertices no face uses, keeping the relative order of the others.

    Returns
    -------
    V2 : (n2, 3) float64
    F2 : (m, 3) int64
    keep : (n2,) int64
        Original index of each kept vertex.
    """
    used = np.zeros(len(V), dtype=bool)
    used[np.asarray(F, dtype=np.int64).reshape(-1)] = True
    keep = np.flatnonzero(used)
    new = np.full(len(V), -1, dtype=np.int64)
    new[keep] = np.arange(len(keep))
    V2 = np.ascontiguousarray(np.asarray(V, dtype=np.float64)[keep])
    F2 = np.ascontiguousarray(new[np.asarray(F, dtype=np.int64)])
    return V2, F2.reshape(-1, 3), keep
