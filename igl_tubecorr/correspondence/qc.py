"""Per-shape quality control: figures and warnings that say which input is suspect.

A correspondence runs on every input, and a bad one (a bifurcation given as
a tube, a sliver-ridden mesh, the same file twice, a shape in metres among
shapes in millimetres) gives a model that looks fine until it is used. This
module measures, per shape,

- the map distortion of its cylindrical parametrization
  (:func:`igl_tubecorr.parametrization.distortion`): ``log_area_p95`` (95th
  percentile of ``|log area ratio|``) and ``qc_p95`` (95th percentile of the
  quasi-conformal ratio ``s1/s2``), both area-weighted;
- the B-spline fit ``x~`` of the mesh (§3.2): RMS and max distance at the
  vertices, also relative to the shape's size;
- the chosen ends: the centroids of the boundary loops that got ``u1 = 0``
  and ``u1 = h``, and whether the rigid stage swapped them;
- branching: a third geodesic tip beyond the two ends (:func:`branch_tips`);
- after the correspondence, the RMS residual of its aligned shape to the
  population mean and its robust z-score;

and warns (``logging`` warnings, one line each, never an error) for

- a branching shape (a tip whose branch is longer than ``BRANCH_RATIO``
  tube widths);
- extreme distortion (``log_area_p95 > LOG_AREA_P95_MAX`` or
  ``qc_p95 > QC_P95_MAX``), with the hint ``--remesh`` or
  ``--method progressive``;
- an outlier (robust z-score of the residual above ``OUTLIER_Z``);
- duplicate or near-identical inputs;
- a size far from the rest (more than ``SIZE_RATIO`` times the median:
  units?).

The thresholds are module constants; each one's comment gives the figures it was
chosen from.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from igl_tubecorr._geometry import face_areas
from igl_tubecorr._threads import single_threaded_blas
from igl_tubecorr.model.mdl import mesh_population_size
from igl_tubecorr.parametrization.distortion import distortion

log = logging.getLogger(__name__)

#: log_area_p95 above this is extreme: e^3 = 20x area crowding at the 95th percentile
#: (healthy tubes and bones: 0.4-1.5; the issue's Y bifurcation: 11.6)
LOG_AREA_P95_MAX = 3.0
#: qc_p95 above this is extreme angle distortion (healthy shapes: 1.1-3)
QC_P95_MAX = 10.0
#: a branch tip whose prominence exceeds this many tube widths is a branch
BRANCH_RATIO = 1.5
#: robust (median/MAD) z-score of the residual to the mean above which a shape is an outlier
OUTLIER_Z = 3.5
#: shapes at least this many times larger or smaller than the median size
SIZE_RATIO = 3.0
#: near-identical: aligned shapes closer than this fraction of the population size
DUPLICATE_FRACTION = 1e-3
#: fewest shapes for the outlier z-score (the median and MAD need a few)
MIN_SHAPES_OUTLIER = 5

__all__ = [
    "BRANCH_RATIO",
    "DUPLICATE_FRACTION",
    "LOG_AREA_P95_MAX",
    "OUTLIER_Z",
    "QC_P95_MAX",
    "SIZE_RATIO",
    "branch_tips",
    "duplicate_pairs",
    "format_table",
    "population_qc",
    "shape_qc",
    "shape_size",
    "robust_z",
]


# ---------------------------------------------------------------- geometry
def _edge_graph(V, F):
    """Symmetric sparse ``(n, n)`` matrix of the mesh edges weighted by their lengths.

    Built from the faces' directed edges both ways (a CSR conversion merges the
    repeats, no sort of the edge list); a zero-length edge keeps a tiny weight,
    so that it stays in the graph.
    """
    n = len(V)
    a = F.reshape(-1)
    b = F[:, [1, 2, 0]].reshape(-1)
    G = sp.csr_matrix((np.ones(2 * len(a)), (np.concatenate([a, b]), np.concatenate([b, a]))),
                      shape=(n, n))
    G.sum_duplicates()
    rows = np.repeat(np.arange(n), np.diff(G.indptr))
    G.data = np.maximum(np.linalg.norm(V[rows] - V[G.indices], axis=1), 1e-300)
    return G


def _loops(u, height):
    tol = 1e-9 * height
    return np.flatnonzero(u[:, 1] <= tol), np.flatnonzero(u[:, 1] >= height - tol)


def shape_size(V, F):
    """Area-weighted RMS distance of the surface to its centroid (the shape's size)."""
    return mesh_population_size([(V, F)])


def branch_tips(V, F, start, end):
    """Geodesic tips of a tube beyond its two ends.

    The geodesic distance ``d`` from the start loop (edge graph, Dijkstra)
    has, on a tube, no local maximum away from the end loop, however bent
    the tube. A closed side branch (the second iliac of an aortic
    bifurcation punctured at the trunk and the first iliac) ends in one. The
    superlevel sets of ``d`` are swept from the top: each local maximum is
    born as a component, which dies where it merges with an older one; its
    *prominence* (birth minus death value) is the branch's length. Maxima on
    the end loop never die.

    Only the critical vertices of the sweep change the components: the local
    maxima, the saddles (whose earlier neighbours fall into several pieces of
    their link) and the end loop. Every other vertex joins the one component
    of its earlier neighbours, so it is attached to its earliest neighbour at
    once (vectorized) and the union-find runs over the critical vertices only
    (about 3 % of a smooth tube's vertices).

    Parameters
    ----------
    V, F : the tube
    start, end : int arrays, vertices of the two boundary loops

    Returns
    -------
    list of dict
        One per maximum, most prominent first: ``vertex``, ``point``,
        ``prominence`` (mesh units), ``width`` (the tube's width
        ``area / (pi * length)``), ``ratio`` (prominence / width).
    """
    G = _edge_graph(V, F)
    d = dijkstra(G, directed=False, indices=np.asarray(start), min_only=True)
    length = float(np.min(d[end])) if len(end) else float(np.max(d))
    area = float(face_areas(V, F).sum())
    width = area / (math.pi * max(length, 1e-300))
    n = len(V)
    order = np.argsort(-d, kind="stable")
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    nbr_ptr, nbr = G.indptr, G.indices
    immortal = np.zeros(n, dtype=bool)
    immortal[np.asarray(end, dtype=np.int64)] = True
    anchor, critical = _sweep_anchors(F, rank, nbr_ptr, nbr, immortal)
    parent = np.arange(n)
    birth = np.full(n, -np.inf)  # birth value of each root's component
    top = np.full(n, -1)

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    tips = []
    for v in critical.tolist():
        rv = rank[v]
        ws = nbr[nbr_ptr[v] : nbr_ptr[v + 1]]
        roots = {find(a) for a in anchor[ws[rank[ws] < rv]].tolist()}
        if not roots:
            birth[v] = np.inf if immortal[v] else d[v]
            top[v] = v
            continue
        roots = sorted(roots, key=lambda r: -birth[r])
        keep = roots[0]
        for r in roots[1:]:
            if np.isfinite(birth[r]):
                tips.append((float(birth[r] - d[v]), int(top[r])))
            parent[r] = keep
        parent[v] = keep
        if immortal[v]:
            birth[keep] = np.inf
    out = []
    for prom, vtx in sorted(tips, reverse=True):
        if prom <= 0:
            break
        out.append({"vertex": vtx, "point": [float(x) for x in V[vtx]],
                    "prominence": prom, "width": width, "ratio": prom / width})
        if len(out) == 5:
            break
    return out


def _sweep_anchors(F, rank, nbr_ptr, nbr, special):
    """The critical vertices of a sweep in ``rank`` order and every vertex's anchor.

    A vertex's *earlier* neighbours are those of lower rank. It is critical
    when they are none (a maximum), when they fall into two or more pieces of
    its link (a saddle: pieces counted as earlier link vertices minus the
    link edges between two of them, plus one for an interior vertex whose
    whole link is earlier), or when it is ``special``. The anchor of a
    critical vertex is itself; of any other vertex, the anchor of its
    earliest neighbour (the component it joins). Returns ``anchor (n,)`` and
    the critical vertices in sweep order.
    """
    n = len(rank)
    deg = np.diff(nbr_ptr)
    earlier_nbr = rank[nbr] < np.repeat(rank, deg)
    n_up = np.bincount(np.repeat(np.arange(n), deg), weights=earlier_nbr, minlength=n)
    # link edges: the edge opposite each corner of each face
    corner = F.reshape(-1)
    b, c = F[:, [1, 2, 0]].reshape(-1), F[:, [2, 0, 1]].reshape(-1)
    both = (rank[b] < rank[corner]) & (rank[c] < rank[corner])
    e_up = np.bincount(corner[both], minlength=n)
    n_faces = np.bincount(corner, minlength=n)
    interior = n_faces == deg  # a closed link: as many faces as neighbours
    pieces = n_up - e_up + (interior & (n_up == deg) & (deg > 0))
    is_critical = (pieces != 1) | special
    # earliest neighbour of every vertex (lowest rank), then anchors by pointer doubling
    first = np.full(n, -1)
    has = deg > 0
    r_n = rank[nbr]
    seg_min = np.minimum.reduceat(r_n, nbr_ptr[:-1][has]) if has.any() else np.empty(0, int)
    inv = np.empty(n, dtype=np.int64)
    inv[rank] = np.arange(n)
    first[has] = inv[seg_min]
    anchor = np.where(is_critical | (first < 0), np.arange(n), first)
    while True:
        nxt = anchor[anchor]
        if np.array_equal(nxt, anchor):
            break
        anchor = nxt
    crit = np.flatnonzero(is_critical)
    return anchor, crit[np.argsort(rank[crit])]


def fit_errors(V, u, surface):
    """RMS and max distance of the vertices to the B-spline fit ``x~`` at their parameters."""
    r = np.linalg.norm(surface.evaluate(u) - V, axis=1)
    return float(np.sqrt(np.mean(r ** 2))), float(r.max())


# ---------------------------------------------------------------- per shape
def shape_qc(V, F, u, *, height, surface=None, name=None, warn=True):
    """QC figures of one parametrized tube (and warnings for the shape alone).

    Parameters
    ----------
    V, F : the tube as parametrized
    u : (n, 2) its cylinder parameters
    height : float
    surface : BSplineSurface, optional
        Its fit ``x~``; without it the fit figures are left out.
    name : str, optional
        Used in the warnings.
    warn : bool
        Log the warnings (else only return them).

    Returns
    -------
    dict
        ``size``, ``log_area_p95``, ``qc_p95``, ``qc_max``, ``n_flipped``,
        ``fit_rms``, ``fit_max`` (with ``surface``), ``ends`` (``start`` /
        ``end`` centroids), ``branch`` (the most prominent extra tip or None),
        ``warnings`` (list of str) and ``flags`` (their kinds: ``branch``,
        ``distortion``).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    u = np.asarray(u, dtype=np.float64)
    d = distortion(V, F, u)
    start, end = _loops(u, height)
    size = shape_size(V, F)
    q = {
        "size": size,
        "log_area_p95": float(d["log_area_p95"]),
        "qc_p95": float(d["qc_p95"]),
        "qc_max": float(d["qc_max"]),
        "n_flipped": int(d["n_flipped"]),
        "ends": {"start": [float(x) for x in V[start].mean(0)] if len(start) else None,
                 "end": [float(x) for x in V[end].mean(0)] if len(end) else None},
    }
    if surface is not None:
        q["fit_rms"], q["fit_max"] = fit_errors(V, u, surface)
        q["fit_rms_rel"] = q["fit_rms"] / size
    tips = branch_tips(V, F, start, end) if len(start) and len(end) else []
    q["branch"] = tips[0] if tips and tips[0]["ratio"] > BRANCH_RATIO else None
    label = name or "a shape"
    warnings, flags = [], []
    if q["branch"] is not None:
        flags.append("branch")
        b = q["branch"]
        p = ", ".join(f"{x:.4g}" for x in b["point"])
        warnings.append(
            f"{label}: branching shape: a third tip at ({p}), {b['prominence']:.3g} beyond "
            f"the surface around it ({b['ratio']:.1f} tube widths), besides the two ends; a "
            "branch gets almost no parameter area: cut it off, or correspond the branches "
            "separately")
    if q["log_area_p95"] > LOG_AREA_P95_MAX or q["qc_p95"] > QC_P95_MAX:
        flags.append("distortion")
        warnings.append(
            f"{label}: extreme map distortion (area log p95 {q['log_area_p95']:.2f}, limit "
            f"{LOG_AREA_P95_MAX:g}; angle p95 {q['qc_p95']:.2f}, limit {QC_P95_MAX:g}); try "
            "--remesh (slivers) or --method progressive")
    q["warnings"] = warnings
    q["flags"] = flags
    if warn:
        for w in warnings:
            log.warning("%s", w)
    return q


# ---------------------------------------------------------------- population
def robust_z(x):
    """Modified z-scores ``0.6745 (x - median) / MAD`` (Iglewicz & Hoaglin); 0 if MAD is 0."""
    x = np.asarray(x, dtype=np.float64)
    med = np.median(x)
    mad = np.median(np.abs(x - med))
    if mad <= 0:
        return np.zeros_like(x)
    return 0.6745 * (x - med) / mad


@single_threaded_blas
def duplicate_pairs(X, size, fraction=DUPLICATE_FRACTION):
    """Pairs ``(i, j, rms)`` of aligned shapes ``X (n_s, n_p, 3)`` closer than
    ``fraction * size``."""
    X = np.asarray(X, dtype=np.float64)
    n = len(X)
    flat = X.reshape(n, -1)
    sq = np.einsum("ij,ij->i", flat, flat)
    D2 = np.maximum(sq[:, None] + sq[None, :] - 2 * flat @ flat.T, 0) / X.shape[1]
    out = []
    for i in range(n):
        for j in range(i + 1, n):
            rms = math.sqrt(D2[i, j])
            if rms <= fraction * size:
                out.append((i, j, rms))
    return out


def size_outliers(sizes, ratio=SIZE_RATIO):
    """Indices and ratios to the median of sizes ``ratio`` times off the median."""
    s = np.asarray(sizes, dtype=np.float64)
    med = float(np.median(s))
    r = s / med
    return [(i, float(r[i])) for i in range(len(s)) if r[i] >= ratio or r[i] <= 1 / ratio]


def units_hint(r):
    """`` (a factor 1000: mm vs m?)`` when the size ratio ``r`` is near a unit factor,
    else ``""``."""
    big = r if r >= 1 else 1 / r
    for f, what in ((1000, "mm vs m"), (25.4, "mm vs inch"), (10, "mm vs cm")):
        if abs(math.log(big / f)) < math.log(1.5):
            return f" (a factor {f:g}: {what}?)"
    return " (other units?)"


def population_qc(names, per_shape, *, aligned=None, swapped=None, warn=True):
    """Population figures and warnings on top of :func:`shape_qc`'s per-shape dicts.

    Parameters
    ----------
    names : list of str
    per_shape : list of dict (from :func:`shape_qc`), updated in place with
        ``residual``, ``residual_z``, the new warnings and flags (``size``,
        ``outlier``, ``duplicate``)
    aligned : (n_s, n_t, 3), optional
        The corresponded shapes in the model frame (residuals, duplicates).
    swapped : list of bool, optional
        Whether the correspondence swapped each shape's ends.
    warn : bool
        Log the new warnings.

    Returns
    -------
    list of str
        The population warnings (also appended to the shapes' ``warnings``).
    """
    n = len(names)
    new = []

    def add(i, kind, text):
        per_shape[i].setdefault("warnings", []).append(text)
        per_shape[i].setdefault("flags", []).append(kind)
        new.append(text)

    sizes = [q["size"] for q in per_shape]
    for i, r in size_outliers(sizes):
        add(i, "size", f"{names[i]}: its size {sizes[i]:.4g} is {r:.3g} times the median "
               f"{np.median(sizes):.4g} of the population{units_hint(r)}; convert all "
               "meshes to one unit")
    if swapped is not None:
        for i, s in enumerate(swapped):
            per_shape[i]["ends"]["swapped"] = bool(s)
    if aligned is not None:
        X = np.asarray(aligned, dtype=np.float64)
        mean = X.mean(axis=0)
        res = np.sqrt(np.mean(np.sum((X - mean) ** 2, axis=2), axis=1))
        z = robust_z(res) if n >= MIN_SHAPES_OUTLIER else np.zeros(n)
        for i in range(n):
            per_shape[i]["residual"] = float(res[i])
            per_shape[i]["residual_z"] = float(z[i])
            if z[i] > OUTLIER_Z:
                add(i, "outlier", f"{names[i]}: outlier: residual to the mean {res[i]:.4g} "
                       f"(robust z {z[i]:.1f} > {OUTLIER_Z:g}; median {np.median(res):.4g}); check "
                       "that it is the same anatomy, in the same units and complete")
        size = float(np.median(sizes))  # not swayed by a shape in other units
        for i, j, rms in duplicate_pairs(X, size):
            add(j, "duplicate", f"{names[j]}: duplicate: it is near-identical to {names[i]} (RMS "
                   f"difference {rms:.3g}, under {DUPLICATE_FRACTION:g} of the size); the "
                   "same file given twice adds no variation: remove one")
    if warn:
        for w in new:
            log.warning("%s", w)
    return new


def format_table(names, per_shape):
    """Lines of a short per-shape QC table (the figures that exist)."""
    cols = [("area p95", "log_area_p95", "{:.2f}"), ("angle p95", "qc_p95", "{:.2f}"),
            ("fit rms", "fit_rms", "{:.3g}"), ("fit max", "fit_max", "{:.3g}"),
            ("residual", "residual", "{:.3g}"), ("z", "residual_z", "{:.1f}")]
    cols = [c for c in cols if any(c[1] in q for q in per_shape)]
    w = max(8, *(len(n) for n in names))
    head = f"  {'shape':<{w}s} " + " ".join(f"{c[0]:>9s}" for c in cols) + "  flags"
    lines = [head]
    for name, q in zip(names, per_shape, strict=True):
        vals = " ".join(f"{(c[2].format(q[c[1]]) if c[1] in q else '-'):>9s}" for c in cols)
        flags = ",".join(dict.fromkeys(q.get("flags", []))) or "ok"
        lines.append(f"  {name:<{w}s} {vals}  {flags}")
    return lines
