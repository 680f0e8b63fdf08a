"""The common triangulation of the cylinder on which every corresponded shape is written."""

from __future__ import annotations

import logging

import igl
import numpy as np

from igl_tubecorr._geometry import barycentric
from igl_tubecorr.correspondence.caps import disk_to_extended, extended_to_disk

log = logging.getLogger(__name__)


def cylinder_template(height=2 * np.pi, *, n_around=64, n_along=None):
    """A regular triangulation of the open cylinder ``C_h``.

    Vertex ``(i, j)`` sits at ``u = (2 pi i / n_around, h j / (n_along - 1))``;
    the grid wraps around in ``u0`` (no seam vertices are duplicated), so
    mapping it through a shape's correspondence gives a tube with two boundary
    loops. Faces are counter-clockwise in the unrolled ``(u0, u1)`` plane, i.e.
    outward-facing under the project's orientation convention.

    Parameters
    ----------
    height : float, default=2*pi
    n_around : int, default=64
    n_along : int or None
        Defaults to ``round(n_around * height / (2 pi) / 2) + 1`` (near-square
        cells in parameter space... halved along, as tubes are long).

    Returns
    -------
    U : (n_around * n_along, 2) float64, vertex ``i * n_along + j``
    F : (2 * n_around * (n_along - 1), 3) int64

    Examples
    --------
    >>> U, F = cylinder_template(n_around=8, n_along=3)
    >>> U.shape, F.shape
    ((24, 2), (32, 3))
    """
    if n_along is None:
        n_along = max(3, int(round(n_around * height / (2 * np.pi) / 2)) + 1)
    n_around, n_along = int(n_around), int(n_along)
    if n_around < 3 or n_along < 2:
        raise ValueError(f"need n_around >= 3 and n_along >= 2; got {n_around}, {n_along}")
    i, j = np.meshgrid(np.arange(n_around), np.arange(n_along), indexing="ij")
    U = np.column_stack(
        [2 * np.pi * i.ravel() / n_around, height * j.ravel() / (n_along - 1)]
    ).astype(np.float64)
    ii, jj = np.meshgrid(np.arange(n_around), np.arange(n_along - 1), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    i1 = (ii + 1) % n_around

    def vid(a, b):
        return a * n_along + b

    a, b, c, d = vid(ii, jj), vid(i1, jj), vid(i1, jj + 1), vid(ii, jj + 1)
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.int64)
    return U, F


# --------------------------------------------------------------------- caps
def _ring(U, value, height):
    """Indices of the template vertices on the end ring ``u1 = value``, by angle."""
    idx = np.flatnonzero(np.abs(U[:, 1] - value) <= 1e-12 * max(height, 1.0))
    return idx[np.argsort(U[idx, 0], kind="stable")]


def _cap_patch(phi, end, height, spacing):
    """Interior vertices and faces of one cap patch closing the end ring ``phi``.

    Concentric rings in the unit disk, ``spacing`` apart radially and along
    each ring, then a Delaunay triangulation of the ring points and the end
    ring in disk coordinates (the end ring is the hull: interior points too
    close to its chords are dropped). Returns the interior vertices in
    extended coordinates ``(k, 2)`` and the faces ``(m, 3)`` indexed as
    ``0..len(phi)-1`` for the end ring, ``len(phi)+j`` for interior vertex ``j``.
    """
    from scipy.spatial import Delaunay  # 0.8 s to import (-X importtime): only when used

    s = -1.0 if end == 0 else 1.0
    B = np.column_stack([np.cos(phi), s * np.sin(phi)])
    n_r = max(1, int(round(1.0 / spacing)))
    pts = []
    for j in range(1, n_r):
        r = 1.0 - j / n_r
        k = max(3, int(round(TWO_PI_ * r / spacing)))
        a = (np.arange(k) + 0.5 * (j % 2)) * (TWO_PI_ / k)
        pts.append(np.column_stack([r * np.cos(a), r * np.sin(a)]))
    pts.append(np.zeros((1, 2)))
    Ipts = np.concatenate(pts)
    # keep interior points well inside the end ring's polygon
    nb = len(B)
    e0, e1 = B, np.roll(B, -1, axis=0)
    d = e1 - e0
    nrm = np.column_stack([d[:, 1], -d[:, 0]]) / np.linalg.norm(d, axis=1)[:, None]
    # outward normals of a counter-clockwise polygon point away from its centroid
    nrm *= np.sign(np.einsum("ij,ij->i", nrm, 0.5 * (e0 + e1)))[:, None]
    dist = np.einsum("nkd,kd->nk", e0[None] - Ipts[:, None, :], nrm)  # >0 inside
    Ipts = Ipts[dist.min(axis=1) > 0.3 * spacing]
    P = np.concatenate([B, Ipts])
    tri = Delaunay(P)
    T = tri.simplices.astype(np.int64)
    Q = P[T]
    a2 = (Q[:, 1, 0] - Q[:, 0, 0]) * (Q[:, 2, 1] - Q[:, 0, 1]) - (
        Q[:, 2, 0] - Q[:, 0, 0]) * (Q[:, 1, 1] - Q[:, 0, 1])
    T[a2 < 0] = T[a2 < 0][:, [0, 2, 1]]
    T = T[np.abs(a2) > 1e-14]
    hull = np.unique(tri.convex_hull)
    if len(hull) != nb or np.any(hull >= nb) or len(tri.coplanar):
        raise RuntimeError("cap patch: the end ring is not the hull of the cap's points")
    return disk_to_extended(Ipts, end, height), T


def add_caps(U, F, height=2 * np.pi, *, spacing=None):
    """Close a cylinder template with two cap patches (extended coordinates).

    The cap patches reuse the template's end-ring vertices (no duplicates, no
    gap), so the result is a closed genus-0 triangulation whose vertex ``k``
    keeps its index for ``k < len(U)``; cap vertices follow, in extended
    cylinder coordinates (:mod:`igl_tubecorr.correspondence.caps`).

    Parameters
    ----------
    U : (n, 2) float
        Template parameters, with end rings at ``u1 = 0`` and ``u1 = h``.
    F : (m, 3) int
        Its faces, counter-clockwise in ``(u0, u1)`` (outward).
    height : float
    spacing : float, optional
        Radial spacing of the cap's rings in the unit disk; by default the
        end ring's mean angular spacing (near-square cells at the rim).

    Returns
    -------
    U2 : (n + k, 2) float64
    F2 : (m + l, 3) int64
    """
    U = np.asarray(U, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    U_parts, F_parts = [U], [F]
    n = len(U)
    for end, value in ((0, 0.0), (1, float(height))):
        ring = _ring(U, value, height)
        if len(ring) < 3:
            raise ValueError(f"the template has no end ring at u1 = {value:g}")
        sp_ = TWO_PI_ / len(ring) if spacing is None else float(spacing)
        Ui, T = _cap_patch(U[ring, 0], end, height, sp_)
        ids = np.concatenate([ring, n + np.arange(len(Ui))])
        U_parts.append(Ui)
        F_parts.append(ids[T])
        n += len(Ui)
    return np.concatenate(U_parts), np.concatenate(F_parts).astype(np.int64)


TWO_PI_ = 2.0 * np.pi


# ------------------------------------------------- a template following the mean
#: default bound on the template's vertices (memory: the aligned shapes take
#: ``24 n_shapes n_vertices`` bytes, the model as much again)
MAX_TEMPLATE_VERTICES = 20000
#: the default template edge length as a fraction of the inputs' median edge
#: length: an isotropic mesh at the inputs' own edge length reconstructs the
#: beam phantoms (straight along the axis, where the regular grid's columns
#: follow the rulings) 1.6 x worse than the old 64 x 33 grid; at 3/4 it matches
#: it on beams and beats it on cylinders and disks (benchmarks/results/template.md)
EDGE_FACTOR = 0.75
#: vertex-count bound of the dense provisional template the mean is sampled on
_MAX_PROVISIONAL = 120000
#: edge of the provisional template over the target's: finer than the target, so the
#: remeshing places its vertices on the mean (demo disks, 30: 0.7 of the edge puts half
#: the vertices of 0.5 there, the remeshing 2.1x faster; the dense mean within 0.07 mm
#: of the template at p95 against 0.06, the same vertex count and angles)
PROVISIONAL_EDGE = 0.7
#: ``(around, along)`` samples of the mean for its arclength profile (the rows' places,
#: the size): length and largest circumference within 0.2 % of a 64 x 513 grid's
PROFILE_GRID = (32, 257)


def _face_coords(Uc, height):
    """Corner coordinates of faces ``Uc (n, 3, 2)`` in one chart each.

    Returns ``(C (n, 3, 2), chart (n,))``: chart ``-1`` is the tube's (angles
    unwrapped about corner 0), chart ``0`` / ``1`` the start / end cap's disk
    (Cartesian disk coordinates; end-ring corners on the unit circle).
    """
    n = len(Uc)
    flat = Uc.reshape(-1, 2)
    end, D = extended_to_disk(flat, height)
    end = end.reshape(n, 3)
    chart = np.where((end == 0).any(axis=1), 0, np.where((end == 1).any(axis=1), 1, -1))
    C = Uc.copy()
    c0 = C[:, :1, 0]
    C[:, :, 0] = c0 + (C[:, :, 0] - c0 - TWO_PI_ * np.round((C[:, :, 0] - c0) / TWO_PI_))
    for e in (0, 1):
        m = chart == e
        if m.any():
            s = -1.0 if e == 0 else 1.0
            sub = Uc[m].reshape(-1, 2)
            e_sub, D_sub = extended_to_disk(sub, height)
            # end-ring corners (not cap points) lie on the circle at their angle
            ring = e_sub < 0
            D_sub[ring] = np.column_stack([np.cos(sub[ring, 0]), s * np.sin(sub[ring, 0])])
            C[m] = D_sub.reshape(-1, 3, 2)
    return C, chart


def locate_on_template(P, X, Ut, Ft, height):
    """Template coordinates of points ``P`` near the template surface ``(X, Ft)``.

    ``X (n, 3)`` are the template's vertices mapped to one shape (e.g. the
    mean), ``Ut`` their extended coordinates. Each point is projected to its
    closest point on ``(X, Ft)``; its face and barycentric coordinates
    interpolate the corner coordinates in the face's chart (the tube's,
    seam-aware, or a cap's disk).

    Returns
    -------
    U : (len(P), 2) float64, extended coordinates
    distance : (len(P),) float64
    """
    P = np.ascontiguousarray(P, dtype=np.float64)
    X = np.ascontiguousarray(X, dtype=np.float64)
    Ft = np.ascontiguousarray(Ft, dtype=np.int64)
    sq, I, Cp = igl.point_mesh_squared_distance(P, X, Ft)
    I = np.asarray(I, dtype=np.int64)
    T = X[Ft[I]]
    B = barycentric(Cp, T[:, 0], T[:, 1], T[:, 2])
    C, chart = _face_coords(np.asarray(Ut, dtype=np.float64)[Ft[I]], height)
    Q = np.einsum("nk,nkd->nd", B, C)
    U = Q.copy()
    tube = chart < 0
    U[tube, 0] = np.mod(Q[tube, 0], TWO_PI_)
    U[tube, 1] = np.clip(Q[tube, 1], 0.0, height)
    for e in (0, 1):
        m = chart == e
        if m.any():
            U[m] = disk_to_extended(Q[m], e, height)
            # a point on the rim is on the tube's end ring
            rim = np.hypot(Q[m, 0], Q[m, 1]) >= 1.0 - 1e-12
            idx = np.flatnonzero(m)[rim]
            U[idx, 1] = 0.0 if e == 0 else height
    return U, np.sqrt(np.maximum(sq, 0.0))


def _profile_rows(sample_mean, height, n0, n1_dense):
    """Row positions ``u1`` (``n1_dense`` of them) evenly spaced in the mean's arclength.

    The mean surface is sampled on a ``n0 x n1_dense`` grid; the axial
    stretch ``|dx/du1|`` averaged around each ring gives the arclength along
    the tube, and the rows are placed at equal arclength (the MDL's
    compressed regions get their rows back).
    """
    t = np.linspace(0.0, height, n1_dense)
    a = (np.arange(n0) + 0.5) * (TWO_PI_ / n0)
    G = np.column_stack([np.repeat(a, n1_dense), np.tile(t, n0)])
    X = sample_mean(G).reshape(n0, n1_dense, 3)
    seg = np.linalg.norm(np.diff(X, axis=1), axis=2).mean(axis=0)  # (n1_dense - 1,)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    circ = np.linalg.norm(X - np.roll(X, 1, axis=0), axis=2).sum(axis=0)  # per row
    return t, s, circ


def population_template(sample_mean, height=2 * np.pi, *, closed=False, edge_length,
                        max_vertices=MAX_TEMPLATE_VERTICES, iterations=8, feature_angle=180.0):
    """A common triangulation spread evenly over the mean shape's surface.

    1. A dense provisional template: rows in ``u1`` at equal arclength of the
       mean (so regions compressed in the parameter domain by the MDL keep
       their rows), ``n_around`` columns, :data:`PROVISIONAL_EDGE` of the target edge length
       in 3D; with ``closed``, cap patches (:func:`add_caps`).
    2. Its image through the mean shape is remeshed isotropically at the
       target edge length (MeshLab's isotropic explicit remeshing through
       pymeshlab; boundary vertices stay on the boundary).
    3. Each new vertex gets the common coordinates of its closest point on the
       provisional mean mesh (:func:`locate_on_template`).

    Parameters
    ----------
    sample_mean : callable
        ``sample_mean(U (n, 2)) -> (n, 3)``: the mean shape at (extended)
        common coordinates.
    height : float
    closed : bool
        Add cap patches (closed inputs).
    edge_length : float
        Target edge length in the mean's units (e.g. the inputs' median).
    max_vertices : int
        Bound on the template's vertices: a longer edge is used if the target
        would exceed it.

    Returns
    -------
    U : (n, 2) float64, extended common coordinates
    F : (m, 3) int64, outward oriented
    info : dict (edge length used, vertex counts, surface area)
    """
    import pymeshlab  # 0.8 s to import (-X importtime): only when used

    edge_length = float(edge_length)
    if not (np.isfinite(edge_length) and edge_length > 0):
        raise ValueError(f"edge_length must be positive; got {edge_length}")
    # the mean's size: arclength along and circumference around
    t, s, circ = _profile_rows(sample_mean, height, *PROFILE_GRID)
    length, c_max = float(s[-1]), float(circ.max())
    area = float(np.trapezoid(np.interp(np.linspace(0, length, 513), s, circ),
                              np.linspace(0, length, 513)))
    if closed:
        area += 2 * c_max ** 2 / (4 * np.pi)  # two flat caps of the rims' size, at most
    # n ~ area / (sqrt(3)/2 l^2) vertices for equilateral triangles of edge l
    n_target = area / (np.sqrt(3) / 2 * edge_length ** 2)
    if n_target > max_vertices:
        edge_length = float(np.sqrt(area / (np.sqrt(3) / 2 * max_vertices)))
    fine = PROVISIONAL_EDGE * edge_length
    n_around = int(np.clip(np.ceil(c_max / fine), 16, 512))
    n_along = int(np.clip(np.ceil(length / fine) + 1, 8, 4096))
    while n_around * n_along > _MAX_PROVISIONAL:
        n_around, n_along = max(16, int(n_around * 0.9)), max(8, int(n_along * 0.9))
    rows = np.interp(np.linspace(0.0, length, n_along), s, t)
    rows[0], rows[-1] = 0.0, height
    U0, F0 = cylinder_template(height, n_around=n_around, n_along=n_along)
    U0[:, 1] = np.tile(rows, n_around)
    if closed:
        U0, F0 = add_caps(U0, F0, height)
    X0 = np.asarray(sample_mean(U0), dtype=np.float64)
    info = {"edge_length": edge_length, "provisional": [n_around, n_along], "area": area}
    try:
        U1, F1, dist = _remesh(X0, U0, F0, height, closed, edge_length, iterations,
                               feature_angle)
        info["max_projection"] = float(dist.max()) if len(dist) else 0.0
    except (RuntimeError, pymeshlab.PyMeshLabException) as e:
        # rows at equal arclength, columns at the target spacing: still follows the
        # mean along the tube (the MDL's compressed rows), if not around it
        n0 = int(np.clip(np.ceil(c_max / edge_length), 8, 512))
        n1 = int(np.clip(np.ceil(length / edge_length) + 1, 3, 4096))
        log.warning("remeshing the mean surface failed (%s); the template is a grid of "
                    "%d x %d with rows at equal arclength of the mean", e, n0, n1)
        rows = np.interp(np.linspace(0.0, length, n1), s, t)
        rows[0], rows[-1] = 0.0, height
        U1, F1 = cylinder_template(height, n_around=n0, n_along=n1)
        U1[:, 1] = np.tile(rows, n0)
        if closed:
            U1, F1 = add_caps(U1, F1, height)
        info["fallback"] = str(e)
    info.update(n_vertices=int(len(U1)), n_faces=int(len(F1)))
    return U1, F1, info


def _remesh(X0, U0, F0, height, closed, edge_length, iterations, feature_angle):
    """Isotropic remesh of the provisional mean mesh; new vertices' coordinates located."""
    import pymeshlab  # 0.8 s to import (-X importtime): only when used

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(X0, F0))
    target = pymeshlab.PureValue(edge_length) if hasattr(pymeshlab, "PureValue") else \
        pymeshlab.AbsoluteValue(edge_length)
    ms.apply_filter("meshing_isotropic_explicit_remeshing", targetlen=target,
                    iterations=int(iterations), featuredeg=float(feature_angle))
    m = ms.current_mesh()
    V1 = np.ascontiguousarray(m.vertex_matrix(), dtype=np.float64)
    F1 = np.ascontiguousarray(m.face_matrix(), dtype=np.int64)
    U1, dist = locate_on_template(V1, X0, U0, F0, height)
    if not closed:
        # the remeshed boundary stays on the provisional boundary: snap it exactly
        b = _boundary_vertices(F1, len(V1))
        U1[b, 1] = np.where(U1[b, 1] < 0.5 * height, 0.0, height)
    _check_template(U1, F1, height, closed)
    return U1, F1, dist


def _boundary_vertices(F, n):
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    key, cnt = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    b = key[cnt == 1]
    return np.unique(np.concatenate([b // n, b % n]))


def _check_template(U, F, height, closed):
    """Raise ``RuntimeError`` unless ``F`` is a manifold tube (or closed genus-0) on ``U``."""
    n = len(U)
    used = np.bincount(F.ravel(), minlength=n)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, cnt = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    chi = n - len(cnt) + len(F)
    want = 2 if closed else 0
    if np.any(used == 0) or np.any(cnt > 2) or chi != want or (closed and np.any(cnt != 2)):
        raise RuntimeError(
            f"template remeshing gave a bad triangulation: {int(np.sum(used == 0))} unused "
            f"vertices, {int(np.sum(cnt > 2))} non-manifold edges, Euler characteristic {chi} "
            f"(expected {want})")
