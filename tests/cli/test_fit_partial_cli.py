"""``tubecorr fit --partial`` in-process (issue 26)."""

import json

import numpy as np
import pytest

from igl_tubecorr._io import write_json, write_npz
from igl_tubecorr.cli.main import main
from igl_tubecorr.evaluation.partial import crop_mesh
from igl_tubecorr.mesh import read_mesh, write_mesh


@pytest.fixture(scope="module")
def run_and_crop(tmp_path_factory, partial_bones):
    """A result folder holding the bone model, and a crop of the held-out bone's head."""
    tmp = tmp_path_factory.mktemp("partial_cli")
    model, faces = partial_bones.model, partial_bones.faces
    out = tmp / "run"
    aligned = model.reconstruct(model.scores_)
    write_npz(out / "model.npz", mean=model.mean_, modes=model.modes_,
              variances=model.variances_, aligned=aligned,
              poses=np.broadcast_to(np.eye(4), (len(aligned), 4, 4)).copy(),
              template_u=np.zeros((len(model.mean_), 2)), faces=faces,
              height=np.float64(2 * np.pi), names=np.array([f"s{i}" for i in range(6)]))
    write_json(out / "correspondence.json", {"closed": True})
    V, F, zf = partial_bones.held_out_surface()
    Vc, Fc = crop_mesh(V, F, zf > 0.4)
    mesh = tmp / "head_crop.ply"
    write_mesh(mesh, Vc, Fc)
    return out, mesh, tmp


def _err_lines(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    return [ln for ln in err if ln.startswith("tubecorr fit: error:")], err


def test_partial_writes_the_completion(run_and_crop, partial_bones, capsys):
    out, mesh, tmp = run_and_crop
    dest = tmp / "completed"
    rc = main(["fit", str(out), str(mesh), "--partial", "--out", str(dest), "--json", "--quiet"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["residual_rms"] > 0 and res["residual_p95"] >= res["residual_rms"] * 0.5
    assert 0 < res["observed_fraction"] < 1
    assert res["sd_missing_median"] > res["sd_observed_median"]
    for name in ("completed.vtp", "completed.ply", "partial.json", "partial.png"):
        assert (dest / name).is_file()
    V, F = read_mesh(dest / "completed.ply")
    assert V.shape == (len(partial_bones.model.mean_), 3)
    assert json.loads((dest / "partial.json").read_text())["units"]


def test_partial_sigma_and_scale_recorded(run_and_crop, capsys):
    out, mesh, _ = run_and_crop
    assert main(["fit", str(out), str(mesh), "--partial", "--sigma", "0.2", "--scale",
                 "--json", "--quiet"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["sigma"] == pytest.approx(0.2) and res["sigma_estimated"] is False
    # the model's first mode is the bones' size, so a scale is only loosely determined
    assert 0.5 <= res["scale"] <= 2.0 and res["scale"] != 1.0
    assert res["sd_missing_median"] > res["sd_observed_median"]


def test_a_crop_without_partial_is_one_line_suggesting_it(run_and_crop, capsys):
    out, mesh, tmp = run_and_crop
    fitted = tmp / "fitted.ply"
    assert main(["fit", str(out), str(mesh), "--out", str(fitted)]) == 1
    errors, err = _err_lines(capsys)
    assert len(err) == 1 and len(errors) == 1
    assert "--partial" in errors[0]
    assert not fitted.exists()


@pytest.mark.parametrize("extra, expected", [
    (["--sigma", "0.5"], "apply to --partial fits only"),
    (["--partial", "--sigma", "-1"], "--sigma must be a positive length"),
    (["--partial", "--bound", "3"], "--bound does not apply to --partial"),
])
def test_partial_option_errors_are_one_line(run_and_crop, capsys, extra, expected):
    out, mesh, _ = run_and_crop
    assert main(["fit", str(out), str(mesh), *extra]) == 1
    errors, err = _err_lines(capsys)
    assert len(err) == 1 and expected in errors[0]


def test_partial_out_that_is_a_file_is_refused(run_and_crop, capsys):
    out, mesh, tmp = run_and_crop
    f = tmp / "a_file.txt"
    f.write_text("keep me")
    assert main(["fit", str(out), str(mesh), "--partial", "--out", str(f)]) == 1
    errors, _ = _err_lines(capsys)
    assert "is a file" in errors[0]
    assert f.read_text() == "keep me"
