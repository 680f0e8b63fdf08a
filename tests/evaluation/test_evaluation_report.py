"""Tests of the result-folder evaluation: metrics.json, PNGs, report.html, exports."""

import base64
import json
import re

import numpy as np
import pytest
from support.folders import _population, _rot, make_folder

from igl_tubecorr._io import write_npz
from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.errors import ResultFolderError
from igl_tubecorr.evaluation import (
    evaluate_folder,
    export_model,
    ideal_correspondence,
    mdl_per_stage,
    plot_measures,
    plot_modes,
    write_report,
)
from igl_tubecorr.evaluation._geometry import apply, to_matrix
from igl_tubecorr.evaluation.folder import load_result
from igl_tubecorr.mesh import read_mesh
from igl_tubecorr.mesh import write_mesh as write_ply
from igl_tubecorr.model import ShapeModel

H = 2 * np.pi


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("eval")
    out, U, F, X, poses = make_folder(tmp)
    # the "ideal" here: the same points, given in the input frame
    ideal = np.stack([apply(P, x) for P, x in zip(poses, X, strict=True)])
    # an extra "rigid" correspondence: shifted along the tube (a worse correspondence)
    Xr = X.copy()
    Xr[1::2, :, 2] = np.roll(X[1::2, :, 2].reshape(len(X[1::2]), 16, 7), 1, axis=2).reshape(
        len(X[1::2]), -1)
    metrics = evaluate_folder(out, ideal=ideal, rigid=(Xr, poses), n_samples=20,
                              n_points=400, max_modes=2, mode_pictures=2)
    return out, metrics


def test_metrics_json_written_with_every_measure(evaluated):
    out, metrics = evaluated
    on_disk = json.loads((out / "metrics.json").read_text())
    assert set(on_disk["models"]) == {"ideal", "rigid", "nonrigid"}
    for r in on_disk["models"].values():
        assert r["m"][:2] == [1, 2]
        for k in ("compactness", "reconstruction", "generalization", "specificity"):
            assert len(r[k]["value"]) == len(r[k]["se"]) == len(r["m"])
    assert [row["stage"] for row in on_disk["mdl"]] == ["initial", "rigid", "level_1"]
    assert on_disk["mdl"][2]["mdl"] == 7.125


def test_ideal_matches_exact_correspondence(evaluated):
    _, metrics = evaluated
    ideal, non = metrics["models"]["ideal"], metrics["models"]["nonrigid"]
    # the ideal points are the same shapes: same model after Procrustes (up to alignment)
    assert ideal["total_variance"] <= non["total_variance"] * (1 + 1e-9)
    assert ideal["reconstruction"]["value"][-1] < 1e-3


def test_pngs_written_and_not_empty(evaluated):
    out, metrics = evaluated
    for name in ("measures.png", "modes_nonrigid.png", "modes_rigid.png", "modes_ideal.png",
                 "spectrum_nonrigid.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_report_is_self_contained(evaluated):
    out, _ = evaluated
    text = (out / "report.html").read_text()
    imgs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(imgs) >= 4
    assert base64.b64decode(imgs[0])[:4] == b"\x89PNG"
    # no external resources
    assert not re.search(r'(src|href)="(https?:)?//', text)
    # the only scripts are inline (the mode explorer): none is loaded from anywhere
    assert not re.search(r"<script[^>]*\bsrc=", text)
    # the MDL table
    assert "level_1" in text and "7.125" in text
    assert "Description length per stage" in text


def test_exports(evaluated):
    out, _ = evaluated
    V, F = read_mesh(out / "model" / "mean.ply")
    assert V.shape == (16 * 7, 3)
    V3, F3 = read_mesh(out / "model" / "mode1_+3sd.ply")
    np.testing.assert_array_equal(F3, F)
    model = ShapeModel().fit(np.load(out / "model.npz")["aligned"])
    np.testing.assert_allclose(V3 - V, 3 * np.sqrt(model.eigenvalues_[0]) * model.modes_[0],
                               atol=1e-5)
    rows = (out / "model" / "scores.csv").read_text().splitlines()
    assert rows[0].startswith("name,mode1_sd") and len(rows) == 7
    z = np.array([float(r.split(",")[1]) for r in rows[1:]])
    # standardized scores of the training shapes have unit sample variance
    assert abs(np.var(z, ddof=1) - 1) < 1e-6
    spec = (out / "model" / "eigenvalues.csv").read_text().splitlines()
    assert spec[0] == "mode,eigenvalue,variance_per_landmark,fraction,cumulative"
    assert abs(float(spec[-1].split(",")[-1]) - 1) < 1e-6


def test_load_result_errors(tmp_path):
    with pytest.raises(ResultFolderError, match="not found"):
        load_result(tmp_path / "nothing")
    out, *_ = make_folder(tmp_path)
    (out / "inputs" / "s3.ply").unlink()
    with pytest.raises(ResultFolderError, match="s3.ply not found"):
        load_result(out)
    (out / "model.npz").unlink()
    with pytest.raises(ResultFolderError, match="model.npz not found"):
        load_result(out)


def test_write_report_without_json(tmp_path):
    out, *_ = make_folder(tmp_path, with_json=False)
    p = write_report(out, n_samples=10, n_points=300, max_modes=1, export=False,
                     mode_pictures=1)
    assert p.is_file() and "no MDL per stage" in p.read_text()
    assert not (out / "model").exists()


def test_mdl_per_stage_formats():
    assert mdl_per_stage({"mdl": {"rigid": 3.0}}) == [{"stage": "rigid", "mdl": 3.0}]
    rows = mdl_per_stage({"stages": [{"name": "rigid", "mdl": 2.0, "iterations": 5}]})
    assert rows == [{"stage": "rigid", "mdl": 2.0, "iterations": 5}]
    assert mdl_per_stage({}) == []


def test_ideal_correspondence_maps_meshes_along():
    U, F, X = _population()
    P = [to_matrix(_rot(0.2 * i, [0, 1, 1]), [3.0 * i, 0, 1]) for i in range(len(X))]
    posed = np.stack([apply(p, x) for p, x in zip(P, X, strict=True)])
    aligned, meshes = ideal_correspondence(posed, [(x, F) for x in posed],
                                           reference=X.mean(axis=0))
    for a, (V, _) in zip(aligned, meshes, strict=True):
        np.testing.assert_allclose(V, a, atol=1e-9)


def test_plots_direct(tmp_path):
    U, F, X = _population()
    m = ShapeModel().fit(X)
    p = plot_modes(m.mean_, m.modes_, m.eigenvalues_, F, tmp_path / "m.png", n_modes=2)
    assert p.stat().st_size > 5000
    res = {"nonrigid": {"m": [1, 2], "modes_99": 2,
                        **{k: {"value": [2.0, 1.0], "se": [0.1, 0.1]}
                           for k in ("compactness", "reconstruction", "generalization",
                                     "specificity")}}}
    assert plot_measures(res, tmp_path / "x.png").stat().st_size > 5000


def test_export_model_from_folder(tmp_path):
    out, *_ = make_folder(tmp_path)
    written = export_model(out, modes=1, sds=(-1.0, 1.0))
    names = sorted(p.name for p in written)
    assert names == ["eigenvalues.csv", "mean.ply", "mode1_+1sd.ply", "mode1_-1sd.ply",
                     "scores.csv"]


def test_phantoms_beside_the_result_give_the_ideal(tmp_path):
    """A folder whose correspondence *is* the phantoms' ideal one, with the phantoms saved
    in OUT/phantoms (as the demo does): the ideal model is found and equals it."""
    from igl_tubecorr.evaluation._geometry import generalized_procrustes, invert
    from igl_tubecorr.phantoms import make_population

    pop = make_population("beams", 4, seed=1, n_vertices=500)
    U, F = cylinder_template(H, n_around=16, n_along=9)
    P = pop.ideal_landmarks(U, height=H)
    X, T = generalized_procrustes(P)
    out = tmp_path / "run"
    names = [f"b{i}" for i in range(len(X))]
    for n, (V, Fm) in zip(names, pop.meshes, strict=True):
        write_ply(out / "inputs" / f"{n}.ply", V, Fm)
    write_npz(out / "model.npz", aligned=X, poses=np.stack([invert(t) for t in T]),
              template_u=U, faces=F, height=np.float64(H), names=np.array(names))
    pop.save(out / "phantoms")
    metrics = evaluate_folder(out, n_samples=10, n_points=300, max_modes=1, export=False,
                              mode_pictures=1)
    ideal, non = metrics["models"]["ideal"], metrics["models"]["nonrigid"]
    np.testing.assert_allclose(ideal["variances"], non["variances"], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(ideal["reconstruction"]["value"],
                               non["reconstruction"]["value"], rtol=1e-3)


@pytest.mark.slow
def test_pipeline_folder_end_to_end(tmp_path):
    """correspond -> evaluate_folder: the rigid stage is rebuilt from the checkpoints and
    the ideal from the saved phantoms; three models in one figure."""
    from igl_tubecorr.correspondence import correspond
    from igl_tubecorr.phantoms import make_population

    pop = make_population("disks", 5, seed=0, n_vertices=800)
    out = tmp_path / "run"
    correspond(pop.meshes, names=pop.names, levels=1, n_landmarks=300, out=out)
    pop.save(out / "phantoms")
    metrics = evaluate_folder(out, n_samples=20, n_points=500, mode_pictures=1)
    assert set(metrics["models"]) == {"ideal", "rigid", "nonrigid"}
    assert [r["stage"] for r in metrics["mdl"]][:2] == ["initial", "rigid"]
    text = (out / "report.html").read_text()
    assert text.count("data:image/png;base64,") >= 7
