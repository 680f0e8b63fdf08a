"""Data safety of the correspondence result folder (issue 13): the manifest and
--overwrite, inputs never written, --resume with nothing to resume, the lock
(two processes), the API's rules, received folders validated, and a property
test over interrupted and refused runs."""

import itertools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support.files import snapshot
from support.pipeline import FAST, varied_population

import igl_tubecorr
from igl_tubecorr import _io
from igl_tubecorr.cli.main import main
from igl_tubecorr.correspondence import CorrespondenceResult, correspond
from igl_tubecorr.errors import (
    FolderLockedError,
    InvalidGeometryError,
    OptionError,
    OutputConflictError,
    ResultFolderError,
    TubecorrError,
)

PKG_PARENT = str(Path(igl_tubecorr.__file__).parents[1])
#: a tiny run: 1 level would do, 0 (rigid only) is enough for the folder's rules
QUICK = dict(levels=0, template=(16, None), **FAST)
CLI_QUICK = ["--levels", "0", "--template", "16", "--landmarks", "300", "--quiet"]


@pytest.fixture(scope="module")
def tubes(tube_files):
    return tube_files(4, seed=13)


@pytest.fixture(scope="module")
def result3(tubes, tmp_path_factory):
    """A finished 3-shape result folder, copied afresh by each test that alters it."""
    out = tmp_path_factory.mktemp("result3") / "run"
    correspond(tubes[:3], out=out, **QUICK)
    return out


@pytest.fixture(scope="module")
def cli3(tubes, tmp_path_factory):
    """The same, written by the command line (its options, for --resume)."""
    out = tmp_path_factory.mktemp("cli3") / "run"
    assert main(["correspond", *tubes[:3], "--out", str(out), *CLI_QUICK]) == 0
    return out


def _copy(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def _lines(capsys, command="correspond"):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"tubecorr {command}: error: "), err
    return err[0]


# ------------------------------------------------- 1. writing only what we own
def test_manifest_lists_exactly_the_files_written(result3):
    listed = set(_io.read_manifest(result3))
    assert listed == set(snapshot(result3)) - {"manifest.json"}
    assert {"model.npz", "correspondence.json", "inputs/tube0.ply", "coords/tube2.npz",
            "checkpoints/rigid.json"} <= listed


def test_overwrite_replaces_exactly_its_files(tubes, result3, tmp_path, capsys):
    out = _copy(result3, tmp_path / "run")
    (out / "notes.txt").write_text("mine")
    (out / "report.html").write_text("an earlier report")
    assert main(["correspond", *tubes[1:3], "--out", str(out), "--overwrite", *CLI_QUICK]) == 0
    files = snapshot(out)
    assert files["notes.txt"] == b"mine" and files["report.html"] == b"an earlier report"
    assert sorted(p.stem for p in (out / "inputs").iterdir()) == ["tube1", "tube2"]
    assert set(_io.read_manifest(out)) == set(files) - {"manifest.json", "notes.txt",
                                                         "report.html"}
    assert json.loads((out / "correspondence.json").read_text())["names"] == ["tube1", "tube2"]


def test_overwrite_refuses_files_it_did_not_write(tubes, result3, tmp_path, capsys):
    out = _copy(result3, tmp_path / "run")
    (out / "inputs" / "raw_colon.vtk").write_text("the user's")
    (out / "checkpoints" / "my_notes.txt").write_text("the user's")
    before = snapshot(out)
    assert main(["correspond", *tubes[:3], "--out", str(out), "--overwrite", *CLI_QUICK]) == 1
    line = _lines(capsys)
    assert "inputs/raw_colon.vtk" in line and "checkpoints/my_notes.txt" in line
    assert "did not write" in line
    assert snapshot(out) == before


def test_an_input_kept_in_out_inputs_survives(tubes, tmp_path, capsys):
    """The issue's case: a raw mesh kept in OUT/inputs/ and passed as an input."""
    out = tmp_path / "run"
    (out / "inputs").mkdir(parents=True)
    raw = [Path(p).read_bytes() for p in tubes[:3]]
    kept = []
    for i, data in enumerate(raw):
        (out / "inputs" / f"tube{i}.ply").write_bytes(data)
        kept.append(str(out / "inputs" / f"tube{i}.ply"))
    before = snapshot(out)
    for flag in ([], ["--overwrite"], ["--resume"]):
        assert main(["correspond", *kept, "--out", str(out), *flag, *CLI_QUICK]) == 1
        line = _lines(capsys)
        assert ("is an input of this run" in line or "not empty" in line), line
        assert snapshot(out) == before
    # our own output of an earlier run, given as an input of the next: refused too
    done = tmp_path / "done"
    correspond(tubes[:3], out=done, **QUICK)
    capsys.readouterr()  # (the run's convergence warnings)
    before = snapshot(done)
    mine = [str(done / "inputs" / f"tube{i}.ply") for i in range(3)]
    assert main(["correspond", *mine, "--out", str(done), "--overwrite", *CLI_QUICK]) == 1
    assert "is an input of this run" in _lines(capsys)
    assert snapshot(done) == before


@pytest.mark.parametrize("content", ["none", "empty", "user files", "result without ckpt"])
def test_resume_with_nothing_to_resume_changes_nothing(tubes, result3, tmp_path, capsys,
                                                       content):
    out = tmp_path / "run"
    if content == "empty":
        out.mkdir()
    elif content == "user files":
        out.mkdir()
        (out / "notes.txt").write_text("mine")
    elif content == "result without ckpt":
        _copy(result3, out)
        import shutil

        shutil.rmtree(out / "checkpoints")
        m = json.loads((out / "manifest.json").read_text())
        m["files"] = {k: v for k, v in m["files"].items() if not k.startswith("checkpoints/")}
        (out / "manifest.json").write_text(json.dumps(m))
    before = snapshot(out) if out.exists() else None
    assert main(["correspond", *tubes[:3], "--out", str(out), "--resume", *CLI_QUICK]) == 1
    line = _lines(capsys)
    assert "nothing to resume" in line and "--resume" in line
    if before is None:
        assert not out.exists()
    else:
        assert snapshot(out) == before


# ------------------------------------------------------------------ 2. lock
def test_two_runs_one_folder(tubes, tmp_path):
    """Two processes, one --out: the second refuses at once and names the first;
    the first finishes with its result whole."""
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": PKG_PARENT}
    cmd = [sys.executable, "-m", "igl_tubecorr", "correspond"]
    # the first run is long enough (three levels) to still hold the lock when the second
    # has started: with one level it could finish first on an idle machine
    first = subprocess.Popen([*cmd, *tubes[:3], "--out", str(out), "--levels", "3",
                              "--template", "16", "--landmarks", "300", "--quiet"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        for _ in range(3000):  # until the first run holds the lock
            if (out / _io.LOCK_NAME).exists():
                break
            assert first.poll() is None, first.communicate()
            time.sleep(0.02)
        # another population on the same folder
        second = subprocess.run([*cmd, *tubes[1:4], "--out", str(out), "--overwrite",
                                 *CLI_QUICK], capture_output=True, text=True, env=env,
                                timeout=120)
        _, first_err = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode == 1
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1 and "is in use by another run" in lines[0], second.stderr
    assert f"pid {first.pid}" in lines[0] and "correspond" in lines[0]
    # naming the first's pid proves the second refused while the lock was held, i.e.
    # at once, not after waiting for it
    assert first.returncode == 0, first_err
    assert json.loads((out / "correspondence.json").read_text())["names"] == [
        "tube0", "tube1", "tube2"]
    assert not (out / _io.LOCK_NAME).exists()


def test_stale_lock_taken_over_with_a_message(tubes, tmp_path, caplog):
    out = tmp_path / "run"
    out.mkdir()
    (out / _io.LOCK_NAME).write_text(json.dumps(
        {"pid": 999999999, "host": "gone", "command": "tubecorr correspond (killed)",
         "started": "2026-01-01T00:00:00+00:00"}))
    with caplog.at_level("WARNING"):  # the CLI logs warnings to stderr
        assert main(["correspond", *tubes[:3], "--out", str(out), *CLI_QUICK]) == 0
    assert "taking over the lock" in caplog.text and "pid 999999999" in caplog.text
    assert not (out / _io.LOCK_NAME).exists() and (out / "correspondence.json").is_file()


def test_api_run_refuses_a_locked_folder(tubes, tmp_path):
    out = tmp_path / "run"
    with _io.FolderLock(out if out.mkdir() is None else out, command="another run"):
        with pytest.raises(FolderLockedError, match="another run"):
            correspond(tubes[:3], out=out, **QUICK)
    assert sorted(p.name for p in out.iterdir()) == []


# ----------------------------------------------------- 3. the API's rules
def test_api_refuses_to_replace_another_result(tubes, result3, tmp_path):
    out = _copy(result3, tmp_path / "run")
    before = snapshot(out)
    with pytest.raises(OutputConflictError, match="overwrite=True"):
        correspond(tubes[:2], out=out, **QUICK)
    assert snapshot(out) == before
    res = correspond(tubes[:2], out=out, overwrite=True, **QUICK)
    assert CorrespondenceResult.load(out).names == res.names == ["tube0", "tube1"]
    # save() follows the same rules
    with pytest.raises(OutputConflictError, match="not empty"):
        res.save(out)
    res.save(out, overwrite=True)


def test_api_bad_arguments_raise_the_package_errors(tubes, tmp_path):
    with pytest.raises(OptionError, match="got NoneType"):
        correspond(None)
    afile = tmp_path / "afile"
    afile.write_text("mine")
    with pytest.raises(TubecorrError, match="exists and is not a folder"):
        correspond(tubes[:3], out=afile, **QUICK)
    assert afile.read_text() == "mine"
    with pytest.raises(OptionError, match="overwrite=True needs the output folder"):
        correspond(tubes[:3], overwrite=True, **QUICK)


def test_api_fractional_float_faces_are_rejected(tmp_path):
    meshes = varied_population(3, seed=4)
    V, F = meshes[1]
    bad = (V, F.astype(np.float64) + 0.4)
    with pytest.raises(InvalidGeometryError, match="input 1 \\(arrays\\): face indices must "
                                                   "be integers"):
        correspond([meshes[0], bad, meshes[2]], **QUICK)
    # whole numbers as floats are faces all the same
    res = correspond([meshes[0], (V, F.astype(np.float64)), meshes[2]], **QUICK)
    assert np.array_equal(res.shapes[1].F.shape, F.shape)


# --------------------------------------------- 4. a received folder is input
def _hostile(result3, tmp_path, name="../../../outside/secret"):
    """A result folder whose first shape is named ``name``, with the file that
    name points at planted outside the folder."""
    root = tmp_path / "a" / "b" / "c"
    out = _copy(result3, root / "run")
    info = json.loads((out / "correspondence.json").read_text())
    old = info["names"][0]
    info["names"][0] = name
    (out / "correspondence.json").write_text(json.dumps(info))
    z = dict(np.load(out / "model.npz"))
    z["names"] = np.array(info["names"])
    np.savez(out / "model.npz", **z)
    planted = (out / "inputs" / f"{name}.ply")
    planted.parent.mkdir(parents=True, exist_ok=True)
    (out / "inputs" / f"{old}.ply").rename(planted)
    (out / "coords" / f"{old}.npz").rename(out / "coords" / f"{name}.npz")
    return out, planted


def test_names_leaving_the_folder_are_refused(result3, tmp_path, capsys):
    out, planted = _hostile(result3, tmp_path)
    assert planted.is_file() and not planted.resolve().is_relative_to(out.resolve())
    with pytest.raises(ResultFolderError, match="plain file name"):
        CorrespondenceResult.load(out)
    for argv in (["evaluate", str(out)], ["fit", str(out), str(out / "corresponded" /
                                                             "tube1.ply")]):
        before = snapshot(tmp_path)
        assert main(argv) == 1
        line = _lines(capsys, argv[0])
        assert "plain file name" in line and "outside/secret" in line
        assert snapshot(tmp_path) == before  # nothing written, inside or outside


def test_truncated_preprocess_checkpoint_on_resume(tubes, cli3, tmp_path, capsys):
    out = _copy(cli3, tmp_path / "run")
    p = out / "checkpoints" / "preprocess.npz"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 3])
    before = snapshot(out)
    assert main(["correspond", *tubes[:3], "--out", str(out), "--resume", *CLI_QUICK]) == 1
    line = _lines(capsys)
    assert "checkpoints/preprocess.npz is corrupt or truncated" in line and "--overwrite" in line
    assert "BadZipFile" in line or "Error" in line  # what was found, in the same line
    assert snapshot(out) == before
    # the way out works
    assert main(["correspond", *tubes[:3], "--out", str(out), "--overwrite", *CLI_QUICK]) == 0


@pytest.mark.parametrize("damage", ["state without center", "no states", "not json",
                                    "wrong shape count"])
def test_damaged_stage_file_on_resume(tubes, cli3, tmp_path, capsys, damage):
    out = _copy(cli3, tmp_path / "run")
    p = out / "checkpoints" / "rigid.json"
    d = json.loads(p.read_text())
    if damage == "state without center":
        for s in d["states"]:
            s.pop("center", None)
            s.pop("t", None)
            s.pop("translation", None)
        d["states"][0] = {"swap": False}
        p.write_text(json.dumps(d))
    elif damage == "no states":
        del d["states"]
        p.write_text(json.dumps(d))
    elif damage == "not json":
        p.write_text(p.read_text()[:100])
    else:
        d["states"] = d["states"][:2]
        p.write_text(json.dumps(d))
    before = snapshot(out)
    assert main(["correspond", *tubes[:3], "--out", str(out), "--resume", *CLI_QUICK]) == 1
    line = _lines(capsys)
    assert "checkpoints/rigid.json" in line and "--overwrite" in line
    assert snapshot(out) == before


def test_damaged_model_npz_for_evaluate_and_fit(result3, tmp_path, capsys):
    out = _copy(result3, tmp_path / "run")
    p = out / "model.npz"
    p.write_bytes(p.read_bytes()[:500])
    for argv in (["evaluate", str(out)], ["fit", str(out), str(out / "inputs" / "tube1.ply")]):
        assert main(argv) == 1
        line = _lines(capsys, argv[0])
        assert "model.npz is corrupt or truncated" in line


def test_model_arrays_checked_against_the_format(result3, tmp_path):
    from igl_tubecorr.evaluation.folder import load_model_npz

    out = _copy(result3, tmp_path / "run")
    z = dict(np.load(out / "model.npz"))
    z["faces"] = z["faces"].astype(np.float64) + 0.5
    np.savez(out / "model.npz", **z)
    with pytest.raises(ResultFolderError, match="'faces' must be an integer array"):
        load_model_npz(out / "model.npz")
    z["faces"] = np.rint(z["faces"] - 0.5).astype(np.int64)
    z["mean"] = z["mean"][:, :2]
    np.savez(out / "model.npz", **z)
    with pytest.raises(ResultFolderError, match=r"'mean' must have shape \(n_t, 3\)"):
        load_model_npz(out / "model.npz")


# ------------------------------------------------- 6. the property test
_RUNS = itertools.count()
USER_FILES = ["notes.txt", "report.html", "inputs/raw.vtk", "model.npz",
              "checkpoints/mine.txt", "phantoms/p.ply"]


@settings(max_examples=14, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture,
                                 HealthCheck.too_slow])
@given(earlier=st.booleans(), user=st.sets(st.sampled_from(USER_FILES), max_size=3),
       mode=st.sampled_from(["plain", "overwrite", "resume"]),
       stop_at=st.one_of(st.none(), st.integers(1, 30)), n=st.sampled_from([2, 3]))
def test_property_no_file_of_the_users_is_lost(tubes, result3, tmp_path, earlier, user, mode,
                                               stop_at, n):
    """After any refused or interrupted correspond run, every file that was in the
    folder and that tubecorr did not write is still there, byte for byte; after a
    refused run, the folder is exactly as it was; our files are always listed in
    the manifest and whole (a result folder with correspondence.json loads)."""
    import unittest.mock as mock

    out = tmp_path / f"run{next(_RUNS)}"
    if earlier:
        _copy(result3, out)
    for rel in user:
        if earlier and rel in (_io.read_manifest(out) or {}):
            continue
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_bytes(f"user {rel}".encode())
    before = snapshot(out) if out.exists() else {}
    ours = set(_io.read_manifest(out) or {}) if out.exists() else set()
    users = {k: v for k, v in before.items() if k not in ours and k != "manifest.json"}

    real = _io.atomic_path
    count = itertools.count(1)

    def interrupting(path, **kw):  # Ctrl-C at the stop_at-th file written
        if stop_at is not None and next(count) == stop_at:
            raise KeyboardInterrupt
        return real(path, **kw)

    outcome = "done"
    with mock.patch.object(_io, "atomic_path", interrupting), \
            mock.patch.object(_io.atomic, "atomic_path", interrupting), \
            mock.patch.object(_io.AtomicBatch, "commit", _interruptible_commit(stop_at)):
        try:
            correspond(tubes[:n], out=out, overwrite=mode == "overwrite",
                       resume=mode == "resume", **QUICK)
        except (OutputConflictError, ResultFolderError):
            outcome = "refused"
        except KeyboardInterrupt:
            outcome = "interrupted"
    after = snapshot(out) if out.exists() else {}
    for rel, data in users.items():
        assert after.get(rel) == data, (outcome, rel)
    if outcome == "refused":
        assert after == before
    if out.exists():
        assert not (out / _io.LOCK_NAME).exists()
        listed = set(_io.read_manifest(out) or {})
        assert {k for k in after if k not in users and k != "manifest.json"} <= listed
        if (out / "correspondence.json").exists():
            CorrespondenceResult.load(out)


def _interruptible_commit(stop_at):
    real = _io.AtomicBatch.commit

    def commit(self):
        if stop_at is not None and stop_at > 25:
            raise KeyboardInterrupt  # before the renames: the batch is discarded
        return real(self)

    return commit


def test_fit_out_never_writes_an_input(result3, tubes, tmp_path, capsys):
    from igl_tubecorr.mesh import write_mesh

    out = _copy(result3, tmp_path / "run")
    mesh = tmp_path / "new.ply"
    write_mesh(mesh, *varied_population(1, seed=21)[0])
    data = mesh.read_bytes()
    before = snapshot(out)
    for target in (mesh, out / "inputs" / "tube0.ply"):
        assert main(["fit", str(out), str(mesh), "--out", str(target)]) == 1
        line = _lines(capsys, "fit")
        assert "an input of this run" in line
    assert mesh.read_bytes() == data and snapshot(out) == before


def test_evaluate_refuses_a_folder_being_written(result3, tmp_path, capsys):
    out = _copy(result3, tmp_path / "run")
    with _io.FolderLock(out, command="tubecorr correspond ... (running)"):
        assert main(["evaluate", str(out)]) == 1
        line = _lines(capsys, "evaluate")
        assert "is in use by another run" in line and "(running)" in line
    assert not (out / "metrics.json").exists()


def test_rigid_npz_checked_against_the_format(result3, tmp_path):
    from igl_tubecorr.correspondence.result import ResultFolder

    out = _copy(result3, tmp_path / "run")
    z = dict(np.load(out / "rigid.npz"))
    z["q"] = z["q"][:, :3]
    np.savez(out / "rigid.npz", **z)
    with pytest.raises(ResultFolderError, match=r"'q' must have shape \(n_s, 4\)"):
        ResultFolder(out).rigid_states()
    (out / "rigid.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ResultFolderError, match="rigid.npz is corrupt or truncated"):
        CorrespondenceResult.load(out)
