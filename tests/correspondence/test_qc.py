"""Per-shape quality control: figures in correspondence.json, one warning line per suspect shape.

Every case is a mesh generated here: a Y-shaped closed tube (branch), a
duplicate, a 1000x outlier, a shape with extreme map distortion, and a bad
file for --skip-invalid.
"""

from __future__ import annotations

import json
import logging
import re

import numpy as np
import pytest
from support.pipeline import FAST, bumpy_tube, posed_copies
from support.shapes import y_tube

from igl_tubecorr.cli.main import main
from igl_tubecorr.correspondence import qc
from igl_tubecorr.correspondence.pipeline import correspond
from igl_tubecorr.errors import MeshError
from igl_tubecorr.mesh import load_mesh, write_mesh
from igl_tubecorr.mesh._testing import bent, closed_tube, s_shape, tube
from igl_tubecorr.parametrization import parametrize

QUICK = dict(FAST, levels=0)


def varied_population(n, *, seed=0):
    """Tubes whose bulge sits at 0.2, 0.3, ... of their length, in random poses.

    (Not symmetric about the middle: a bulge at 0.25 and one at 0.75 are the
    same shape with its ends swapped, which QC rightly calls a duplicate.)
    """
    rng = np.random.default_rng(seed)
    return [posed_copies(*bumpy_tube(bump_at=0.2 + 0.1 * i), 1,
                         seed=int(rng.integers(1 << 30)))[0][0] for i in range(n)]


def _qc(V, F, **kw):
    V, F = load_mesh((V, F), puncture=True)
    p = parametrize(V, F)
    return qc.shape_qc(V, F, p.u, height=p.height, warn=False, **kw)


# ------------------------------------------------------------- per shape
def test_y_tube_is_branching_and_distorted():
    q = _qc(*y_tube(), name="Y")
    assert q["branch"] is not None and q["branch"]["ratio"] > qc.BRANCH_RATIO
    # the third tip is the arm that was not punctured: far up (z > 2) in the Y
    assert q["branch"]["point"][2] > 2.0
    assert q["log_area_p95"] > qc.LOG_AREA_P95_MAX
    assert q["flags"] == ["branch", "distortion"]
    assert any(w.startswith("Y: branching shape: a third tip at") for w in q["warnings"])
    assert any("--remesh (slivers) or --method progressive" in w for w in q["warnings"])


@pytest.mark.parametrize("make", [
    lambda: tube(n_around=24, n_along=30),
    lambda: tube(n_around=24, n_along=60, curve=bent(8.0, 3.0)),  # a U: 170 degrees
    lambda: closed_tube(n_along=60, curve=s_shape(8.0, 1.5)),
])
def test_tubes_are_not_flagged(make):
    q = _qc(*make())
    assert q["branch"] is None and q["flags"] == [] and q["warnings"] == []
    assert q["log_area_p95"] < 1.5 and q["qc_p95"] < 3


def test_branch_tips_prominence_is_the_branch_length():
    """A straight tube with a closed side branch of length L: prominence ~ L."""
    from support.shapes import _segment_sdf, implicit_mesh

    def sdf(P):
        return np.minimum(_segment_sdf(P, (0, 0, -4), (0, 0, 4), 0.5),
                          _segment_sdf(P, (0, 0, 0), (3, 0, 0), 0.4))

    V, F = implicit_mesh(sdf, (-0.8, -0.8, -4.8), (3.8, 0.8, 4.8), 0.1)
    # open the trunk by cutting its rounded ends off with planes
    from igl_tubecorr.mesh._topology import remove_unreferenced

    V, F, _ = remove_unreferenced(V, F[np.all(np.abs(V[F][:, :, 2]) < 3.8, axis=1)])
    V, F = load_mesh((V, F))
    p = parametrize(V, F)
    start, end = qc._loops(p.u, p.height)
    tips = qc.branch_tips(V, F, start, end)
    # the branch sticks out 2.9 from the trunk; its prominence is measured from the saddle
    assert tips and 2.0 < tips[0]["prominence"] < 3.5
    assert tips[0]["point"][0] > 3.0  # at the branch's tip
    assert len(tips) == 1 or tips[1]["prominence"] < 0.05 * tips[0]["prominence"]


def test_fit_errors_are_measured():
    V, F = load_mesh(tube(n_around=24, n_along=30))
    from igl_tubecorr.bspline import CylinderGrid, fit_mesh

    p = parametrize(V, F)
    surf, _ = fit_mesh(V, F, p.u, CylinderGrid(8, 5, p.height))
    q = qc.shape_qc(V, F, p.u, height=p.height, surface=surf, warn=False)
    r = np.linalg.norm(surf.evaluate(p.u) - V, axis=1)
    assert q["fit_max"] == pytest.approx(r.max())
    assert 0 < q["fit_rms"] <= q["fit_max"]


# ------------------------------------------------------------- population
def test_robust_z_and_size_outliers():
    z = qc.robust_z([1.0, 1.1, 0.9, 1.05, 0.95, 5.0])
    assert z[-1] > qc.OUTLIER_Z and np.all(np.abs(z[:-1]) < 1.5)
    assert qc.size_outliers([1, 1.2, 0.9, 1000.0]) == [(3, pytest.approx(1000 / 1.1))]
    assert qc.units_hint(1000.0) == " (a factor 1000: mm vs m?)"


@pytest.fixture(scope="module")
def flagged_run(tmp_path_factory):
    """4 varied tubes, one given twice, one scaled 1000x, and a bad file; --skip-invalid."""
    out = tmp_path_factory.mktemp("qc") / "run"
    folder = out.parent
    meshes = varied_population(4, seed=3)
    paths = []
    for k, (V, F) in enumerate(meshes):
        paths.append(folder / f"t{k}.ply")
        write_mesh(paths[-1], V, F)
    paths.append(folder / "t0_again.ply")
    write_mesh(paths[-1], *meshes[0])
    paths.append(folder / "huge.ply")
    write_mesh(paths[-1], 1000.0 * meshes[1][0], meshes[1][1])
    bad = folder / "bad.ply"
    bad.write_text("ply\nformat ascii 1.0\nelement vertex 3\nend_header\n")
    paths.append(bad)
    code = main(["correspond", *map(str, paths), "--out", str(out), "--levels", "0",
                 "--landmarks", "400", "--template", "16", "--skip-invalid"])
    return code, out, paths


def test_skip_invalid_goes_on_and_records(flagged_run, capsys):
    code, out, paths = flagged_run
    assert code == 0
    info = json.loads((out / "correspondence.json").read_text())
    assert [s["name"] for s in info["skipped"]] == ["bad"]
    assert "bad.ply" in info["skipped"][0]["input"] and info["skipped"][0]["reason"]
    assert info["names"] == ["t0", "t1", "t2", "t3", "t0_again", "huge"]
    assert set(info["qc"]) == set(info["names"])


def test_qc_flags_in_correspondence_json(flagged_run):
    _, out, _ = flagged_run
    q = json.loads((out / "correspondence.json").read_text())["qc"]
    assert "duplicate" in q["t0_again"]["flags"]
    assert "size" in q["huge"]["flags"] and "outlier" in q["huge"]["flags"]
    assert q["huge"]["size"] / q["t1"]["size"] == pytest.approx(1000, rel=1e-6)
    for name in ("t1", "t2", "t3"):
        assert q[name]["flags"] == [], (name, q[name]["warnings"])
        for key in ("log_area_p95", "qc_p95", "fit_rms", "fit_max", "residual", "residual_z"):
            assert np.isfinite(q[name][key])
        assert q[name]["ends"]["start"] and "swapped" in q[name]["ends"]
    assert "1000" in " ".join(q["huge"]["warnings"]) and "mm vs m" in " ".join(
        q["huge"]["warnings"])


def test_default_refuses_with_one_line_per_bad_file(tmp_path, capsys):
    meshes = varied_population(2, seed=1)
    paths = []
    for k, (V, F) in enumerate(meshes):
        paths.append(tmp_path / f"t{k}.ply")
        write_mesh(paths[-1], V, F)
    for k in range(2):
        paths.append(tmp_path / f"bad{k}.ply")
        paths[-1].write_text("ply\nformat ascii 1.0\nend_header\n")
    out = tmp_path / "run"
    code = main(["correspond", *map(str, paths), "--out", str(out), "--levels", "0"])
    err = capsys.readouterr().err
    assert code == 1 and not out.exists()
    lines = err.strip().splitlines()
    assert lines[0].startswith("tubecorr correspond: error: 2 of 4 inputs cannot be used")
    assert len(lines) == 3
    assert lines[1].startswith(f"  {paths[2]}: ") and lines[2].startswith(f"  {paths[3]}: ")


def test_skip_invalid_needs_two_good_shapes(tmp_path):
    V, F = tube()
    bad = (np.vstack([V, np.full((1, 3), np.nan)]), F)
    with pytest.raises(MeshError, match=re.escape("only 1 of 3 inputs can be used (2 skipped)")):
        correspond([(V, F), bad, bad], skip_invalid=True, **QUICK)


def test_warnings_are_logged_one_line_each(caplog):
    meshes = varied_population(3, seed=5)
    with caplog.at_level(logging.WARNING, logger="igl_tubecorr"):
        res = correspond([meshes[0], meshes[1], meshes[2], meshes[0]], **QUICK)
    dup = [r.getMessage() for r in caplog.records if "duplicate" in r.getMessage()]
    assert len(dup) == 1 and "\n" not in dup[0]
    assert dup[0].startswith("shape_003: duplicate: it is near-identical to shape_000")
    assert res.info["qc"]["shape_003"]["flags"] == ["duplicate"]


# ------------------------------------------------------------- tubecorr check
def test_check_prints_quality_and_warns(tmp_path, capsys, caplog):
    V, F = tube(n_around=24, n_along=20)
    files = {"a.ply": (V, F), "a_copy.ply": (V @ np.diag([1, -1, -1]) + 5.0, F),
             "b.ply": tube(n_around=24, n_along=20, radius=1.2), "mm.ply": (1000.0 * V, F),
             "y.ply": y_tube()}
    for name, (Vk, Fk) in files.items():
        write_mesh(tmp_path / name, Vk, Fk)
    with caplog.at_level(logging.WARNING, logger="igl_tubecorr"):
        code = main(["check", "--puncture", *(str(tmp_path / n) for n in files)])
    out, err = capsys.readouterr()
    assert code == 0  # warnings are never failures
    lines = out.splitlines()
    assert len(lines) == 2 * len(files)
    for k in range(len(files)):
        assert lines[2 * k].startswith("OK   ")
        assert lines[2 * k + 1].startswith("     qc: map distortion: area log p95 ")
        assert "B-spline fit rms" in lines[2 * k + 1] and " ends (" in lines[2 * k + 1]
    assert lines[-1].endswith("[branch,distortion]")
    # (the CLI's logging handler prints them on stderr; under pytest its capture takes them)
    warn = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert all("\n" not in w for w in warn)
    assert any("y.ply: branching shape: a third tip at" in w for w in warn)
    assert any("y.ply: extreme map distortion" in w and "--remesh" in w for w in warn)
    assert any("a_copy.ply: duplicate: the same shape as" in w for w in warn)
    assert any(re.search(r"mm\.ply: its size [\d.]+ is [\d.]+ times the median .*mm vs m", w)
               for w in warn)
    assert not any(w.startswith(str(tmp_path / "b.ply")) for w in warn)
    assert not any(w.startswith(str(tmp_path / "a.ply")) for w in warn)


def test_check_no_qc(tmp_path, capsys):
    p = tmp_path / "y.ply"
    write_mesh(p, *y_tube())
    assert main(["check", "--puncture", "--no-qc", str(p)]) == 0
    out, err = capsys.readouterr()
    assert len(out.splitlines()) == 1 and err == ""


# ------------------------------------------------------------- real meshes
def test_real_cords_and_aorta_have_quality_figures_and_no_flags(shared_data, capsys, caplog):
    files = [shared_data / "sct-spinalcord" / "t1w_cord.ply",
             shared_data / "sct-spinalcord" / "t2_cord.ply",
             shared_data / "totalsegmentator-aorta" / "aorta_mc_s1.ply"]
    with caplog.at_level(logging.WARNING, logger="igl_tubecorr"):
        assert main(["check", "--puncture", *map(str, files)]) == 0
    lines = capsys.readouterr().out.splitlines()
    qc_lines = [ln for ln in lines if ln.startswith("     qc: ")]
    assert len(qc_lines) == 3
    for ln in qc_lines:
        area, angle = (float(x) for x in re.search(
            r"area log p95 ([\d.]+), angle p95 ([\d.]+)", ln).groups())
        assert area < qc.LOG_AREA_P95_MAX and angle < qc.QC_P95_MAX
        assert not ln.endswith("]")  # no flags
    warn = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert not any("branching" in w or "distortion" in w for w in warn)


@pytest.mark.slow
def test_real_aorta_with_handles_is_fixed(shared_data):
    """TotalSegmentator's raw marching cubes: 3 components, the main one genus 13."""
    from igl_tubecorr.mesh import load_mesh_report

    V, F, report = load_mesh_report(shared_data / "totalsegmentator-aorta" / "aorta_mc.ply",
                                    largest_component=True, fix_topology=True, puncture=True)
    fix = report.repairs["fix_topology"]
    assert fix["genus_before"] == 13 and fix["handles_removed"] == 13
    assert fix["hausdorff_fraction"] < 0.05
    assert report.n_boundary_loops == 2
