"""The removed caps of punctured closed shapes: disk maps and points in correspondence.

A closed genus-0 input is punctured (:func:`igl_tubecorr.mesh.puncture`) into
a tube and two small caps; the tube is parametrized on the cylinder and
corresponded by the MDL. To give back the whole surface, each cap gets its
own map onto the unit disk and the common triangulation gets two cap
patches (:mod:`igl_tubecorr.correspondence.template`).

The disk map of a cap (:func:`cap_disk_map`) is harmonic (libigl
``igl.harmonic``, cotangent weights) with its boundary, the cut loop, on the
unit circle at the tube's own angle: loop vertex ``v`` goes to
``(cos u0_v, s sin u0_v)``, with ``s = -1`` at the start end (``u1 = 0``)
and ``s = +1`` at the end (``u1 = h``). With the tube's faces oriented
outward and ``u0`` right-handed about the outward normal, ``s`` makes the
cap's faces counter-clockwise in the disk, so the disk angle agrees with the
tube's seam convention and the cap and the tube together are one consistently
oriented closed surface. The Laplacian is libigl's intrinsic Delaunay
cotangent Laplacian (non-negative weights on obtuse meshes); if that map
still folds a triangle (a sliver at the rim), the vertices within 2, then 5
edge rings of the folds are re-solved as convex combinations, the rest kept;
failing that, the input's cotangent weights, then clamped cotangent and last
uniform (Tutte) weights over the whole cap, the convex combinations being
one-to-one on a convex boundary.

Cap points are written in *extended* cylinder coordinates, so a template
with caps is still one ``(n, 2)`` array ``u``: a point at radius ``r`` in
``[0, 1)`` and angle ``u0`` of the start cap has ``u = (u0, -(1 - r))``, of
the end cap ``u = (u0, h + (1 - r))`` (``u1 < 0`` or ``u1 > h`` marks a cap
point; the cap's centre is ``u1 = -1`` or ``h + 1``, its angle arbitrary).

The correspondence on the caps follows the tube's at the cut
(:func:`sample_caps`): a common cap point ``(phi, r)`` at common end ``e``
takes the shape's boundary point ``param_map((phi, e)) = (psi, e')`` (the end
swap, the rotation and ``rho``; ``rho`` maps each end onto itself, eq. 32,
so at ``u1 = 0`` and ``h`` it only shifts the angle) and is the point of
the shape's cap at own end ``e'`` at disk position ``r (cos psi, s' sin
psi)``. The same angular shift is applied on every ring, so at ``r = 1`` the
cap meets the tube's end ring exactly and inside it the cap turns with it.

How the cap size (``cap_fraction``) affects the result
------------------------------------------------------
- The caps are not in the MDL: their correspondence is the tube's at the cut
  (the angle) and the harmonic disk map inside (the radius). On a cap, two
  shapes correspond only as well as two harmonic maps with matched rims do:
  fine for a smooth rounded end, not for a feature inside the cap (a condyle,
  a tuberosity). So large caps give away correspondence quality at the ends.
- Small caps leave the ends to the MDL, but the cylinder map compresses the
  surface near a small hole (the cut loop becomes a whole ring of the
  cylinder): more area distortion at the ends, the B-spline approximation
  the MDL sees fits them less closely, and a template uniform in the
  parameter domain would undersample them (the default template follows the
  mean surface instead, so it does not).
- Coverage does not depend on the size: tube and caps together are the whole
  input (for the spinal cords t1w + t2 the p95 input-to-corresponded distance
  is 0.11-0.17 of the median edge at cap_fraction 0.05, 0.02 and 0.01).
- Measured on the shared closed meshes (spinal cords, colon 00090, aorta) and
  generated bones, the harmonic disk maps were one-to-one and the tube's
  parametrization had no flipped face at every cap_fraction from 0.05 down
  to 0.01; below about 0.02 the caps of the coarse cords have 7 vertices.
  The default stays 0.05: at 0.02 a hole on a flat end (a vessel cut by the
  field of view) is no longer centred on it (its loop's centroid 0.32 radii
  off the axis on the flat-ended test cylinder), and the caps, kept now,
  cost nothing in coverage. Give a smaller ``--cap-fraction`` for rounded
  ends with features the MDL should see.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import igl
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from igl_tubecorr._geometry import TWO_PI, barycentric
from igl_tubecorr.correspondence.transforms import invert_param_map
from igl_tubecorr.errors import TubecorrError

# igl and scipy.sparse are imported where they are used: result.py imports this
# module, and importing igl_tubecorr.correspondence must not pull them in (~0.3 s)

log = logging.getLogger(__name__)



def _signed_areas(D, F):
    a, b, c = D[F[:, 0]], D[F[:, 1]], D[F[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                  - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1]))


def _convex_laplacian(F, n, V=None):
    """``diag(W 1) - W`` with positive weights ``W`` on the mesh's edges: the
    cotangent weights clamped to 1 % of their mean magnitude (with ``V``), else
    uniform. Its Dirichlet solutions are convex combinations (one-to-one on a
    convex boundary)."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    if V is None:
        w = np.ones(len(e))
    else:
        C = igl.cotmatrix(np.asarray(V, dtype=np.float64), F).tocsr()
        w = np.asarray(C[e[:, 0], e[:, 1]]).reshape(-1)
        w = np.maximum(w, 1e-2 * np.mean(np.abs(w)))
    W = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    W = W + W.T
    return (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()


def _tutte(F, n, loop, bc, V=None):
    """Convex-combination (Tutte) embedding with the boundary ``loop`` fixed at ``bc``.

    With ``V`` the weights are the cotangent weights clamped to a small
    positive floor (the harmonic map's where they are positive, so the map
    stays close to it and to the other shapes' caps); else uniform. Positive
    weights on the mesh's own edges and a convex boundary give a one-to-one
    map (Tutte, Floater).
    """
    L = _convex_laplacian(F, n, V)
    free = np.setdiff1d(np.arange(n), loop)
    D = np.zeros((n, 2))
    D[loop] = bc
    if len(free):
        A = L[free][:, free].tocsc()
        rhs = -(L[free][:, loop] @ bc)
        D[free] = spla.splu(A).solve(rhs)
    return D


def cap_disk_map(V, F, loop, angles, end):
    """Map a cap (a disk) onto the unit disk, its boundary at the given angles.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
        The cap, oriented like the (outward) tube it closes.
    loop : (k,) int
        Boundary loop (cap vertex indices).
    angles : (k,) float
        The tube's ``u0`` at the loop vertices.
    end : 0 or 1
        Which end of the tube the cap closes (0: ``u1 = 0``, 1: ``u1 = h``).

    Returns
    -------
    D : (n, 2) float64
        Disk coordinates; boundary vertices on the unit circle, every face
        counter-clockwise (positive signed area).

    Raises
    ------
    TubecorrError
        No one-to-one map was found (the cap's faces are not oriented like
        the tube's, or its boundary angles are not monotone).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    loop = np.asarray(loop, dtype=np.int64)
    s = -1.0 if int(end) == 0 else 1.0
    a = np.asarray(angles, dtype=np.float64)
    bc = np.column_stack([np.cos(a), s * np.sin(a)])
    n = len(V)
    if len(loop) == n:
        D = bc.copy() if np.array_equal(loop, np.arange(n)) else _place(n, loop, bc)
        method = "boundary"
    else:
        # the harmonic map with libigl's intrinsic Delaunay cotangent Laplacian (non-negative
        # weights on obtuse meshes, as the tube's map), then the input's cotangent weights,
        # then convex combinations: clamped cotangent, uniform. The first one-to-one map
        # wins; the early ones follow the geometry, not the triangulation, so two meshes of
        # one cap get nearly the same map (a uniform Tutte map on one twin and a harmonic
        # map on the other put their caps' points up to 10 mm apart on a colon, measured)
        D, method = None, None
        first = None
        for method in ("intrinsic", "local-2", "local-5", "harmonic", "clamped", "tutte"):
            if method.startswith("local"):
                if first is None:
                    continue
                D = _local_repair(V, F, loop, first, int(method.split("-")[1]))
            else:
                D = _disk_candidate(method, V, F, loop, bc)
            if method == "intrinsic" and np.all(np.isfinite(D)):
                first = D
            if np.all(np.isfinite(D)) and not np.any(_signed_areas(D, F) <= 0):
                break
    ar = _signed_areas(D, F)
    if np.any(ar <= 0):
        raise TubecorrError(
            f"the disk map of the cap at end {int(end)} folds {int((ar <= 0).sum())} of "
            f"{len(F)} faces; the cap must be a disk oriented like the tube")
    log.debug("cap disk map (%s): %d vertices, %d faces", method, n, len(F))
    return D


def _local_repair(V, F, loop, D, rings):
    """``D`` with the vertices within ``rings`` edge rings of its folded faces re-solved
    as convex combinations of their neighbours (clamped cotangent weights), the rest
    kept: a sliver at the rim (the cut passing near a vertex) folds one face of the
    harmonic map, and a local repair keeps the map everywhere else."""
    n = len(V)
    bad = _signed_areas(D, F) <= 0
    region = np.zeros(n, dtype=bool)
    region[F[bad].reshape(-1)] = True
    for _ in range(int(rings)):
        region[F[region[F].any(axis=1)].reshape(-1)] = True
    region[loop] = False
    free = np.flatnonzero(region)
    if len(free) == 0:
        return D
    L = _convex_laplacian(F, n, V)
    fixed = np.flatnonzero(~region)
    out = D.copy()
    A = L[free][:, free].tocsc()
    out[free] = spla.splu(A).solve(-(L[free][:, fixed] @ D[fixed]))
    return out


def _disk_candidate(method, V, F, loop, bc):
    """One candidate disk map (see :func:`cap_disk_map`)."""
    n = len(V)
    if method == "intrinsic":
        L, _, _ = igl.intrinsic_delaunay_cotmatrix(V, F)
        L = sp.csr_matrix(L)
        free = np.setdiff1d(np.arange(n), loop)
        D = np.zeros((n, 2))
        D[loop] = bc
        if len(free):
            A = (-L[free][:, free]).tocsc()
            rhs = L[free][:, loop] @ bc
            try:
                D[free] = spla.splu(A).solve(np.asarray(rhs))
            except RuntimeError:
                D[free] = np.nan
        return D
    if method == "harmonic":
        return np.asarray(igl.harmonic(V, F, loop, bc, 1), dtype=np.float64)
    if method == "clamped":
        return _tutte(F, n, loop, bc, V)
    return _tutte(F, n, loop, bc)


def _place(n, loop, bc):
    D = np.zeros((n, 2))
    D[loop] = bc
    return D


@dataclass
class CapMap:
    """One cap of one shape with its disk map.

    Attributes
    ----------
    end : int
        The shape's own end it closes: 0 (``u1 = 0``) or 1 (``u1 = h``).
    V : (n, 3) float64, input frame
    F : (m, 3) int64, oriented like the outward tube
    D : (n, 2) float64, disk coordinates (:func:`cap_disk_map`)
    loop : (k,) int64, the boundary loop (cap vertices)
    tube_loop : (k,) int64, the same loop as vertices of the tube
    """

    end: int
    V: np.ndarray
    F: np.ndarray
    D: np.ndarray
    loop: np.ndarray
    tube_loop: np.ndarray

    def __post_init__(self):
        self.end = int(self.end)
        self.V = np.ascontiguousarray(self.V, dtype=np.float64)
        self.F = np.ascontiguousarray(self.F, dtype=np.int64)
        self.D = np.ascontiguousarray(self.D, dtype=np.float64)
        self.loop = np.ascontiguousarray(self.loop, dtype=np.int64)
        self.tube_loop = np.ascontiguousarray(self.tube_loop, dtype=np.int64)
        self._D3 = None

    def extended_u(self, height):
        """Own extended cylinder coordinates of the cap's vertices, ``(n, 2)``."""
        return disk_to_extended(self.D, self.end, height)

    def locate(self, Q):
        """Faces and barycentric coordinates of disk points ``Q (n, 2)`` (clamped)."""
        if self._D3 is None:
            self._D3 = np.column_stack([self.D, np.zeros(len(self.D))])
        Q3 = np.column_stack([np.asarray(Q, dtype=np.float64), np.zeros(len(Q))])
        _, I, C = igl.point_mesh_squared_distance(Q3, self._D3, self.F)
        I = np.asarray(I, dtype=np.int64)
        T = self._D3[self.F[I]]
        return I, barycentric(C, T[:, 0], T[:, 1], T[:, 2])

    def sample(self, Q):
        """Points of the cap at disk points ``Q (n, 2)``, ``(n, 3)``."""
        if len(Q) == 0:
            return np.zeros((0, 3))
        I, B = self.locate(Q)
        return np.einsum("nk,nkd->nd", B, self.V[self.F[I]])

    def to_arrays(self, prefix):
        return {f"{prefix}_{k}": getattr(self, k) for k in ("V", "F", "D", "loop", "tube_loop")} | {
            f"{prefix}_end": np.int64(self.end)}

    @classmethod
    def from_arrays(cls, z, prefix):
        return cls(end=int(z[f"{prefix}_end"]), **{
            k: np.array(z[f"{prefix}_{k}"]) for k in ("V", "F", "D", "loop", "tube_loop")})


def disk_to_extended(D, end, height):
    """Disk coordinates of cap ``end`` -> extended cylinder coordinates, ``(n, 2)``."""
    D = np.asarray(D, dtype=np.float64)
    s = -1.0 if int(end) == 0 else 1.0
    r = np.minimum(np.hypot(D[:, 0], D[:, 1]), 1.0)
    a = np.mod(np.arctan2(s * D[:, 1], D[:, 0]), TWO_PI)
    depth = 1.0 - r
    u1 = -depth if int(end) == 0 else height + depth
    return np.column_stack([a, u1])


def extended_to_disk(U, height):
    """Extended coordinates of cap points -> ``(end (n,), disk (n, 2))``.

    Points with ``u1 < 0`` are on cap 0, ``u1 > h`` on cap 1; others (the
    tube's) get end ``-1`` and their angle on the unit circle.
    """
    U = np.asarray(U, dtype=np.float64)
    end = np.where(U[:, 1] < 0, 0, np.where(U[:, 1] > height, 1, -1))
    r = np.where(end == 0, 1.0 + U[:, 1], np.where(end == 1, 1.0 - (U[:, 1] - height), 1.0))
    r = np.clip(r, 0.0, 1.0)
    s = np.where(end == 0, -1.0, 1.0)
    return end, np.column_stack([r * np.cos(U[:, 0]), s * r * np.sin(U[:, 0])])


def is_cap_point(U, height):
    """Mask of the extended coordinates ``U (n, 2)`` that lie on a cap."""
    U = np.asarray(U, dtype=np.float64)
    return (U[:, 1] < 0) | (U[:, 1] > height)


def make_cap_maps(punctured, tube_u, height, *, flipped=False):
    """The two :class:`CapMap` of a punctured shape, ordered by own end (0, 1).

    Parameters
    ----------
    punctured : igl_tubecorr.mesh.puncturing.Punctured
    tube_u : (n_v, 2) float
        The tube's parametrization (its vertices are ``punctured.V``).
    height : float
    flipped : bool
        The tube's faces were flipped after puncturing (outward orientation):
        flip the caps' faces too.
    """
    tube_u = np.asarray(tube_u, dtype=np.float64)
    out = [None, None]
    for c in punctured.caps:
        u1 = tube_u[c.tube_loop, 1]
        if np.all(np.abs(u1) <= 1e-9 * height):
            end = 0
        elif np.all(np.abs(u1 - height) <= 1e-9 * height):
            end = 1
        else:
            raise TubecorrError(
                "a cap's cut loop is not an end of the tube's parametrization "
                f"(u1 from {u1.min():.3g} to {u1.max():.3g} on it)")
        if out[end] is not None:
            raise TubecorrError("both caps close the same end of the tube")
        F = c.F[:, ::-1] if flipped else c.F
        D = cap_disk_map(c.V, F, c.loop, tube_u[c.tube_loop, 0], end)
        out[end] = CapMap(end=end, V=c.V, F=F, D=D, loop=c.loop, tube_loop=c.tube_loop)
    return tuple(out)


def sample_caps(caps, state, W, height):
    """Points of a shape's caps at extended common coordinates ``W`` (cap points only).

    Parameters
    ----------
    caps : (CapMap, CapMap), ordered by the shape's own end
    state : ShapeState (its ``param_map`` takes common to own parameters)
    W : (n, 2) float
        Extended common coordinates, every row a cap point.
    height : float

    Returns
    -------
    X : (n, 3) float64, input frame
    """
    W = np.asarray(W, dtype=np.float64)
    end, D = extended_to_disk(W, height)
    if np.any(end < 0):
        raise TubecorrError("sample_caps got points that are not on a cap")
    r = np.hypot(D[:, 0], D[:, 1])
    # the boundary point of the same common angle, through the shape's map
    B = np.column_stack([W[:, 0], np.where(end == 0, 0.0, height)])
    P = state.param_map(B)
    own_end = np.where(P[:, 1] < 0.5 * height, 0, 1)
    psi = P[:, 0]
    s = np.where(own_end == 0, -1.0, 1.0)
    Q = np.column_stack([r * np.cos(psi), s * r * np.sin(psi)])
    X = np.zeros((len(W), 3))
    for e in (0, 1):
        m = own_end == e
        if m.any():
            X[m] = caps[e].sample(Q[m])
    return X


def closed_surface(V, F, u, caps, height):
    """The whole closed shape: the tube and its two caps as one mesh.

    Vertex order: the tube's vertices (unchanged), then each cap's interior
    vertices (cap 0, then cap 1); face order: the tube's faces, then cap 0's,
    then cap 1's. The loop vertices are the tube's (no duplicates).

    Returns
    -------
    Vc : (n, 3) float64
    Fc : (m, 3) int64
    uc : (n, 2) float64, the shape's own extended coordinates
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    Vs, Fs, us = [V], [F], [np.asarray(u, dtype=np.float64)]
    n = len(V)
    for c in caps:
        inner = np.setdiff1d(np.arange(len(c.V)), c.loop)
        new = np.full(len(c.V), -1, dtype=np.int64)
        new[c.loop] = c.tube_loop
        new[inner] = n + np.arange(len(inner))
        Vs.append(c.V[inner])
        Fs.append(new[c.F])
        us.append(c.extended_u(height)[inner])
        n += len(inner)
    return np.concatenate(Vs), np.concatenate(Fs), np.concatenate(us)


def split_closed_surface(Vc, Fc, n_tube_vertices, n_tube_faces):
    """The tube part of :func:`closed_surface`'s mesh, ``(V, F)``."""
    return (np.ascontiguousarray(Vc[:n_tube_vertices]),
            np.ascontiguousarray(Fc[:n_tube_faces]))


def own_to_common(state, U, height):
    """Common extended coordinates of a shape's own extended coordinates ``U`` (caps).

    Tube points go through :func:`~igl_tubecorr.correspondence.transforms.invert_param_map`;
    a cap point at own depth ``d`` and angle ``psi`` takes the common angle of
    its own boundary point ``(psi, 0 or h)`` and keeps its depth.

    Returns
    -------
    W : (n, 2) float64
    residual : (n,) float64
    """
    U = np.asarray(U, dtype=np.float64)
    cap = is_cap_point(U, height)
    B = U.copy()
    depth = np.where(U[:, 1] < 0, -U[:, 1], U[:, 1] - height)
    B[cap, 1] = np.where(U[cap, 1] < 0, 0.0, height)
    W, res = invert_param_map(state, B, height)
    common_end = W[:, 1] >= 0.5 * height
    W[cap, 1] = np.where(common_end[cap], height + depth[cap], -depth[cap])
    return W, res
