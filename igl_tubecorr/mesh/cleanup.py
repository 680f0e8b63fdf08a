"""Clean-up of segmentation meshes: isotropic remeshing and topology repair (pymeshlab, libigl).

Meshes from segmentations often come with sliver triangles (long thin faces
from an MRI or CT mesher), small handles (genus 1-5 where a bone should be a
sphere-like surface) and specks (tiny extra components). The pipeline needs
a tube, and a good cylindrical map needs well-shaped triangles:

- :func:`remesh` -- isotropic explicit remeshing (pymeshlab's
  ``meshing_isotropic_explicit_remeshing``) to a target edge length; the
  default edge is the one an equilateral mesh of the same area and face
  count would have, so the resolution stays and only the shape of the
  triangles changes.
- :func:`simplify` -- shortest-edge collapse (libigl ``decimate``, the
  topology kept) of a mesh with more faces than the later stages can use (a CT-resolution
  bone of millions of faces, where the template has at most 20,000
  vertices); the report gives the Hausdorff distance to the input.
- :func:`fix_topology` -- tiny components are dropped, and the handles of a
  closed surface are removed by a morphological closing (fills tunnels) or
  opening (cuts thin bridges) of its solid on a voxel grid, with the
  smallest radius that makes the surface genus 0. Away from the changed
  voxels the new surface is the zero set of the exact signed distance to the
  input, so it stays within a fraction of a voxel of it; the marching-cubes
  result is then remeshed isotropically. The report says how many handles
  were removed, which components were dropped and the Hausdorff distance to
  the input.
"""

from __future__ import annotations

import logging
import math

import igl
import numpy as np

from igl_tubecorr._geometry import face_areas
from igl_tubecorr.errors import MeshError, MultipleComponentsError, OptionError
from igl_tubecorr.mesh._topology import Topology, face_components, remove_unreferenced
from igl_tubecorr.mesh.repair import repair_mesh

logger = logging.getLogger(__name__)

#: components with less than this fraction of the total area are "tiny" and dropped
TINY_COMPONENT_FRACTION = 0.05
#: largest closing/opening radius tried, as a fraction of the bounding-box diagonal
MAX_RADIUS_FRACTION = 0.05
#: voxel grids are kept below this many cells (memory and time on a laptop)
MAX_GRID_CELLS = 6_000_000


def equilateral_edge(V, F):
    """The edge of an equilateral mesh with the area and face count of ``(V, F)``.

    ``sqrt(4 A / (sqrt(3) m))``: the default target of :func:`remesh`. Unlike
    the mean or median edge it is not inflated by slivers (a sliver has long
    edges but little area).
    """
    area = float(face_areas(V, F).sum())
    return math.sqrt(4.0 * area / (math.sqrt(3.0) * max(len(F), 1)))


def _genus_and_loops(V, F):
    topo = Topology(F, len(V))
    chi = len(V) - topo.n_edges + len(F)
    n_loops = len(topo.boundary_cycles()) if len(topo.boundary_he) else 0
    return (2 - chi - n_loops) // 2, n_loops


def remesh(V, F, target_edge=None, *, iterations=10):
    """Isotropic remeshing to edges of about ``target_edge`` (pymeshlab).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    target_edge : float, optional
        Target edge length in the mesh's units; default
        :func:`equilateral_edge`.
    iterations : int
        Split / collapse / flip / smooth rounds.

    Returns
    -------
    V2 : (n2, 3) float64
    F2 : (m2, 3) int64
    info : dict
        ``target_edge``, ``faces_before``, ``faces_after``,
        ``max_edge_before``, ``max_edge_after``, ``hausdorff`` (symmetric,
        vertex-to-surface, in mesh units).

    Raises
    ------
    OptionError
        A target edge that is not a positive number.
    MeshError
        The remeshed surface changed its topology (it should not).
    """
    import pymeshlab  # 0.8 s to import (-X importtime): only when used

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if target_edge is None:
        target_edge = equilateral_edge(V, F)
    target_edge = float(target_edge)
    if not (math.isfinite(target_edge) and target_edge > 0):
        raise OptionError(f"the remeshing edge length must be a positive number in the mesh's "
                          f"units; got {target_edge}")
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    if target_edge > 0.25 * diag:
        raise OptionError(f"the remeshing edge {target_edge:.4g} is more than a quarter of the "
                          f"mesh's size (bounding-box diagonal {diag:.4g}); give a smaller "
                          "--remesh EDGE, or none for the default")
    g0, loops0 = _genus_and_loops(V, F)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.meshing_isotropic_explicit_remeshing(
        iterations=int(iterations),
        targetlen=pymeshlab.PureValue(target_edge),
        maxsurfdist=pymeshlab.PureValue(target_edge),
    )
    m = ms.current_mesh()
    V2 = np.ascontiguousarray(m.vertex_matrix(), dtype=np.float64)
    F2 = np.ascontiguousarray(m.face_matrix(), dtype=np.int64)
    V2, F2, _ = remove_unreferenced(V2, F2)
    g1, loops1 = _genus_and_loops(V2, F2)
    if (g1, loops1) != (g0, loops0):
        raise MeshError(
            f"isotropic remeshing changed the surface's topology (genus {g0} -> {g1}, "
            f"boundary loops {loops0} -> {loops1}); try a smaller --remesh EDGE"
        )
    info = {
        "target_edge": target_edge,
        "faces_before": int(len(F)),
        "faces_after": int(len(F2)),
        "max_edge_before": _max_edge(V, F),
        "max_edge_after": _max_edge(V2, F2),
        "hausdorff": hausdorff(V, F, V2, F2),
    }
    logger.info("remeshed to edge %.4g: %d -> %d faces, longest edge %.4g -> %.4g, Hausdorff "
                "%.4g", target_edge, len(F), len(F2), info["max_edge_before"],
                info["max_edge_after"], info["hausdorff"])
    return V2, F2, info


#: default face budget of the loading options: a larger input is simplified to half of it
#: (50,000 faces, about 25,000 vertices), still more than the template's vertices (at most
#: 20,000) and the fits' samples; a femur at 1 mm (60-90k vertices) is simplified, a colon
#: segmentation (up to 86k faces in ../shared/data) is not
DEFAULT_MAX_FACES = 100_000


#: a collapse is refused when it turns a face's normal by more than acos of this
_COLLAPSE_MIN_COS = 0.2
#: selection passes per collapse round (each adds edges away from those chosen)
_COLLAPSE_PASSES = 4
_HASH = np.uint64(0x9E3779B97F4A7C15)


def _collapse_round(V, F, boundary, max_faces):
    """One round of simultaneous short-edge collapses: ``(V, F, n_collapsed)``.

    The candidates are the interior edges (no endpoint on the boundary,
    ``boundary`` a vertex mask). A candidate is chosen when its priority
    (its length in steps of an eighth of the mean edge, ties broken by a
    hash of its two vertex indices) is the smallest of all candidates touching its endpoints'
    one-rings, then again among the candidates away from those chosen
    (``_COLLAPSE_PASSES`` times): two chosen edges are then two or more
    edges apart, their stars disjoint and their collapses independent. Each
    is collapsed to its midpoint unless the two endpoints share a neighbour
    besides the two opposite vertices (the link condition: the collapse
    would pinch the surface and change its topology) or a face around it
    would turn over (its normal by more than ``acos(_COLLAPSE_MIN_COS)``) or
    be crushed. ``V`` is changed in place; removed vertices stay, unreferenced.
    """
    n, m = len(V), len(F)
    # every edge between interior vertices once: its half-edge from the lower index
    h0 = F.reshape(-1)
    h1 = F[:, [1, 2, 0]].reshape(-1)
    up = h0 < h1
    up &= ~boundary[h0]
    up &= ~boundary[h1]
    up = np.flatnonzero(up)
    if len(up) == 0:
        return V, F, 0
    lo, hi = h0[up], h1[up]
    del h0, h1, up
    d = V[lo]
    d -= V[hi]
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
    del d
    # shorter edges first (length in steps of 1/8 of the mean), ties by a hash
    step = float(length.mean()) / 8.0
    top = np.iinfo(np.uint64).max
    prio = lo * n
    prio += hi
    prio = prio.view(np.uint64)
    prio *= _HASH
    prio >>= np.uint64(12)
    bucket = np.minimum(length / step, 4095.0).astype(np.uint64)
    bucket <<= np.uint64(52)
    prio |= bucket
    del bucket
    chosen = []
    near = np.zeros(n, dtype=bool)  # within one edge of a chosen endpoint
    live = np.arange(len(lo))  # the candidates not yet near a chosen endpoint
    r1 = np.empty(n, dtype=np.uint64)
    for _ in range(_COLLAPSE_PASSES):
        lo_l, hi_l, prio_l = lo[live], hi[live], prio[live]
        r1.fill(top)
        np.minimum.at(r1, lo_l, prio_l)
        np.minimum.at(r1, hi_l, prio_l)
        r2 = r1.copy()
        np.minimum.at(r2, lo_l, r1[hi_l])
        np.minimum.at(r2, hi_l, r1[lo_l])
        new = prio_l == np.minimum(r2[lo_l], r2[hi_l])
        if not new.any():
            break
        chosen.append(live[new])
        end = np.zeros(n, dtype=bool)
        end[lo_l[new]] = end[hi_l[new]] = True
        near |= end
        near[lo_l[end[hi_l]]] = True
        near[hi_l[end[lo_l]]] = True
        live = live[~(near[lo_l] | near[hi_l])]
        if len(live) == 0:
            break
    del r1, r2, prio, near, live, lo_l, hi_l, prio_l
    sel = np.sort(np.concatenate(chosen))
    sel = sel[np.argsort(length[sel], kind="stable")]
    sel = sel[:(m - max_faces + 1) // 2]  # each collapse removes two faces
    a, b = lo[sel], hi[sel]
    del lo, hi, length, chosen
    k_of = np.full(n, -1, dtype=np.int64)
    k_of[a] = np.arange(len(a))
    k_of[b] = np.arange(len(b))
    kF = k_of[F]
    t = np.flatnonzero(kF.max(axis=1) >= 0)
    T = F[t]
    kT = kF[t]
    del kF
    k = kT.max(axis=1)
    both = (kT >= 0).sum(axis=1) == 2
    ok = np.bincount(k[both], minlength=len(a)) == 2  # an interior edge has two faces
    # link condition: the neighbours of b (in its faces without a) that are also
    # neighbours of a are the two opposite vertices, each met once
    has_a = (T == a[k][:, None]).any(axis=1)
    has_b = (T == b[k][:, None]).any(axis=1)
    ring_a = T[has_a]
    key_a = np.sort((k[has_a][:, None] * n + ring_a).reshape(-1))
    sel_b = has_b & ~has_a
    w = T[sel_b]
    kw = np.broadcast_to(k[sel_b][:, None], w.shape)
    q = np.sort((kw * n + w)[w != b[kw]])  # sorted: the search runs through key_a once
    pos = np.minimum(np.searchsorted(key_a, q), len(key_a) - 1)
    hits = np.bincount(q[key_a[pos] == q] // n, minlength=len(a))
    ok &= hits == 2
    del key_a, q, pos, w, kw, ring_a, has_a, has_b, sel_b
    # no face around a collapse turns over or is crushed: each kept face around a
    # collapse has one moving corner (the stars are disjoint); rotated to come first
    kept = ~both
    Tk, kk = T[kept], k[kept]
    j = np.argmax(kT[kept] >= 0, axis=1)
    rows = np.arange(len(Tk))
    A = V[Tk[rows, j]]
    e1 = V[Tk[rows, (j + 1) % 3]]
    e2 = V[Tk[rows, (j + 2) % 3]]
    mid = 0.5 * (V[a] + V[b])
    M = mid[kk]
    n0 = np.cross(e1 - A, e2 - A)
    e1 -= M
    e2 -= M
    n1 = np.cross(e1, e2)
    del A, e1, e2, M
    l0 = np.sqrt(np.einsum("ij,ij->i", n0, n0))
    l1 = np.sqrt(np.einsum("ij,ij->i", n1, n1))
    good = (np.einsum("ij,ij->i", n0, n1) > _COLLAPSE_MIN_COS * l0 * l1) & (l1 > 1e-3 * l0)
    ok[kk[~good]] = False
    drop = t[both & ok[k]]  # the two faces on each edge collapsed
    a, b, mid = a[ok], b[ok], mid[ok]
    if len(a) == 0:
        return V, F, 0
    V[a] = mid
    gone = np.zeros(len(F), dtype=bool)
    gone[drop] = True
    rep = np.arange(n)
    rep[b] = a
    F = rep[F[~gone]]
    return V, F, len(a)


def check_max_faces(max_faces, *, name="max_faces"):
    """The face budget of a ``max_faces`` option: 0 (never simplify, also for None) or a whole
    number of at least 8; :class:`OptionError` naming ``name`` otherwise."""
    if max_faces is None or max_faces is False:
        return 0
    try:
        budget = int(max_faces)
        ok = budget == max_faces and (budget == 0 or budget >= 8)
    except (TypeError, ValueError):
        ok = False
    if not ok or isinstance(max_faces, bool):
        raise OptionError(f"{name} must be a whole number of faces (at least 8), or 0 "
                          f"to never simplify (e.g. {name} {DEFAULT_MAX_FACES}); got {max_faces!r}")
    return budget


def simplify(V, F, max_faces):
    """Edge collapse of ``(V, F)`` to at most ``max_faces`` faces.

    Rounds of simultaneous shortest-edge collapses to the edges' midpoints
    (:func:`_collapse_round`: each edge collapsed is the shortest around
    it, the link condition keeps the surface manifold and its topology, no
    face turns over; boundary vertices never move, so open ends keep their
    rims), vectorized over the mesh so that a 2.7M-face bone takes seconds;
    if the rounds stall above ``max_faces`` (every short edge refused),
    libigl's sequential ``decimate`` (the same cost and placement) finishes.
    The topology (genus, boundary loops) is checked at the end. On a fine,
    smooth mesh (a segmentation at CT resolution) the result stays within a
    small fraction of its edge length of the input.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
        A clean, manifold mesh with ``m > max_faces``.
    max_faces : int
        Face budget of the result.

    Returns
    -------
    V2 : (n2, 3) float64
    F2 : (m2, 3) int64
        ``m2 <= max_faces``.
    info : dict
        ``faces_in``, ``faces_out``, ``vertices_in``, ``vertices_out`` and
        ``hausdorff``: the largest distance from an input vertex to the
        simplified surface, in mesh units (the input's vertices sample it
        densely; the simplified vertices are midpoints of its chords).

    Raises
    ------
    MeshError
        The simplification changed the topology or did not reach
        ``max_faces`` (it should do neither on a manifold mesh).

    Examples
    --------
    >>> from igl_tubecorr.mesh._testing import closed_tube
    >>> V, F = closed_tube()
    >>> V2, F2, info = simplify(V, F, len(F) // 2)
    >>> info["faces_out"] <= len(F) // 2, info["hausdorff"] < 0.05
    (True, True)
    """
    V0 = np.ascontiguousarray(V, dtype=np.float64)
    F0 = np.ascontiguousarray(F, dtype=np.int64)
    boundary, genus_loops = _boundary_and_genus(Topology(F0, len(V0)))
    return _simplify(V0, F0, int(max_faces), boundary, genus_loops)


def _boundary_and_genus(topo):
    """``(boundary vertex mask, (genus, boundary loops))`` of a :class:`Topology`."""
    boundary = np.zeros(topo.n_vertices, dtype=bool)
    boundary[topo.he[topo.boundary_he].reshape(-1)] = True
    chi = topo.n_vertices - topo.n_edges + topo.n_faces
    loops = len(topo.boundary_cycles()) if len(topo.boundary_he) else 0
    return boundary, ((2 - chi - loops) // 2, loops)


def _simplify(V0, F0, max_faces, boundary, genus_loops):
    """:func:`simplify` given the input's boundary vertices and ``(genus, loops)`` (from
    a :class:`Topology` the caller already has and can free first)."""
    g0, loops0 = genus_loops
    V2, F2 = V0.copy(), F0
    while len(F2) > max_faces:
        V2, F2, k = _collapse_round(V2, F2, boundary, max_faces)
        if k == 0:
            break
        if 2 * len(F2) < len(V2):  # drop the collapsed vertices now and then
            V2, F2, keep = remove_unreferenced(V2, F2)
            boundary = boundary[keep]
    V2, F2, _ = remove_unreferenced(V2, F2)
    if len(F2) > max_faces:
        V2, F2, _, _ = igl.decimate(np.asfortranarray(V2), np.asfortranarray(F2, np.int32),
                                    max_faces)
        V2, F2, _ = remove_unreferenced(np.ascontiguousarray(V2, dtype=np.float64),
                                        np.ascontiguousarray(F2, dtype=np.int64))
    g1, loops1 = _genus_and_loops(V2, F2)
    if len(F2) > max_faces or (g1, loops1) != (g0, loops0):
        raise MeshError(
            f"simplifying {len(F0):,} faces to {max_faces:,} failed (reached {len(F2):,} "
            f"faces, genus {g0} -> {g1}, boundary loops {loops0} -> {loops1}); give a larger "
            "--max-faces, or --max-faces 0 to keep the input as it is")
    h = float(np.sqrt(np.max(igl.point_mesh_squared_distance(V0, V2, F2)[0])))
    info = {"faces_in": int(len(F0)), "faces_out": int(len(F2)), "vertices_in": int(len(V0)),
            "vertices_out": int(len(V2)), "hausdorff": h}
    logger.info("simplified %d -> %d faces, Hausdorff distance to the input %.4g", len(F0),
                len(F2), h)
    return V2, F2, info


def _max_edge(V, F):
    E = V[np.roll(F, -1, axis=1)] - V[F]
    return float(np.linalg.norm(E, axis=2).max()) if len(F) else 0.0


def _samples(V, F):
    """Vertices and face centroids: the points a vertex-based Hausdorff distance checks."""
    return np.vstack([V, V[F].mean(axis=1)])


def hausdorff(VA, FA, VB, FB):
    """Symmetric Hausdorff distance, sampled at the vertices and face centroids of each mesh."""
    dab = igl.point_mesh_squared_distance(_samples(VA, FA), VB, FB)[0]
    dba = igl.point_mesh_squared_distance(_samples(VB, FB), VA, FA)[0]
    return float(math.sqrt(max(float(np.max(dab)), float(np.max(dba)))))


# -------------------------------------------------------------- topology fix
def _drop_tiny_components(V, F, fraction):
    n_c, label = face_components(F, len(V))
    if n_c == 1:
        return V, F, []
    area = np.bincount(label, weights=face_areas(V, F), minlength=n_c)
    share = area / area.sum()
    keep = share >= fraction
    if not keep.any():
        keep[np.argmax(share)] = True
    dropped = [{"faces": int(np.count_nonzero(label == c)), "area_fraction": float(share[c])}
               for c in np.flatnonzero(~keep).tolist()]
    if keep.sum() > 1:
        big = ", ".join(f"{100 * s:.0f}%" for s in np.sort(share[keep])[::-1])
        raise MultipleComponentsError(
            f"the mesh has {int(keep.sum())} large components (areas {big} of the total); "
            "--fix-topology only drops components under "
            f"{100 * fraction:.0f}% of the area; keep one with --largest-component"
        )
    V2, F2, _ = remove_unreferenced(V, F[keep[label]])
    return V2, F2, dropped


def _grid(V, pitch, pad):
    lo = V.min(axis=0) - pad
    n = np.ceil((V.max(axis=0) + pad - lo) / pitch).astype(np.int64) + 1
    axes = [lo[k] + pitch * np.arange(n[k]) for k in range(3)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")  # x fastest, as igl wants
    return np.column_stack([x.ravel(), y.ravel(), z.ravel()]), n


def _mc(S, GV, n):
    S = S.copy()
    S[np.abs(S) < 1e-12] = 1e-12  # exact zeros make marching cubes drop faces
    V, F, _ = igl.marching_cubes(S, GV, int(n[0]), int(n[1]), int(n[2]), 0.0)
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    if len(F) == 0:
        return V.reshape(0, 3), F.reshape(0, 3)
    V, F, _ = repair_mesh(V, F)  # zero-area faces removed without leaving holes
    n_c, lab = face_components(F, len(V))
    if n_c > 1:  # cavities and debris: keep the largest surface
        keep = int(np.argmax(np.bincount(lab, weights=face_areas(V, F))))
        V, F, _ = remove_unreferenced(V, F[lab == keep])
    return V, F


def _solid_field(d, inside, solid, pitch):
    """Signed field whose zero set is the boundary of ``solid`` (negative inside).

    Where the solid is unchanged the exact signed distance ``d`` is used,
    elsewhere the voxel distance to the solid's boundary.
    """
    from scipy.ndimage import distance_transform_edt as edt  # only when used

    sd = pitch * (edt(~solid) - edt(solid)) + 0.5 * pitch * np.where(solid, 1.0, -1.0)
    near = (edt(solid == inside) * pitch) > 1.5 * pitch  # well inside the unchanged region
    return np.where(near, d, sd)


def _morph(inside, r_vox, kind):
    from scipy.ndimage import binary_fill_holes  # 0.5 s to import (-X importtime): only when used
    from scipy.ndimage import distance_transform_edt as edt  # only when used
    from scipy.ndimage import label as cc_label  # 0.5 s to import (-X importtime): only when used

    if kind == "closing":
        dil = edt(~inside) <= r_vox
        out = edt(dil) > r_vox
    else:
        ero = edt(inside) > r_vox
        out = edt(~ero) <= r_vox
    lab, n = cc_label(out)
    if n > 1:
        out = lab == (1 + int(np.argmax(np.bincount(lab.ravel())[1:])))
    return binary_fill_holes(out)


def fix_topology(V, F, *, target_edge=None, tiny_fraction=TINY_COMPONENT_FRACTION,
                 max_radius=None, pitch=None):
    """Make a segmentation surface one genus-0 surface close to it.

    1. Components with less than ``tiny_fraction`` of the area are dropped
       (specks); two or more large components raise (use the largest
       component option for those).
    2. A closed surface of genus ``g > 0`` is voxelized (signed distance by
       generalized winding number on a grid of spacing ``pitch``), its solid
       closed (tunnels filled) or opened (thin bridges cut) with ball radii
       ``pitch, 2 pitch, ...`` up to ``max_radius``; the first radius at
       which either gives a genus-0 surface wins (closing, then opening, at
       each radius), the surface is extracted by marching cubes on the exact
       signed distance where the solid is unchanged, and remeshed
       isotropically to ``target_edge``.

    Open meshes (with boundary loops) only get step 1: their handles cannot
    be told from the tube's own hole; a closed genus-0 mesh is returned
    unchanged.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    target_edge : float, optional
        Edge length of the result (default: :func:`equilateral_edge` of the input).
    tiny_fraction : float
    max_radius : float, optional
        Largest closing/opening radius (default ``MAX_RADIUS_FRACTION`` of the
        bounding-box diagonal).
    pitch : float, optional
        Voxel size (default: the target edge, enlarged to keep the grid
        under ``MAX_GRID_CELLS``).

    Returns
    -------
    V2 : (n2, 3) float64
    F2 : (m2, 3) int64
    info : dict
        ``genus_before``, ``genus_after``, ``handles_removed``,
        ``components_dropped`` (list of ``{"faces", "area_fraction"}``),
        ``operation`` ("none", "closing" or "opening"), ``radius``,
        ``pitch``, ``hausdorff`` (symmetric, mesh units, between the kept
        surface and the result: the dropped components are reported on
        their own) and ``hausdorff_fraction`` (of the bounding-box diagonal).

    Raises
    ------
    MultipleComponentsError
        Two or more components above ``tiny_fraction`` of the area.
    MeshError
        No radius up to ``max_radius`` gives a genus-0 surface.
    """
    V0 = np.ascontiguousarray(V, dtype=np.float64)
    F0 = np.ascontiguousarray(F, dtype=np.int64)
    V1, F1, dropped = _drop_tiny_components(V0, F0, tiny_fraction)
    g, loops = _genus_and_loops(V1, F1)
    diag = float(np.linalg.norm(V1.max(0) - V1.min(0)))
    info = {"genus_before": int(g), "genus_after": int(g), "handles_removed": 0,
            "components_dropped": dropped, "operation": "none", "radius": 0.0, "pitch": 0.0}
    if loops or g <= 0:
        if dropped:
            logger.info("dropped %d tiny components", len(dropped))
        h = 0.0  # the kept surface is unchanged
        info.update(hausdorff=h, hausdorff_fraction=h / diag if diag else 0.0)
        return V1, F1, info
    if target_edge is None:
        target_edge = equilateral_edge(V1, F1)
    if max_radius is None:
        max_radius = MAX_RADIUS_FRACTION * diag
    if pitch is None:
        pitch = target_edge
    pad = max_radius + 3 * pitch
    ext = V1.max(0) - V1.min(0) + 2 * pad
    pitch = max(pitch, float((np.prod(ext) / MAX_GRID_CELLS) ** (1 / 3)))
    GV, n = _grid(V1, pitch, pad)
    d = igl.signed_distance(GV, V1, F1, sign_type=igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER)[0]
    d = np.asarray(d, dtype=np.float64)
    shape = (int(n[2]), int(n[1]), int(n[0]))  # z, y, x: x fastest in GV
    inside = (d < 0).reshape(shape)
    D = d.reshape(shape)
    best = None
    k = 1
    while k * pitch <= max_radius + 1e-12 and best is None:
        for kind in ("closing", "opening"):
            solid = _morph(inside, float(k), kind)
            S = _solid_field(D, inside, solid, pitch).ravel()
            Vm, Fm = _mc(S, GV, n)
            if len(Fm) and _genus_and_loops(Vm, Fm) == (0, 0):
                best = (kind, k * pitch, Vm, Fm)
                break
        k += 1
    if best is None:
        raise MeshError(
            f"--fix-topology could not remove the {g} handle{'s' if g != 1 else ''} of this "
            f"surface with a closing or opening of radius up to {max_radius:.4g} "
            f"({100 * max_radius / diag:.0f}% of its size); the handles are too large to be "
            "segmentation errors: fix the segmentation, or check that this is the right shape"
        )
    kind, radius, Vm, Fm = best
    V2, F2, _ = remesh(Vm, Fm, target_edge)
    h = hausdorff(V1, F1, V2, F2)
    info.update(genus_after=0, handles_removed=int(g), operation=kind, radius=float(radius),
                pitch=float(pitch), hausdorff=h, hausdorff_fraction=h / diag)
    logger.info("fix-topology: removed %d handles by a %s of radius %.4g, dropped %d tiny "
                "components; Hausdorff distance to the input %.4g", g, kind, radius,
                len(dropped), h)
    return V2, F2, info


__all__ = ["DEFAULT_MAX_FACES", "check_max_faces", "equilateral_edge", "fix_topology",
           "hausdorff", "remesh", "simplify"]
