"""Distortion measures, the Fig. 2 picture and the ``tubecorr parametrize`` CLI."""

import json
import math

import numpy as np
import pytest

from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.parametrization import parametrize
from igl_tubecorr.parametrization.distortion import distortion, face_jacobians, format_summary
from igl_tubecorr.parametrization.plot import iso_segments, parametrization_lines

TWO_PI = 2 * np.pi


def cylinder(n_around=24, n_along=7, radius=1.0, height=TWO_PI):
    U, F = cylinder_template(height, n_around=n_around, n_along=n_along)
    V = np.column_stack([radius * np.cos(U[:, 0]), radius * np.sin(U[:, 0]), U[:, 1]])
    return V, F, U


# -- distortion -----------------------------------------------------------------------------


def test_jacobian_of_an_affine_map_is_exact():
    """A planar strip mapped by a known linear map: J is that map in the face frames."""
    U, F = cylinder_template(TWO_PI, n_around=12, n_along=4)
    # cut open: use faces away from the seam only, mapped into the plane z = 0
    keep = U[F][:, :, 0].max(axis=1) - U[F][:, :, 0].min(axis=1) < np.pi
    F = F[keep]
    A = np.array([[2.0, 0.5], [0.0, 1.5]])
    V = np.column_stack([U, np.zeros(len(U))])
    u = U @ A.T
    u[:, 0] = np.mod(u[:, 0], TWO_PI)
    J, area = face_jacobians(V, F, u)
    # the face frame of a z = 0 face with ccw corners is the xy frame rotated by the
    # angle of its first edge: J R = A, so J J^T = A A^T
    np.testing.assert_allclose(J @ np.swapaxes(J, 1, 2), np.broadcast_to(A @ A.T, J.shape),
                               atol=1e-10)
    d = distortion(V, F, u)
    s = np.linalg.svd(A, compute_uv=False)
    np.testing.assert_allclose(d["qc_ratio"], s[0] / s[1], rtol=1e-10)
    np.testing.assert_allclose(d["log_area_ratio"], 0.0, atol=1e-10)


def test_distortion_of_the_exact_cylinder_is_small_and_grows_with_squashing():
    V, F, U = cylinder(48, 25)
    d = distortion(V, F, U)
    assert d["n_flipped"] == 0 and d["n_faces"] == len(F)
    assert 1.0 <= d["qc_mean"] < 1.01 and d["log_area_std"] < 1e-3
    # the same mesh but u1 squashed towards the start: angle and area distortion appear
    W = U.copy()
    W[:, 1] = TWO_PI * (U[:, 1] / TWO_PI) ** 2
    e = distortion(V, F, W)
    assert e["qc_p95"] > 1.5 and e["log_area_std"] > 0.3
    assert "QC mean" in format_summary(e)


def test_distortion_counts_flips():
    V, F, U = cylinder()
    W = U.copy()
    W[:, 0] = np.mod(-U[:, 0], TWO_PI)  # mirrored: every face flipped
    d = distortion(V, F, W)
    assert d["n_flipped"] == len(F)
    assert np.all(np.isnan(d["log_area_ratio"]))


# -- iso lines and the picture ----------------------------------------------------------------


def test_iso_segments_lie_on_the_level():
    X = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    S = X[:, :, 0] + 2 * X[:, :, 1]  # s = x + 2y
    seg = iso_segments(X, S, 0.5)
    assert seg.shape == (1, 2, 3)
    np.testing.assert_allclose(seg[0, :, 0] + 2 * seg[0, :, 1], 0.5, atol=1e-9)
    assert len(iso_segments(X, S, 5.0)) == 0


def test_iso_u0_lines_are_seam_aware():
    """Every iso-u0 line, also u0 = 0 on the seam, goes all along the cylinder."""
    V, F, U = cylinder(24, 7)
    rot = U.copy()
    rot[:, 0] = np.mod(U[:, 0] + 0.1, TWO_PI)  # the seam now cuts through faces
    seg0, seg1 = parametrization_lines(V, F, rot, n_u0=8, n_u1=5)
    ang = np.mod(np.arctan2(seg0[:, :, 1], seg0[:, :, 0]) + 0.1, TWO_PI)
    levels = np.round(ang / (TWO_PI / 8)) % 8
    length = np.linalg.norm(seg0[:, 1] - seg0[:, 0], axis=1)
    for k in range(8):
        assert abs(length[levels[:, 0] == k].sum() - TWO_PI) < 1e-6
    assert abs(np.linalg.norm(seg1[:, 1] - seg1[:, 0], axis=1).sum() - 5 * 24 * 2 * np.sin(
        np.pi / 24)) < 1e-6


def test_plot_writes_a_png(tmp_path):
    from igl_tubecorr.parametrization import plot_parametrization

    V, F, U = cylinder()
    out = plot_parametrization(V, F, U, tmp_path / "sub" / "p.png", title="cylinder")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["p.png"]  # no temp file left


# -- CLI ------------------------------------------------------------------------------------


def test_cli_writes_meshes_png_and_summary(tmp_path, capsys):
    from igl_tubecorr.cli.main import main
    from igl_tubecorr.mesh import read_mesh, write_mesh

    V, F, U = cylinder(20, 6)
    src = tmp_path / "tube.ply"
    write_mesh(src, V, F)
    out = tmp_path / "out"
    assert main(["parametrize", str(src), "--height", "3", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "OK   tube" in text and "QC mean" in text and "flipped 0" in text
    for ext in ("ply", "obj", "png"):
        assert (out / f"tube.{ext}").stat().st_size > 0
    rec = json.loads((out / "parametrization.json").read_text())["tube"]
    assert rec["distortion"]["n_flipped"] == 0 and rec["height"] == 3.0
    V2, F2 = read_mesh(out / "tube.ply")
    np.testing.assert_array_equal(F2, F)
    import trimesh

    ply = trimesh.load(out / "tube.ply", process=False)
    v = np.asarray(ply.metadata["_ply_raw"]["vertex"]["data"]["v"])
    np.testing.assert_allclose(v, 3.0 * U[:, 1] / TWO_PI, atol=1e-9)
    vt = [line.split()[1:] for line in (out / "tube.obj").read_text().splitlines()
          if line.startswith("vt ")]
    vt = np.array(vt, dtype=float)
    assert vt.shape == (len(V), 2) and vt.min() >= 0 and vt.max() <= 1


def test_cli_reports_failures(tmp_path, capsys):
    from igl_tubecorr.cli.main import main

    rc = main(["parametrize", str(tmp_path / "missing.ply"), "--out", str(tmp_path / "o"),
               "--no-png"])
    assert rc == 1
    assert "FAIL" in capsys.readouterr().out
    assert main(["parametrize", "x.ply", "--height", "-1", "--out", str(tmp_path)]) == 1


@pytest.mark.slow
def test_cli_progressive_on_a_colon(tmp_path, shared_data):
    from igl_tubecorr.cli.main import main

    path = shared_data / "gca-colon" / "EdinGCA_3D_00020" / "large-intestine-DSJ-SF-.vtk"
    assert main(["parametrize", str(path), "--method", "progressive", "--out",
                 str(tmp_path), "--no-png"]) == 0
    rec = json.loads((tmp_path / "parametrization.json").read_text())
    assert next(iter(rec.values()))["distortion"]["n_flipped"] == 0
    assert math.isfinite(next(iter(rec.values()))["distortion"]["qc_mean"])


def test_progressive_dispatch_follows_the_conventions():
    pytest.importorskip("igl_tubecorr.parametrization.progressive")
    V, F, U = cylinder(24, 8)
    r = 1.0 + 0.4 * U[:, 1] / TWO_PI
    V = V * np.column_stack([r, r, np.ones_like(r)])
    p = parametrize(V, F, method="progressive")
    h = parametrize(V, F, method="harmonic")
    assert p.method == "progressive" and not p.flipped().any()
    np.testing.assert_array_equal(np.sort(p.start_loop), np.sort(h.start_loop))
    np.testing.assert_allclose(p.u[p.start_loop, 1], 0.0, atol=1e-9)
    from igl_tubecorr.parametrization.harmonic import origin_vertex

    assert p.u[origin_vertex(V, F, p.start_loop), 0] == 0.0


def test_cli_output_names_are_unique():
    from igl_tubecorr.cli.parametrize import _names

    # one rule (issue 16): when two stems collide, every name carries its folder
    assert _names(["a/x.vtk", "b/x.vtk", "c/y.ply"]) == ["a_x", "b_x", "c_y"]
    names = _names(["a/x.vtk", "a/x.ply", "x.off"])
    assert len(set(names)) == 3


def test_cli_method_options(tmp_path, capsys):
    from igl_tubecorr.cli.main import main
    from igl_tubecorr.cli.parametrize import parse_options
    from igl_tubecorr.mesh import write_mesh

    assert parse_options(["a=0.5", "b=cotan", "c=3"]) == {"a": 0.5, "b": "cotan", "c": 3}
    V, F, _ = cylinder(16, 5)
    write_mesh(tmp_path / "t.ply", V, F)
    out = tmp_path / "o"
    assert main(["parametrize", str(tmp_path / "t.ply"), "--out", str(out), "--no-png",
                 "--option", "laplacian=cotan"]) == 0
    rec = json.loads((out / "parametrization.json").read_text())["t"]
    assert rec["info"]["laplacian"] == "cotan"
    capsys.readouterr()
    # fresh folders, so that the failure is the option's and not the non-empty --out
    assert main(["parametrize", str(tmp_path / "t.ply"), "--out", str(tmp_path / "o2"),
                 "--no-png", "--option", "nonsense=1"]) == 1
    assert "nonsense" in capsys.readouterr().out
    assert main(["parametrize", str(tmp_path / "t.ply"), "--out", str(tmp_path / "o3"),
                 "--no-png", "--option", "novalue"]) == 1
    assert "novalue" in capsys.readouterr().err
