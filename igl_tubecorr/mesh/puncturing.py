"""Puncturing closed genus-0 surfaces into tubes (paper §7.1, the clavicles).

The paper makes its closed clavicles cylindrical "by puncturing both ends";
it does not say how. We remove a small cap at each of the two ends of the
tube, found ON THE SURFACE (the extremes of a principal axis are the wrong
notion of "end" for bent, tortuous or U-shaped tubes: for an aorta it is the
top of the arch, not the aortic root):

1. the two tips ``a`` and ``b`` are found by a geodesic double sweep
   (:func:`tube_tips`): ``d`` is the shortest-path distance along the edges
   (edge lengths as weights, scipy ``dijkstra``); from a start vertex the
   farthest vertex is ``a``, the farthest from ``a`` is ``b``, and the sweep
   is repeated from ``b`` while the distance grows. On a tube the two
   mutually farthest points are its two ends, however it bends;
   ``L = d(a, b)`` is the geodesic length between the tips
   (:func:`tube_length`);
2. each cap is centred on its end (``_end_pole``): the sweep's tip of a flat
   end (a vessel or cord cut by the field of view) lies on the rim of the end
   face, so the centre is moved to the pole / middle of the end face, found
   from the ring ``d(other end, .) = max - depth`` (depth: two diameters,
   from the mean radius ``area / (2 pi L)``), alternately for the two ends;
3. at each centre, the cap is the vertices with
   ``d(centre, .) <= cap_fraction * L`` (a geodesic disc, connected to the
   centre), and every face touching them;
4. the cut is cleaned until the kept surface has one simple boundary loop at
   this end: pieces of the kept surface cut off by the cap (islands) join the
   cap, as do all kept faces around a vertex where the new boundary touches
   itself (pinches) and "ear" faces with two edges on the new boundary;
5. after both ends, unreferenced vertices are dropped (the kept vertices in
   their original order) and the result is validated as a tube.

The default cap size, ``cap_fraction=0.05`` (a geodesic radius of 5 % of the
tip-to-tip geodesic length at each end), keeps the holes small and at the
extremities (METHOD_NOTES) while being wide enough to span a few rings of
typical medical meshes. Edge-path distances exceed true geodesics by a few
percent on irregular meshes; only the tips and the cap size depend on them.
:func:`principal_axis` is kept for callers that want an axis, it no longer
decides the ends.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from igl_tubecorr._cap_fraction import DEFAULT_CAP_FRACTION, check_cap_fraction
from igl_tubecorr._geometry import face_areas, principal_frame
from igl_tubecorr.errors import NotATubeError, OptionError
from igl_tubecorr.mesh._topology import Topology, remove_unreferenced
from igl_tubecorr.mesh.check import (
    _loops,
    check_clean,
    check_components,
    check_manifold,
    check_mesh,
    check_orientation,
    coerce_mesh,
)

logger = logging.getLogger(__name__)

#: clean-up rounds per end before giving up
_MAX_ROUNDS = 200
#: alternating passes centring the caps on the end faces
_CENTRING_PASSES = 4


def principal_axis(V, F=None):
    """Unit first principal direction of a point set or surface, and its centre.

    With ``F`` the covariance is that of the surface (face centroids weighted
    by area), so a mesh that is finer at one end is not pulled towards it;
    without, that of the points ``V``. The sign is fixed (largest component
    positive), so the result is deterministic.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int, optional

    Returns
    -------
    axis : (3,) float64
    center : (3,) float64
    """
    V = np.asarray(V, dtype=np.float64)
    if F is None:
        c, E, _ = principal_frame(V)
    else:
        F = np.asarray(F, dtype=np.int64)
        c, E, _ = principal_frame(V[F].mean(axis=1), face_areas(V, F))
    a = E[:, 0]
    if a[np.argmax(np.abs(a))] < 0:
        a = -a
    return a, c


def _edge_graph(V, F):
    """Symmetric sparse ``(n, n)`` matrix of the mesh edges weighted by their lengths."""
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    n = len(V)
    # the unique edges in lexicographic order, by one sorted int64 key per edge (np.unique
    # of rows, axis=0, or of the keys, by hashing, costs 20 times more on 60k vertices)
    key = np.sort(e[:, 0].astype(np.int64) * n + e[:, 1])
    key = key[np.concatenate([[True], key[1:] != key[:-1]])]
    e = np.column_stack([key // n, key % n])
    w = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    # a zero-length edge would vanish from a sparse matrix: keep it with a tiny weight
    w = np.maximum(w, 1e-300)
    G = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    return G + G.T


def _distances(G, source):
    return dijkstra(G, directed=False, indices=int(source))


def tube_tips(V, F):
    """The two ends of a tube-like surface by a geodesic double sweep.

    Distances are shortest paths along the edges (edge lengths as weights).
    From the vertex farthest (in space) from the area centroid, the farthest
    vertex is ``a``, the farthest from ``a`` is ``b``; the sweep is repeated
    from the newest tip while the tip-to-tip distance grows (at most 4
    sweeps). Unlike the extremes of a principal axis, this finds the two
    ends of bent, S- or U-shaped tubes (the mutually farthest surface points).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
        A connected surface.

    Returns
    -------
    a, b : int
        Vertex indices of the two tips.
    da, db : (n,) float64
        Edge-path distances of every vertex to ``a`` and to ``b``
        (``da[b] == db[a]`` is the tip-to-tip length).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    G = _edge_graph(V, F)
    _, c = principal_axis(V, F)
    start = int(np.argmax(np.linalg.norm(V - c, axis=1)))
    d0 = _distances(G, start)
    if not np.isfinite(d0).all():
        raise NotATubeError(
            "tube_tips needs a connected surface; found unreachable vertices; "
            "fix: keep the largest component first"
        )
    a = int(np.argmax(d0))
    da = _distances(G, a)
    b = int(np.argmax(da))
    db = _distances(G, b)
    for _ in range(3):
        c2 = int(np.argmax(db))
        if db[c2] <= da[b] * (1 + 1e-12):
            break
        a, da = b, db
        b = c2
        db = _distances(G, b)
    return a, b, da, db


def _end_pole(V, G, tip, d_other, depth):
    """Centre of the end around ``tip`` (the double sweep's tip can be on a rim).

    The end region is the vertices with ``d_other >= d_other[tip] - depth``
    connected to ``tip`` (``d_other``: distances from the other tip); with
    ``depth`` of about two diameters its rim is a ring around the tube (oblique
    when the other tip is off-centre, but its centroid ``c`` stays near the
    tube's axis). With ``n`` the unit direction from ``c`` to the region's
    vertex centroid (the local axis, pointing out of the tube), the centre is
    the region vertex maximizing ``(x - c) . n - |x - c - ((x - c) . n) n|``:
    the pole of a rounded end, the middle of a flat end face (a vessel or
    cord cut by the field of view), whose rim points the sweep often picks.
    """
    inside = d_other >= d_other[tip] - depth
    idx = np.flatnonzero(inside)
    _, label = connected_components(G[idx][:, idx], directed=False)
    region = idx[label == label[np.searchsorted(idx, tip)]]
    is_region = np.zeros(len(V), dtype=bool)
    is_region[region] = True
    Gc = G.tocoo()
    ring = np.unique(Gc.row[is_region[Gc.row] & ~is_region[Gc.col]])
    if len(ring) < 3:
        return tip
    c = V[ring].mean(axis=0)
    n = V[region].mean(axis=0) - c
    if np.linalg.norm(n) == 0:
        return tip
    n /= np.linalg.norm(n)
    X = V[region] - c
    along = X @ n
    across = np.linalg.norm(X - along[:, None] * n, axis=1)
    return int(region[np.argmax(along - across)])


def tube_length(V, F):
    """Geodesic (edge-path) length between the two tips of :func:`tube_tips`.

    ``puncture(..., cap_fraction=f)`` removes at each tip a geodesic disc of
    radius ``f * tube_length(V, F)``.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    float

    Examples
    --------
    >>> from igl_tubecorr.mesh._testing import closed_tube
    >>> L = tube_length(*closed_tube())  # capsule: poles 4.6 apart along the axis
    >>> 4.6 < L < 6.0
    True
    """
    a, b, da, _ = tube_tips(V, F)
    return float(da[b])


def _cap_seed_region(F, keep, depth, seed, limit, n_vertices):
    """Faces (mask over ``F``) of the kept surface touching the seed's shallow vertices."""
    shallow = depth <= limit
    Fk = F[keep]
    he = np.concatenate([Fk[:, [0, 1]], Fk[:, [1, 2]], Fk[:, [2, 0]]])
    both = shallow[he[:, 0]] & shallow[he[:, 1]]
    he = he[both]
    graph = sp.coo_matrix(
        (np.ones(len(he), dtype=np.int8), (he[:, 0], he[:, 1])), shape=(n_vertices, n_vertices)
    )
    _, label = connected_components(graph, directed=False)
    cap_vertices = shallow & (label == label[seed])
    return keep & cap_vertices[F].any(axis=1)


def _face_pairs(F, n_vertices):
    """Pairs of faces sharing an edge, ``(a, b)`` face-index arrays (built once)."""
    topo = Topology(F, n_vertices)
    p, q = topo.interior_pairs()
    return p // 3, q // 3


def _clean_cap(F, keep, R, n_vertices, pairs):
    """Grow the cap ``R`` until ``keep & ~R`` is connected and has no pinch or ear there.

    Each round costs one sparse connected-components pass over the faces (for
    the islands) plus the topology of the thin layer of kept faces touching
    the cap (for pinches and ears), so meshes of 10^5 faces take well under a
    second per cap.
    """
    pa, pb = pairs
    m = len(F)
    for _ in range(_MAX_ROUNDS):
        changed = False
        S = keep & ~R
        if not S.any():
            return R
        # 1. islands: only the largest piece of the kept surface stays
        sel = S[pa] & S[pb]
        graph = sp.coo_matrix(
            (np.ones(int(sel.sum()), dtype=np.int8), (pa[sel], pb[sel])), shape=(m, m)
        )
        _, label = connected_components(graph, directed=False)
        counts = np.bincount(label[S], minlength=int(label.max()) + 1)
        island = S & (label != int(np.argmax(counts)))
        if island.any():
            R = R | island
            changed = True
            S = keep & ~R
        cap_vertex = np.zeros(n_vertices, dtype=bool)
        cap_vertex[F[R].reshape(-1)] = True
        # the kept faces around the cap's vertices hold every fan and edge we look at
        idx = np.flatnonzero(S & cap_vertex[F].any(axis=1))
        topo = Topology(F[idx], n_vertices)
        # 2. pinches (and any other non-manifold vertex) of the new boundary
        pinched, other = topo.nonmanifold_vertices()
        bad_vertex = (pinched | other) & cap_vertex
        if bad_vertex.any():
            R = R.copy()
            R[idx[bad_vertex[F[idx]].any(axis=1)]] = True
            changed = True
        else:
            # 3. ears: faces with two or three edges on the new boundary
            bnd = topo.edge_count[topo.edge_of_he] == 1
            on_cap = cap_vertex[topo.he[:, 0]] & cap_vertex[topo.he[:, 1]]
            n_b = (bnd & on_cap).reshape(-1, 3).sum(axis=1)
            ears = n_b >= 2
            if ears.any():
                R = R.copy()
                R[idx[ears]] = True
                changed = True
        if not changed:
            return R
    raise NotATubeError(
        f"puncturing did not converge after {_MAX_ROUNDS} clean-up rounds; a tube needs two "
        "simple boundary loops; fix: try another cap_fraction or remesh the surface"
    )


def puncture(V, F, *, cap_fraction=DEFAULT_CAP_FRACTION, tips=None, keep_caps=False):
    """Remove a small cap at each of the two geodesic tips of a closed genus-0 mesh.

    See the module docstring for the construction (paper §7.1 punctures the
    closed clavicles at both ends; the details are our choice).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
        A clean, manifold, connected, consistently oriented closed surface of
        genus 0.
    cap_fraction : float, default=0.05
        Geodesic radius of each cap as a fraction of the geodesic length
        between the two tips (:func:`tube_length`), in ``(0, 0.5)``.
    tips : (int, int) or None
        Vertex indices of the two cap centres. By default they are found by
        the geodesic double sweep and centred on the end faces (module
        docstring); given, the caps are centred exactly there (e.g. on ends
        chosen from the whole shape) and the cap radius is ``cap_fraction``
        times the edge-path distance between them.
    keep_caps : bool, default=False
        Return a :class:`Punctured` (the tube, the two removed caps and the
        index maps) instead of ``(V2, F2)``.

    Returns
    -------
    V2 : (n2, 3) float64
        The kept vertices, in their original relative order.
    F2 : (m2, 3) int64
        The kept faces (orientation unchanged): a tube with two boundary loops.
    (or, with ``keep_caps``, one :class:`Punctured`)

    Raises
    ------
    OptionError
        ``cap_fraction`` outside ``(0, 0.5)``.
    NotATubeError
        The input is not a closed genus-0 surface, or the result is not a tube.

    Examples
    --------
    >>> from igl_tubecorr.mesh._testing import closed_tube
    >>> V2, F2 = puncture(*closed_tube())
    >>> from igl_tubecorr.mesh import check_mesh
    >>> check_mesh(V2, F2).n_boundary_loops
    2
    """
    cap_fraction = check_cap_fraction(cap_fraction)
    V, F = _closed_genus0(V, F, "puncture")
    G = _edge_graph(V, F)
    if tips is None:
        a, b, da, db = tube_tips(V, F)
        pa, pb, d_pa, d_pb = _centre_caps(V, F, G, a, b, da, db, cap_fraction)
    else:
        a, b = _check_tips(tips, len(V))
        da, db = _distances(G, a), _distances(G, b)
        if not np.isfinite(da).all():
            raise NotATubeError(
                "puncture needs a connected surface; found unreachable vertices; "
                "fix: keep the largest component first")
        pa, pb, d_pa, d_pb = a, b, da, db
    length = float(da[b])
    limit = cap_fraction * length
    poles = (pa, pb)
    logger.info(
        "puncture: tips at vertices %d and %d (cap centres %d and %d), geodesic length %.4g, "
        "cap radius %.4g", a, b, poles[0], poles[1], length, limit,
    )
    keep = np.ones(len(F), dtype=bool)
    pairs = _face_pairs(F, len(V))
    caps = []
    for seed, depth in ((pa, d_pa), (pb, d_pb)):
        R = _cap_seed_region(F, keep, depth, seed, limit, len(V))
        R = _clean_cap(F, keep, R, len(V), pairs)
        logger.info("puncture: removed a cap of %d faces", int(R.sum()))
        keep &= ~R
        caps.append(R)
    V2, F2, kept = remove_unreferenced(V, F[keep])
    if len(F2) == 0:
        raise NotATubeError(
            "puncturing removed the whole surface; a tube needs faces between the caps; "
            "fix: use a smaller cap_fraction"
        )
    try:
        check_mesh(V2, F2)
    except NotATubeError as e:
        raise NotATubeError(
            f"puncturing with cap_fraction={cap_fraction:g} did not give a tube ({e}); "
            "fix: try a smaller or larger cap_fraction, or remesh the surface"
        ) from e
    logger.info("punctured: %d -> %d vertices, %d -> %d faces", len(V), len(V2), len(F), len(F2))
    if not keep_caps:
        return V2, F2
    return _punctured(V, F, V2, F2, kept, caps, (pa, pb))


def puncture_at(V, F, centres, radius, *, keep_caps=False):
    """Cut a closed genus-0 mesh into a tube along two geodesic circles.

    Unlike :func:`puncture`, whose caps are whole faces around a vertex (a
    rim through the triangulation's vertices), the caps here are exactly the
    geodesic discs ``d(c_k, .) < radius[k]`` about the surface points nearest
    ``centres``: the rims are inserted into the mesh
    (:mod:`igl_tubecorr.mesh._isocut`), so two triangulations of one surface
    are cut along the same curves, to within about ``h^2 / (8 r)`` for edge
    length ``h``. This is how the pipeline punctures a population whose ends
    and cut points were chosen in correspondence on the whole shapes
    (:mod:`igl_tubecorr.correspondence.ends`).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
        A clean, manifold, connected, consistently oriented closed genus-0 surface.
    centres : (2, 3) float
        Points near the two ends (each is projected onto the surface).
    radius : float or (2,) float
        Geodesic radius of each cap (input units).
    keep_caps : bool, default=False
        Return a :class:`Punctured`; its ``surface`` is the input with the cuts.

    Returns
    -------
    V2, F2 : the tube (or one :class:`Punctured` with ``keep_caps``)

    Raises
    ------
    OptionError
        Bad ``centres`` or ``radius``.
    NotATubeError
        The input is not closed genus 0, the discs overlap or do not fit, or
        the result is not a tube.
    """
    from igl_tubecorr.mesh._isocut import cut_along_level, geodesic_patch, insert_point

    C = np.asarray(centres, dtype=np.float64)
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (2,)).copy()
    if C.shape != (2, 3) or not np.isfinite(C).all():
        raise OptionError(f"centres must be two 3D points, shape (2, 3); got {C.shape}")
    if not (np.isfinite(r).all() and (r > 0).all()):
        raise OptionError(f"radius must be positive; got {r.tolist()}")
    V, F = _closed_genus0(V, F, "puncture_at")
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    srcs = []
    for k in range(2):
        V, F, s_k = insert_point(V, F, C[k])
        srcs.append(s_k)
    cap0_vertices = None
    for k in range(2):
        try:
            d = geodesic_patch(V, F, srcs[k], r[k])
        except ValueError as e:
            raise NotATubeError(
                f"a cap of geodesic radius {r[k]:.4g} does not fit on the surface; fix: use a "
                "smaller cap_fraction") from e
        if np.isfinite(d[srcs[1 - k]]) and d[srcs[1 - k]] <= r[k] + r[1 - k]:
            raise NotATubeError(
                f"the two caps (radii {r[0]:.4g}, {r[1]:.4g}) overlap: the centres are "
                f"{d[srcs[1 - k]]:.4g} apart on the surface; fix: use a smaller cap_fraction")
        V, F, _, side = cut_along_level(V, F, d - r[k])
        if k == 0:
            # the second cut renumbers the faces (not the vertices): cap 0 as its vertices
            cap0_vertices = np.zeros(len(V), dtype=bool)
            cap0_vertices[np.unique(F[side < 0])] = True
    cap1 = side < 0
    cap0_vertices = np.concatenate([cap0_vertices,
                                    np.zeros(len(V) - len(cap0_vertices), dtype=bool)])
    # every face of the kept surface has a vertex strictly outside cap 0's disc
    cap0 = cap0_vertices[F].all(axis=1) & ~cap1
    n = len(V)
    pairs = _face_pairs(F, n)
    keep = np.ones(len(F), dtype=bool)
    caps = []
    for seed, R in ((srcs[0], cap0), (srcs[1], cap1)):
        # only the piece of the disc holding the centre; stray bits stay on the tube
        R = R & _face_component(F, R, seed, pairs)
        R = _clean_cap(F, keep, R, n, pairs)
        keep &= ~R
        caps.append(R)
    V2, F2, kept = remove_unreferenced(V, F[keep])
    try:
        check_mesh(V2, F2)
    except NotATubeError as e:
        raise NotATubeError(
            f"cutting at the given points did not give a tube ({e}); fix: try another "
            "cap_fraction or remesh the surface") from e
    logger.info("punctured at points: %d -> %d vertices (radii %.4g, %.4g)", n, len(V2),
                r[0], r[1])
    if not keep_caps:
        return V2, F2
    from dataclasses import replace

    return replace(_punctured(V, F, V2, F2, kept, caps, tuple(srcs)), surface=(V, F))


def _face_component(F, R, seed, pairs):
    """Faces of ``R`` connected (through edges) to a face of ``R`` at vertex ``seed``."""
    pa, pb = pairs
    m = len(F)
    sel = R[pa] & R[pb]
    G = sp.coo_matrix((np.ones(int(sel.sum()), dtype=np.int8), (pa[sel], pb[sel])),
                      shape=(m, m))
    _, lab = connected_components(G, directed=False)
    at = np.flatnonzero(R & (F == seed).any(axis=1))
    if len(at) == 0:
        return np.zeros(m, dtype=bool)
    return np.isin(lab, np.unique(lab[at]))


def _centre_caps(V, F, G, a, b, da, db, cap_fraction=DEFAULT_CAP_FRACTION):
    """The cap centres from the sweep's tips ``a``, ``b``: ``(pa, pb, d_pa, d_pb)``.

    Each is moved to the pole of its end (:func:`_end_pole`); the end region
    reaches two tube diameters (mean radius ``r`` from ``area = 2 pi r L``)
    or twice the cap radius deep, at most ``L / 3``. Alternately, each end's
    centre from the other's: the end ring is the less oblique the nearer the
    other centre is to the middle of its end.
    """
    length = float(da[b])
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    radius = float(area.sum()) / (2 * np.pi * length)
    end_depth = min(max(4 * radius, 2 * cap_fraction * length), length / 3)
    pa, pb, d_pa, d_pb = a, b, da, db
    for _ in range(_CENTRING_PASSES):
        new_a = _end_pole(V, G, pa, d_pb, end_depth)
        if new_a != pa:
            pa, d_pa = new_a, _distances(G, new_a)
        new_b = _end_pole(V, G, pb, d_pa, end_depth)
        if new_b != pb:
            pb, d_pb = new_b, _distances(G, new_b)
        elif new_a == pa:
            break
    return pa, pb, d_pa, d_pb


def cap_centres(V, F, cap_fraction=DEFAULT_CAP_FRACTION):
    """Where :func:`puncture` centres its two caps on a closed surface.

    Returns
    -------
    centres : (2,) int
        Vertex indices: the geodesic tips (:func:`tube_tips`, in its order)
        moved to the poles of their ends.
    length : float
        The edge-path distance between the two centres.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    a, b, da, db = tube_tips(V, F)
    pa, pb, d_pa, _ = _centre_caps(V, F, _edge_graph(V, F), a, b, da, db, cap_fraction)
    return np.array([pa, pb], dtype=np.int64), float(d_pa[pb])


def _closed_genus0(V, F, who):
    """``(V, F)`` validated as a clean, manifold, connected, oriented closed genus-0 mesh."""
    V, F = coerce_mesh(V, F)
    check_clean(V, F)
    topo = Topology(F, len(V))
    check_manifold(topo)
    check_components(V, F)
    check_orientation(topo)
    chi = len(V) - topo.n_edges + len(F)
    if len(topo.boundary_he) or chi != 2:
        loops = topo.boundary_cycles()
        lengths = sorted((len(c) for c in loops), reverse=True)
        genus = (2 - chi - len(loops)) // 2
        raise NotATubeError(
            f"{who} needs a closed surface of genus 0; found genus {genus} and "
            f"{_loops(lengths)}; "
            "fix: puncture only closed genus-0 meshes"
            + (" (this one is already a tube)" if genus == 0 and len(loops) == 2 else "")
        )
    return V, F


def _check_tips(tips, n):
    try:
        a, b = (int(t) for t in tips)
        ok = all(float(t) == int(t) for t in tips)
    except (TypeError, ValueError) as e:
        raise OptionError(f"tips must be two vertex indices (i, j); got {tips!r}") from e
    if not ok or not (0 <= a < n and 0 <= b < n) or a == b:
        raise OptionError(
            f"tips must be two different vertex indices in [0, {n}); got {tips!r}")
    return a, b


@dataclass(frozen=True)
class Cap:
    """One removed cap: a disk whose boundary is the cut loop.

    Attributes
    ----------
    V : (n_c, 3) float64
    F : (m_c, 3) int64
        The cap's faces (orientation as in the input, so the cap and the tube
        together are the consistently oriented closed input).
    vertex_index : (n_c,) int64
        Input vertex of each cap vertex.
    loop : (k,) int64
        The cap's boundary loop (cap vertex indices), in the order of the
        tube's boundary loop ``tube_loop``.
    tube_loop : (k,) int64
        The same loop as tube vertex indices: ``tube.V[tube_loop] ==
        cap.V[loop]``.
    centre : int
        Input vertex the cap was centred on.
    """

    V: np.ndarray
    F: np.ndarray
    vertex_index: np.ndarray
    loop: np.ndarray
    tube_loop: np.ndarray
    centre: int


@dataclass(frozen=True)
class Punctured:
    """The result of ``puncture(..., keep_caps=True)``.

    Attributes
    ----------
    V, F : the tube (exactly what ``puncture(V, F)`` returns)
    vertex_index : (n2,) int64
        Input vertex of each tube vertex.
    caps : (Cap, Cap)
        The caps centred on ``tips[0]`` and ``tips[1]``. Tube, caps and the
        cut loops partition the input's faces; the loop vertices are shared
        (same positions) between the tube and its cap.
    tips : (int, int)
        The input vertices the caps were centred on.
    surface : (V, F) or None
        From :func:`puncture_at`: the input with the two cut loops inserted
        (its centres and rims are vertices), which ``vertex_index`` and the
        caps' indices refer to; None when they refer to the input itself.
    """

    V: np.ndarray
    F: np.ndarray
    vertex_index: np.ndarray
    caps: tuple
    tips: tuple
    surface: tuple = None

    def __iter__(self):  # ``V2, F2 = puncture(..., keep_caps=True)`` still works
        return iter((self.V, self.F))

    def cap_of_loop(self, tube_loop):
        """Which cap (0 or 1) closes a boundary loop of the tube (tube vertex indices)."""
        s = set(np.asarray(tube_loop).tolist())
        for k, c in enumerate(self.caps):
            if s == set(c.tube_loop.tolist()):
                return k
        raise ValueError("not a boundary loop of this punctured tube")


def _punctured(V, F, V2, F2, kept, caps, centres):
    """Assemble a :class:`Punctured`: caps as submeshes matched to the tube's loops."""
    tube_of = np.full(len(V), -1, dtype=np.int64)
    tube_of[kept] = np.arange(len(kept))
    topo = Topology(F2, len(V2))
    loops = topo.boundary_cycles()
    out = []
    for R, centre in zip(caps, centres, strict=True):
        Vc, Fc, idx = remove_unreferenced(V, F[R])
        cap_of = np.full(len(V), -1, dtype=np.int64)
        cap_of[idx] = np.arange(len(idx))
        # the tube loop whose vertices are all on this cap
        match = [lp for lp in loops if (cap_of[kept[lp]] >= 0).all()]
        if len(match) != 1:
            raise NotATubeError(
                "puncturing left a cap that does not close exactly one boundary loop of the "
                "tube; fix: try another cap_fraction or remesh the surface")
        lp = np.asarray(match[0], dtype=np.int64)
        out.append(Cap(V=Vc, F=Fc, vertex_index=idx, loop=cap_of[kept[lp]],
                       tube_loop=lp, centre=int(centre)))
    return Punctured(V=V2, F=F2, vertex_index=kept, caps=tuple(out),
                     tips=(int(centres[0]), int(centres[1])))
