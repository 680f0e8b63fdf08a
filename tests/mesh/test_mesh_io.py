"""read_mesh / write_mesh: round trips of every format, VTK variants, file errors."""

import base64
import re
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from igl_tubecorr.errors import InvalidGeometryError, MeshFileError
from igl_tubecorr.mesh import SUPPORTED_FORMATS, read_mesh, write_mesh
from igl_tubecorr.mesh._testing import tube


def shuffled_tube(seed=0):
    """A tube whose vertex order is random (so order preservation is really tested)."""
    V, F = tube(n_around=8, n_along=4)
    perm = np.random.default_rng(seed).permutation(len(V))
    inv = np.argsort(perm)
    return np.ascontiguousarray(V[perm]), np.ascontiguousarray(inv[F])


def first_occurrence_order(V, F):
    order = np.unique(F.reshape(-1), return_index=True)[1]
    first = F.reshape(-1)[np.sort(order)]
    new = np.empty(len(V), dtype=np.int64)
    new[first] = np.arange(len(first))
    return V[first], new[F]


@pytest.mark.parametrize("ext", [".ply", ".obj", ".off", ".vtk", ".vtp"])
def test_round_trip_keeps_vertex_order(tmp_path, ext):
    V, F = shuffled_tube()
    path = tmp_path / f"m{ext}"
    write_mesh(path, V, F)
    V2, F2 = read_mesh(path)
    assert V2.dtype == np.float64 and F2.dtype == np.int64
    assert V2.flags.c_contiguous and F2.flags.c_contiguous
    np.testing.assert_array_equal(V2, V)  # full double precision, same order
    np.testing.assert_array_equal(F2, F)


def test_round_trip_stl_welds_by_position(tmp_path):
    V, F = first_occurrence_order(*shuffled_tube(1))
    V = V.astype(np.float32).astype(np.float64)  # STL stores float32
    write_mesh(tmp_path / "m.stl", V, F)
    V2, F2 = read_mesh(tmp_path / "m.stl")
    assert len(V2) == len(V)  # welded: 32 vertices, not 3 * 48
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)


def test_stl_weld_merges_only_exact_duplicates(tmp_path):
    V, F = tube(n_around=8, n_along=4)
    V = V.astype(np.float32).astype(np.float64)
    V[5] += 1e-6  # near but not coincident with nothing else: stays its own vertex
    write_mesh(tmp_path / "m.stl", V, F)
    V2, _ = read_mesh(str(tmp_path / "m.stl"))
    assert len(V2) == 32


def test_ply_uv_and_scalars(tmp_path):
    import trimesh

    V, F = shuffled_tube()
    uv = np.column_stack([np.arange(32) * 0.1, np.arange(32) * 0.2])
    write_mesh(tmp_path / "m.ply", V, F, uv=uv, vertex_scalars={"curv": np.arange(32.0)})
    raw = trimesh.load(tmp_path / "m.ply", process=False).metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_array_equal(raw["u"], uv[:, 0])
    np.testing.assert_array_equal(raw["v"], uv[:, 1])
    np.testing.assert_array_equal(raw["curv"], np.arange(32.0))
    V2, F2 = read_mesh(tmp_path / "m.ply")
    np.testing.assert_array_equal(V2, V)


def test_obj_vt(tmp_path):
    V, F = shuffled_tube()
    uv = np.column_stack([np.linspace(0, 1, 32), np.linspace(1, 2, 32)])
    write_mesh(tmp_path / "m.obj", V, F, uv=uv)
    lines = (tmp_path / "m.obj").read_text().splitlines()
    vt = np.array([[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith("vt ")])
    np.testing.assert_array_equal(vt, uv)
    V2, F2 = read_mesh(tmp_path / "m.obj")
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)


@pytest.mark.parametrize("ext", [".vtk", ".vtp"])
def test_vtk_point_data_written(tmp_path, ext):
    V, F = shuffled_tube()
    write_mesh(tmp_path / f"m{ext}", V, F, uv=V[:, :2], vertex_scalars={"s": V[:, 2]})
    text = (tmp_path / f"m{ext}").read_bytes().decode("latin-1")
    assert re.search(r"\buv\b", text) and re.search(r"\bs\b", text)
    V2, F2 = read_mesh(tmp_path / f"m{ext}")
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)


def test_write_is_atomic(tmp_path):
    V, F = shuffled_tube()
    with pytest.raises(ValueError, match="must be identifiers"):
        write_mesh(tmp_path / "m.ply", V, F, vertex_scalars={"bad name": V[:, 0]})
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(MeshFileError, match=re.escape("cannot write '.xyz'")):
        write_mesh(tmp_path / "m.xyz", V, F)


# ------------------------------------------------------------ VTK variants
def _legacy_binary(V, F, version="4.2"):
    head = f"# vtk DataFile Version {version}\nbin\nBINARY\nDATASET POLYDATA\n"
    body = head.encode() + f"POINTS {len(V)} double\n".encode()
    body += np.asarray(V, ">f8").tobytes() + b"\n"
    cells = np.column_stack([np.full(len(F), 3), F]).astype(">i4")
    body += f"POLYGONS {len(F)} {cells.size}\n".encode() + cells.tobytes() + b"\n"
    body += f"POINT_DATA {len(V)}\n".encode()
    return body


def test_legacy_binary_vtk(tmp_path):
    V, F = shuffled_tube()
    (tmp_path / "b.vtk").write_bytes(_legacy_binary(V, F))
    V2, F2 = read_mesh(tmp_path / "b.vtk")
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)


def test_legacy_vtk_51_quads_and_strips(tmp_path):
    text = """# vtk DataFile Version 5.1
quads
ASCII
DATASET POLYDATA
POINTS 6 float
0 0 0 1 0 0 1 1 0 0 1 0
2 0 0 2 1 0
POLYGONS 2 4
OFFSETS vtktypeint64
0 4
CONNECTIVITY vtktypeint64
0 1 2 3
TRIANGLE_STRIPS 2 4
OFFSETS vtktypeint64
0 4
CONNECTIVITY vtktypeint64
1 4 2 5
"""
    (tmp_path / "q.vtk").write_text(text)
    _, F = read_mesh(tmp_path / "q.vtk")
    # quad fan-triangulated, strip split with alternating orientation
    np.testing.assert_array_equal(F, [[0, 1, 2], [0, 2, 3], [1, 4, 2], [2, 4, 5]])


def test_legacy_vtk_mixed_polygons(tmp_path):
    text = (
        "# vtk DataFile Version 3.0\nmixed\nASCII\nDATASET POLYDATA\nPOINTS 5 float\n"
        "0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\nVERTICES 1 2\n1 4\nPOLYGONS 2 9\n4 0 1 2 3\n3 1 4 2\n"
    )
    (tmp_path / "m.vtk").write_text(text)
    _, F = read_mesh(tmp_path / "m.vtk")
    np.testing.assert_array_equal(F, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])


def test_unstructured_grid_vtk_via_meshio(tmp_path):
    import meshio

    V, F = shuffled_tube()
    meshio.write(tmp_path / "u.vtk", meshio.Mesh(V, [("triangle", F)]), binary=False)
    V2, F2 = read_mesh(tmp_path / "u.vtk")
    np.testing.assert_allclose(V2, V)
    np.testing.assert_array_equal(F2, F)


def _b64_block(arr, compress):
    raw = np.ascontiguousarray(arr).tobytes()
    if not compress:
        return base64.b64encode(struct.pack("<Q", len(raw)) + raw).decode()
    comp = zlib.compress(raw)
    header = struct.pack("<4Q", 1, len(raw), len(raw), len(comp))
    return base64.b64encode(header).decode() + base64.b64encode(comp).decode()


@pytest.mark.parametrize("compress", [False, True])
def test_vtp_binary(tmp_path, compress):
    V, F = shuffled_tube()
    comp = ' compressor="vtkZLibDataCompressor"' if compress else ""

    def da(name, arr, t, n):
        return (
            f'<DataArray type="{t}" Name="{name}" NumberOfComponents="{n}" format="binary">'
            f"{_b64_block(arr, compress)}</DataArray>"
        )

    xml = (
        f'<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" '
        f'header_type="UInt64"{comp}><PolyData><Piece NumberOfPoints="{len(V)}" '
        f'NumberOfPolys="{len(F)}"><Points>{da("p", V.astype("<f4"), "Float32", 3)}</Points>'
        f"<Polys>{da('connectivity', F.astype('<i8'), 'Int64', 1)}"
        f"{da('offsets', 3 * np.arange(1, len(F) + 1, dtype='<i8'), 'Int64', 1)}</Polys>"
        "</Piece></PolyData></VTKFile>"
    )
    (tmp_path / "b.vtp").write_text(xml)
    V2, F2 = read_mesh(tmp_path / "b.vtp")
    np.testing.assert_allclose(V2, V, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(F2, F)


def test_vtp_appended_raw(tmp_path):
    V, F = shuffled_tube()
    blocks, offsets = b"", []
    for arr in (V.astype("<f8"), F.astype("<i4"), 3 * np.arange(1, len(F) + 1, dtype="<i4")):
        offsets.append(len(blocks))
        raw = arr.tobytes()
        blocks += struct.pack("<I", len(raw)) + raw
    xml = (
        (
            '<VTKFile type="PolyData" byte_order="LittleEndian"><PolyData>'
            f'<Piece NumberOfPoints="{len(V)}" NumberOfPolys="{len(F)}"><Points>'
            '<DataArray type="Float64" NumberOfComponents="3" format="appended" '
            f'offset="{offsets[0]}"/>'
            "</Points><Polys>"
            f'<DataArray type="Int32" Name="connectivity" format="appended" offset="{offsets[1]}"/>'
            f'<DataArray type="Int32" Name="offsets" format="appended" offset="{offsets[2]}"/>'
            '</Polys></Piece></PolyData><AppendedData encoding="raw">_'
        ).encode()
        + blocks
        + b"</AppendedData></VTKFile>"
    )
    (tmp_path / "a.vtp").write_bytes(xml)
    V2, F2 = read_mesh(tmp_path / "a.vtp")
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)


def test_real_colon_vtk(shared_data):
    V, F = read_mesh(shared_data / "gca-colon/EdinGCA_3D_00020/large-intestine-DSJ-SF-.vtk")
    assert V.shape == (9421, 3) and F.shape == (18644, 3)
    np.testing.assert_allclose(V[0], [405.792, 224.572, 469.258])  # the file's first point


# ------------------------------------------------------------------ errors
def test_missing_file(tmp_path):
    p = tmp_path / "nope.ply"
    with pytest.raises(MeshFileError, match=re.escape(f"mesh file not found: {p}; check the path")):
        read_mesh(p)


def test_folder(tmp_path):
    with pytest.raises(MeshFileError, match="^the path is a folder, not a mesh file"):
        read_mesh(tmp_path)


def test_unsupported_extension_lists_formats(tmp_path):
    p = tmp_path / "m.xyz"
    p.write_text("1 2 3\n")
    msg = (
        f"unsupported mesh format '.xyz' of {p}; supported: .obj, .off, .ply, .stl, .vtk, "
        ".vtp, .vtu; convert it first (e.g. with meshio or MeshLab)"
    )
    with pytest.raises(MeshFileError, match=re.escape(msg)):
        read_mesh(p)
    assert SUPPORTED_FORMATS == (".obj", ".off", ".ply", ".stl", ".vtk", ".vtp", ".vtu")


@pytest.mark.parametrize("ext", [".ply", ".obj", ".stl", ".off", ".vtk", ".vtp"])
def test_empty_file(tmp_path, ext):
    p = tmp_path / f"empty{ext}"
    p.write_bytes(b"")
    # no file name in the message: the CLI prefixes it ("empty.ply: empty.ply is empty" before)
    msg = "the file is empty (0 bytes); a mesh file needs vertices and faces; fix: export the mesh"
    with pytest.raises(MeshFileError, match="^" + re.escape(msg)):
        read_mesh(p)


@pytest.mark.parametrize("ext", [".ply", ".vtk", ".vtp", ".off"])
def test_garbage_file(tmp_path, ext):
    p = tmp_path / f"junk{ext}"
    p.write_text("hello world, not a mesh <\n")
    with pytest.raises(
        MeshFileError, match=re.escape(f"could not read {p} as {ext[1:].upper()}: ")
    ):
        read_mesh(p)


def test_truncated_vtk(tmp_path):
    p = tmp_path / "t.vtk"
    p.write_text(
        "# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0\n"
    )
    msg = (
        f"could not read {p} as VTK: file ends after 6 of 9 values; check that the file is a "
        "complete, valid mesh of that format"
    )
    with pytest.raises(MeshFileError, match=re.escape(msg)):
        read_mesh(p)


def test_points_only(tmp_path):
    p = tmp_path / "pts.vtk"
    p.write_text(
        "# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\nPOINTS 2 float\n0 0 0 1 0 0\n"
    )
    msg = (
        "the file contains no triangles (2 vertices, 0 faces); a tube mesh needs faces; export the "
        "surface, not a point cloud"
    )
    with pytest.raises(MeshFileError, match=re.escape(msg)):
        read_mesh(p)


NAN_MSG = (
    "found 3 vertices with NaN or infinite coordinates (the first is vertex 0); a tube mesh "
    "needs finite coordinates; fix the export or remove those vertices"
)


@pytest.mark.parametrize("ext", [".ply", ".obj", ".off", ".vtk"])
def test_file_of_nans(tmp_path, ext):
    V = np.full((3, 3), np.nan)
    p = tmp_path / f"nan{ext}"
    write_mesh(p, V, np.array([[0, 1, 2]]))
    with pytest.raises(InvalidGeometryError, match=re.escape(NAN_MSG)):
        read_mesh(p)


OUT_MSG = (
    "found 1 face index out of range (they span 0..7, but there are 3 vertices, so 0..2 is "
    "valid); faces must index the mesh's own vertices (0-based); check that faces and "
    "vertices come from the same mesh"
)


@pytest.mark.parametrize("ext", [".ply", ".obj", ".off", ".vtk", ".vtp"])
def test_index_out_of_range_in_file(tmp_path, ext):
    p = tmp_path / f"bad{ext}"
    write_mesh(p, np.eye(3), np.array([[0, 1, 7]]))
    with pytest.raises(InvalidGeometryError, match=re.escape(OUT_MSG)):
        read_mesh(p)


def test_accepts_str_and_path(tmp_path):
    V, F = shuffled_tube()
    write_mesh(str(tmp_path / "m.ply"), V, F)
    a = read_mesh(str(tmp_path / "m.ply"))
    b = read_mesh(Path(tmp_path) / "m.ply")
    np.testing.assert_array_equal(a[0], b[0])


def test_obj_with_texture_seams_keeps_vertices(tmp_path):
    # vt indices differ from v indices (a texture seam): no vertex may be split
    p = tmp_path / "seam.obj"
    p.write_text(
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.5 0.5\n"
        "f 1/1 2/2 3/3\nf 1/5 3/3 4/4\n"
    )
    V, F = read_mesh(p)
    assert V.shape == (4, 3)
    np.testing.assert_array_equal(F, [[0, 1, 2], [0, 2, 3]])


def test_large_polygon_fan_order(tmp_path):
    n = 5000  # one polygon with more vertices than any small fixed stride
    t = 2 * np.pi * np.arange(n) / n
    pts = "\n".join(f"{np.cos(a):.9f} {np.sin(a):.9f} 0" for a in t)
    conn = " ".join(map(str, range(n)))
    p = tmp_path / "poly.vtk"
    p.write_text(
        f"# vtk DataFile Version 3.0\np\nASCII\nDATASET POLYDATA\nPOINTS {n} float\n{pts}\n"
        f"POLYGONS 1 {n + 1}\n{n} {conn}\n"
    )
    _, F = read_mesh(p)
    assert len(F) == n - 2
    np.testing.assert_array_equal(F[:, 0], 0)
    np.testing.assert_array_equal(F[:, 1], np.arange(1, n - 1))


@pytest.mark.parametrize("ext", [".ply", ".obj", ".stl", ".off", ".vtk", ".vtp"])
def test_corrupted_files_give_only_our_errors(tmp_path, ext, capfd):
    """Truncated / overwritten / cut files: a mesh, or a TubecorrError, never anything else."""
    from igl_tubecorr.errors import TubecorrError
    from igl_tubecorr.mesh import load_mesh

    V, F = tube(n_around=8, n_along=4)
    write_mesh(tmp_path / f"m{ext}", V, F)
    data = (tmp_path / f"m{ext}").read_bytes()
    rng = np.random.default_rng(7)
    n_errors = 0
    for k in range(30):
        d = bytearray(data)
        if k % 3 == 0:
            d = d[: rng.integers(0, len(d))]
        elif k % 3 == 1:
            for _ in range(5):
                d[rng.integers(0, len(d))] = rng.integers(0, 256)
        else:
            i = rng.integers(0, len(d))
            d = d[:i] + d[i + rng.integers(1, 50) :]
        (tmp_path / f"c{ext}").write_bytes(bytes(d))
        try:
            load_mesh(tmp_path / f"c{ext}")
        except TubecorrError:
            n_errors += 1
    assert n_errors > 0
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_write_rejects_bad_scalars(tmp_path):
    from igl_tubecorr.errors import OptionError

    V, F = shuffled_tube()
    with pytest.raises(OptionError, match=re.escape("vertex_scalars['s'] has 3 values; need one")):
        write_mesh(tmp_path / "m.ply", V, F, vertex_scalars={"s": [1, 2, 3]})
    with pytest.raises(OptionError, match=re.escape("vertex_scalars name 'u' clashes")):
        write_mesh(tmp_path / "m.ply", V, F, uv=V[:, :2], vertex_scalars={"u": V[:, 0]})
    assert list(tmp_path.iterdir()) == []
