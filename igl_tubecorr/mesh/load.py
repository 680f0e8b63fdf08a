"""The mesh stage's entry point: read or take ``(V, F)``, repair, validate, orient outward."""

from __future__ import annotations

import contextlib
import contextvars
import copy
import logging
import os

import igl
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from igl_tubecorr.errors import OptionError
from igl_tubecorr.mesh._topology import Topology, face_components, remove_unreferenced
from igl_tubecorr.mesh.check import (
    check_clean,
    check_components,
    check_manifold,
    check_orientation,
    check_topology,
    coerce_mesh,
    degenerate_faces,
    largest_component_label,
    make_report,
    unreferenced_vertices,
)
from igl_tubecorr.mesh.cleanup import _boundary_and_genus, _simplify, check_max_faces
from igl_tubecorr.mesh.io import read_mesh
from igl_tubecorr.mesh.orient import orient_outward
from igl_tubecorr.mesh.puncturing import DEFAULT_CAP_FRACTION
from igl_tubecorr.mesh.puncturing import puncture as _puncture
from igl_tubecorr.mesh.repair import repair_mesh

logger = logging.getLogger(__name__)

#: simplified inputs of this process: key of :func:`_memo_key` -> (V, F, repairs)
_MEMO = {}
#: simplified inputs remembered (a few MB each at the default budget)
_MEMO_SIZE = 64
#: the list :func:`recording_simplifications` collects into (None: not recording)
_SIMPLIFIED = contextvars.ContextVar("igl_tubecorr_simplified", default=None)


@contextlib.contextmanager
def recording_simplifications():
    """Collect the ``simplified`` records of the loads run inside the block.

    For callers that load through functions returning only ``(V, F)`` (the
    pipeline's per-shape stage) and must still report how a large input
    was simplified::

        with recording_simplifications() as records:
            V, F = load_mesh(path, max_faces=100_000)
        # records: [{"faces_in": ..., "faces_out": ..., "hausdorff": ...}]
    """
    records = []
    token = _SIMPLIFIED.set(records)
    try:
        yield records
    finally:
        _SIMPLIFIED.reset(token)


def reorient(F):
    """Consistently orient the faces of each component (libigl ``bfs_orient``).

    Returns
    -------
    F2 : (m, 3) int64
    n_flipped : int
        Faces flipped, counting per component the smaller of the two
        orientation classes (the global direction is set later by
        :func:`~igl_tubecorr.mesh.orient.orient_outward`).
    """
    FF, C = igl.bfs_orient(np.ascontiguousarray(F, dtype=np.int64))
    FF = np.ascontiguousarray(FF, dtype=np.int64)
    # a face is flipped when FF is not a cyclic rotation of F
    same = np.zeros(len(F), dtype=bool)
    for k in range(3):
        same |= np.all(np.roll(F, k, axis=1) == FF, axis=1)
    flipped = ~same
    n = 0
    for c in np.unique(C):
        in_c = C == c
        k = int(flipped[in_c].sum())
        n += min(k, int(in_c.sum()) - k)
    return FF, n


def _remesh_edge(remesh):
    """The target edge of the ``remesh`` option: None (mesh default) or a positive number."""
    if remesh is None or isinstance(remesh, bool):
        return None
    try:
        edge = float(remesh)
    except (TypeError, ValueError):
        edge = float("nan")
    if not (np.isfinite(edge) and edge > 0):
        raise OptionError(f"remesh must be True (edge length from the mesh) or a positive edge "
                          f"length in the mesh's units; got {remesh!r}")
    return edge


def _read_validated(source, repair, largest_component, budget):
    """Read (or coerce), repair, keep the largest component, check clean and manifold and,
    over the face ``budget``, simplify: ``(V, F, repairs, topo)``.

    A simplified file is remembered (by path, size, modification time and
    these options) for the rest of the process, so that the per-shape
    stage's second load of a closed input (the cut at corresponding points)
    does not read and simplify it again.
    """
    key = _memo_key(source, repair, largest_component, budget)
    if key in _MEMO:
        V, F, repairs = _MEMO[key]
        if _SIMPLIFIED.get() is not None:
            _SIMPLIFIED.get().append(dict(repairs["simplified"]))
        return V.copy(), F.copy(), copy.deepcopy(repairs), Topology(F, len(V))
    if isinstance(source, (str, os.PathLike)):
        V, F = read_mesh(source)
    else:
        try:
            V, F = source
        except (TypeError, ValueError) as e:
            raise TypeError(
                f"source must be a path or a (V, F) pair; got {type(source).__name__}"
            ) from e
        V, F = coerce_mesh(V, F)
    repairs = {}
    if repair:
        V, F, counts = repair_mesh(V, F)
        repairs.update(counts)
        if any(counts.values()):
            logger.info(
                "repair: %(degenerate_faces)d degenerate faces (%(collapsed_vertices)d vertices "
                "merged, %(flipped_edges)d edges flipped), %(duplicate_faces)d duplicate faces "
                "and %(unreferenced_vertices)d unreferenced vertices removed",
                counts,
            )
    if budget and len(F) > budget and not repair:
        # simplified before the components and the fans are computed on millions of
        # faces (a GB of half-edge arrays): only the edges are checked here, the
        # simplified mesh gets every check below
        census = None
        if not (degenerate_faces(V, F).any() or unreferenced_vertices(len(V), F).any()):
            census = _edge_census(F, len(V))  # duplicate faces give an edge of 3 or 4
        if census is not None:
            V, F = _simplified(V, F, budget, *census, repairs)
    if largest_component:
        n_c, label = face_components(F, len(V))
        removed_v = 0
        if n_c > 1:
            n_before = len(V)
            keep = largest_component_label(V, F, label, n_c)
            V, F, _ = remove_unreferenced(V, F[label == keep])
            removed_v = n_before - len(V)
            logger.info(
                "kept the largest by area of %d components (%d vertices dropped)", n_c, removed_v
            )
        repairs["removed_components"] = max(n_c - 1, 0)
        repairs["removed_component_vertices"] = removed_v
    check_clean(V, F)
    topo = Topology(F, len(V))
    check_manifold(topo)
    if budget and len(F) > budget:
        # before anything else costs its share of millions of faces
        if repair and topo.n_inconsistent_edges():
            F, n_flip = reorient(F)
            repairs["reoriented_faces"] = n_flip
            topo = Topology(F, len(V))
        check_orientation(topo)
        boundary, genus_loops = _boundary_and_genus(topo)
        del topo  # hundreds of MB for millions of faces
        V, F = _simplified(V, F, budget, boundary, genus_loops, repairs)
        del boundary
        topo = Topology(F, len(V))
    if key is not None and "simplified" in repairs:
        _MEMO[key] = (V.copy(), F.copy(), copy.deepcopy(repairs))
        while len(_MEMO) > _MEMO_SIZE:
            _MEMO.pop(next(iter(_MEMO)))
    return V, F, repairs, topo


def _simplified(V, F, budget, boundary, genus_loops, repairs):
    """``(V, F)`` simplified to half the budget, the record in ``repairs`` (and collected)."""
    V, F, info = _simplify(V, F, budget // 2, boundary, genus_loops)
    repairs["simplified"] = info
    if _SIMPLIFIED.get() is not None:
        _SIMPLIFIED.get().append(dict(info))
    return V, F


def _edge_census(F, n):
    """``(boundary vertex mask, (genus, boundary loops))`` from the edges of a clean mesh,
    or None when an edge has more than two faces or two faces run through it the same
    way (the full checks then say what is wrong).

    Two sorts of the edge keys, instead of the half-edge structure of
    :class:`~igl_tubecorr.mesh._topology.Topology` (a few times the memory).
    """
    h0 = F.reshape(-1)
    h1 = F[:, [1, 2, 0]].reshape(-1)
    d = h0 * n + h1
    d.sort()
    if (d[1:] == d[:-1]).any():
        return None
    key = np.minimum(h0, h1) * n + np.maximum(h0, h1)
    del d, h0, h1
    key.sort()
    first = np.ones(len(key), dtype=bool)
    np.not_equal(key[1:], key[:-1], out=first[1:])
    starts = np.flatnonzero(first)
    del first
    count = np.diff(np.append(starts, len(key)))
    if (count > 2).any():
        return None
    bkey = key[starts[count == 1]]
    a, b = bkey // n, bkey % n
    boundary = np.zeros(n, dtype=bool)
    boundary[a] = boundary[b] = True
    loops = 0
    if len(bkey):
        G = sp.coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n))
        _, label = connected_components(G, directed=False)
        loops = len(np.unique(label[boundary]))
    chi = n - len(starts) + len(F)
    return boundary, ((2 - chi - loops) // 2, loops)


def _memo_key(source, repair, largest_component, budget):
    if not budget or not isinstance(source, (str, os.PathLike)):
        return None
    try:
        st = os.stat(source)
    except OSError:
        return None
    return (os.path.realpath(source), st.st_size, st.st_mtime_ns, bool(repair),
            bool(largest_component), int(budget))


def load_mesh_report(
    source,
    *,
    repair=False,
    largest_component=False,
    puncture=False,
    cap_fraction=DEFAULT_CAP_FRACTION,
    require_tube=True,
    remesh=None,
    fix_topology=False,
    max_faces=None,
):
    """Like :func:`load_mesh`, and also return the :class:`MeshReport` with the repairs.

    Returns
    -------
    V : (n, 3) float64
    F : (m, 3) int64
    report : MeshReport
        ``report.repairs`` holds what was changed: the counts of
        :func:`repair_mesh` and ``reoriented_faces`` (with ``repair``),
        ``removed_components`` and ``removed_component_vertices`` (with
        ``largest_component``),
        ``punctured`` (bool) and ``punctured_vertices`` (with ``puncture``),
        ``fix_topology`` (the dict of :func:`~igl_tubecorr.mesh.cleanup.fix_topology`),
        ``remesh`` (the dict of :func:`~igl_tubecorr.mesh.cleanup.remesh`),
        ``simplified`` (the dict of :func:`~igl_tubecorr.mesh.cleanup.simplify`:
        ``faces_in``, ``faces_out``, ``vertices_in``, ``vertices_out``,
        ``hausdorff``; only when the input was simplified),
        ``flipped_outward`` (bool, always).
    """
    budget = check_max_faces(max_faces)
    V, F, repairs, topo = _read_validated(source, repair, largest_component, budget)
    edge = _remesh_edge(remesh)
    if fix_topology:
        from igl_tubecorr.mesh.cleanup import fix_topology as _fix_topology

        V, F, info = _fix_topology(V, F, target_edge=edge)
        repairs["fix_topology"] = info
        topo = Topology(F, len(V))
    if remesh is not None and remesh is not False:
        from igl_tubecorr.mesh.cleanup import remesh as _remesh

        if repair and topo.n_inconsistent_edges():
            F, n_flip = reorient(F)
            repairs["reoriented_faces"] = n_flip
        V, F, info = _remesh(V, F, edge)
        repairs["remesh"] = info
        topo = Topology(F, len(V))
    if require_tube:
        check_components(V, F, topo)
    if repair:
        n_flip = 0
        if topo.n_inconsistent_edges():
            F, n_flip = reorient(F)
            topo = Topology(F, len(V))
            logger.info("re-oriented %d faces", n_flip)
        repairs["reoriented_faces"] = repairs.get("reoriented_faces", 0) + n_flip
    check_orientation(topo)
    if puncture:
        closed = len(topo.boundary_he) == 0
        genus0 = len(V) - topo.n_edges + len(F) == 2
        if closed and genus0 and face_components(F, len(V))[0] == 1:
            n_before = len(V)
            V, F = _puncture(V, F, cap_fraction=cap_fraction)
            topo = Topology(F, len(V))
            repairs["punctured"] = True
            repairs["punctured_vertices"] = n_before - len(V)
        else:
            repairs["punctured"] = False
    if require_tube:
        check_topology(topo)
    F, flipped = orient_outward(V, F, topo)
    repairs["flipped_outward"] = bool(flipped)
    report = make_report(V, F, topo=None if flipped else topo, repairs=repairs)
    return V, F, report


def load_mesh(
    source,
    *,
    repair=False,
    largest_component=False,
    puncture=False,
    cap_fraction=DEFAULT_CAP_FRACTION,
    require_tube=True,
    remesh=None,
    fix_topology=False,
    max_faces=None,
):
    """Load a mesh as a validated, outward-oriented tube.

    Steps, in order: read (:func:`read_mesh`) or coerce ``(V, F)``; with
    ``repair`` fix degenerate faces and remove duplicate faces and
    unreferenced vertices (:func:`repair_mesh`);
    with ``largest_component`` keep the component with the largest surface
    area (for the two-wall colon files, whose walls are separate components,
    that is the outer wall, whichever wall has more faces); check
    clean and manifold (with ``max_faces``, a mesh of more faces is
    simplified to half of them before these checks); with ``fix_topology``
    drop tiny components and remove handles; with ``remesh`` remesh isotropically; check one
    component (if ``require_tube``); with
    ``repair`` re-orient inconsistent faces (libigl ``bfs_orient``); check
    orientation; with ``puncture`` puncture a closed genus-0 surface
    (:func:`~igl_tubecorr.mesh.puncturing.puncture`; other meshes are left
    alone); check the tube topology (if ``require_tube``); finally orient the
    faces outward (:func:`~igl_tubecorr.mesh.orient.orient_outward`: flip all
    faces if the signed volume with the loops closed by fans is negative).

    The input is never mutated; vertex order is kept, except that vertices
    removed by ``repair``, ``largest_component`` or ``puncture`` drop out
    (the others keep their relative order). Use :func:`load_mesh_report` to
    get the counts of what was repaired.

    Parameters
    ----------
    source : str, pathlib.Path or (V, F)
    repair, largest_component, puncture : bool, default=False
    cap_fraction : float, default=DEFAULT_CAP_FRACTION
        With ``puncture``: the cap radius as a fraction of the tube's length
        between its tips (:mod:`igl_tubecorr._cap_fraction`).
    require_tube : bool, default=True
        With False, a clean, manifold, oriented mesh of any topology is
        accepted (still oriented outward).
    remesh : None, True or float, default=None
        Isotropic remeshing (:func:`~igl_tubecorr.mesh.cleanup.remesh`, for
        sliver meshes) after the manifold check: True for the default edge
        (that of an equilateral mesh of the same area and face count), or
        the target edge length in the mesh's units.
    fix_topology : bool, default=False
        Drop tiny components and remove the handles of a closed surface
        (:func:`~igl_tubecorr.mesh.cleanup.fix_topology`), before remeshing.
    max_faces : int or None, default=None
        Face budget: a mesh with more faces (a segmentation at CT
        resolution, millions of faces) is simplified once, right after it is
        read (and repaired), to ``max_faces // 2`` faces
        (:func:`~igl_tubecorr.mesh.cleanup.simplify`, topology kept; half the
        budget, so that a cut or remeshing of the result stays within it).
        Only the input's edges are checked first (no degenerate face or
        unreferenced vertex, at most two faces per edge, consistently
        oriented); the components, manifoldness and every later step are
        those of the simplified mesh. A simplified file is remembered for the
        rest of the process (by path, size and modification time). None or
        0: never (the pipeline's default is
        :data:`~igl_tubecorr.mesh.cleanup.DEFAULT_MAX_FACES`).

    Returns
    -------
    V : (n, 3) float64, C-contiguous
    F : (m, 3) int64, C-contiguous

    Raises
    ------
    MeshFileError, InvalidGeometryError, NonManifoldError,
    MultipleComponentsError, OrientationError, NotATubeError

    Examples
    --------
    >>> from igl_tubecorr.mesh._testing import closed_tube
    >>> V, F = load_mesh(closed_tube(), puncture=True)
    >>> V.dtype, F.dtype
    (dtype('float64'), dtype('int64'))
    """
    V, F, _ = load_mesh_report(
        source,
        repair=repair,
        largest_component=largest_component,
        puncture=puncture,
        cap_fraction=cap_fraction,
        require_tube=require_tube,
        remesh=remesh,
        fix_topology=fix_topology,
        max_faces=max_faces,
    )
    return V, F
