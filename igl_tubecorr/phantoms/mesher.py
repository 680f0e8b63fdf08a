"""Irregular triangulations of an analytic tube, with each vertex's exact ideal parameter.

The recipe (for any :class:`~igl_tubecorr.phantoms.shapes.AnalyticTube`):

1. Work in the shape's meshing chart ``(a, b)`` (periodic in ``a``), where
   the metric is (nearly) isotropic and ``chart_density`` is the 3D area
   element.
2. Choose the vertex spacing ``delta`` from the surface area and the two
   boundary lengths so the mesh gets about ``n_vertices`` vertices.
3. Put vertices ON both boundary loops ``b = 0`` and ``b = b_max``, evenly
   spaced in 3D arclength, with a random phase (the two loops are not
   aligned with each other).
4. Draw the interior vertices at random with density proportional to the 3D
   area element (rejection sampling), then relax them with a few Lloyd-like
   steps: each interior vertex moves to the density-weighted mean of its
   incident triangles' centroids. That turns white noise into blue noise
   (no clumps, no holes) while keeping it irregular (no grid).
5. Triangulate in the periodic chart (Delaunay of the points and their
   copies shifted by +-period; keep the triangles whose centroid lies in
   the fundamental domain, indices taken modulo the number of points),
   orient every face counter-clockwise in the chart, which maps to
   counter-clockwise in ``(u0, u1)`` and to outward normals.
6. Map the chart points to ``(u0, t)`` (their exact ideal parameters) and
   through the analytic surface to 3D.
"""

from __future__ import annotations

import logging

import igl
import numpy as np
import scipy.sparse as sp
from scipy.spatial import Delaunay

from igl_tubecorr.errors import OptionError

logger = logging.getLogger(__name__)

#: area of a unit-spacing hexagonal cell (area per vertex of an equilateral mesh)
_HEX_CELL = np.sqrt(3.0) / 2.0


def _periodic_delaunay(P, period, band=None):
    """Delaunay triangles of points ``P (n, 2)`` on the strip periodic in column 0.

    Points within ``band`` of a seam are copied to the other side (default
    and maximum ``period / 2``, i.e. all of them); the band must be a few
    vertex spacings wide for the triangles near the seam to be right.

    Returns ``F (k, 3)`` int64 (indices into ``P``, counter-clockwise in the
    unrolled chart) and ``Q (k, 3, 2)``, the triangles' corners unrolled.
    """
    n = len(P)
    band = 0.5 * period if band is None else min(float(band), 0.5 * period)
    lo, hi = np.flatnonzero(P[:, 0] < band), np.flatnonzero(P[:, 0] > period - band)
    idx = np.concatenate([np.arange(n), lo, hi])
    shift = np.zeros((len(idx), 2))
    shift[n : n + len(lo), 0] = period
    shift[n + len(lo) :, 0] = -period
    ext = P[idx] + shift
    tri = Delaunay(ext)
    if len(getattr(tri, "coplanar", [])):
        raise RuntimeError(
            f"Delaunay dropped {len(tri.coplanar)} coplanar points; phantom sampling is broken"
        )
    S = tri.simplices.astype(np.int64)
    Q = ext[S]
    cen = Q.mean(axis=1)
    keep = (cen[:, 0] >= 0.0) & (cen[:, 0] < period)
    S, Q = S[keep], Q[keep]
    area2 = (Q[:, 1, 0] - Q[:, 0, 0]) * (Q[:, 2, 1] - Q[:, 0, 1]) - (Q[:, 2, 0] - Q[:, 0, 0]) * (
        Q[:, 1, 1] - Q[:, 0, 1]
    )
    flip = area2 < 0
    S[flip] = S[flip][:, [0, 2, 1]]
    Q[flip] = Q[flip][:, [0, 2, 1]]
    area2 = np.abs(area2)
    # triangles of three collinear boundary points (flat hull facets)
    scale = np.median(area2)
    ok = area2 > 1e-10 * scale
    return idx[S[ok]].astype(np.int64), Q[ok]


def _check_strip_topology(F, n):
    """Raise ``RuntimeError`` unless ``F`` is a manifold annulus using all ``n`` vertices."""
    used = np.bincount(F.ravel(), minlength=n)
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, cnt = np.unique(E[:, 0] * n + E[:, 1], return_counts=True)
    euler = n - len(cnt) + len(F)
    if np.any(used == 0) or np.any(cnt > 2) or euler != 0:
        raise RuntimeError(
            f"phantom triangulation is not a tube: {int(np.sum(used == 0))} unused vertices, "
            f"{int(np.sum(cnt > 2))} non-manifold edges, Euler characteristic {euler}"
        )


def _boundary_points(shape, b, n_points, phase):
    """``n_points`` chart points on the loop ``chart b = b``, evenly spaced in 3D arclength."""
    period = shape.chart_size[0]
    a = np.linspace(0.0, period, 2049)
    A = np.column_stack([a, np.full_like(a, b)])
    X = shape._surface(*shape.chart_to_param(A))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(X, axis=0), axis=1))])
    target = (np.arange(n_points) + phase) * (s[-1] / n_points)
    return np.column_stack([np.interp(target, s, a), np.full(n_points, float(b))]), s[-1]


def _loop_length(shape, b):
    return _boundary_points(shape, b, 1, 0.0)[1]


def remesh(shape, n_vertices=3000, *, rng=None, n_relax=8):
    """An irregular, well-shaped triangulation of an analytic tube.

    Parameters
    ----------
    shape : AnalyticTube
    n_vertices : int, default=3000
        Approximate number of vertices (the result is within a few of it).
    rng : numpy.random.Generator, int or None
        Randomness of the vertex placement (boundary phases, interior points).
    n_relax : int, default=8
        Lloyd-like relaxation steps of the interior vertices.

    Returns
    -------
    V : (n, 3) float64
        Vertices in the shape's analytic frame (exactly on the surface).
    F : (m, 3) int64
        Faces, outward oriented (counter-clockwise in ``(u0, u1)``).
    T : (n, 2) float64
        Each vertex's exact ideal parameter ``(u0, t)``, ``u0`` in
        ``[0, 2 pi)``, ``t = u1 / h`` in ``[0, 1]`` (``t`` is exactly 0 and 1
        on the two boundary loops).
    """
    n_vertices = int(n_vertices)
    if n_vertices < 100:
        raise OptionError(f"n_vertices must be at least 100 for a phantom mesh; got {n_vertices}")
    rng = np.random.default_rng(rng)
    period, bmax = shape.chart_size
    # surface area by the midpoint rule on a chart grid
    ga = (np.arange(128) + 0.5) * (period / 128)
    gb = (np.arange(512) + 0.5) * (bmax / 512)
    G = np.column_stack([np.repeat(ga, gb.size), np.tile(gb, ga.size)])
    dens = shape.chart_density(G)
    area = float(dens.mean() * period * bmax)
    dmax = float(dens.max()) * 1.05
    L0, L1 = _loop_length(shape, 0.0), _loop_length(shape, bmax)
    # n = area / (c delta^2) + (L0 + L1) / (2 delta): a quadratic in x = 1/delta
    qa, qb = area / _HEX_CELL, 0.5 * (L0 + L1)
    x = (-qb + np.sqrt(qb * qb + 4 * qa * n_vertices)) / (2 * qa)
    nb0, nb1 = max(8, int(round(L0 * x))), max(8, int(round(L1 * x)))
    n_int = n_vertices - nb0 - nb1
    if n_int < 10:
        raise OptionError(f"n_vertices={n_vertices} is too small for this phantom")
    B0, _ = _boundary_points(shape, 0.0, nb0, rng.uniform())
    B1, _ = _boundary_points(shape, bmax, nb1, rng.uniform())
    # interior: rejection sampling with density proportional to the area element
    chunks, have = [], 0
    while have < n_int:
        m = 2 * (n_int - have) + 64
        C = np.column_stack([rng.uniform(0, period, m), rng.uniform(0, bmax, m)])
        C = C[(C[:, 1] > 0) & (C[:, 1] < bmax)]
        C = C[rng.uniform(0, dmax, len(C)) < shape.chart_density(C)]
        chunks.append(C)
        have += len(C)
    I = np.concatenate(chunks)[:n_int]
    nb = nb0 + nb1
    P = np.concatenate([B0, B1, I])
    # copies within a band of several (chart) vertex spacings beside each seam
    spacing = 1.0 / (x * np.sqrt(max(float(dens.min()), 1e-300)))
    band = max(0.1 * period, 6.0 * spacing)
    for it in range(int(n_relax)):
        if it % 2 == 0:
            # re-triangulate every other step; in between, the (slightly stale)
            # connectivity still gives a good smoothing direction
            P[nb:, 0] = np.mod(P[nb:, 0], period)
            F, Q = _periodic_delaunay(P, period, band)
            shifts = Q - P[F]
        Q = P[F] + shifts
        cen = Q.mean(axis=1)
        a2 = np.abs(
            (Q[:, 1, 0] - Q[:, 0, 0]) * (Q[:, 2, 1] - Q[:, 0, 1])
            - (Q[:, 2, 0] - Q[:, 0, 0]) * (Q[:, 1, 1] - Q[:, 0, 1])
        )
        w = a2 * shape.chart_density(np.column_stack([np.mod(cen[:, 0], period), cen[:, 1]]))
        delta = (cen[:, None, :] - Q) * w[:, None, None]
        acc = np.zeros_like(P)
        np.add.at(acc, F.ravel(), delta.reshape(-1, 2))
        wsum = np.bincount(F.ravel(), weights=np.repeat(w, 3), minlength=len(P))
        P[nb:] += acc[nb:] / np.maximum(wsum[nb:], 1e-300)[:, None]
        P[nb:, 1] = np.clip(P[nb:, 1], 1e-9 * bmax, bmax * (1 - 1e-9))
    P[nb:, 0] = np.mod(P[nb:, 0], period)
    F, _ = _periodic_delaunay(P, period, band)
    _check_strip_topology(F, len(P))
    u0, t = shape.chart_to_param(P)
    T = np.column_stack([u0, t])
    T[:nb0, 1] = 0.0
    T[nb0:nb, 1] = 1.0
    V = shape._surface(T[:, 0], T[:, 1])
    logger.debug(
        "remeshed %r: %d vertices (%d + %d on the ends), %d faces", shape, len(V), nb0, nb1, len(F)
    )
    return np.ascontiguousarray(V), np.ascontiguousarray(F), T


def mesh_quality(V, F):
    """Topology and shape measures of a triangle mesh, for checking phantom tubes.

    Returns a dict: ``n_vertices``, ``n_faces``, ``euler`` (V - E + F),
    ``n_boundary_loops``, ``manifold`` (every edge in one or two faces, used
    consistently), ``consistent`` (every interior edge used once in each
    direction), ``n_components``, ``min_angle_deg``, ``min_area``,
    ``mean_edge``.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.minimum(E[:, 0], E[:, 1]) * len(V) + np.maximum(E[:, 0], E[:, 1])
    uk, cnt = np.unique(key, return_counts=True)
    dkey = E[:, 0] * len(V) + E[:, 1]
    consistent = len(np.unique(dkey)) == len(dkey)
    n_edges = len(uk)
    loops = igl.boundary_loop_all(F) if np.any(cnt == 1) else []
    A = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(len(V), len(V)))
    n_comp = sp.csgraph.connected_components(A, directed=False)[0]
    e = V[F[:, [1, 2, 0]]] - V[F]  # edge vectors a->b, b->c, c->a
    ln = np.linalg.norm(e, axis=2)
    ang = []
    for i in range(3):
        u, v = e[:, i], -e[:, (i + 2) % 3]
        c = np.sum(u * v, axis=1) / (ln[:, i] * ln[:, (i + 2) % 3])
        ang.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    area = 0.5 * np.linalg.norm(np.cross(e[:, 0], -e[:, 2]), axis=1)
    return {
        "n_vertices": len(V),
        "n_faces": len(F),
        "euler": len(V) - n_edges + len(F),
        "n_boundary_loops": len(loops),
        "manifold": bool(np.all(cnt <= 2)),
        "consistent": bool(consistent),
        "n_components": int(n_comp),
        "min_angle_deg": float(np.min(ang)),
        "min_area": float(area.min()),
        "mean_edge": float(ln.mean()),
    }
