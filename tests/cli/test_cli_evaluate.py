"""In-process tests of ``tubecorr evaluate`` and ``tubecorr fit``."""

import json

import numpy as np
import pytest
from support.folders import _rot, make_folder

from igl_tubecorr._io import write_npz
from igl_tubecorr.cli.main import main
from igl_tubecorr.errors import OptionError
from igl_tubecorr.evaluation._geometry import apply, to_matrix
from igl_tubecorr.mesh import read_mesh
from igl_tubecorr.mesh import write_mesh as write_ply
from igl_tubecorr.model import ShapeModel


def test_evaluate_cli_writes_report(tmp_path, capsys):
    out, *_ = make_folder(tmp_path)
    rc = main(["evaluate", str(out), "--samples", "10", "--max-modes", "1", "--seed", "3",
               "--points", "300", "--quiet"])
    assert rc == 0
    assert (out / "report.html").stat().st_size > 10000
    m = json.loads((out / "metrics.json").read_text())
    assert m["models"]["nonrigid"]["m"][0] == 1
    assert "report.html" in capsys.readouterr().out


def test_evaluate_cli_missing_folder(tmp_path, capsys):
    rc = main(["evaluate", str(tmp_path / "missing")])
    assert rc == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "not found" in err and "tubecorr evaluate: error:" in err


def test_evaluate_cli_incomplete_folder(tmp_path, capsys):
    out, *_ = make_folder(tmp_path)
    (out / "model.npz").unlink()
    assert main(["evaluate", str(out)]) == 1
    assert "model.npz not found" in capsys.readouterr().err


def test_evaluate_cli_bad_option(tmp_path, capsys):
    out, *_ = make_folder(tmp_path)
    assert main(["evaluate", str(out), "--samples", "1"]) == 1
    assert "--samples must be at least 2" in capsys.readouterr().err


def test_fit_cli_recovers_coefficients(tmp_path, capsys):
    out, U, F, X, _ = make_folder(tmp_path)
    model = ShapeModel().fit(X)
    sd = np.sqrt(model.eigenvalues_[:2])
    shape = model.reconstruct(np.array([1.0, -0.5]) * sd)
    V = apply(to_matrix(_rot(0.7, [1, 0, 1]), [5.0, 1.0, -2.0]), shape)
    mesh = tmp_path / "new.ply"
    write_ply(mesh, V, F)
    fitted = tmp_path / "fitted.ply"
    rc = main(["fit", str(out), str(mesh), "--modes", "2", "--out", str(fitted), "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    # this population's bend is a mode, so a flipped pose with the bend reversed fits as
    # well: check the fit itself, not one particular solution
    assert res["mean_distance"] < 1e-3
    Vf, _ = read_mesh(fitted)
    b = np.asarray(res["coefficients"])
    np.testing.assert_allclose(Vf, apply(np.asarray(res["pose"]), model.reconstruct(b)),
                               atol=1e-5)
    assert np.all(np.abs(res["coefficients_sd"]) < 3)


def test_fit_cli_bad_modes(tmp_path, capsys):
    out, U, F, X, _ = make_folder(tmp_path)
    mesh = tmp_path / "new.ply"
    write_ply(mesh, X[0], F)
    assert main(["fit", str(out), str(mesh), "--modes", "50"]) == 1
    assert "--modes must be in [0, 5]" in capsys.readouterr().err


def _error_line(capsys, command="evaluate"):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"tubecorr {command}: error: ")
    return err[0]


@pytest.mark.parametrize("opts, expected", [
    (["--points", "0"], "--points must be a positive integer"),
    (["--points", "-5"], "--points must be a positive integer"),
    (["--seed", "-1"], "--seed must be a non-negative integer"),
    (["--max-modes", "0"], "--max-modes must be at least 1"),
    (["--rigid", "nope.npz"], "--rigid nope.npz: not found"),
])
def test_evaluate_cli_rejects_bad_options_nothing_written(tmp_path, capsys, opts, expected):
    out, *_ = make_folder(tmp_path)
    before = sorted(p.name for p in out.iterdir())
    assert main(["evaluate", str(out), *opts, "--quiet"]) == 1
    assert expected in _error_line(capsys)
    assert sorted(p.name for p in out.iterdir()) == before


def _shrink_to_two_shapes(out):
    with np.load(out / "model.npz") as d:
        arrays = {k: d[k] for k in d.files}
    arrays["aligned"] = arrays["aligned"][:2]
    arrays["poses"] = arrays["poses"][:2]
    arrays["names"] = arrays["names"][:2]
    write_npz(out / "model.npz", **arrays)


def test_evaluate_and_fit_cli_two_shapes_one_clear_line(tmp_path, capsys):
    out, U, F, X, _ = make_folder(tmp_path)
    _shrink_to_two_shapes(out)
    assert main(["evaluate", str(out), "--quiet"]) == 1
    line = _error_line(capsys)
    assert "model of 2 shapes" in line and "at least 3" in line and "n_s" not in line
    assert not (out / "metrics.json").exists()
    mesh = tmp_path / "new.ply"
    write_ply(mesh, X[0], F)
    assert main(["fit", str(out), str(mesh)]) == 1
    line = _error_line(capsys, "fit")
    assert "model of 2 shapes" in line and "at least 3" in line


def _phantom_index(folder, kind, names):
    folder.mkdir(parents=True)
    (folder / "phantoms.json").write_text(json.dumps(
        {"kind": kind, "n": len(names), "shapes": [{"name": n} for n in names]}))


def test_evaluate_cli_refuses_phantoms_of_another_population(tmp_path, capsys):
    out, *_ = make_folder(tmp_path)
    beams = tmp_path / "beams"
    _phantom_index(beams, "beams", [f"beams_{i:03d}" for i in range(6)])
    assert main(["evaluate", str(out), "--ideal", str(beams), "--quiet"]) == 1
    line = _error_line(capsys)
    assert "6 beams phantoms" in line and "not among them" in line
    assert not (out / "metrics.json").exists()
    assert main(["evaluate", str(out), "--ideal", str(tmp_path / "nowhere"), "--quiet"]) == 1
    assert "not found" in _error_line(capsys)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["evaluate", str(out), "--ideal", str(empty), "--quiet"]) == 1
    assert "no readable phantoms.json" in _error_line(capsys)


def test_check_ideal_accepts_the_result_population(tmp_path):
    from igl_tubecorr.cli.evaluate import check_ideal, result_shapes

    out, *_ = make_folder(tmp_path)
    names = result_shapes(out)
    assert names == [f"s{i}" for i in range(len(names))]
    own = tmp_path / "own"
    _phantom_index(own, "disks", list(reversed(names)) + ["s99"])  # order and extras are fine
    check_ideal(own, out, names)
    (out / "demo.json").write_text(json.dumps({"made_by": "tubecorr demo", "kind": "beams"}))
    with pytest.raises(OptionError, match="holds disks phantoms but"):
        check_ideal(own, out, names)


@pytest.mark.parametrize("bound", ["-1", "0", "nan"])
def test_fit_cli_rejects_a_non_positive_bound(tmp_path, capsys, bound):
    out, U, F, X, _ = make_folder(tmp_path)
    mesh = tmp_path / "new.ply"
    write_ply(mesh, X[0], F)
    fitted = tmp_path / "fitted.ply"
    assert main(["fit", str(out), str(mesh), "--bound", bound, "--out", str(fitted)]) == 1
    assert "--bound must be a positive number" in _error_line(capsys, "fit")
    assert not fitted.exists()


def test_fit_cli_folder_as_mesh(tmp_path, capsys):
    out, *_ = make_folder(tmp_path)
    assert main(["fit", str(out), str(tmp_path)]) == 1
    assert "is a folder, not a mesh file" in _error_line(capsys, "fit")


def test_fit_cli_refuses_a_closed_mesh_unless_punctured(tmp_path, capsys):
    import trimesh

    out, *_ = make_folder(tmp_path)
    sphere = tmp_path / "sphere.ply"
    trimesh.creation.icosphere(2).export(str(sphere))
    fitted = tmp_path / "fitted.ply"
    assert main(["fit", str(out), str(sphere), "--out", str(fitted)]) == 1
    line = _error_line(capsys, "fit")
    assert "closed surface" in line and "puncture" in line
    assert not fitted.exists()
    # --puncture makes it a tube: it fits (badly, but it fits)
    assert main(["fit", str(out), str(sphere), "--puncture", "--modes", "1", "--json"]) == 0
    assert "mean_distance" in capsys.readouterr().out


def test_fit_cli_warns_far_from_the_model(tmp_path, capsys):
    out, U, F, X, _ = make_folder(tmp_path)
    model = ShapeModel().fit(X)
    sd = np.sqrt(model.eigenvalues_[:2])
    # mode 2, not mode 1: mode 1 (the bend) fits a flipped pose as well at large values
    mesh = tmp_path / "far.ply"
    write_ply(mesh, model.reconstruct(np.array([0.0, 6.0]) * sd), F)
    assert main(["fit", str(out), str(mesh), "--modes", "2"]) == 0
    captured = capsys.readouterr()
    assert "the mesh is far from the model: mode 2: +" in captured.err
    assert "mode 1" not in captured.err
    near = tmp_path / "near.ply"
    write_ply(near, model.reconstruct(np.array([0.0, 0.5]) * sd), F)
    assert main(["fit", str(out), str(near), "--modes", "2"]) == 0
    assert "far from the model" not in capsys.readouterr().err


def test_far_from_model_warning_lists_only_far_modes():
    from igl_tubecorr.cli.fit import far_from_model_warning

    assert far_from_model_warning([0.1, -2.9, 2.99]) is None
    w = far_from_model_warning([0.1, -3.5, 4.0])
    assert "mode 2: -3.50 sd" in w and "mode 3: +4.00 sd" in w and "mode 1" not in w


def test_fit_cli_refuses_a_non_tube_aorta(tmp_path, capsys, shared_data):
    """The marching-cubes aorta (genus 13) is refused by load_mesh's validation."""
    path = shared_data / "totalsegmentator-aorta" / "aorta_mc.ply"
    if not path.is_file():
        pytest.skip("shared aorta mesh not available")
    out, *_ = make_folder(tmp_path)
    fitted = tmp_path / "fitted.ply"
    assert main(["fit", str(out), str(path), "--out", str(fitted)]) == 1
    line = _error_line(capsys, "fit")
    assert "genus" in line or "tube" in line
    assert not fitted.exists()
