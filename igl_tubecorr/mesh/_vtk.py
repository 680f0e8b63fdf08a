"""Readers and writers of VTK polygon meshes: legacy ``.vtk`` POLYDATA and XML ``.vtp``.

meshio (5.3) reads legacy VTK only as UNSTRUCTURED_GRID and has no VTP
support, while medical meshes (e.g. the GCA colon models) come as legacy
POLYDATA, so both are implemented here:

- legacy VTK, versions 1.0 to 5.1, ASCII or BINARY, ``DATASET POLYDATA``
  with ``POINTS`` and ``POLYGONS`` / ``TRIANGLE_STRIPS`` (``VERTICES`` and
  ``LINES`` are skipped, point and cell data ignored); ``UNSTRUCTURED_GRID``
  files are delegated to meshio (triangles, quads and polygons);
- VTP, ``PolyData`` with ``Points`` and ``Polys`` / ``Strips``, DataArrays in
  ``ascii``, ``binary`` (base64, optionally zlib-compressed) or raw
  ``appended`` format.

Polygons with more than three vertices are triangulated as fans
``(p0, p_i, p_i+1)``; strips are split into triangles with alternating
orientation as VTK defines them.
"""

from __future__ import annotations

import base64
import re
import xml.etree.ElementTree as ET
import zlib

import numpy as np

_LEGACY_TYPES = {
    "bit": None,
    "unsigned_char": "u1",
    "char": "i1",
    "unsigned_short": "u2",
    "short": "i2",
    "unsigned_int": "u4",
    "int": "i4",
    "unsigned_long": "u8",
    "long": "i8",
    "float": "f4",
    "double": "f8",
    "vtktypeint64": "i8",
    "vtktypeuint64": "u8",
    "vtkidtype": "i8",
}

_XML_TYPES = {
    "Int8": "i1",
    "UInt8": "u1",
    "Int16": "i2",
    "UInt16": "u2",
    "Int32": "i4",
    "UInt32": "u4",
    "Int64": "i8",
    "UInt64": "u8",
    "Float32": "f4",
    "Float64": "f8",
}


class VTKFormatError(ValueError):
    """A VTK file this reader cannot parse (wrapped into MeshFileError by read_mesh)."""


# ------------------------------------------------------------ triangulation
def polygons_to_triangles(offsets, connectivity):
    """Fan-triangulate polygons given by ``offsets (k+1,)`` into ``connectivity``."""
    offsets = np.asarray(offsets, dtype=np.int64)
    conn = np.asarray(connectivity, dtype=np.int64)
    sizes = np.diff(offsets)
    if np.any(sizes < 0) or (len(offsets) and offsets[-1] > len(conn)):
        raise VTKFormatError("polygon offsets are inconsistent with the connectivity")
    tris = []
    for n in np.unique(sizes):
        if n < 3:
            continue  # points and lines are not surface cells
        start = offsets[:-1][sizes == n]
        for i in range(1, n - 1):
            tris.append(
                (np.column_stack([conn[start], conn[start + i], conn[start + i + 1]]), start, i)
            )
    if not tris:
        return np.zeros((0, 3), dtype=np.int64)
    # keep the file's polygon order (then fan order within a polygon)
    T = np.concatenate([t[0] for t in tris])
    start = np.concatenate([t[1] for t in tris])
    fan = np.concatenate([np.full(len(t[1]), t[2]) for t in tris])
    return np.ascontiguousarray(T[np.lexsort((fan, start))])


def strips_to_triangles(offsets, connectivity):
    offsets = np.asarray(offsets, dtype=np.int64)
    conn = np.asarray(connectivity, dtype=np.int64)
    out = []
    for s, e in zip(offsets[:-1], offsets[1:], strict=True):
        strip = conn[s:e]
        for i in range(len(strip) - 2):
            a, b, c = strip[i], strip[i + 1], strip[i + 2]
            out.append((a, b, c) if i % 2 == 0 else (b, a, c))
    return np.asarray(out, dtype=np.int64).reshape(-1, 3)


def _legacy_cells_to_offsets(data):
    """Legacy cell list ``n, i1..in, n, ...`` -> ``(offsets, connectivity)``."""
    data = np.asarray(data, dtype=np.int64)
    offsets = [0]
    conn_idx = []
    pos = 0
    # vectorize the common all-same-size case
    if len(data) and len(data) % (data[0] + 1) == 0:
        n = int(data[0])
        blocks = data.reshape(-1, n + 1)
        if np.all(blocks[:, 0] == n):
            conn = blocks[:, 1:].reshape(-1)
            return np.arange(len(blocks) + 1, dtype=np.int64) * n, conn
    while pos < len(data):
        n = int(data[pos])
        conn_idx.append(np.arange(pos + 1, pos + 1 + n))
        offsets.append(offsets[-1] + n)
        pos += n + 1
    if pos != len(data):
        raise VTKFormatError("truncated cell list")
    conn = data[np.concatenate(conn_idx)] if conn_idx else np.zeros(0, dtype=np.int64)
    return np.asarray(offsets, dtype=np.int64), conn


# ------------------------------------------------------------ legacy reader
class _Cursor:
    def __init__(self, data: bytes):
        self.data = data
        self.pos = 0

    def line(self):
        while self.pos < len(self.data):
            end = self.data.find(b"\n", self.pos)
            if end < 0:
                end = len(self.data)
            s = self.data[self.pos : end].decode("latin-1").strip()
            self.pos = end + 1
            if s:
                return s
        return None

    def ascii_values(self, count, dtype):
        """Read ``count`` whitespace-separated numbers from the current position."""
        out = []
        got = 0
        while got < count:
            s = self.line()
            if s is None:
                raise VTKFormatError(f"file ends after {got} of {count} values")
            vals = np.array(s.split(), dtype=np.float64 if dtype[0] == "f" else np.int64)
            out.append(vals)
            got += len(vals)
        vals = np.concatenate(out) if out else np.zeros(0)
        if got != count:
            raise VTKFormatError(f"expected {count} values, found {got}")
        return vals

    def binary_values(self, count, dtype):
        dt = np.dtype(">" + dtype)
        n = count * dt.itemsize
        if self.pos + n > len(self.data):
            raise VTKFormatError("binary data ends early")
        vals = np.frombuffer(self.data, dtype=dt, count=count, offset=self.pos)
        self.pos += n
        if self.pos < len(self.data) and self.data[self.pos : self.pos + 1] == b"\n":
            self.pos += 1
        return vals.astype(vals.dtype.newbyteorder("="))


def read_legacy_vtk(path):
    """Read a legacy ``.vtk`` file; returns ``(V (n,3) float64, F (m,3) int64)``.

    Datasets other than POLYDATA are read with meshio (triangles, and quads /
    polygons fan-triangulated).
    """
    data = open(path, "rb").read()
    cur = _Cursor(data)
    header = cur.line()
    if header is None or not header.lower().startswith("# vtk datafile"):
        raise VTKFormatError("not a legacy VTK file (no '# vtk DataFile' header)")
    version = header.split()[-1]
    cur.line()  # title
    fmt = (cur.line() or "").upper()
    if fmt not in ("ASCII", "BINARY"):
        raise VTKFormatError(f"unknown VTK data format {fmt!r} (expected ASCII or BINARY)")
    ascii_ = fmt == "ASCII"
    values = cur.ascii_values if ascii_ else cur.binary_values
    dataset = None
    V = None
    tris = []
    while True:
        s = cur.line()
        if s is None:
            break
        words = s.split()
        key = words[0].upper()
        if key == "DATASET":
            dataset = words[1].upper()
            if dataset == "UNSTRUCTURED_GRID":
                return _read_with_meshio(path)
            if dataset != "POLYDATA":
                raise VTKFormatError(
                    f"unsupported VTK dataset {words[1]!r} (supported: POLYDATA, UNSTRUCTURED_GRID)"
                )
        elif key == "POINTS":
            n, dt = int(words[1]), _LEGACY_TYPES.get(words[2].lower())
            if dt is None:
                raise VTKFormatError(f"unsupported point type {words[2]!r}")
            V = np.asarray(values(3 * n, dt), dtype=np.float64).reshape(n, 3)
        elif key in ("POLYGONS", "TRIANGLE_STRIPS", "LINES", "VERTICES"):
            if version == "5.1":
                offs, conn = _read_51_cells(cur, values, int(words[1]), int(words[2]))
            else:
                offs, conn = _legacy_cells_to_offsets(values(int(words[2]), "i4"))
            if key == "POLYGONS":
                tris.append(polygons_to_triangles(offs, conn))
            elif key == "TRIANGLE_STRIPS":
                tris.append(strips_to_triangles(offs, conn))
        elif key in ("POINT_DATA", "CELL_DATA"):
            break  # attributes are not needed
        elif key in ("METADATA", "FIELD"):
            break
        else:
            raise VTKFormatError(f"unexpected section {words[0]!r}")
    if dataset is None:
        raise VTKFormatError("no DATASET section")
    if V is None:
        V = np.zeros((0, 3))
    F = np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64)
    return V, F.astype(np.int64)


def _read_51_cells(cur, values, n_offsets, n_conn):
    """VTK 5.1 cells: ``OFFSETS <type>`` then ``CONNECTIVITY <type>`` arrays."""
    out = {}
    for _ in range(2):
        words = (cur.line() or "").split()
        if len(words) < 2 or words[0].upper() not in ("OFFSETS", "CONNECTIVITY"):
            raise VTKFormatError("expected OFFSETS and CONNECTIVITY arrays (VTK 5.1)")
        dt = _LEGACY_TYPES.get(words[1].lower())
        if dt is None:
            raise VTKFormatError(f"unsupported cell index type {words[1]!r}")
        count = n_offsets if words[0].upper() == "OFFSETS" else n_conn
        out[words[0].upper()] = np.asarray(values(count, dt), dtype=np.int64)
    return out["OFFSETS"], out["CONNECTIVITY"]


def _read_with_meshio(path):
    import meshio

    m = meshio.read(path)
    tris = []
    for block in m.cells:
        d = np.asarray(block.data, dtype=np.int64)
        if block.type == "triangle":
            tris.append(d)
        elif block.type in ("quad", "polygon") or block.type.startswith("polygon"):
            offs = np.arange(len(d) + 1) * d.shape[1]
            tris.append(polygons_to_triangles(offs, d.reshape(-1)))
    F = np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64)
    return np.asarray(m.points, dtype=np.float64)[:, :3], F


# --------------------------------------------------------------- VTP reader
def _decode_binary(text, dtype, header_type, compressed, byte_order):
    raw = base64.b64decode("".join(text.split()))
    ht = np.dtype(header_type).newbyteorder(byte_order)
    hs = ht.itemsize
    if not compressed:
        n = int(np.frombuffer(raw[:hs], dtype=ht)[0])
        body = raw[hs : hs + n]
    else:
        nb = int(np.frombuffer(raw[:hs], dtype=ht)[0])
        head = np.frombuffer(raw[: hs * (3 + nb)], dtype=ht).astype(np.int64)
        sizes = head[3:]
        # compressed header and blocks may be encoded together or separately
        body_all = raw[hs * (3 + nb) :]
        if len(body_all) < sizes.sum():
            # header and data base64-encoded separately
            hlen = 4 * ((hs * (3 + nb) + 2) // 3)
            t = "".join(text.split())
            head = np.frombuffer(base64.b64decode(t[:hlen]), dtype=ht).astype(np.int64)
            sizes = head[3:]
            body_all = base64.b64decode(t[hlen:])
        parts, pos = [], 0
        for s in sizes:
            parts.append(zlib.decompress(body_all[pos : pos + s]))
            pos += s
        body = b"".join(parts)
    return np.frombuffer(body, dtype=np.dtype(dtype).newbyteorder(byte_order))


def read_vtp(path):
    """Read an XML PolyData ``.vtp`` file; returns ``(V, F)``."""
    data = open(path, "rb").read()
    appended = b""
    m = re.search(rb"<AppendedData[^>]*>\s*_", data)
    if m:
        end = data.rfind(b"</AppendedData>")
        appended = data[m.end() : end]
        data = data[: m.start()] + b"<AppendedData/>" + data[end + len(b"</AppendedData>") :]
    root = ET.fromstring(data)
    if root.tag != "VTKFile" or root.get("type") != "PolyData":
        raise VTKFormatError(f"not a VTK PolyData XML file (type={root.get('type')!r})")
    byte_order = "<" if root.get("byte_order", "LittleEndian") == "LittleEndian" else ">"
    header_type = _XML_TYPES[root.get("header_type", "UInt32")]
    compressed = root.get("compressor") is not None

    def array(el):
        dtype = _XML_TYPES[el.get("type")]
        fmt = el.get("format", "ascii")
        if fmt == "ascii":
            return np.array((el.text or "").split(), dtype=dtype)
        if fmt == "binary":
            return _decode_binary(el.text or "", dtype, header_type, compressed, byte_order)
        if fmt == "appended":
            off = int(el.get("offset", 0))
            ht = np.dtype(header_type).newbyteorder(byte_order)
            if compressed:
                nb = int(np.frombuffer(appended[off : off + ht.itemsize], dtype=ht)[0])
                head = np.frombuffer(appended[off : off + ht.itemsize * (3 + nb)], dtype=ht)
                pos = off + ht.itemsize * (3 + nb)
                parts = []
                for s in head[3:].astype(np.int64):
                    parts.append(zlib.decompress(appended[pos : pos + s]))
                    pos += s
                body = b"".join(parts)
            else:
                n = int(np.frombuffer(appended[off : off + ht.itemsize], dtype=ht)[0])
                body = appended[off + ht.itemsize : off + ht.itemsize + n]
            return np.frombuffer(body, dtype=np.dtype(dtype).newbyteorder(byte_order))
        raise VTKFormatError(f"unsupported DataArray format {fmt!r}")

    Vs, Fs = [], []
    n_before = 0
    for piece in root.iter("Piece"):
        pts = piece.find("Points/DataArray")
        if pts is None:
            raise VTKFormatError("a Piece without Points")
        V = np.asarray(array(pts), dtype=np.float64).reshape(-1, 3)
        for tag, fn in (("Polys", polygons_to_triangles), ("Strips", strips_to_triangles)):
            cells = piece.find(tag)
            if cells is None:
                continue
            arrays = {a.get("Name"): a for a in cells.findall("DataArray")}
            if "connectivity" not in arrays or "offsets" not in arrays:
                raise VTKFormatError(f"{tag} needs connectivity and offsets arrays")
            conn = np.asarray(array(arrays["connectivity"]), dtype=np.int64)
            offs = np.concatenate([[0], np.asarray(array(arrays["offsets"]), dtype=np.int64)])
            Fs.append(fn(offs, conn) + n_before)
        Vs.append(V)
        n_before += len(V)
    V = np.concatenate(Vs) if Vs else np.zeros((0, 3))
    F = np.concatenate(Fs) if Fs else np.zeros((0, 3), dtype=np.int64)
    return V, F.astype(np.int64)


# ------------------------------------------------------------------ writers
def write_legacy_vtk(path, V, F, point_data):
    """ASCII legacy VTK 4.2 POLYDATA, with float point data (scalars or tuples)."""
    lines = [
        "# vtk DataFile Version 4.2",
        "written by igl_tubecorr",
        "ASCII",
        "DATASET POLYDATA",
        f"POINTS {len(V)} double",
    ]
    parts = ["\n".join(lines), _rows(V, "%.17g"), f"POLYGONS {len(F)} {4 * len(F)}"]
    parts.append(_rows(np.column_stack([np.full(len(F), 3), F]), "%d"))
    if point_data:
        parts.append(f"POINT_DATA {len(V)}")
        for name, values in point_data.items():
            values = np.asarray(values, dtype=np.float64).reshape(len(V), -1)
            parts.append(f"SCALARS {_safe(name)} double {values.shape[1]}")
            parts.append("LOOKUP_TABLE default")
            parts.append(_rows(values, "%.17g"))
    with open(path, "w", encoding="ascii") as fh:
        fh.write("\n".join(parts) + "\n")


def write_vtp(path, V, F, point_data):
    """ASCII XML PolyData."""

    def arr(name, a, type_, ncomp):
        text = " ".join(("%.17g" if type_.startswith("Float") else "%d") % x for x in a.ravel())
        nm = f' Name="{_safe(name)}"' if name else ""
        return (
            f'<DataArray type="{type_}"{nm} NumberOfComponents="{ncomp}" format="ascii">'
            f"{text}</DataArray>"
        )

    pd = ""
    if point_data:
        pd = (
            "<PointData>"
            + "".join(
                arr(
                    k,
                    np.asarray(v, dtype=np.float64).reshape(len(V), -1),
                    "Float64",
                    np.asarray(v).reshape(len(V), -1).shape[1],
                )
                for k, v in point_data.items()
            )
            + "</PointData>"
        )
    xml = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
        f'<PolyData><Piece NumberOfPoints="{len(V)}" NumberOfPolys="{len(F)}">\n'
        f"{pd}<Points>{arr('', V, 'Float64', 3)}</Points>\n"
        "<Polys>"
        + arr("connectivity", F.reshape(-1), "Int64", 1)
        + arr("offsets", 3 * np.arange(1, len(F) + 1), "Int64", 1)
        + "</Polys>\n</Piece></PolyData>\n</VTKFile>\n"
    )
    with open(path, "w", encoding="ascii") as fh:
        fh.write(xml)


def _safe(name):
    return re.sub(r"[^A-Za-z0-9_]", "_", str(name)) or "scalars"


def _rows(a, fmt):
    a = np.atleast_2d(a)
    return "\n".join(" ".join(fmt % x for x in row) for row in a.tolist())


__all__ = [
    "read_legacy_vtk",
    "read_vtp",
    "write_legacy_vtk",
    "write_vtp",
    "VTKFormatError",
]
