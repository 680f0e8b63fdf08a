"""Readers and writers of VTK surface meshes: legacy ``.vtk``, XML ``.vtp`` and ``.vtu``.

meshio (5.3) reads legacy VTK only as UNSTRUCTURED_GRID and has no VTP
support, while medical meshes come as legacy POLYDATA (the GCA colons) or as
VTP written by VTK with its default appended, zlib-compressed layout
(SimVascular, 3D Slicer), so both are implemented here:

- legacy VTK, versions 1.0 to 5.1, ASCII or BINARY, ``DATASET POLYDATA``
  with ``POINTS`` and ``POLYGONS`` / ``TRIANGLE_STRIPS`` (``VERTICES`` and
  ``LINES`` skipped, ``FIELD`` and ``METADATA`` blocks skipped, point and
  cell data ignored); ``UNSTRUCTURED_GRID`` files are delegated to meshio;
- VTK XML ``PolyData`` (``.vtp``: ``Polys`` / ``Strips``) and
  ``UnstructuredGrid`` (``.vtu``: surface cells), DataArrays in every layout
  VTK writes: ``ascii``, ``binary`` (inline base64) and ``appended`` (raw or
  base64), uncompressed or zlib / LZ4 / LZMA compressed, ``UInt32`` or
  ``UInt64`` block headers, either byte order. LZ4 needs the optional
  ``lz4`` package (imported only for such a file).

Polygons with more than three vertices are triangulated as fans
``(p0, p_i, p_i+1)``; strips are split into triangles with alternating
orientation as VTK defines them. Every parse error is a one-line
:class:`~igl_tubecorr.errors.VTKFormatError` saying what was found and how
to get a readable file. :func:`write_vtp` writes binary appended data as
VTK's writer does.
"""

from __future__ import annotations

import base64
import lzma
import re
import xml.etree.ElementTree as ET
import zlib
from xml.sax.saxutils import quoteattr

import numpy as np

from igl_tubecorr.errors import VTKFormatError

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


#: uncompressed size of a zlib block in written files (VTK's default)
_BLOCK = 32768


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

    def peek(self):
        pos = self.pos
        s = self.line()
        self.pos = pos
        return s

    def skip_block(self):
        """Skip lines up to and including the next empty line (a METADATA block)."""
        while self.pos < len(self.data):
            end = self.data.find(b"\n", self.pos)
            end = len(self.data) if end < 0 else end
            s = self.data[self.pos : end].strip()
            self.pos = end + 1
            if not s:
                return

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
        elif key == "METADATA":
            cur.skip_block()  # VTK 9 writes array information after POINTS and cells
        elif key == "FIELD":
            _skip_field(cur, values, words)
        else:
            raise VTKFormatError(f"unexpected section {words[0]!r}")
    if dataset is None:
        raise VTKFormatError("no DATASET section")
    if V is None:
        V = np.zeros((0, 3))
    F = np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64)
    return V, F.astype(np.int64)


def _skip_field(cur, values, words):
    """Skip a ``FIELD name n`` block of numeric arrays (dataset-level field data)."""
    try:
        n_arrays = int(words[2])
    except (IndexError, ValueError):
        raise VTKFormatError(f"malformed FIELD line {' '.join(words)!r} (expected 'FIELD name "
                             "count')") from None
    for _ in range(n_arrays):
        head = (cur.line() or "").split()
        if len(head) != 4:
            raise VTKFormatError(f"malformed FIELD array line {' '.join(head)!r} (expected "
                                 "'name components tuples type')")
        dt = _LEGACY_TYPES.get(head[3].lower())
        if dt is None:
            raise VTKFormatError(f"FIELD array {head[0]!r} has type {head[3]!r}, which this "
                                 "reader cannot skip; save the file without field data")
        values(int(head[1]) * int(head[2]), dt)
        s = cur.peek()
        if s is not None and s.split()[0].upper() == "METADATA":
            cur.line()
            cur.skip_block()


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
    import meshio  # 0.2 s to import (-X importtime): only for its formats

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


# ------------------------------------------------------------- XML reader
#: VTK XML compressors -> short names
_COMPRESSORS = {
    "vtkZLibDataCompressor": "zlib",
    "vtkLZ4DataCompressor": "lz4",
    "vtkLZMADataCompressor": "lzma",
}

#: VTK cell type ids of surface cells (legacy and XML share them)
_VTK_TRIANGLE, _VTK_STRIP, _VTK_POLYGON, _VTK_PIXEL, _VTK_QUAD = 5, 6, 7, 8, 9
_SURFACE_CELLS = {_VTK_TRIANGLE, _VTK_STRIP, _VTK_POLYGON, _VTK_PIXEL, _VTK_QUAD}
#: vertices, poly-vertices, lines, poly-lines: not surface cells, skipped
_SKIPPED_CELLS = {1, 2, 3, 4}
_VOLUME_CELL_NAMES = {10: "tetra", 11: "voxel", 12: "hexahedron", 13: "wedge", 14: "pyramid",
                      15: "pentagonal prism", 16: "hexagonal prism", 24: "quadratic tetra",
                      25: "quadratic hexahedron", 42: "polyhedron"}


def _decompressor(name):
    """``f(block, uncompressed_size) -> bytes`` for a VTK compressor name (None: no compression)."""
    if name is None:
        return None
    kind = _COMPRESSORS.get(name)
    if kind is None:
        raise VTKFormatError(
            f"unknown compressor {name!r}; supported: {', '.join(_COMPRESSORS)}; "
            "save the file again with zlib compression or none"
        )
    if kind == "zlib":
        return lambda block, n: zlib.decompress(block)
    if kind == "lzma":
        return lambda block, n: lzma.decompress(block)
    try:
        import lz4.block  # optional dependency
    except ImportError:
        raise VTKFormatError(
            "the file is LZ4-compressed (vtkLZ4DataCompressor) and the lz4 package is not "
            "installed; install it with `pip install lz4`, or save the file with zlib compression"
        ) from None
    return lambda block, n: lz4.block.decompress(block, uncompressed_size=n)


class _Format:
    """The file-wide settings that decide how a binary DataArray is laid out."""

    def __init__(self, root):
        order = root.get("byte_order", "LittleEndian")
        if order not in ("LittleEndian", "BigEndian"):
            raise VTKFormatError(f"unknown byte_order {order!r} (expected LittleEndian or "
                                 "BigEndian)")
        self.byte_order = "<" if order == "LittleEndian" else ">"
        header = root.get("header_type", "UInt32")
        if header not in ("UInt32", "UInt64"):
            raise VTKFormatError(f"unknown header_type {header!r} (expected UInt32 or UInt64)")
        self.header = np.dtype(_XML_TYPES[header]).newbyteorder(self.byte_order)
        self.compressor = root.get("compressor")
        self.decompress = _decompressor(self.compressor)


def _take(buf, pos, n, what):
    if n < 0 or pos + n > len(buf):
        raise VTKFormatError(
            f"the data of {what} ends early: {n:,} bytes announced at byte {pos:,}, "
            f"{max(len(buf) - pos, 0):,} there; the file is truncated, save it again"
        )
    return buf[pos : pos + n]


def _header_ints(buf, pos, count, fmt, what):
    raw = _take(buf, pos, count * fmt.header.itemsize, what)
    return [int(x) for x in np.frombuffer(raw, dtype=fmt.header)]


def _block_from_bytes(buf, pos, fmt, what):
    """One binary DataArray block (header + data) at ``buf[pos:]`` -> its uncompressed bytes."""
    hs = fmt.header.itemsize
    if fmt.decompress is None:
        (n,) = _header_ints(buf, pos, 1, fmt, what)
        return bytes(_take(buf, pos + hs, n, what))
    nb, block_size, last_size = _header_ints(buf, pos, 3, fmt, what)
    sizes = _header_ints(buf, pos + 3 * hs, nb, fmt, what)
    pos += (3 + nb) * hs
    parts = []
    for k, s in enumerate(sizes):
        n = last_size if (k == nb - 1 and last_size) else block_size
        parts.append(_decompress(fmt, _take(buf, pos, s, what), n, what))
        pos += s
    return b"".join(parts)


def _decompress(fmt, block, n, what):
    try:
        out = fmt.decompress(bytes(block), n)
    except Exception as e:
        kind = _COMPRESSORS[fmt.compressor]
        raise VTKFormatError(
            f"the {kind} data of {what} cannot be decompressed ({type(e).__name__}: {e}); "
            "the file is damaged or truncated, save it again"
        ) from None
    if len(out) != n:
        raise VTKFormatError(f"a compressed block of {what} gives {len(out):,} bytes, its header "
                             f"says {n:,}; the file is damaged, save it again")
    return out


def _b64(text, what):
    try:
        return base64.b64decode(text, validate=False)
    except (ValueError, TypeError) as e:
        raise VTKFormatError(f"the base64 data of {what} is invalid ({e}); the file is "
                             "damaged, save it again") from None


def _chars(nbytes):
    """Base64 characters encoding ``nbytes`` bytes (with padding)."""
    return 4 * ((nbytes + 2) // 3)


def _block_from_base64(text, fmt, what):
    """One base64 DataArray block -> its uncompressed bytes.

    VTK encodes the header and the data as two separate base64 streams; a
    block encoded as one stream (some other writers) is read too.
    """
    text = "".join(text.split())
    hs = fmt.header.itemsize
    try:
        return _separate_base64(text, fmt, hs, what)
    except VTKFormatError as first:
        try:
            return _block_from_bytes(_b64(text, what), 0, fmt, what)
        except VTKFormatError:
            raise first from None


def _separate_base64(text, fmt, hs, what):
    """A block whose header and data are two base64 streams (VTK's layout)."""
    if fmt.decompress is None:
        hlen = _chars(hs)
        n = int(np.frombuffer(_b64(text[:hlen], what)[:hs].ljust(hs, b"\0"), dtype=fmt.header)[0])
        body = _b64(text[hlen : hlen + _chars(n)], what)
        if len(body) != n:
            raise _short_base64(what, len(body), n)
        return body
    head3 = _b64(text[: _chars(3 * hs)], what)[: 3 * hs].ljust(3 * hs, b"\0")
    nb = int(np.frombuffer(head3, dtype=fmt.header)[0])
    hlen = _chars((3 + nb) * hs)
    head = _b64(text[:hlen], what)
    if len(head) < (3 + nb) * hs:
        raise _short_base64(what, len(head), (3 + nb) * hs)
    total = int(np.frombuffer(head[: (3 + nb) * hs], dtype=fmt.header)[3:].astype(np.int64).sum())
    data = _b64(text[hlen : hlen + _chars(total)], what)
    if len(data) != total:
        raise _short_base64(what, len(data), total)
    return _block_from_bytes(head[: (3 + nb) * hs] + data, 0, fmt, what)


def _short_base64(what, got, expected):
    return VTKFormatError(
        f"the base64 data of {what} decodes to {got:,} bytes where its header says "
        f"{expected:,}; the file is damaged or truncated, save it again"
    )


def _to_array(body, dtype, fmt, what):
    dt = np.dtype(dtype).newbyteorder(fmt.byte_order)
    if len(body) % dt.itemsize:
        raise VTKFormatError(
            f"{what} holds {len(body):,} bytes, not a whole number of {dtype} values "
            f"({dt.itemsize} bytes each); the file is damaged or its header_type is wrong"
        )
    return np.frombuffer(body, dtype=dt).astype(dt.newbyteorder("="))


def _split_appended(data):
    """``(xml bytes without the appended section, appended payload, encoding)``."""
    m = re.search(rb"<AppendedData([^>]*)>", data)
    if m is None:
        return data, b"", None
    enc = re.search(rb'encoding\s*=\s*"([^"]*)"', m.group(1))
    encoding = enc.group(1).decode("ascii", "replace") if enc else "raw"
    start = data.find(b"_", m.end())
    end = data.rfind(b"</AppendedData>")
    if start < 0 or end < start:
        raise VTKFormatError("the AppendedData section has no '_' start mark or no end tag; "
                             "the file is truncated, save it again")
    payload = data[start + 1 : end]
    if encoding == "base64":
        payload = payload.rstrip()
    elif encoding != "raw":
        raise VTKFormatError(f"unknown AppendedData encoding {encoding!r} (expected raw or "
                             "base64)")
    xml = data[: m.start()] + b"<AppendedData/>" + data[end + len(b"</AppendedData>") :]
    return xml, payload, encoding


class _ArrayReader:
    def __init__(self, root, appended, encoding):
        self.fmt = _Format(root)
        self.appended = appended
        self.encoding = encoding
        # every appended offset, to cut a base64 payload into blocks
        offs = sorted({int(el.get("offset", 0)) for el in root.iter("DataArray")
                       if el.get("format") == "appended"})
        self.next_offset = dict(zip(offs, [*offs[1:], len(appended)], strict=False))

    def __call__(self, el, what):
        type_ = el.get("type")
        if type_ not in _XML_TYPES:
            raise VTKFormatError(f"{what} has type {type_!r}; expected one of "
                                 f"{', '.join(_XML_TYPES)}")
        dtype = _XML_TYPES[type_]
        fmt = el.get("format", "ascii")
        if fmt == "ascii":
            words = (el.text or "").split()
            try:
                return np.array(words, dtype=np.float64 if dtype[0] == "f" else np.int64)
            except ValueError as e:
                raise VTKFormatError(f"{what} has a non-number in its ascii values ({e}); "
                                     "the file is damaged") from None
        if fmt == "binary":
            body = _block_from_base64(el.text or "", self.fmt, what)
        elif fmt == "appended":
            if self.encoding is None:
                raise VTKFormatError(f"{what} is 'appended' but the file has no AppendedData "
                                     "section; the file is truncated, save it again")
            off = int(el.get("offset", 0))
            if self.encoding == "raw":
                body = _block_from_bytes(self.appended, off, self.fmt, what)
            else:
                seg = self.appended[off : self.next_offset[off]].decode("ascii", "replace")
                body = _block_from_base64(seg, self.fmt, what)
        else:
            raise VTKFormatError(f"{what} has format {fmt!r}; expected ascii, binary or "
                                 "appended")
        return _to_array(body, dtype, self.fmt, what)


def _parse_xml(path, expected_types):
    data = open(path, "rb").read()
    xml, appended, encoding = _split_appended(data)
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as e:
        raise VTKFormatError(f"not a valid VTK XML file ({e}); check that it was saved "
                             "completely") from None
    type_ = root.get("type")
    if root.tag != "VTKFile" or type_ not in expected_types:
        raise VTKFormatError(
            f"not a VTK {' or '.join(expected_types)} XML file (found <{root.tag}> "
            f"type={type_!r}); save the surface as {expected_types[0]}"
        )
    return root, _ArrayReader(root, appended, encoding)


def _points(piece, array, k):
    el = piece.find("Points/DataArray")
    if el is None:
        raise VTKFormatError(f"piece {k} has no Points; the file holds no surface")
    P = np.asarray(array(el, "the Points"), dtype=np.float64)
    ncomp = int(el.get("NumberOfComponents", 3))
    n = piece.get("NumberOfPoints")
    if ncomp != 3 or (n is not None and P.size != 3 * int(n)):
        raise VTKFormatError(
            f"the Points of piece {k} hold {P.size:,} values with {ncomp} components; "
            f"expected 3 x NumberOfPoints = {3 * int(n or 0):,}; the file is damaged"
        )
    return P.reshape(-1, 3)


def _cells(piece, tag, array, names=("connectivity", "offsets")):
    """The ``connectivity`` and ``offsets`` (with a leading 0) of a cell block, or None."""
    block = piece.find(tag)
    if block is None:
        return None
    arrays = {a.get("Name"): a for a in block.findall("DataArray")}
    if not arrays:
        return None
    missing = [nm for nm in names if nm not in arrays]
    if missing:
        raise VTKFormatError(f"{tag} has no {' or '.join(missing)} array; the file is damaged")
    conn = np.asarray(array(arrays["connectivity"], f"{tag}/connectivity"), dtype=np.int64)
    offs = np.asarray(array(arrays["offsets"], f"{tag}/offsets"), dtype=np.int64)
    if len(offs) and offs[0] != 0:
        offs = np.concatenate([[0], offs])  # XML stores end offsets only
    elif not len(offs):
        offs = np.zeros(1, dtype=np.int64)
    if np.any(np.diff(offs) < 0) or offs[-1] != len(conn):
        raise VTKFormatError(f"{tag}/offsets do not match its connectivity ({len(conn):,} "
                             f"indices, last offset {offs[-1]:,}); the file is damaged")
    out = {"connectivity": conn, "offsets": offs}
    for nm in names[2:]:
        out[nm] = np.asarray(array(arrays[nm], f"{tag}/{nm}"), dtype=np.int64)
    return out


def read_vtp(path):
    """Read an XML PolyData ``.vtp`` file; returns ``(V, F)``.

    Every layout VTK writes is read: DataArrays ``ascii``, ``binary``
    (inline base64) or ``appended`` (raw or base64), uncompressed or
    compressed with zlib, LZ4 (needs the ``lz4`` package) or LZMA, with
    ``UInt32`` or ``UInt64`` headers, either byte order; several pieces are
    concatenated. ``Polys`` are fan-triangulated, ``Strips`` split;
    ``Verts`` and ``Lines`` are skipped.
    """
    root, array = _parse_xml(path, ("PolyData",))

    def triangles(piece):
        for tag, fn in (("Polys", polygons_to_triangles), ("Strips", strips_to_triangles)):
            cells = _cells(piece, tag, array)
            if cells is not None:
                yield fn(cells["offsets"], cells["connectivity"])

    return _join_pieces(root, array, triangles)


def _join_pieces(root, array, triangles):
    """``(V, F)`` of every ``Piece``, concatenated; ``triangles(piece)`` yields its faces
    (indices local to the piece)."""
    Vs, Fs = [], []
    n_before = 0
    for k, piece in enumerate(root.iter("Piece")):
        V = _points(piece, array, k)
        Fs += [T + n_before for T in triangles(piece)]
        Vs.append(V)
        n_before += len(V)
    if not Vs:
        raise VTKFormatError("the file has no Piece; it holds no surface")
    V = np.concatenate(Vs)
    F = np.concatenate(Fs) if Fs else np.zeros((0, 3), dtype=np.int64)
    return V, F.astype(np.int64)


def cells_to_triangles(types, offsets, connectivity):
    """Triangles of VTK cells given by type ids (surface cells only).

    Triangles, polygons and quads are fan-triangulated, pixels reordered to
    quads first, strips split; vertices and lines are skipped. Volume cells
    raise :class:`VTKFormatError` (a tube is a surface).
    """
    types = np.asarray(types, dtype=np.int64)
    offsets = np.asarray(offsets, dtype=np.int64)
    conn = np.asarray(connectivity, dtype=np.int64)
    if len(types) != len(offsets) - 1:
        raise VTKFormatError(f"{len(types):,} cell types for {len(offsets) - 1:,} cells; "
                             "the file is damaged")
    bad = sorted(set(np.unique(types).tolist()) - _SURFACE_CELLS - _SKIPPED_CELLS)
    if bad:
        names = ", ".join(_VOLUME_CELL_NAMES.get(t, f"type {t}") for t in bad)
        n_bad = int(np.isin(types, bad).sum())
        raise VTKFormatError(
            f"the file holds {n_bad:,} cells that are not surface cells ({names}); a tube is "
            "a triangle surface: extract its boundary surface first (e.g. ParaView's Extract "
            "Surface, or vtkDataSetSurfaceFilter)"
        )
    conn = conn.copy()
    pixel = np.flatnonzero(types == _VTK_PIXEL)
    for c in pixel.tolist():  # pixel corners 0 1 3 2 -> quad order
        s = offsets[c]
        conn[s + 2], conn[s + 3] = conn[s + 3], conn[s + 2]
    tri = []
    order = []
    poly = np.isin(types, [_VTK_TRIANGLE, _VTK_POLYGON, _VTK_QUAD, _VTK_PIXEL])
    if poly.any():
        idx = np.flatnonzero(poly)
        starts, ends = offsets[idx], offsets[idx + 1]
        sub_conn = np.concatenate([conn[s:e] for s, e in zip(starts, ends, strict=True)])
        sub_offs = np.concatenate([[0], np.cumsum(ends - starts)])
        T = polygons_to_triangles(sub_offs, sub_conn)
        tri.append(T)
        order.append(np.repeat(idx, np.maximum(ends - starts - 2, 0)))
    for c in np.flatnonzero(types == _VTK_STRIP).tolist():
        T = strips_to_triangles(offsets[c : c + 2] - offsets[c], conn[offsets[c] : offsets[c + 1]])
        tri.append(T)
        order.append(np.full(len(T), c))
    if not tri:
        return np.zeros((0, 3), dtype=np.int64)
    T = np.concatenate(tri)
    return np.ascontiguousarray(T[np.argsort(np.concatenate(order), kind="stable")])


def read_vtu(path):
    """Read an XML UnstructuredGrid ``.vtu`` file of surface cells; returns ``(V, F)``.

    The same encodings as :func:`read_vtp`. Triangles, quads, pixels and
    polygons are fan-triangulated, strips split, vertices and lines skipped;
    volume cells raise :class:`VTKFormatError`.
    """
    root, array = _parse_xml(path, ("UnstructuredGrid",))

    def triangles(piece):
        cells = _cells(piece, "Cells", array, ("connectivity", "offsets", "types"))
        if cells is not None:
            yield cells_to_triangles(cells["types"], cells["offsets"], cells["connectivity"])

    return _join_pieces(root, array, triangles)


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


def write_vtp(path, V, F, point_data=None, *, header_type="UInt64", compress=True):
    """XML PolyData with binary appended data, laid out as VTK's own writer does.

    The file is what ``vtkXMLPolyDataWriter`` writes in its default
    (appended) mode: a raw ``AppendedData`` section, each array a ``UInt32``
    or ``UInt64`` byte-count header followed by its data, or with
    ``compress`` a zlib block header ``[n_blocks, block_size, last_size,
    compressed sizes...]`` followed by 32 KiB zlib blocks.

    Parameters
    ----------
    path : str or pathlib.Path
        Written directly (the caller makes it atomic).
    V : (n, 3) float
    F : (m, 3) int
    point_data : dict of str -> (n,) or (n, k) array, optional
        Stored as PointData arrays of their dtype (floats as Float64,
        integers as Int64, booleans as UInt8).
    header_type : {"UInt64", "UInt32"}
    compress : bool
    """
    if header_type not in ("UInt32", "UInt64"):
        raise ValueError(f"header_type must be 'UInt32' or 'UInt64'; got {header_type!r}")
    V = np.ascontiguousarray(V, dtype="<f8").reshape(-1, 3)
    F = np.ascontiguousarray(F, dtype="<i8").reshape(-1, 3)
    ht = np.dtype(_XML_TYPES[header_type]).newbyteorder("<")
    blocks = []
    offset = 0

    def append(name, a, ncomp):
        nonlocal offset
        a = np.asarray(a)
        if a.dtype == bool:
            a, type_ = a.astype("<u1"), "UInt8"
        elif np.issubdtype(a.dtype, np.integer):
            a, type_ = a.astype("<i8"), "Int64"
        else:
            a, type_ = a.astype("<f8"), "Float64"
        raw = np.ascontiguousarray(a).tobytes()
        if compress:
            chunks = [raw[i : i + _BLOCK] for i in range(0, len(raw), _BLOCK)] or [b""]
            packed = [zlib.compress(c) for c in chunks]
            last = len(chunks[-1]) if len(chunks[-1]) < _BLOCK else 0
            head = [len(chunks), _BLOCK, last, *[len(p) for p in packed]]
            block = np.asarray(head, dtype=ht).tobytes() + b"".join(packed)
        else:
            block = np.asarray([len(raw)], dtype=ht).tobytes() + raw
        tag = (f'<DataArray type="{type_}" Name={quoteattr(str(name))} '
               f'NumberOfComponents="{ncomp}" format="appended" offset="{offset}"/>')
        blocks.append(block)
        offset += len(block)
        return tag

    pd_tags = []
    for name, values in (point_data or {}).items():
        values = np.asarray(values)
        if values.shape[0] != len(V) or values.ndim not in (1, 2):
            raise ValueError(f"point_data[{name!r}] has shape {values.shape}; need (n,) or "
                             f"(n, k) with n = {len(V)} vertices")
        ncomp = 1 if values.ndim == 1 else values.shape[1]
        pd_tags.append(append(name, values, ncomp))
    pts = append("Points", V, 3)
    conn = append("connectivity", F.reshape(-1), 1)
    offs = append("offsets", 3 * np.arange(1, len(F) + 1, dtype=np.int64), 1)
    comp = ' compressor="vtkZLibDataCompressor"' if compress else ""
    version = "1.0" if header_type == "UInt64" else "0.1"
    xml = "\n".join([
        '<?xml version="1.0"?>',
        f'<VTKFile type="PolyData" version="{version}" byte_order="LittleEndian" '
        f'header_type="{header_type}"{comp}>',
        "  <PolyData>",
        f'    <Piece NumberOfPoints="{len(V)}" NumberOfVerts="0" NumberOfLines="0" '
        f'NumberOfStrips="0" NumberOfPolys="{len(F)}">',
        "      <PointData>" + "".join(pd_tags) + "</PointData>",
        "      <CellData></CellData>",
        f"      <Points>{pts}</Points>",
        f"      <Polys>{conn}{offs}</Polys>",
        "    </Piece>",
        "  </PolyData>",
        '  <AppendedData encoding="raw">',
        "   _",
    ])
    with open(path, "wb") as fh:
        fh.write(xml.encode("utf-8"))
        for block in blocks:
            fh.write(block)
        fh.write(b"\n  </AppendedData>\n</VTKFile>\n")


def _safe(name):
    return re.sub(r"[^A-Za-z0-9_]", "_", str(name)) or "scalars"


def _rows(a, fmt):
    a = np.atleast_2d(a)
    return "\n".join(" ".join(fmt % x for x in row) for row in a.tolist())


__all__ = [
    "read_legacy_vtk",
    "read_vtp",
    "read_vtu",
    "cells_to_triangles",
    "write_legacy_vtk",
    "write_vtp",
    "VTKFormatError",
]
