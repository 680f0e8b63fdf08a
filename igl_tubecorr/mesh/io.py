"""Reading and writing triangle meshes (PLY, OBJ, STL, OFF, legacy VTK, VTP, VTU)."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from igl_tubecorr._io import atomic_path
from igl_tubecorr.errors import MeshFileError, OptionError, VTKFormatError
from igl_tubecorr.mesh import _vtk
from igl_tubecorr.mesh.check import coerce_mesh

logger = logging.getLogger(__name__)

#: extensions read_mesh understands (lower case)
SUPPORTED_FORMATS = (".obj", ".off", ".ply", ".stl", ".vtk", ".vtp", ".vtu")


def _supported():
    return ", ".join(SUPPORTED_FORMATS)


def weld_by_position(V, F):
    """Merge exactly coincident vertices, keeping first occurrences in order.

    The vertex kept for a position is its first occurrence, and the kept
    vertices stay in their original relative order, so a file without
    duplicates comes back unchanged.

    Returns
    -------
    V2 : (n2, 3) float64
    F2 : (m, 3) int64
    """
    V = np.asarray(V, dtype=np.float64)
    if len(V) == 0:
        return V.reshape(0, 3), np.asarray(F, dtype=np.int64).reshape(-1, 3)
    _, first, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(first)  # unique rows by first occurrence
    rank = np.empty(len(first), dtype=np.int64)
    rank[order] = np.arange(len(first))
    V2 = np.ascontiguousarray(V[np.sort(first)])
    F2 = np.ascontiguousarray(rank[inverse][np.asarray(F, dtype=np.int64)])
    return V2, F2.reshape(-1, 3)


#: PLY scalar types -> numpy type codes (both the classic and the sized names)
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}


def _ply_header(fh):
    """``(byte order, [(element, count, [(name, type or (count type, item type))])])`` of a
    binary PLY header, the file positioned at its body; None when the file is not
    a binary PLY made of vertex and face elements only."""
    if fh.readline().strip() != b"ply":
        return None
    order, elements = None, []
    while True:
        line = fh.readline()
        if not line:
            return None
        w = line.decode("ascii", errors="replace").split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "end_header":
            break
        if w[0] == "format" and len(w) >= 2:
            order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(w[1])
        elif w[0] == "element" and len(w) == 3 and w[2].isdigit():
            elements.append((w[1], int(w[2]), []))
        elif w[0] == "property" and elements and len(w) == 5 and w[1] == "list":
            if w[2] not in _PLY_TYPES or w[3] not in _PLY_TYPES:
                return None
            elements[-1][2].append((w[4], (_PLY_TYPES[w[2]], _PLY_TYPES[w[3]])))
        elif w[0] == "property" and elements and len(w) == 3 and w[1] in _PLY_TYPES:
            elements[-1][2].append((w[2], _PLY_TYPES[w[1]]))
        else:
            return None
    if order is None or [e[0] for e in elements] != ["vertex", "face"]:
        return None
    return order, elements


def _read_ply_binary(path):
    """``(V, F)`` of a binary PLY of triangles, straight from its body with numpy, or None
    when the file is anything else (ASCII, polygons, other elements, a body of another
    length):
    :func:`_read_trimesh` reads those. Peak memory about the arrays' own size
    (trimesh's reader: about ten times it on a 2.7M-face mesh)."""
    with open(path, "rb") as fh:
        head = _ply_header(fh)
        if head is None:
            return None
        order, ((_, n_v, vprops), (_, n_f, fprops)) = head
        if any(isinstance(t, tuple) for _, t in vprops) or not {"x", "y", "z"} <= {
                n for n, _ in vprops}:
            return None
        lists = [(n, t) for n, t in fprops if isinstance(t, tuple)]
        if len(lists) != 1 or lists[0][0] not in ("vertex_indices", "vertex_index"):
            return None
        vdt = np.dtype([(n, order + t) for n, t in vprops])
        fields = []
        for n, t in fprops:
            if isinstance(t, tuple):  # the triangles' count and three indices
                fields += [("_n", order + t[0]), ("_i", order + t[1], (3,))]
            else:
                fields.append((n, order + t))
        fdt = np.dtype(fields)
        start = fh.tell()
        body = os.fstat(fh.fileno()).st_size - start
        if body != n_v * vdt.itemsize + n_f * fdt.itemsize:
            return None  # polygons, or a truncated or padded body: trimesh says which
        vert = np.fromfile(fh, dtype=vdt, count=n_v)
        face = np.fromfile(fh, dtype=fdt, count=n_f)
    if len(vert) != n_v or len(face) != n_f or (face["_n"] != 3).any():
        return None  # polygons (a count other than 3) or a short read
    V = np.empty((n_v, 3))
    for j, c in enumerate("xyz"):
        V[:, j] = vert[c]
    del vert
    F = face["_i"].astype(np.int64)
    return V, F


def _read_trimesh(path):
    import trimesh  # 1+ s to import (-X importtime): only for formats it reads

    kwargs = {"maintain_order": True} if path.suffix.lower() == ".obj" else {}
    mesh = trimesh.load(str(path), process=False, force="mesh", **kwargs)
    V = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    F = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    return V.reshape(-1, 3), F.reshape(-1, 3)


def _raise_if_index_out_of_range(path, ext, error):
    """trimesh fails on out-of-range OBJ / OFF indices: re-raise as InvalidGeometryError."""
    if ext not in (".obj", ".off"):
        return
    try:
        text = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return
    idx, n_v = [], 0
    if ext == ".obj":
        for line in text:
            w = line.split()
            if not w:
                continue
            if w[0] == "v":
                n_v += 1
            elif w[0] == "f":
                for tok in w[1:]:
                    try:
                        i = int(tok.split("/")[0])
                    except ValueError:
                        return
                    idx.append(i - 1 if i > 0 else n_v + i)
    else:
        rows = [ln.split("#")[0].split() for ln in text]
        rows = [r for r in rows if r]
        if not rows or not rows[0][0].upper().endswith("OFF"):
            return
        head = rows[0][1:] if len(rows[0]) > 1 else rows[1]
        start = 1 if len(rows[0]) > 1 else 2
        try:
            n_v, n_f = int(head[0]), int(head[1])
            for r in rows[start + n_v : start + n_v + n_f]:
                idx += [int(x) for x in r[1 : 1 + int(r[0])]]
        except (ValueError, IndexError):
            return
    if not idx:
        return
    flat = np.asarray(idx, dtype=np.int64)
    flat = np.concatenate([flat, np.zeros((-len(flat)) % 3, dtype=np.int64)])
    if n_v and ((flat < 0) | (flat >= n_v)).any():
        coerce_mesh(np.zeros((n_v, 3)), flat.reshape(-1, 3))  # raises the standard message


def read_mesh(path):
    """Read a triangle mesh file.

    PLY, OBJ, STL and OFF are read by trimesh with ``process=False`` (vertex
    order as in the file, polygons triangulated by trimesh); legacy VTK
    (POLYDATA, or any dataset meshio reads), VTP and VTU (every encoding VTK
    writes: ascii, base64, appended raw or base64; zlib, LZ4 or LZMA
    compression; UInt32 or UInt64 headers) by :mod:`igl_tubecorr.mesh._vtk`
    (polygons fan-triangulated). STL files,
    which store every triangle with its own corners, are welded by position:
    exactly coincident vertices are merged, first occurrences kept in order.
    Nothing else is changed (no vertex merging, reordering or cleaning).

    Parameters
    ----------
    path : str or pathlib.Path

    Returns
    -------
    V : (n, 3) float64
    F : (m, 3) int64

    Raises
    ------
    MeshFileError
        Missing, unreadable or empty file, unsupported extension, no triangles.
    InvalidGeometryError
        NaN / infinite coordinates, face indices out of range.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if not path.exists():
        raise MeshFileError(f"mesh file not found: {path}; check the path")
    if path.is_dir():
        raise MeshFileError("the path is a folder, not a mesh file; pass the mesh files in it")
    if ext not in SUPPORTED_FORMATS:
        raise MeshFileError(
            f"unsupported mesh format '{ext or path.name}' of {path}; supported: {_supported()}; "
            "convert it first (e.g. with meshio or MeshLab)"
        )
    if path.stat().st_size == 0:
        # no path in the message: callers (the CLI, the pipeline) prefix it
        raise MeshFileError(
            "the file is empty (0 bytes); a mesh file needs vertices and faces; "
            "fix: export the mesh again"
        )
    try:
        if ext == ".vtk":
            V, F = _vtk.read_legacy_vtk(path)
        elif ext == ".vtp":
            V, F = _vtk.read_vtp(path)
        elif ext == ".vtu":
            V, F = _vtk.read_vtu(path)
        else:
            mesh = _read_ply_binary(path) if ext == ".ply" else None
            V, F = mesh if mesh is not None else _read_trimesh(path)
    except OSError as e:
        raise MeshFileError(f"could not read {path}: {e}") from e
    except VTKFormatError as e:
        detail = str(e) if ";" in str(e) else (  # the XML reader's messages say how to fix
            f"{e}; check that the file is a complete, valid mesh of that format")
        raise VTKFormatError(f"could not read {path} as {ext[1:].upper()}: {detail}") from None
    except Exception as e:  # parsers raise anything (ValueError, KeyError, XML, zlib ...)
        _raise_if_index_out_of_range(path, ext, e)
        detail = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise MeshFileError(
            f"could not read {path} as {ext[1:].upper()}: {detail}; check that the file is a "
            "complete, valid mesh of that format"
        ) from e
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    if len(F) == 0:
        raise MeshFileError(
            f"the file contains no triangles ({len(V):,} vertices, 0 faces); a tube mesh needs "
            "faces; export the surface, not a point cloud"
        )
    if ext == ".stl":
        V, F = weld_by_position(V, F)
    V, F = coerce_mesh(V, F)
    logger.info("read %s: %d vertices, %d faces", path, len(V), len(F))
    return V, F


def write_mesh(path, V, F, *, uv=None, vertex_scalars=None, point_data=None, vtp_header="UInt64",
               vtp_compress=True):
    """Write a triangle mesh atomically, the format chosen by the extension.

    - ``.ply``: binary little-endian PLY; ``uv`` as per-vertex float64
      properties ``u``, ``v`` and each ``vertex_scalars[name]`` as a per-vertex
      float64 property ``name``;
    - ``.obj``: ``v`` lines, ``vt`` lines (one per vertex, from ``uv``) and
      faces ``f a/a b/b c/c`` (1-based);
    - ``.vtp``: XML PolyData with binary appended data as VTK's own writer
      lays it out (raw, ``vtp_header`` ``UInt64`` or ``UInt32`` headers,
      zlib-compressed unless ``vtp_compress`` is False); read back by VTK,
      ParaView, 3D Slicer and :func:`read_mesh`; ``uv`` and scalars as point
      data (``uv`` a 2-component array);
    - ``.vtk`` (ASCII legacy POLYDATA): the same point data;
    - ``.vtu``: XML UnstructuredGrid of triangles (meshio), the same point data;
    - ``.off``: ASCII, geometry only, full double precision;
    - ``.stl``: binary (float32, by trimesh), geometry only; STL has no
      shared vertices, so :func:`read_mesh` gives them back in the order of
      their first appearance in the faces.

    Vertex order and face order are kept exactly.

    Parameters
    ----------
    path : str or pathlib.Path
    V : (n, 3) float
    F : (m, 3) int
    uv : (n, 2) float, optional
    vertex_scalars : dict of str -> (n,) float, optional
        Names must differ from ``x, y, z`` (and ``u, v`` when ``uv`` is given).
    point_data : dict of str -> (n,) or (n, k) array, optional
        Per-vertex arrays for the formats that store them (VTP, VTK, VTU
        keep their shape; PLY stores column ``j`` of an ``(n, k)`` array as
        property ``name_j``); OBJ, OFF and STL raise :class:`OptionError`.
    vtp_header : {"UInt64", "UInt32"}
        Header type of ``.vtp`` blocks (UInt32 for readers older than VTK 6).
    vtp_compress : bool
        zlib-compress ``.vtp`` data (VTK's default).

    Raises
    ------
    MeshFileError
        An extension that cannot be written.
    OptionError
        Scalars of the wrong length or with clashing / invalid names.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in SUPPORTED_FORMATS:
        raise MeshFileError(
            f"cannot write '{ext or path.name}' ({path}); supported: {_supported()}"
        )
    V = np.ascontiguousarray(np.asarray(V, dtype=np.float64).reshape(-1, 3))
    F = np.ascontiguousarray(np.asarray(F, dtype=np.int64).reshape(-1, 3))
    extra_arrays = point_data
    point_data = {}
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64).reshape(len(V), 2)
        point_data["u"], point_data["v"] = uv[:, 0], uv[:, 1]
    for name, values in (vertex_scalars or {}).items():
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if len(values) != len(V):
            raise OptionError(
                f"vertex_scalars[{name!r}] has {len(values)} values; need one per vertex ({len(V)})"
            )
        if str(name) in point_data or str(name) in ("x", "y", "z"):
            raise OptionError(
                f"vertex_scalars name {name!r} clashes with the coordinates or the uv "
                "properties (x, y, z, u, v); rename it"
            )
        point_data[str(name)] = values
    if vtp_header not in ("UInt32", "UInt64"):
        raise OptionError(f"vtp_header must be 'UInt32' or 'UInt64'; got {vtp_header!r}")
    arrays = {}
    for name, values in (extra_arrays or {}).items():
        values = np.asarray(values)
        if values.ndim not in (1, 2) or values.shape[0] != len(V):
            raise OptionError(
                f"point_data[{name!r}] has shape {values.shape}; need (n,) or (n, k) with one "
                f"row per vertex ({len(V)})"
            )
        if str(name) in _taken_names(point_data, arrays, uv) or str(name) in ("x", "y", "z"):
            raise OptionError(f"point_data name {name!r} clashes with another array; rename it")
        arrays[str(name)] = values
    if arrays and ext in (".obj", ".off", ".stl"):
        raise OptionError(
            f"{ext[1:].upper()} files cannot store per-vertex data ({', '.join(arrays)}); "
            "write .vtp, .vtk, .vtu or .ply instead"
        )
    if ext == ".ply":
        for name, values in arrays.items():
            cols = values.reshape(len(V), -1)
            names = [name] if values.ndim == 1 else [f"{name}_{j}" for j in range(cols.shape[1])]
            for nm, col in zip(names, cols.T, strict=True):
                if nm in point_data or nm in ("x", "y", "z"):
                    raise OptionError(f"point_data column {nm!r} clashes with another property; "
                                      "rename the array")
                point_data[nm] = col.astype(np.float64)
    with atomic_path(path) as tmp:
        if ext == ".ply":
            _write_ply(tmp, V, F, point_data)
        elif ext == ".obj":
            _write_obj(tmp, V, F, uv)
        elif ext == ".off":
            _write_off(tmp, V, F)
        elif ext in (".vtk", ".vtp", ".vtu"):
            vtk_data = {k: v for k, v in point_data.items() if k not in ("u", "v")}
            if uv is not None:
                vtk_data = {"uv": uv, **vtk_data}
            vtk_data.update(arrays)
            if ext == ".vtk":
                _vtk.write_legacy_vtk(tmp, V, F, vtk_data)
            elif ext == ".vtp":
                _vtk.write_vtp(tmp, V, F, vtk_data, header_type=vtp_header,
                               compress=vtp_compress)
            else:
                import meshio  # 0.2 s to import (-X importtime): only for its formats

                meshio.write(tmp, meshio.Mesh(V, [("triangle", F)], point_data=vtk_data),
                             file_format="vtu")
        else:
            import trimesh  # 1+ s to import (-X importtime): only for formats it reads

            trimesh.Trimesh(V, F, process=False).export(str(tmp), file_type=ext[1:])
    logger.info("wrote %s: %d vertices, %d faces", path, len(V), len(F))


def _taken_names(point_data, arrays, uv):
    """Names already taken by ``uv`` / ``vertex_scalars`` / earlier ``point_data`` arrays."""
    taken = set(point_data) | set(arrays)
    if uv is not None:
        taken.add("uv")
    return taken


def _write_ply(path, V, F, point_data):
    names = ["x", "y", "z", *point_data]
    for n in point_data:
        if not n.isidentifier():
            raise OptionError(
                f"PLY property names must be identifiers (letters, digits, _); got {n!r}"
            )
    header = ["ply", "format binary_little_endian 1.0", "comment written by igl_tubecorr"]
    header.append(f"element vertex {len(V)}")
    header += [f"property double {n}" for n in names]
    header += [f"element face {len(F)}", "property list uchar int vertex_indices", "end_header"]
    vdt = np.dtype([(n, "<f8") for n in names])
    vert = np.empty(len(V), dtype=vdt)
    vert["x"], vert["y"], vert["z"] = V[:, 0], V[:, 1], V[:, 2]
    for n, values in point_data.items():
        vert[n] = values
    fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    face = np.empty(len(F), dtype=fdt)
    face["n"] = 3
    face["i"] = F
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(vert.tobytes())
        fh.write(face.tobytes())


def _write_off(path, V, F):
    lines = ["OFF", f"{len(V)} {len(F)} 0"]
    lines += [f"{x:.17g} {y:.17g} {z:.17g}" for x, y, z in V.tolist()]
    lines += [f"3 {a} {b} {c}" for a, b, c in F.tolist()]
    with open(path, "w", encoding="ascii") as fh:
        fh.write("\n".join(lines) + "\n")


def _write_obj(path, V, F, uv):
    lines = ["# written by igl_tubecorr"]
    lines += [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V.tolist()]
    if uv is not None:
        lines += [f"vt {a:.17g} {b:.17g}" for a, b in uv.tolist()]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in (F + 1).tolist()]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in (F + 1).tolist()]
    with open(path, "w", encoding="ascii") as fh:
        fh.write("\n".join(lines) + "\n")
