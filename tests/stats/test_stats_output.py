"""What the statistics write: stats.json, VTP files VTK opens, the manifest, the report."""

import json

import numpy as np
import pytest
import vtk

from igl_tubecorr.errors import OutputConflictError
from igl_tubecorr.stats import covariate_test, group_test, write_stats
from igl_tubecorr.stats.report import BEGIN, END

POINT_ARRAYS = {"difference": 3, "difference_norm": 1, "normal_difference": 1, "t2": 1,
                "p_raw": 1, "p_corrected": 1, "significant": 1}


def _vtp_arrays(path):
    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(str(path))
    r.Update()
    out = r.GetOutput()
    pd = out.GetPointData()
    return out.GetNumberOfPoints(), {pd.GetArrayName(i): pd.GetArray(i).GetNumberOfComponents()
                                     for i in range(pd.GetNumberOfArrays())}


@pytest.fixture
def run(tmp_path, bulges):
    X = bulges.shapes([3.0] * 6 + [3.8] * 6, seed=1)
    folder, names = bulges.folder(tmp_path / "run", X)
    groups = {n: ("ctl" if i < 6 else "pat") for i, n in enumerate(names)}
    cov = {"age": {n: float(i) for i, n in enumerate(names)}}
    return folder, groups, cov


def test_files_vtk_manifest_and_report(run, bulges):
    folder, groups, cov = run
    (folder / "report.html").write_text("<html><body><h1>r</h1></body></html>")
    g = group_test(folder, groups, n_permutations=99)
    c = covariate_test(folder, cov, n_permutations=99)
    res = write_stats(folder, g, c)
    out = folder / "stats"
    n, arrays = _vtp_arrays(out / "groups_ctl_vs_pat.vtp")
    assert n == len(bulges.U) and arrays == POINT_ARRAYS
    _, arrays = _vtp_arrays(out / "covariate_age.vtp")
    assert {"slope", "normal_slope", "p_corrected", "significant"} <= set(arrays)
    assert arrays["slope"] == 3
    for name in ("lda_minus.vtp", "lda_plus.vtp", "covariate_age_low.vtp"):
        assert _vtp_arrays(out / name)[0] == len(bulges.U)
    stats = json.loads((out / "stats.json").read_text())
    assert stats["groups"]["groups"] == {"ctl": 6, "pat": 6}
    assert stats["groups"]["units"] == "mm" and stats["groups"]["size_kept"] is True
    assert "rigid" in stats["groups"]["pose"]
    assert stats["covariates"][0]["covariate"] == "age"
    manifest = json.loads((folder / "manifest.json").read_text())["files"]
    assert {f"stats/{f}" for f in stats["files"]} <= {k for k, v in manifest.items()
                                                     if v == "stats"}
    text = (folder / "report.html").read_text()
    assert text.count(BEGIN) == 1 and "id='statistics'" in text and "data:image/png" in text
    # a second run replaces the section and drops files it no longer writes
    write_stats(folder, g)
    text = (folder / "report.html").read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1 and "Covariate age" not in text
    assert not (out / "covariate_age.vtp").exists()
    assert res["report"] == folder / "report.html"


def test_refuses_foreign_files_and_writes_nothing(run):
    folder, groups, _ = run
    (folder / "stats").mkdir()
    (folder / "stats" / "mine.txt").write_text("keep")
    g = group_test(folder, groups, n_permutations=99)
    with pytest.raises(OutputConflictError, match="did not write: stats/mine.txt"):
        write_stats(folder, g)
    assert sorted(p.name for p in (folder / "stats").iterdir()) == ["mine.txt"]


def test_other_out_folder(run, tmp_path):
    folder, groups, _ = run
    g = group_test(folder, groups, n_permutations=99)
    res = write_stats(folder, g, out=tmp_path / "elsewhere")
    assert (tmp_path / "elsewhere" / "stats.json").is_file()
    assert "stats.json" in json.loads((tmp_path / "elsewhere" / "manifest.json").read_text())[
        "files"]
    assert res["report"] is None
    assert np.isfinite(json.loads((tmp_path / "elsewhere" / "stats.json").read_text())[
        "groups"]["global"]["p"])


def test_correspond_overwrite_removes_the_stats_of_the_result_it_replaces(run):
    from igl_tubecorr._io import OutputFolder
    from igl_tubecorr.correspondence.result import RESULT_PLACES

    folder, groups, _ = run
    write_stats(folder, group_test(folder, groups, n_permutations=99))
    assert (folder / "stats" / "stats.json").is_file()
    with OutputFolder(folder, kind="correspond", places=RESULT_PLACES, overwrite=True) as of:
        of.keep("model.npz", "correspondence.json")
    assert not (folder / "stats" / "stats.json").exists()
    assert (folder / "model.npz").is_file()
