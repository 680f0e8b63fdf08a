"""Cutting a surface exactly along a geodesic circle (puncturing at given points).

:func:`igl_tubecorr.mesh.puncture_at` needs caps whose rims do not depend on
the triangulation: two meshes of the same surface must be cut along the same
curve, or their parametrizations differ by up to an edge length at the ends
(a cap made of whole faces around a vertex has a jagged rim through the
triangulation's vertices). Here the rim is the geodesic circle
``d(p, .) = r`` about a surface point ``p``:

1. ``p`` is inserted as a vertex (its face split in three; on an edge, the
   edge split; on a vertex, that vertex);
2. ``d`` is libigl's exact geodesic distance (``igl.exact_geodesic``, MMP),
   computed on a patch around ``p``: the surface within a Euclidean ball of
   ``1.6 r`` (geodesic distances are never shorter than Euclidean ones, so
   the shortest paths to points within ``1.3 r`` stay inside it), grown until
   every patch-boundary vertex is beyond ``1.3 r``. Its cost depends on the
   cap, not on the mesh (MMP grows faster than linearly: the whole of a
   17k-vertex bone takes 25 s, a cap of an 87k-vertex one 1.3 s);
3. vertices within ``SNAP`` of their shortest incident edge of the circle
   are moved onto it along the surface (a step along the tangential gradient
   of ``d``, then projected back onto the input surface), so no sliver
   triangle is made; a vertex is not moved if a face of it would then have
   all three vertices on the circle, or turn over or lose 90 % of its area.
   A vertex not moved whose crossing edge meets the circle within ``PIN`` of
   the edge's length goes on the circle as it is (the circle passes through
   it, at most ``PIN`` of an edge off);
4. every edge that the circle crosses is split where the linear interpolant
   of ``d`` is ``r``, and each crossed face is split into the triangles on
   either side (a quad into two by its shorter diagonal).

The circle is then a loop of edges: on a smooth surface sampled at edge
length ``h`` its points lie within about ``h^2 / (8 r)`` of the true circle
(the linear interpolation of ``d``), far below the edge length. Every vertex
of the result lies on the input surface (new ones on its edges, moved ones
projected onto it); only the faces around a moved vertex are new chords of
it, off it by a small fraction of the chord error.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

#: vertices this close to the circle (fraction of their shortest edge) move onto it
SNAP = 0.2
#: crossings this close to an unmoved endpoint (fraction of the edge) go through it
PIN = 0.05
#: barycentric coordinate below which a point counts as on an edge / vertex
_ON_EDGE = 0.02


def insert_point(V, F, p):
    """The mesh with the surface point nearest ``p`` as a vertex: ``(V, F, index)``."""
    import igl

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    q = np.asarray(p, dtype=np.float64).reshape(1, 3)
    # the nearest surface point is no farther than the nearest vertex, so its face has
    # every vertex within that distance plus the longest edge: only those faces are
    # searched (no tree over a whole bone for one point)
    dv = np.linalg.norm(V - q, axis=1)
    longest = max(float(np.linalg.norm(V[F[:, k]] - V[F[:, (k + 1) % 3]], axis=1).max())
                  for k in range(3))
    cand = np.flatnonzero(dv[F].max(axis=1) <= dv.min() + longest)
    _, fi, C = igl.point_mesh_squared_distance(q, V, np.ascontiguousarray(F[cand]))
    f = int(cand[int(np.asarray(fi).reshape(-1)[0])])
    c = np.asarray(C, dtype=np.float64).reshape(3)
    tri = F[f]
    bc = np.asarray(igl.barycentric_coordinates(
        c[None], V[tri[0]][None], V[tri[1]][None], V[tri[2]][None]), dtype=np.float64)[0]
    small = bc < _ON_EDGE
    if small.sum() >= 2:  # at a vertex
        return V, F, int(tri[int(np.argmax(bc))])
    n = len(V)
    if small.sum() == 1:  # on the edge opposite the small coordinate: split it
        k = int(np.flatnonzero(small)[0])
        a, b = int(tri[(k + 1) % 3]), int(tri[(k + 2) % 3])
        t = bc[(k + 2) % 3] / (bc[(k + 1) % 3] + bc[(k + 2) % 3])
        x = (1 - t) * V[a] + t * V[b]
        V2 = np.vstack([V, x])
        rows = []
        keep = np.ones(len(F), dtype=bool)
        for g in np.flatnonzero(((F == a) | (F == b)).sum(axis=1) == 2):
            fa = F[g]
            j = int(np.flatnonzero((fa != a) & (fa != b))[0])
            o, u, w = int(fa[j]), int(fa[(j + 1) % 3]), int(fa[(j + 2) % 3])
            # face (o, u, w) with edge u -> w: (o, u, n) and (o, n, w)
            rows += [[o, u, n], [o, n, w]]
            keep[g] = False
        return V2, np.vstack([F[keep], np.array(rows, dtype=np.int64)]), n
    V2 = np.vstack([V, c])
    a, b, d = (int(x) for x in tri)
    rows = np.array([[a, b, n], [b, d, n], [d, a, n]], dtype=np.int64)
    keep = np.ones(len(F), dtype=bool)
    keep[f] = False
    return V2, np.vstack([F[keep], rows]), n


def _vertex_faces(F, n):
    m = len(F)
    return sp.csr_matrix((np.ones(3 * m, dtype=np.int8),
                          (F.reshape(-1), np.repeat(np.arange(m), 3))), shape=(n, m))


def geodesic_patch(V, F, source, radius):
    """Exact geodesic distances from vertex ``source`` near it: ``d (n,)``, inf elsewhere.

    Raises ValueError when even the whole mesh does not hold the circle.
    """
    import igl

    n = len(V)
    faces_at = np.bincount(F.reshape(-1), minlength=n)  # faces per vertex
    ball = 1.6 * float(radius)
    while True:
        inside = np.linalg.norm(V - V[source], axis=1) <= ball
        fmask = inside[F].all(axis=1)
        Fp = F[fmask]
        used = np.unique(Fp)
        loc = np.full(n, -1, dtype=np.int64)
        loc[used] = np.arange(len(used))
        if loc[source] < 0:  # faces larger than the ball: grow it
            ball *= 2.0
            continue
        Fl = loc[Fp]
        # the component of the patch holding the source
        e = np.concatenate([Fl[:, [0, 1]], Fl[:, [1, 2]], Fl[:, [2, 0]]])
        G = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(used),) * 2)
        _, lab = connected_components(G, directed=False)
        comp = lab == lab[loc[source]]
        fsel = comp[Fl[:, 0]]
        Fl2 = Fl[fsel]
        sub = np.flatnonzero(comp)
        loc2 = np.full(len(used), -1, dtype=np.int64)
        loc2[sub] = np.arange(len(sub))
        Fs = np.ascontiguousarray(loc2[Fl2])
        Vs = np.ascontiguousarray(V[used[sub]])
        ds = igl.exact_geodesic(Vs, Fs, np.array([loc2[loc[source]]], dtype=np.int64),
                                np.array([], dtype=np.int64),
                                np.arange(len(Vs), dtype=np.int64), np.array([], dtype=np.int64))
        d = np.full(n, np.inf)
        d[used[sub]] = ds
        whole = bool(inside.all())
        # the patch's boundary: vertices of the component with a face outside it
        gv = used[sub]
        rim = gv[np.bincount(Fs.reshape(-1), minlength=len(Vs)) < faces_at[gv]]
        if len(rim) == 0 or np.min(d[rim]) > 1.3 * radius:
            return d
        if whole:
            raise ValueError("the geodesic circle does not fit on the surface")
        ball *= 2.0


def _tangent_gradient(V, F, f, idx):
    """Unit-free gradient of the piecewise linear ``f`` at vertices ``idx``, in their
    tangent planes (area-weighted mean of the face gradients)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    nrm = np.cross(b - a, c - a)
    dbl = np.linalg.norm(nrm, axis=1)
    ok = dbl > 0
    nu = np.zeros_like(nrm)
    nu[ok] = nrm[ok] / dbl[ok, None]
    fa, fb, fc = f[F[:, 0]], f[F[:, 1]], f[F[:, 2]]
    # grad f = sum_k f_k (n x e_k) / (2A), e_k the edge opposite vertex k
    g = (fa[:, None] * np.cross(nu, c - b) + fb[:, None] * np.cross(nu, a - c)
         + fc[:, None] * np.cross(nu, b - a))
    g[ok] /= dbl[ok, None]
    g[~ok] = 0
    out = np.zeros((len(idx), 3))
    wsum = np.zeros(len(idx))
    vn = np.zeros((len(idx), 3))
    pos = np.full(len(V), -1, dtype=np.int64)
    pos[idx] = np.arange(len(idx))
    for k in range(3):
        sel = pos[F[:, k]] >= 0
        np.add.at(out, pos[F[sel, k]], dbl[sel, None] * g[sel])
        np.add.at(wsum, pos[F[sel, k]], dbl[sel])
        np.add.at(vn, pos[F[sel, k]], nrm[sel])
    out[wsum > 0] /= wsum[wsum > 0, None]
    ln = np.linalg.norm(vn, axis=1)
    vn[ln > 0] /= ln[ln > 0, None]
    out -= (out * vn).sum(axis=1)[:, None] * vn
    return out


def _fans_ok(V0, V, T, min_ratio=0.1):
    """The faces ``T`` keep their orientation (normals within 90 degrees) and at least
    ``min_ratio`` of their area, between ``V0`` and ``V``."""
    def nrm(X):
        return np.cross(X[T[:, 1]] - X[T[:, 0]], X[T[:, 2]] - X[T[:, 0]])

    n0, n1 = nrm(V0), nrm(V)
    a0, a1 = np.linalg.norm(n0, axis=1), np.linalg.norm(n1, axis=1)
    return bool(np.all((n0 * n1).sum(axis=1) > 0) and np.all(a1 >= min_ratio * a0))


def cut_along_level(V, F, f, *, snap=SNAP):
    """Insert the zero level of ``f`` (per vertex; ``inf`` = far) as edges.

    Returns ``(V2, F2, f2, side)``: the refined mesh (old vertices first, in
    order; moved ones moved), ``f`` on it (0 on the level) and per face
    ``side`` = -1 (``f <= 0``, some ``< 0``) or +1.
    """
    V = np.array(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    f = np.array(f, dtype=np.float64)
    n = len(V)
    fin = np.isfinite(f)
    # only the faces with a vertex where f is finite can be crossed or moved (a patch
    # about a cap on a whole bone): the rest is kept as it is
    act = np.flatnonzero(fin[F].any(axis=1))
    FA = F[act]
    e = np.concatenate([FA[:, [0, 1]], FA[:, [1, 2]], FA[:, [2, 0]]])
    el = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    hmin = np.full(n, np.inf)
    np.minimum.at(hmin, e[:, 0], el)
    np.minimum.at(hmin, e[:, 1], el)
    fz = np.where(fin, f, 0.0)
    close = fin & (np.abs(fz) < snap * hmin)
    # a crossing within PIN of its edge's length from an endpoint that is not moved (a
    # vertex with one very short edge): the circle passes through that vertex instead
    a, b = e[:, 0], e[:, 1]
    cr = fin[a] & fin[b] & (fz[a] * fz[b] < 0)
    ta = np.abs(fz[a]) / np.maximum(np.abs(fz[a] - fz[b]), 1e-300)
    pin = np.zeros(n, dtype=bool)
    pin[a[cr & (ta < PIN)]] = True
    pin[b[cr & (1 - ta < PIN)]] = True
    near = np.flatnonzero(close)
    zero = fin & (f == 0)
    VF = _vertex_faces(FA, n).tocsr()
    V0, moved = V.copy(), []
    if len(near):
        g = _tangent_gradient(V, FA, np.where(fin, f, 0.0), near)
        gn2 = (g * g).sum(axis=1)
        for k in np.argsort(np.abs(f[near]), kind="stable"):
            i = int(near[k])
            if gn2[k] < 0.25:  # not a distance-like field here: leave it
                continue
            faces = VF.indices[VF.indptr[i]:VF.indptr[i + 1]]
            others = FA[faces][FA[faces] != i].reshape(-1, 2)
            if np.any(zero[others[:, 0]] & zero[others[:, 1]]):
                continue
            x_old = V[i].copy()
            V[i] = V[i] - f[i] * g[k] / gn2[k]
            if not _fans_ok(V0, V, FA[faces]):  # the move would fold or crush a face
                V[i] = x_old
                continue
            f[i] = 0.0
            zero[i] = True
            moved.append(i)
    for i in np.flatnonzero(pin & ~zero):
        faces = VF.indices[VF.indptr[i]:VF.indptr[i + 1]]
        others = FA[faces][FA[faces] != i].reshape(-1, 2)
        if not np.any(zero[others[:, 0]] & zero[others[:, 1]]):
            f[i] = 0.0
            zero[i] = True
    if moved:
        # back onto the input surface (the tangent step leaves it by O(step^2 k))
        import igl

        m = np.array(moved)
        _, _, Cp = igl.point_mesh_squared_distance(np.ascontiguousarray(V[m]), V0, F)
        V[m] = Cp
    s = np.where(fin, np.sign(f), 1.0)
    # crossed edges -> one new vertex each
    key = np.unique(np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1]))
    ue = np.column_stack([key // n, key % n])
    cross = s[ue[:, 0]] * s[ue[:, 1]] < 0
    ce = ue[cross]
    t = f[ce[:, 0]] / (f[ce[:, 0]] - f[ce[:, 1]])
    Xn = V[ce[:, 0]] + t[:, None] * (V[ce[:, 1]] - V[ce[:, 0]])
    new_id = {(int(a), int(b)): n + k for k, (a, b) in enumerate(ce)}
    V2 = np.vstack([V, Xn])
    f2 = np.concatenate([f, np.zeros(len(ce))])
    fs = s[FA]
    crossed = np.zeros(len(F), dtype=bool)
    crossed[act] = ((fs[:, [0, 1, 2]] * fs[:, [1, 2, 0]]) < 0).any(axis=1)
    inner = np.zeros(len(F), dtype=bool)  # f <= 0 at every corner, < 0 at one
    inner[act] = (fs <= 0).all(axis=1) & (fs < 0).any(axis=1)
    out_F, out_side = [F[~crossed]], [np.where(inner[~crossed], -1, 1)]
    rows, sides = [], []
    for tri in F[crossed]:
        poly_neg, poly_pos = [], []
        for j in range(3):
            a, b = int(tri[j]), int(tri[(j + 1) % 3])
            if s[a] <= 0:
                poly_neg.append(a)
            if s[a] >= 0:
                poly_pos.append(a)
            if s[a] * s[b] < 0:
                m = new_id[(min(a, b), max(a, b))]
                poly_neg.append(m)
                poly_pos.append(m)
        for poly, side in ((poly_neg, -1), (poly_pos, 1)):
            if len(poly) == 3:
                rows.append(poly)
                sides.append(side)
            elif len(poly) == 4:
                p0, p1, p2, p3 = poly
                if (np.linalg.norm(V2[p0] - V2[p2]) <= np.linalg.norm(V2[p1] - V2[p3])):
                    rows += [[p0, p1, p2], [p0, p2, p3]]
                else:
                    rows += [[p1, p2, p3], [p1, p3, p0]]
                sides += [side, side]
    if rows:
        out_F.append(np.array(rows, dtype=np.int64))
        out_side.append(np.array(sides, dtype=np.int64))
    F2 = np.vstack(out_F)
    side = np.concatenate(out_side)
    return V2, F2, f2, side
