"""VTK XML and legacy files written by VTK itself (and meshio) read back exactly.

The files are generated here with VTK's own writers in every layout they
write (ascii, inline base64, appended raw / base64; no, zlib, LZ4 and LZMA
compression; UInt32 and UInt64 headers), so the reader is checked against
the reference implementation, not against our own writer.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from igl_tubecorr.errors import MeshFileError, VTKFormatError
from igl_tubecorr.mesh import _vtk
from igl_tubecorr.mesh._testing import tube
from igl_tubecorr.mesh.io import read_mesh, write_mesh

vtk = pytest.importorskip("vtk")
from vtk.util.numpy_support import numpy_to_vtk, vtk_to_numpy  # noqa: E402


def _mesh():
    """A tube with float64 coordinates no float32 can hold, and a quad to triangulate."""
    V, F = tube(n_around=12, n_along=6)
    rng = np.random.default_rng(0)
    return V + 1e-9 * rng.standard_normal(V.shape), F


def _polydata(V, F, *, quad=False):
    pts = vtk.vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(V), deep=True))
    cells = vtk.vtkCellArray()
    for f in F.tolist():
        cells.InsertNextCell(len(f), f)
    pd = vtk.vtkPolyData()
    pd.SetPoints(pts)
    pd.SetPolys(cells)
    pd.GetPointData().AddArray(_named(numpy_to_vtk(V[:, 0].copy(), deep=True), "x"))
    return pd


def _named(arr, name):
    arr.SetName(name)
    return arr


def _ugrid(V, F):
    pts = vtk.vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(V), deep=True))
    ug = vtk.vtkUnstructuredGrid()
    ug.SetPoints(pts)
    for f in F.tolist():
        ug.InsertNextCell(vtk.VTK_TRIANGLE, 3, f)
    return ug


MODES = ["ascii", "binary", "appended-raw", "appended-base64"]
COMPRESSORS = ["none", "zlib", "lz4", "lzma"]
HEADERS = ["UInt32", "UInt64"]


def _write_xml(writer, path, mode, compressor, header):
    writer.SetFileName(str(path))
    if mode == "ascii":
        writer.SetDataModeToAscii()
    elif mode == "binary":
        writer.SetDataModeToBinary()
    else:
        writer.SetDataModeToAppended()
        writer.SetEncodeAppendedData(mode == "appended-base64")
    {"none": writer.SetCompressorTypeToNone, "zlib": writer.SetCompressorTypeToZLib,
     "lz4": writer.SetCompressorTypeToLZ4, "lzma": writer.SetCompressorTypeToLZMA}[compressor]()
    getattr(writer, f"SetHeaderTypeTo{header}")()
    assert writer.Write() == 1


def _cases():
    out = []
    for mode in MODES:
        for comp in COMPRESSORS if mode != "ascii" else ["none"]:
            for header in HEADERS:
                out.append((mode, comp, header))
    return out


@pytest.mark.parametrize(("mode", "compressor", "header"), _cases())
@pytest.mark.parametrize("kind", ["vtp", "vtu"])
def test_vtk_xml_writer_layouts(tmp_path, kind, mode, compressor, header):
    if compressor == "lz4":
        pytest.importorskip("lz4")
    V, F = _mesh()
    if kind == "vtp":
        writer, data = vtk.vtkXMLPolyDataWriter(), _polydata(V, F)
    else:
        writer, data = vtk.vtkXMLUnstructuredGridWriter(), _ugrid(V, F)
    writer.SetInputData(data)
    path = tmp_path / f"m.{kind}"
    _write_xml(writer, path, mode, compressor, header)
    text = path.read_bytes()[:600].decode("latin-1")
    assert f'header_type="{header}"' in text
    if compressor != "none":
        assert "compressor=" in text
    V2, F2 = read_mesh(path)
    # ascii is written with 17 significant digits by VTK 9, so exact too
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)


def test_vtk_default_writer_is_appended_zlib(tmp_path):
    """The issue's failing case: vtkXMLPolyDataWriter with its defaults."""
    V, F = _mesh()
    w = vtk.vtkXMLPolyDataWriter()
    w.SetInputData(_polydata(V, F))
    w.SetFileName(str(tmp_path / "d.vtp"))
    w.Write()
    head = (tmp_path / "d.vtp").read_bytes()[:400]
    assert b"vtkZLibDataCompressor" in head and b'format="appended"' in (
        tmp_path / "d.vtp").read_bytes()
    V2, F2 = read_mesh(tmp_path / "d.vtp")
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("kind", ["polydata", "ugrid"])
@pytest.mark.parametrize("version", [42, 51])
def test_vtk_legacy_writer(tmp_path, kind, binary, version):
    V, F = _mesh()
    if kind == "polydata":
        w, data = vtk.vtkPolyDataWriter(), _polydata(V, F)
    else:
        w, data = vtk.vtkUnstructuredGridWriter(), _ugrid(V, F)
    w.SetInputData(data)
    w.SetFileName(str(tmp_path / "m.vtk"))
    w.SetFileVersion(version)
    if binary:
        w.SetFileTypeToBinary()
    else:
        w.SetFileTypeToASCII()
    assert w.Write() == 1
    V2, F2 = read_mesh(tmp_path / "m.vtk")
    if binary:
        np.testing.assert_array_equal(V2, V)
    else:  # the legacy ASCII writer prints 6 significant digits
        np.testing.assert_allclose(V2, V, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(F2, F)


def test_legacy_metadata_and_field_data_are_skipped(tmp_path):
    """VTK 9 writes METADATA blocks after POINTS, and FIELD data before it."""
    V, F = _mesh()
    pd = _polydata(V, F)
    fd = numpy_to_vtk(np.array([1.0, 2.0, 3.0]), deep=True)
    fd.SetName("TimeValue")
    pd.GetFieldData().AddArray(fd)
    pd.GetPoints().GetData().GetRange(-1)  # stores L2_NORM_RANGE, written as METADATA
    w = vtk.vtkPolyDataWriter()
    w.SetInputData(pd)
    w.SetFileName(str(tmp_path / "m.vtk"))
    w.Write()
    text = (tmp_path / "m.vtk").read_text()
    assert "METADATA" in text and "FIELD" in text
    _, F2 = read_mesh(tmp_path / "m.vtk")
    np.testing.assert_array_equal(F2, F)


def test_vtp_polygons_and_strips_from_vtk(tmp_path):
    """Strips split the way VTK's triangle filter splits them; a quad into two triangles."""
    pts = vtk.vtkPoints()
    P = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0.0]])
    pts.SetData(numpy_to_vtk(P, deep=True))
    polys = vtk.vtkCellArray()
    polys.InsertNextCell(4, [0, 1, 2, 3])
    strips = vtk.vtkCellArray()
    strips.InsertNextCell(4, [1, 4, 2, 5])
    pd = vtk.vtkPolyData()
    pd.SetPoints(pts)
    pd.SetPolys(polys)
    pd.SetStrips(strips)
    w = vtk.vtkXMLPolyDataWriter()
    w.SetInputData(pd)
    w.SetFileName(str(tmp_path / "s.vtp"))
    w.Write()
    _, F = read_mesh(tmp_path / "s.vtp")
    assert len(F) == 4
    quad, strip = F[:2], F[2:]
    # the quad: two triangles with the quad's orientation (+z), covering it
    normals = np.cross(P[quad[:, 1]] - P[quad[:, 0]], P[quad[:, 2]] - P[quad[:, 0]])
    np.testing.assert_allclose(normals, [[0, 0, 1], [0, 0, 1]])
    assert set(quad.ravel().tolist()) == {0, 1, 2, 3}
    only_strip = vtk.vtkPolyData()
    only_strip.SetPoints(pts)
    only_strip.SetStrips(strips)
    tri = vtk.vtkTriangleFilter()
    tri.SetInputData(only_strip)
    tri.Update()
    ref = vtk_to_numpy(tri.GetOutput().GetPolys().GetConnectivityArray()).reshape(-1, 3)
    # the same triangles, each up to a rotation of its corners (orientation kept)
    canon = lambda T: sorted(tuple(np.roll(t, -int(np.argmin(t)))) for t in T.tolist())  # noqa: E731
    assert canon(strip) == canon(ref)


@pytest.mark.parametrize("fmt", ["vtu", "vtk"])
def test_meshio_written_files(tmp_path, fmt):
    import meshio

    V, F = _mesh()
    for binary in (False, True):
        p = tmp_path / f"m{int(binary)}.{fmt}"
        meshio.write(p, meshio.Mesh(V, [("triangle", F)]), binary=binary)
        V2, F2 = read_mesh(p)
        np.testing.assert_array_equal(F2, F)
        np.testing.assert_allclose(V2, V, rtol=1e-15 if binary else 1e-6, atol=1e-15)


def test_vtu_with_volume_cells_says_extract_surface(tmp_path):
    import meshio

    p = tmp_path / "t.vtu"
    meshio.write(p, meshio.Mesh(np.eye(4, 3), [("tetra", np.array([[0, 1, 2, 3]]))]))
    msg = "holds 1 cells that are not surface cells (tetra); a tube is a triangle surface"
    with pytest.raises(VTKFormatError, match=re.escape(msg)):
        read_mesh(p)


# ------------------------------------------------------------------- writer
@pytest.mark.parametrize("header", HEADERS)
@pytest.mark.parametrize("compress", [False, True])
def test_vtp_writer_read_by_vtk_and_by_us(tmp_path, header, compress):
    V, F = _mesh()
    scal = np.linspace(0, 1, len(V))
    vec = np.column_stack([V[:, 0], 2 * V[:, 1]])
    ids = np.arange(len(V))
    p = tmp_path / "w.vtp"
    write_mesh(p, V, F, point_data={"s": scal, "grad u": vec, "id": ids},
               vtp_header=header, vtp_compress=compress)
    head = p.read_bytes()[:800].decode("latin-1")
    assert f'header_type="{header}"' in head and 'format="appended"' in head
    assert ("vtkZLibDataCompressor" in head) == compress
    V2, F2 = read_mesh(p)
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)
    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(str(p))
    r.Update()
    assert not r.GetErrorCode()
    out = r.GetOutput()
    np.testing.assert_array_equal(vtk_to_numpy(out.GetPoints().GetData()), V)
    conn = vtk_to_numpy(out.GetPolys().GetConnectivityArray())
    np.testing.assert_array_equal(conn.reshape(-1, 3), F)
    pdata = out.GetPointData()
    np.testing.assert_array_equal(vtk_to_numpy(pdata.GetArray("s")), scal)
    np.testing.assert_array_equal(vtk_to_numpy(pdata.GetArray("grad u")), vec)
    np.testing.assert_array_equal(vtk_to_numpy(pdata.GetArray("id")), ids)


def test_vtp_writer_large_array_spans_zlib_blocks(tmp_path):
    """More than one 32 KiB block, with a partial last block."""
    V, F = tube(n_around=64, n_along=80)
    assert V.nbytes > 2 * _vtk._BLOCK
    write_mesh(tmp_path / "big.vtp", V, F)
    V2, F2 = read_mesh(tmp_path / "big.vtp")
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)
    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(str(tmp_path / "big.vtp"))
    r.Update()
    np.testing.assert_array_equal(vtk_to_numpy(r.GetOutput().GetPoints().GetData()), V)


def test_point_data_shapes_checked(tmp_path):
    from igl_tubecorr.errors import OptionError

    V, F = _mesh()
    with pytest.raises(OptionError, match=re.escape("point_data['s'] has shape (3,); need")):
        write_mesh(tmp_path / "m.vtp", V, F, point_data={"s": np.zeros(3)})
    with pytest.raises(OptionError, match="OBJ files cannot store per-vertex data"):
        write_mesh(tmp_path / "m.obj", V, F, point_data={"s": V[:, 0]})
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------- corrupt files
def _vtk_default_file(tmp_path, raw=True):
    """VTK's default (appended, zlib) file; VTK encodes appended data as base64 unless raw."""
    V, F = _mesh()
    w = vtk.vtkXMLPolyDataWriter()
    w.SetInputData(_polydata(V, F))
    p = tmp_path / "d.vtp"
    w.SetFileName(str(p))
    w.SetEncodeAppendedData(not raw)
    w.Write()
    return p


def test_truncated_appended_vtp_one_line(tmp_path):
    p = _vtk_default_file(tmp_path)
    data = p.read_bytes()
    cut = _points_block(data) + 40
    p.write_bytes(data[:cut] + b"\n</AppendedData></VTKFile>\n")
    with pytest.raises(MeshFileError) as e:
        read_mesh(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg
    assert re.search(r"(ends early|cannot be decompressed).*save it again", msg), msg


def _points_block(data):
    """Byte position of the Points block in the appended payload of a VTK-written file."""
    start = data.index(b"_", data.index(b"<AppendedData")) + 1
    pts = data[data.index(b"<Points>") : data.index(b"</Points>")]
    return start + int(re.search(rb'offset="\s*(\d+)', pts).group(1))


def test_damaged_zlib_block(tmp_path):
    p = _vtk_default_file(tmp_path)
    data = bytearray(p.read_bytes())
    pos = _points_block(bytes(data)) + 16 + 10  # past the UInt32 header of one block
    data[pos : pos + 20] = b"\x00" * 20
    p.write_bytes(bytes(data))
    with pytest.raises(VTKFormatError, match=r"the zlib data of the Points cannot be decompressed"):
        read_mesh(p)


def test_damaged_base64_block(tmp_path):
    p = _vtk_default_file(tmp_path, raw=False)
    data = bytearray(p.read_bytes())
    pos = _points_block(bytes(data)) + 30
    data[pos : pos + 20] = b"!" * 20
    p.write_bytes(bytes(data))
    with pytest.raises(VTKFormatError) as e:
        read_mesh(p)
    msg = str(e.value)
    assert "\n" not in msg and "the Points" in msg and "save it again" in msg


def test_lz4_missing_package_message(monkeypatch):
    import builtins

    real = builtins.__import__

    def fake(name, *a, **k):
        if name.startswith("lz4"):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(VTKFormatError, match=re.escape("install it with `pip install lz4`")):
        _vtk._decompressor("vtkLZ4DataCompressor")


def test_unknown_compressor(tmp_path):
    p = _vtk_default_file(tmp_path)
    p.write_bytes(p.read_bytes().replace(b"vtkZLibDataCompressor", b"vtkFooCompressor"))
    with pytest.raises(VTKFormatError, match=re.escape("unknown compressor 'vtkFooCompressor'")):
        read_mesh(p)


def test_wrong_header_type_is_explained(tmp_path):
    V, F = _mesh()
    p = tmp_path / "u.vtp"
    write_mesh(p, V, F, vtp_header="UInt32", vtp_compress=False)
    p.write_bytes(p.read_bytes().replace(b'header_type="UInt32"', b'header_type="UInt64"'))
    with pytest.raises(MeshFileError) as e:
        read_mesh(p)
    assert "\n" not in str(e.value) and "save it again" in str(e.value) or "header_type" in str(
        e.value)
