"""The report for people (issue 16): units, directions and verdicts, convergence warnings,
the per-shape table, pictures; ``jobs`` that do not change the metrics."""

import base64
import json
import re
import shutil

import numpy as np
import pytest
from support.folders import _population, make_folder

from igl_tubecorr._io import write_npz
from igl_tubecorr.cli.main import main
from igl_tubecorr.evaluation import evaluate_correspondence, evaluate_folder
from igl_tubecorr.evaluation.plots import live_modes, plot_modes, point_sd
from igl_tubecorr.evaluation.report import (
    convergence_records,
    shape_table,
    units_of,
    verdicts,
)
from igl_tubecorr.mesh import write_mesh
from igl_tubecorr.model import ShapeModel

LEVELS = [
    {"level": 1, "iterations": 400, "evaluations": 413, "mdl_before": 22.0, "mdl_after": 19.8,
     "message": "STOP: TOTAL NO. OF ITERATIONS REACHED LIMIT"},
    {"level": 2, "iterations": 37, "evaluations": 40, "mdl_before": 19.8, "mdl_after": 19.1,
     "message": "CONVERGENCE: REL_REDUCTION_OF_F_<=_FACTR*EPSMCH"},
]


def _record(out, **extra):
    info = json.loads((out / "correspondence.json").read_text())
    info.update(extra)
    (out / "correspondence.json").write_text(json.dumps(info))


# ------------------------------------------------------------------ jobs ---

def test_jobs_do_not_change_the_measures():
    U, F, X = _population(n=6)
    meshes = [(x, F) for x in X]
    kw = dict(n_samples=12, n_points=300, max_modes=2, rng=4)
    one = evaluate_correspondence(X, F, meshes, jobs=1, **kw)
    two = evaluate_correspondence(X, F, meshes, jobs=2, **kw)
    for meas in ("compactness", "reconstruction", "generalization", "specificity"):
        assert one[meas] == two[meas], meas  # exactly, not approximately
    assert one["per_shape"] == two["per_shape"]
    assert two["options"]["jobs"] == 2


def test_evaluate_cli_jobs_2_equals_jobs_1(tmp_path, capsys):
    out, *_ = make_folder(tmp_path)
    out2 = tmp_path / "run2"
    shutil.copytree(out, out2)
    common = ["--samples", "10", "--points", "300", "--max-modes", "2", "--quiet"]
    assert main(["evaluate", str(out), "--jobs", "1", *common]) == 0
    assert main(["evaluate", str(out2), "--jobs", "2", *common]) == 0
    capsys.readouterr()
    m1 = json.loads((out / "metrics.json").read_text())["models"]
    m2 = json.loads((out2 / "metrics.json").read_text())["models"]
    for name in m1:
        for meas in ("compactness", "reconstruction", "generalization", "specificity"):
            assert m1[name][meas] == m2[name][meas]
        assert m1[name]["per_shape"] == m2[name]["per_shape"]


def test_jobs_must_be_positive(tmp_path, capsys):
    out, *_ = make_folder(tmp_path)
    assert main(["evaluate", str(out), "--jobs", "0"]) == 1
    assert "--jobs must be at least 1" in capsys.readouterr().err


# ------------------------------------------------------- reading the run ---

def test_units_from_the_run():
    assert units_of({"options": {"units": "mm"}}) == "mm"
    assert units_of({"options": {}}) == "mesh units"
    assert units_of({}) == "mesh units"
    assert units_of({"options": {"units": None}}) == "mesh units"


def test_convergence_records_flag_the_iteration_cap():
    info = {"stages": {"rigid": {"iterations": {"phi": {
        "iterations": 7, "message": "CONVERGENCE: NORM OF PROJECTED GRADIENT <= PGTOL",
        "converged": True}}}, "nonrigid": {"levels": LEVELS}}}
    rows = convergence_records(info)
    assert [r["stage"] for r in rows] == ["rigid: phi", "level 1", "level 2"]
    assert [r["at_cap"] for r in rows] == [False, True, False]
    assert rows[1]["converged"] is False and rows[2]["converged"] is True
    # a record naming its cap is read too, without the message
    rows = convergence_records({"stages": {"nonrigid": {"levels": [
        {"level": 1, "iterations": 50, "maxiter": 50}]}}})
    assert rows[0]["at_cap"] is True
    assert convergence_records({}) == [] and convergence_records(None) == []


def test_verdicts_name_the_best_and_the_margin_in_standard_errors():
    def model(v, se):
        return {"m": [1, 2], "modes_99": 2,
                **{k: {"value": [9.0, v], "se": [1.0, se]} for k in
                   ("compactness", "reconstruction", "generalization", "specificity")}}

    v = verdicts({"rigid": model(5.0, 0.3), "nonrigid": model(4.0, 0.4)})
    g = v["generalization"]
    assert g["m"] == 2 and g["best"] == "nonrigid" and g["better"] == "lower"
    assert g["margin"] == pytest.approx(1.0)
    assert g["margin_se"] == pytest.approx(1.0 / 0.5)  # hypot(0.3, 0.4) = 0.5
    assert "clearly best" in g["text"]
    v = verdicts({"rigid": model(4.1, 0.3), "nonrigid": model(4.0, 0.4)})
    assert "no clear winner" in v["generalization"]["text"]


# ----------------------------------------------------------------- report ---

@pytest.fixture(scope="module")
def report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("people")
    out, U, F, X, poses = make_folder(tmp)
    names = [f"s{i}" for i in range(len(X))]
    # inputs with their parametrization, as correspond writes them
    for n in names:
        from igl_tubecorr.mesh import read_mesh

        V, Fi = read_mesh(out / "inputs" / f"{n}.ply")
        write_mesh(out / "inputs" / f"{n}.ply", V, Fi, uv=U)
        # coords/<name>.npz: the initial map and the common coordinates of each vertex
        write_npz(out / "coords" / f"{n}.npz", u=U, coords=U, residual=np.zeros(len(U)),
                  height=np.float64(2 * np.pi))
    _record(out, options={"units": "mm", "puncture": True, "cap_fraction": 0.05,
                          "largest_component": False, "repair": False},
            stages={"nonrigid": {"levels": LEVELS}},
            states=[{"swap": i % 2 == 1} for i in range(len(X))],
            inputs=[{"name": n, "punctured": n == "s2", "genus": 0} for n in names])
    metrics = evaluate_folder(out, n_samples=10, n_points=300, max_modes=2, mode_pictures=1)
    return out, metrics, (out / "report.html").read_text()


def test_report_says_units_and_directions(report):
    out, metrics, text = report
    assert metrics["units"] == "mm"
    assert "Lengths are in <b>mm</b>" in text
    assert "generalization G(m) [mm], lower is better" in text
    assert ("compactness: variance explained by m modes (fraction of the total variance), "
            "higher is better") in text
    assert text.count("lower is better") >= 6
    assert "mesh units" not in text


def test_report_has_verdicts(report):
    _, metrics, text = report
    assert set(metrics["verdicts"]) == {"compactness", "reconstruction", "generalization",
                                        "specificity"}
    for v in metrics["verdicts"].values():
        assert v["text"] in text


def test_report_warns_about_the_iteration_cap(report):
    _, metrics, text = report
    assert [r["at_cap"] for r in metrics["convergence"]] == [True, False]
    assert "level 1 stopped at its iteration cap" in text
    assert "level 2 stopped" not in text


def test_report_per_shape_table(report):
    _, metrics, text = report
    shapes = metrics["shapes"]
    assert [r["name"] for r in shapes] == [f"s{i}" for i in range(6)]
    assert [r["ends"] for r in shapes[:2]] == ["kept", "swapped"]
    assert "punctured" in shapes[2]["flags"] and "punctured" not in shapes[1]["flags"]
    assert shapes[0]["genus"] == 0
    m = metrics["verdicts"]["generalization"]["m"]  # the per-shape errors are at the same m
    for r in shapes:
        assert r["residual to mean (RMS)"] >= 0
        assert f"G({m})" in r and f"R({m})" in r
        assert f">{r['name']}</td>" in text
    assert "<h2 id='shapes'>Shapes</h2>" in text


def test_report_embeds_parametrization_thumbnails(report):
    out, metrics, text = report
    thumbs = metrics["files"]["parametrizations"]
    assert len(thumbs) == 6
    for rel in thumbs.values():
        assert (out / rel).read_bytes()[:4] == b"\x89PNG"
    imgs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(imgs) >= 6 + 3  # thumbnails, measures, modes, spectrum
    assert "6 of 6 shapes shown" in text and "<b>optimized</b> common" in text
    assert base64.b64decode(imgs[-1])[:4] == b"\x89PNG"
    assert not re.search(r'(src|href)="(https?:)?//', text)


def test_shape_table_flags_an_outlier(tmp_path):
    out, U, F, X, poses = make_folder(tmp_path)
    from igl_tubecorr.evaluation.folder import load_result

    res = load_result(out)
    Xo = res["aligned"].copy()
    Xo[3] *= 1.8  # one shape much larger than the others
    res["aligned"] = Xo
    rows = shape_table(res)
    flagged = [r["name"] for r in rows if any(f.startswith("outlier") for f in r["flags"])]
    assert flagged == ["s3"]


def test_mode_pictures_fill_the_frame_of_a_long_tube(tmp_path):
    import matplotlib.image as mpimg

    U, F, X = _population(n=6)
    X = X * np.array([0.1, 0.1, 3.0])  # 30 times longer than wide
    m = ShapeModel().fit(X)
    p = plot_modes(m.mean_, m.modes_, m.eigenvalues_, F, tmp_path / "m.png", n_modes=1,
                   units="mm")
    img = mpimg.imread(p)[..., :3]
    ink = np.any(img < 0.85, axis=2)
    # the tube lies across the picture: drawn over most of the width...
    cols = np.flatnonzero(ink.any(axis=0))
    assert cols.max() - cols.min() > 0.8 * img.shape[1]
    # ...and its row (low end, mean, high end side by side) is at least 60 pixels tall
    assert img.shape[0] >= 60
    sd = point_sd(m.modes_, m.eigenvalues_)
    assert sd.shape == (X.shape[1],) and np.all(sd >= 0)
    # the point sd is the RMS deviation of the points about the mean
    np.testing.assert_allclose(
        sd ** 2, np.sum(np.var(X - X.mean(axis=0), axis=0, ddof=1), axis=1), rtol=1e-6)


# --------------------------------------------------------------- explorer ---

def _chromium():
    return next((shutil.which(c) for c in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(c)), None)


def test_explorer_is_inline_and_complete(report):
    _, metrics, text = report
    assert "class='explorer'" in text
    # one slider per mode that has variance, up to 5
    lam = np.asarray(metrics["models"]["nonrigid"]["variances"])
    assert text.count("type='range'") == min(5, len(live_modes(lam)))
    assert not re.search(r"<script[^>]*\bsrc=", text)
    assert "fetch(" not in text and "XMLHttpRequest" not in text


@pytest.mark.skipif(_chromium() is None, reason="needs chromium (apt-get install chromium)")
def test_explorer_runs_in_headless_chromium(report, tmp_path):
    import subprocess

    out, _, _ = report
    cmd = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu",
           "--disable-background-networking", "--no-first-run",
           f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom",
           f"file://{out / 'report.html'}#selftest"]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=300).stdout
    status = re.search(r'class="status note">([^<]*)<', dom)
    assert status is not None, dom[-2000:]
    # the script drew the surface, moving the first slider and rotating changed the picture
    assert status.group(1).startswith("selftest ok"), status.group(1)
