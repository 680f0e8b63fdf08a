"""In-process tests of ``tubecorr evaluate`` and ``tubecorr fit``."""

import json

import numpy as np
from test_evaluation_report import _rot, make_folder

from igl_tubecorr.cli.main import main
from igl_tubecorr.evaluation._geometry import apply, to_matrix
from igl_tubecorr.evaluation.export import write_ply
from igl_tubecorr.evaluation.folder import read_mesh_file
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
    Vf, _ = read_mesh_file(fitted)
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
