"""The numpy reader of binary PLY files (read_mesh's path for large meshes) against trimesh's."""

import numpy as np
import pytest

from igl_tubecorr.errors import MeshFileError
from igl_tubecorr.mesh import io as mesh_io
from igl_tubecorr.mesh import read_mesh
from igl_tubecorr.mesh._testing import tube


def _tube():
    V, F = tube(n_around=8, n_along=5)
    rng = np.random.default_rng(3)
    return V + 1e-3 * rng.standard_normal(V.shape), F[rng.permutation(len(F))]


def _write(path, V, F, *, order="<", vprops=(("x", "f8"), ("y", "f8"), ("z", "f8")),
           extra_v=(), count="u1", index="i4", face_extra=(), counts=None, trailing=b""):
    """A binary PLY written by hand: ``extra_v`` / ``face_extra`` as (name, type code) with
    PLY type names from ``mesh_io._PLY_TYPES``."""
    names = {v: k for k, v in mesh_io._PLY_TYPES.items() if not k[-1].isdigit()}
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    head = ["ply", f"format {fmt} 1.0", "comment by hand", f"element vertex {len(V)}"]
    head += [f"property {names[t]} {n}" for n, t in (*vprops, *extra_v)]
    head += [f"element face {len(F)}", f"property list {names[count]} {names[index]} "
             "vertex_indices"]
    head += [f"property {names[t]} {n}" for n, t in face_extra]
    head.append("end_header")
    vdt = np.dtype([(n, order + t) for n, t in (*vprops, *extra_v)])
    vert = np.zeros(len(V), dtype=vdt)
    for j, c in enumerate("xyz"):
        vert[c] = V[:, j]
    rows = []
    for k, f in enumerate(F):
        c = 3 if counts is None else counts[k]
        ids = list(f) + [f[0]] * (c - 3)
        rows.append(np.array([c], dtype=order + count).tobytes()
                    + np.array(ids, dtype=order + index).tobytes()
                    + b"".join(np.array([k], dtype=order + t).tobytes() for _, t in face_extra))
    path.write_bytes(("\n".join(head) + "\n").encode() + vert.tobytes() + b"".join(rows)
                     + trailing)
    return path


@pytest.mark.parametrize("kw", [
    {},
    {"order": ">"},
    {"vprops": (("z", "f4"), ("x", "f4"), ("y", "f4")), "extra_v": (("nx", "f4"),)},
    {"extra_v": (("red", "u1"), ("quality", "f8")), "count": "u4", "index": "u4"},
    {"face_extra": (("flags", "i2"),)},
], ids=["le", "be", "float-order", "extras", "face-props"])
def test_binary_reader_matches_trimesh(tmp_path, kw):
    V, F = _tube()
    if "vprops" in kw:
        V = V.astype(np.float32).astype(np.float64)
    p = _write(tmp_path / "m.ply", V, F, **kw)
    got = mesh_io._read_ply_binary(p)
    assert got is not None
    ref = mesh_io._read_trimesh(p)
    np.testing.assert_array_equal(got[0], ref[0])
    np.testing.assert_array_equal(got[1], ref[1])
    np.testing.assert_array_equal(got[0], V)
    np.testing.assert_array_equal(got[1], F)
    V2, F2 = read_mesh(p)
    assert V2.dtype == np.float64 and F2.dtype == np.int64 and F2.flags.c_contiguous


def test_polygons_and_ascii_go_to_trimesh(tmp_path):
    V, F = _tube()
    p = _write(tmp_path / "q.ply", V, F, counts=[4] * len(F))  # quads (a repeated corner)
    assert mesh_io._read_ply_binary(p) is None
    V2, F2 = read_mesh(p)  # trimesh splits each quad in two
    assert len(F2) == 2 * len(F)
    a = tmp_path / "a.ply"
    a.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                 "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
                 "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    assert mesh_io._read_ply_binary(a) is None
    assert read_mesh(a)[1].tolist() == [[0, 1, 2]]


@pytest.mark.parametrize("cut", [-40, 1])
def test_truncated_or_padded_binary_ply_is_a_mesh_file_error(tmp_path, cut):
    V, F = _tube()
    p = _write(tmp_path / "t.ply", V, F, trailing=b"\n" if cut > 0 else b"")
    if cut < 0:
        p.write_bytes(p.read_bytes()[:cut])
    assert mesh_io._read_ply_binary(p) is None
    with pytest.raises(MeshFileError, match="could not read"):
        read_mesh(p)


def test_out_of_range_index_is_reported(tmp_path):
    V, F = _tube()
    F = F.copy()
    F[2, 1] = len(V) + 5
    p = _write(tmp_path / "o.ply", V, F)
    with pytest.raises(Exception, match="index|range"):
        read_mesh(p)
