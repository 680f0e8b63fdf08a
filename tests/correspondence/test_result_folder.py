"""The result folder: one reader/writer (ResultFolder), its format version, rigid.npz."""

import json

import numpy as np
import pytest
from support.pipeline import FAST, varied_population

from igl_tubecorr import _io
from igl_tubecorr.correspondence import CorrespondenceResult, correspond
from igl_tubecorr.correspondence.result import FORMAT_VERSION, LAYOUT, ResultFolder
from igl_tubecorr.errors import OutputConflictError, ResultFolderError
from igl_tubecorr.evaluation.folder import find_rigid, load_result


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    meshes = varied_population(3, seed=5)
    out = tmp_path_factory.mktemp("folder") / "run"
    res = correspond(meshes, levels=1, out=out, template=(16, None), **FAST)
    return res, out


def test_the_folder_has_its_layout_and_version(run):
    res, out = run
    for part in LAYOUT:
        assert (out / part).exists(), part
    info = json.loads((out / "correspondence.json").read_text())
    assert info["format_version"] == FORMAT_VERSION == 2
    assert "format" not in info


def test_rigid_npz_is_the_rigid_stage(run):
    """rigid.npz holds the rigid stage's states (those of its checkpoint) and the
    aligned shapes and poses they give on the folder's template."""
    res, out = run
    folder = ResultFolder(out)
    d = folder.rigid()
    ck = json.loads((out / "checkpoints" / "rigid.json").read_text())["states"]
    for i, st in enumerate(ck):
        np.testing.assert_array_equal(d["q"][i], st["q"])
        np.testing.assert_array_equal(d["t"][i], st["t"])
        assert d["phi"][i] == st["phi"] and bool(d["swap"][i]) == st["swap"]
    assert [str(n) for n in d["names"]] == res.names
    rigid = CorrespondenceResult(res.names, res.shapes, folder.rigid_states(), {},
                                 template=res.template)
    np.testing.assert_allclose(d["aligned"], rigid.aligned(), atol=1e-12)
    np.testing.assert_allclose(d["poses"], rigid.poses(), atol=1e-12)
    # the final correspondence differs from the rigid one
    assert not np.allclose(d["aligned"], np.load(out / "model.npz")["aligned"])
    aligned, poses = find_rigid(out)
    np.testing.assert_array_equal(aligned, d["aligned"])
    back = CorrespondenceResult.load(out)
    np.testing.assert_allclose(back.rigid().aligned(), d["aligned"], atol=1e-9)


def test_versions_read_and_refused(run, tmp_path):
    res, out = run
    info = json.loads((out / "correspondence.json").read_text())
    old = tmp_path / "v1"
    res.save(old)
    v1 = {k: v for k, v in info.items() if k != "format_version"} | {"format": 1}
    _io.write_json(old / "correspondence.json", v1)
    (old / "rigid.npz").unlink()
    back = CorrespondenceResult.load(old)  # format 1: no rigid stage
    assert back.rigid() is None and find_rigid(old) is None
    assert load_result(old)["names"] == res.names
    _io.write_json(old / "correspondence.json", {**info, "format_version": 99})
    with pytest.raises(ResultFolderError, match="format version 99"):
        CorrespondenceResult.load(old)
    with pytest.raises(ResultFolderError, match="format version 99"):
        load_result(old)


def test_a_result_without_rigid_stage_removes_an_old_rigid_npz(run, tmp_path):
    res, out = run
    res.save(tmp_path / "r")
    assert (tmp_path / "r" / "rigid.npz").is_file()
    again = CorrespondenceResult(res.names, res.shapes, res.states, res.info,
                                 template=res.template)
    with pytest.raises(OutputConflictError, match="not empty"):  # never replaced silently
        again.save(tmp_path / "r")
    again.save(tmp_path / "r", overwrite=True)
    assert not (tmp_path / "r" / "rigid.npz").exists()
    with pytest.raises(ResultFolderError, match="result folder .* not found"):
        ResultFolder(tmp_path / "nothing").check_exists()
