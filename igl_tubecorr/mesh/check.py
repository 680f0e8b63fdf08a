"""Validation of a triangle mesh as a tube (paper §2, §3.1: inputs of cylindrical topology).

A *tube* is a connected, manifold, consistently oriented triangle mesh
without degenerate or duplicate faces or unreferenced vertices, with Euler
characteristic 0 and exactly two boundary loops (genus 0), each a simple
closed curve. :func:`check_mesh` runs the checks in this order and raises the
first failure as a specific subclass of
:class:`~igl_tubecorr.errors.TubecorrError` whose message says what was
found, what a tube needs and how to fix it:

1. geometry (:class:`~igl_tubecorr.errors.InvalidGeometryError`): shape,
   NaN / infinite coordinates, face indices out of range, then degenerate
   (zero-area) and duplicate faces and unreferenced vertices;
2. manifoldness (:class:`~igl_tubecorr.errors.NonManifoldError`);
3. connected components (:class:`~igl_tubecorr.errors.MultipleComponentsError`);
4. orientation (:class:`~igl_tubecorr.errors.OrientationError`);
5. topology (:class:`~igl_tubecorr.errors.NotATubeError`,
   :class:`~igl_tubecorr.errors.ClosedSurfaceError`, :class:`PinchedBoundaryError`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import igl
import numpy as np

from igl_tubecorr._tol import tol
from igl_tubecorr.errors import (
    ClosedSurfaceError,
    InvalidGeometryError,
    MultipleComponentsError,
    NonManifoldError,
    NotATubeError,
    OrientationError,
    PinchedBoundaryError,
)
from igl_tubecorr.mesh._topology import Topology, face_components, remove_unreferenced

logger = logging.getLogger(__name__)

# the same options exist on every loading subcommand (check, parametrize, correspond ...)
REPAIR_HINT = "--repair (CLI) or repair=True (Python)"
COMPONENT_HINT = "--largest-component (CLI) or largest_component=True (Python)"
PUNCTURE_HINT = "--puncture (CLI) or puncture=True (Python)"


def _n(x):
    return f"{int(x):,}"


def _plural(k, word, plural=None):
    return f"{_n(k)} {word if k == 1 else (plural or word + 's')}"


def _join(parts):
    parts = list(parts)
    if len(parts) <= 1:
        return "".join(parts)
    return ", ".join(parts[:-1]) + " and " + parts[-1]


def _handles(genus):
    return "the handle" if genus == 1 else f"the {_n(genus)} handles"


def _lengths(lengths):
    return " + ".join(_n(n) for n in lengths) if len(lengths) else "none"


def _loops(lengths):
    """``"2 boundary loops (8 + 8 edges)"``, or ``"no boundary loops"``."""
    if not len(lengths):
        return "no boundary loops"
    return f"{_plural(len(lengths), 'boundary loop')} ({_lengths(lengths)} edges)"


@dataclass
class MeshReport:
    """What :func:`check_mesh` found (all counts for the whole mesh).

    Attributes
    ----------
    n_vertices, n_faces, n_edges, n_components : int
    euler_characteristic : int
        ``V - E + F``.
    genus : int
        ``(2 - chi - b) / 2`` for a connected surface with ``b`` loops
        (for several components: of the largest by area).
    boundary_loop_lengths : tuple of int
        Edges per boundary loop, in the order of :func:`boundary_loops`.
    bbox_min, bbox_max : tuple of float
        Axis-aligned bounding box.
    repairs : dict
        What :func:`~igl_tubecorr.mesh.load_mesh_report` changed (counts of
        removed faces / vertices, re-oriented faces, punctured, flipped
        outward); empty from :func:`check_mesh`.
    """

    n_vertices: int
    n_faces: int
    n_edges: int
    n_components: int
    euler_characteristic: int
    genus: int
    boundary_loop_lengths: tuple
    bbox_min: tuple
    bbox_max: tuple
    repairs: dict = field(default_factory=dict)

    @property
    def n_boundary_loops(self):
        return len(self.boundary_loop_lengths)

    @property
    def is_tube(self):
        return (
            self.n_components == 1 and self.euler_characteristic == 0 and self.n_boundary_loops == 2
        )

    def summary(self):
        """One line: counts, boundary-loop lengths and bounding box."""

        def vec(x):
            return "[" + ", ".join(f"{c:.6g}" for c in x) + "]"

        return (
            f"{_n(self.n_vertices)} vertices, {_n(self.n_faces)} faces, "
            f"boundary loops {_lengths(self.boundary_loop_lengths)}, "
            f"bbox {vec(self.bbox_min)}..{vec(self.bbox_max)}"
        )


# ---------------------------------------------------------------- geometry
def coerce_mesh(V, F):
    """Copy ``(V, F)`` to C-contiguous float64 ``(n, 3)`` / int64 ``(m, 3)``; check values.

    Raises
    ------
    InvalidGeometryError
        Wrong shapes, an empty mesh, NaN / infinite coordinates, non-integer
        or out-of-range face indices.
    """
    V = np.array(V, dtype=np.float64, copy=True, order="C")
    F0 = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise InvalidGeometryError(
            f"vertices must be an (n, 3) array of x, y, z coordinates; got shape {V.shape}; "
            "pass one row per vertex"
        )
    if F0.ndim != 2 or F0.shape[1] != 3:
        raise InvalidGeometryError(
            f"faces must be an (m, 3) array of vertex indices; got shape {F0.shape}; "
            "triangulate polygons first (one row per triangle)"
        )
    if F0.size and not np.issubdtype(F0.dtype, np.integer):
        Ff = np.asarray(F0, dtype=np.float64)
        if not np.all(np.isfinite(Ff)) or np.any(Ff != np.round(Ff)):
            raise InvalidGeometryError(
                "face indices must be integers; got non-integer values; "
                "pass the faces as an integer array of 0-based vertex indices"
            )
    F = np.array(F0, dtype=np.int64, copy=True, order="C").reshape(-1, 3)
    if len(V) == 0 or len(F) == 0:
        raise InvalidGeometryError(
            f"the mesh is empty ({_plural(len(V), 'vertex', 'vertices')}, "
            f"{_plural(len(F), 'face')}); a tube needs triangles; check the file or the arrays"
        )
    bad = ~np.all(np.isfinite(V), axis=1)
    if bad.any():
        raise InvalidGeometryError(
            f"found {_plural(int(bad.sum()), 'vertex', 'vertices')} with NaN or infinite "
            f"coordinates (the first is vertex {int(np.flatnonzero(bad)[0])}); a tube mesh "
            "needs finite coordinates; fix the export or remove those vertices"
        )
    out = (F < 0) | (F >= len(V))
    if out.any():
        raise InvalidGeometryError(
            f"found {_plural(int(out.sum()), 'face index', 'face indices')} out of range "
            f"(they span {int(F.min())}..{int(F.max())}, but there are {_n(len(V))} vertices, "
            f"so 0..{len(V) - 1} is valid); faces must index the mesh's own vertices "
            "(0-based); check that faces and vertices come from the same mesh"
        )
    return V, F


def _diag(V):
    return float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))


def degenerate_faces(V, F):
    """Mask of faces with a repeated vertex or (near-)zero area, ``(m,) bool``.

    Zero area means doubled area ``< 2 * tol.zero_area * diag**2`` with
    ``diag`` the bounding-box diagonal.
    """
    rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    dblarea = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    return rep | (dblarea <= 2 * tol.zero_area * _diag(V) ** 2)


def duplicate_faces(F):
    """Mask of faces on the same three vertices as an earlier face (any order)."""
    key = np.sort(F, axis=1)
    order = np.lexsort((key[:, 2], key[:, 1], key[:, 0]))
    k = key[order]
    same_as_prev = np.zeros(len(F), dtype=bool)
    same_as_prev[1:] = np.all(k[1:] == k[:-1], axis=1)
    dup = np.zeros(len(F), dtype=bool)
    dup[order[same_as_prev]] = True  # lexsort is stable: the first occurrence comes first
    return dup


def unreferenced_vertices(n_vertices, F):
    """Mask of vertices no face uses, ``(n,) bool``."""
    used = np.zeros(n_vertices, dtype=bool)
    used[F.reshape(-1)] = True
    return ~used


def check_clean(V, F):
    """Raise :class:`InvalidGeometryError` for degenerate or duplicate faces and
    unreferenced vertices (with their counts)."""
    n_deg = int(degenerate_faces(V, F).sum())
    n_dup = int(duplicate_faces(F).sum())
    n_unref = int(unreferenced_vertices(len(V), F).sum())
    parts = []
    if n_deg:
        parts.append(f"{_plural(n_deg, 'degenerate (zero-area) face')}")
    if n_dup:
        parts.append(f"{_plural(n_dup, 'duplicate face')}")
    if n_unref:
        parts.append(f"{_plural(n_unref, 'unreferenced vertex', 'unreferenced vertices')}")
    if parts:
        raise InvalidGeometryError(
            f"found {_join(parts)}; a tube mesh has none; fix: {REPAIR_HINT} removes them"
        )


# ------------------------------------------------------------- manifoldness
def check_manifold(topo):
    """Raise :class:`NonManifoldError` for non-manifold edges or (non-boundary) vertices.

    Pinched boundary vertices are left to :func:`check_topology` (they are
    reported with the boundary loops).
    """
    n_edges = int(np.count_nonzero(topo.edge_count > 2))
    pinched, other = topo.nonmanifold_vertices()
    n_vert = int(other.sum())
    if n_edges or n_vert:
        parts = []
        if n_edges:
            parts.append(f"{_plural(n_edges, 'non-manifold edge')} (on more than two faces)")
        if n_vert:
            parts.append(
                f"{_plural(n_vert, 'non-manifold vertex', 'non-manifold vertices')} "
                "(where separate sheets of faces meet)"
            )
        if pinched.any():
            n_p = int(pinched.sum())
            parts.append(
                f"{_plural(n_p, 'pinched boundary vertex', 'pinched boundary vertices')} "
                "(where boundary loops touch)"
            )
        raise NonManifoldError(
            f"found {_join(parts)}; a tube is a manifold surface (every edge on one or two "
            "faces, every vertex with one fan of faces); fix: delete the faces there and "
            "close the holes (e.g. MeshLab: Select Non Manifold Edges / Vertices, "
            "Delete, Close Holes)"
        )


# --------------------------------------------------------------- components
def _surface_summary(F, n_vertices, topo=None):
    """``(chi, genus, loop lengths, n_pinched)`` of one connected surface."""
    if topo is None:
        topo = Topology(F, n_vertices)
    used = np.unique(F)
    chi = len(used) - topo.n_edges + len(F)
    if topo.n_inconsistent_edges():
        F = igl.bfs_orient(F)[0]
        topo = Topology(F, n_vertices)
    pinched, _ = topo.nonmanifold_vertices()
    cycles = topo.boundary_cycles()
    extra = int((topo.fans_per_vertex()[pinched] - 1).sum())
    genus = (2 - (chi + extra) - len(cycles)) // 2
    lengths = sorted((len(c) for c in cycles), reverse=True)
    return chi, genus, lengths, int(pinched.sum())


def _describe_surface(chi, genus, lengths, n_pinched):
    if n_pinched:
        pinched = _plural(n_pinched, "pinched boundary vertex", "pinched boundary vertices")
        return f"not a tube either ({pinched})"
    if genus == 0 and len(lengths) == 2:
        return f"a tube with boundary loops of {_lengths(lengths)} edges"
    if len(lengths) == 0:
        what = "a closed surface of genus 0" if genus == 0 else f"a closed surface of genus {genus}"
        return what + (", which --puncture makes a tube" if genus == 0 else ", not a tube either")
    return (
        f"of genus {genus} with {_plural(len(lengths), 'boundary loop')} "
        f"({_lengths(lengths)} edges), not a tube either"
    )


def component_areas(V, F, label, n_components):
    """Surface area of each face component, ``(n_components,)`` float64."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    a = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    return np.bincount(label, weights=a, minlength=n_components)


def largest_component_label(V, F, label, n_components):
    """Label of the component with the largest surface AREA (ties: the lowest label).

    By area, not by face count: of the two walls of a segmented colon the
    outer one has the larger area, whatever the mesh density of each.
    """
    return int(np.argmax(component_areas(V, F, label, n_components)))


def check_components(V, F, topo=None):
    """Raise :class:`MultipleComponentsError` if the faces form several edge-connected pieces.

    The message lists the component sizes (vertices, largest area first) and
    what the largest one (by surface area, the one ``largest_component``
    keeps) is (a tube, closed of genus g, ...).
    """
    n_c, label = face_components(F, len(V), topo)
    if n_c <= 1:
        return
    order = np.argsort(-component_areas(V, F, label, n_c), kind="stable")
    sizes = []
    for c in order[:5]:
        sizes.append(len(np.unique(F[label == c])))
    if n_c <= 5:
        listed = f"{_join(_n(s) for s in sizes)} vertices"
    else:
        listed = (
            f"{', '.join(_n(s) for s in sizes[:5])} vertices and "
            f"{_plural(n_c - 5, 'smaller component')}"
        )
    F0 = F[label == order[0]]
    _, F0r, _ = remove_unreferenced(V, F0)
    summary = _surface_summary(F0r, int(F0r.max()) + 1)
    desc = _describe_surface(*summary)
    then = "" if desc.startswith("a tube") else ", then fix it as well"
    n_coincident = len(V) - len(np.unique(V, axis=0))
    soup = ""
    if n_coincident:
        soup = (
            f"; or, as {_plural(n_coincident, 'vertex', 'vertices')} coincide exactly with "
            "others, the pieces may be meant to be joined: weld them by position (e.g. "
            "MeshLab: Merge Close Vertices)"
        )
    raise MultipleComponentsError(
        f"found {_n(n_c)} connected components ({listed}; the largest by area is "
        f"{desc}); a tube is one connected surface; fix: keep the largest by area with "
        f"{COMPONENT_HINT}{then}{soup}"
    )


# -------------------------------------------------------------- orientation
def check_orientation(topo):
    """Raise :class:`OrientationError` if neighbouring faces are oriented oppositely."""
    k = topo.n_inconsistent_edges()
    if k:
        FF = igl.bfs_orient(topo.F)[0]
        if Topology(FF, topo.n_vertices).n_inconsistent_edges():
            raise OrientationError(
                f"found a non-orientable surface (like a Moebius strip: {_plural(k, 'edge')} "
                "with inconsistent orientation that no re-orientation removes); a tube is "
                "orientable; fix the mesh in a mesh editor"
            )
        raise OrientationError(
            f"found {_plural(k, 'edge')} where neighbouring faces are oriented oppositely "
            "(inconsistent orientation); a tube's faces are consistently oriented; fix: "
            f"{REPAIR_HINT} re-orients them"
        )


# ----------------------------------------------------------------- topology
def check_topology(topo):
    """Raise a :class:`NotATubeError` unless Euler characteristic 0 and two simple loops.

    ``topo`` must be of a clean, edge-manifold, connected, consistently
    oriented mesh. Returns ``(chi, genus, loop_lengths)`` when it is a tube.
    """
    chi, genus, lengths, n_pinched = _surface_summary(topo.F, topo.n_vertices, topo)
    b = len(lengths)
    if n_pinched:
        raise PinchedBoundaryError(
            f"found {_plural(n_pinched, 'pinched boundary vertex', 'pinched boundary vertices')} "
            f"(where two boundary loops touch or a loop touches itself), genus {genus} and "
            f"{_loops(lengths)}; a tube has exactly two "
            "boundary loops, each a simple closed curve, that do not touch; fix: delete the "
            "faces around the pinched vertices or re-cut the segment"
        )
    if b == 2 and chi == 0:
        return chi, genus, lengths
    if b == 0 and genus == 0:
        raise ClosedSurfaceError(
            "found a closed surface (genus 0, no boundary loops); a tube has exactly two "
            f"boundary loops; fix: puncture both ends with {PUNCTURE_HINT}"
        )
    if b == 0:
        raise NotATubeError(
            f"found a closed surface of genus {genus} (no boundary loops, Euler characteristic "
            f"{chi}); a tube has genus 0 and exactly two boundary loops; fix: add "
            f"--fix-topology --puncture (CLI; fix_topology=True, puncture=True in Python), "
            f"which removes small handles by a voxel closing and punctures the genus-0 "
            f"surface, or remove {_handles(genus)} (e.g. where walls "
            "touch) in the segmentation or a mesh editor, then puncture the genus-0 surface"
        )
    if genus > 0:
        hint = (
            f"remove {_handles(genus)} (e.g. where the walls touch) in the "
            "segmentation or a mesh editor"
        )
    elif b == 1:
        hint = "the surface has one opening only: cut the other end open"
    else:
        hint = (
            "close the extra holes and keep the two end openings "
            "(e.g. MeshLab: Close Holes with a maximum size below the ends)"
        )
    raise NotATubeError(
        f"found genus {genus} and {_plural(b, 'boundary loop')} ({_lengths(lengths)} edges; "
        f"Euler characteristic {chi}); a tube has genus 0 and exactly two boundary loops "
        f"(Euler characteristic 0); fix: {hint}"
    )


# ------------------------------------------------------------------- public
def boundary_loops(V, F):
    """Ordered boundary loops of a manifold mesh (libigl ``boundary_loop_all``).

    Deterministic order: loops by decreasing length (ties: smallest vertex
    index first); each loop starts at its smallest vertex index and runs in
    the direction of the faces' orientation: the boundary half-edge
    ``loop[i] -> loop[i + 1]`` belongs to a face, so, seen from outside an
    outward-oriented tube, the surface lies to the left of the loop.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    list of (k,) int64 arrays

    Examples
    --------
    >>> from igl_tubecorr.mesh._testing import tube
    >>> V, F = tube(n_around=8, n_along=3)
    >>> [len(loop) for loop in boundary_loops(V, F)]
    [8, 8]
    """
    F = np.ascontiguousarray(np.asarray(F, dtype=np.int64))
    if len(F) == 0:
        return []
    try:
        loops = igl.boundary_loop_all(F)
    except RuntimeError as e:  # pragma: no cover - libigl refuses odd meshes
        raise NonManifoldError(f"libigl could not trace the boundary loops: {e}") from e
    topo = Topology(F, int(F.max()) + 1)
    bhe = topo.he[topo.boundary_he]
    directed = set(map(tuple, bhe.tolist()))
    out = []
    for loop in loops:
        loop = np.asarray(loop, dtype=np.int64)
        if len(loop) == 0:
            continue
        if len(loop) > 1 and (int(loop[0]), int(loop[1])) not in directed:
            loop = loop[::-1]
        k = int(np.argmin(loop))
        out.append(np.ascontiguousarray(np.roll(loop, -k)))
    out.sort(key=lambda lp: (-len(lp), int(lp[0])))
    return out


def tube_boundary_loops(V, F):
    """The two boundary loops of a tube, as :func:`boundary_loops` orders them.

    Raises
    ------
    NotATubeError
        When the mesh has another number of boundary loops.
    """
    loops = boundary_loops(V, F)
    if len(loops) != 2:
        raise NotATubeError(
            f"found {len(loops)} boundary loops; a tube has exactly 2 "
            "(puncture closed surfaces, fill or cut the extra holes)"
        )
    return loops


def check_mesh(V, F, *, require_tube=True):
    """Validate ``(V, F)`` as a tube and describe it.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    require_tube : bool, default=True
        With False only steps 1, 2 and 4 of the module docstring are
        checked (clean, manifold, oriented); components and topology are
        reported but not enforced.

    Returns
    -------
    MeshReport

    Raises
    ------
    InvalidGeometryError, NonManifoldError, MultipleComponentsError,
    OrientationError, NotATubeError (ClosedSurfaceError, PinchedBoundaryError)

    Examples
    --------
    >>> from igl_tubecorr.mesh._testing import tube
    >>> check_mesh(*tube(n_around=8, n_along=3)).boundary_loop_lengths
    (8, 8)
    """
    V, F = coerce_mesh(V, F)
    check_clean(V, F)
    topo = Topology(F, len(V))
    check_manifold(topo)
    if require_tube:
        check_components(V, F, topo)
    check_orientation(topo)
    if require_tube:
        check_topology(topo)
    return make_report(V, F, topo=topo)


def make_report(V, F, *, topo=None, repairs=None):
    """:class:`MeshReport` of a clean, manifold, oriented mesh (no checks)."""
    if topo is None:
        topo = Topology(F, len(V))
    n_c, label = face_components(F, len(V), topo)
    if n_c == 1:
        chi, genus, lengths, _ = _surface_summary(F, len(V), topo)  # lengths sorted
    else:
        _, F0, _ = remove_unreferenced(V, F[label == largest_component_label(V, F, label, n_c)])
        _, genus, _, _ = _surface_summary(F0, int(F0.max()) + 1)
        chi = len(V) - topo.n_edges + len(F)
        lengths = sorted((len(c) for c in topo.boundary_cycles()), reverse=True)
    return MeshReport(
        n_vertices=len(V),
        n_faces=len(F),
        n_edges=topo.n_edges,
        n_components=n_c,
        euler_characteristic=int(chi),
        genus=int(genus),
        boundary_loop_lengths=tuple(int(x) for x in lengths),
        bbox_min=tuple(float(x) for x in V.min(axis=0)),
        bbox_max=tuple(float(x) for x in V.max(axis=0)),
        repairs=dict(repairs or {}),
    )
