"""Data safety, the generic pieces (igl_tubecorr._io): names, reading back, the
folder lock, the manifest and its rules, all-or-nothing batches."""

import itertools
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support.files import snapshot

import igl_tubecorr
from igl_tubecorr import _io
from igl_tubecorr.errors import (
    FolderLockedError,
    OutputConflictError,
    ResultFolderError,
    TubecorrError,
)

PKG_PARENT = str(Path(igl_tubecorr.__file__).parents[1])


# ------------------------------------------------------------------ names
@pytest.mark.parametrize("name", ["../../../outside/secret", "a/b", "/etc/passwd", "..", ".",
                                  "", "a\\b", "a\0b", ".hidden", "C:evil", "x..", "..x"])
def test_names_that_are_not_plain_are_refused(name):
    with pytest.raises(ResultFolderError, match="plain file name") as e:
        _io.check_plain_name(name, what="shape name", where="OUT/correspondence.json")
    assert "OUT/correspondence.json" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("name", ["colon", "EdinGCA_3D_00020_large-intestine-DSJ-SF-",
                                  "a.b", "shape_000", "x.y.z"])
def test_plain_names_pass(name):
    assert _io.check_plain_name(name) == name


def test_relative_paths_checked_part_by_part():
    assert _io.check_relative_path("inputs/a.ply") == "inputs/a.ply"
    for rel in ("inputs/../../x", "/abs/x", "inputs//x", "a/./b"):
        with pytest.raises(ResultFolderError):
            _io.check_relative_path(rel)


def test_one_naming_rule():
    # the three descending colons of the shared data: two stems collide, so *every*
    # name carries its folder (before, the third did not)
    paths = ["gca/EdinGCA_3D_00020/large-intestine-DSJ-SF-.vtk",
             "gca/EdinGCA_3D_00060/large-intestine-DSJ-SF-.vtk",
             "gca/EdinGCA_3D_00090/large_intestine_DSJ-SF-.vtk"]
    assert _io.output_names(paths) == [
        "EdinGCA_3D_00020_large-intestine-DSJ-SF-", "EdinGCA_3D_00060_large-intestine-DSJ-SF-",
        "EdinGCA_3D_00090_large_intestine_DSJ-SF-"]
    # no collision: the stems, whatever the folders
    assert _io.output_names(["a/x.ply", "b/y.vtk"]) == ["x", "y"]
    # equal after making them file-safe, or differing only in case: a collision too
    assert _io.output_names(["p/a b.ply", "q/a_b.ply"]) == ["p_a_b", "q_a_b"]
    assert _io.output_names(["p/Tube.ply", "q/tube.ply"]) == ["p_Tube", "q_tube"]
    # still equal with the folder: numbered in input order
    assert _io.output_names(["d/x.ply", "d/x.vtk", "d/x.off"]) == ["d_x", "d_x_2", "d_x_3"]
    # arrays by position; they never collide with files' names silently
    arrays = [(np.zeros((3, 3)), np.zeros((1, 3)))] * 2
    assert _io.output_names([*arrays, "shape_000.ply"]) == ["shape_000", "shape_001",
                                                            "shape_000_2"]


# -------------------------------------------------------- reading back
def _npz(path, **arrays):
    np.savez(path, **arrays)
    return path


SPEC = {"mean": ("f", ("n_t", 3)), "faces": ("i", (None, 3)), "names": ("U", ("n_s",))}


def test_read_npz_checks_keys_shapes_dtypes(tmp_path):
    good = _npz(tmp_path / "m.npz", mean=np.zeros((5, 3)), faces=np.zeros((2, 3)),
                names=np.array(["a", "b"]))
    dims = {}
    d = _io.read_npz(good, SPEC, dims=dims)
    assert d["faces"].dtype == np.int64 and dims == {"n_t": 5, "n_s": 2}
    cases = {
        "lacks the array(s) names": dict(mean=np.zeros((5, 3)), faces=np.zeros((2, 3))),
        "'mean' must have shape (n_t, 3)": dict(mean=np.zeros((5, 2)), faces=np.zeros((2, 3)),
                                                names=np.array(["a"])),
        "'faces' must be an integer array": dict(mean=np.zeros((5, 3)),
                                                 faces=np.full((2, 3), 0.5),
                                                 names=np.array(["a"])),
        "'names' must be an array of strings": dict(mean=np.zeros((5, 3)),
                                                    faces=np.zeros((2, 3), int),
                                                    names=np.array([1, 2])),
        "NaN or infinite": dict(mean=np.full((5, 3), np.nan), faces=np.zeros((2, 3), int),
                                names=np.array(["a"])),
    }
    for msg, arrays in cases.items():
        bad = _npz(tmp_path / "bad.npz", **arrays)
        with pytest.raises(ResultFolderError, match=re.escape(msg)) as e:
            _io.read_npz(bad, SPEC, way_out="run again with --overwrite")
        assert str(bad) in str(e.value) and str(e.value).endswith("--overwrite")
    # a dimension named twice must agree
    with pytest.raises(ResultFolderError, match=re.escape("with n_t = 7; found (5, 3)")):
        _io.read_npz(good, {"mean": ("f", ("n_t", 3))}, dims={"n_t": 7})


def test_truncated_or_corrupt_npz_gives_one_line(tmp_path):
    good = _npz(tmp_path / "m.npz", mean=np.random.default_rng(0).normal(size=(400, 3)),
                faces=np.zeros((2, 3), int), names=np.array(["a"]))
    data = good.read_bytes()
    for k, damaged in enumerate([data[: len(data) // 2], data[:40], b"", b"not a zip at all",
                                 data[:200] + bytes(200) + data[400:]]):
        p = tmp_path / f"damaged{k}.npz"
        p.write_bytes(damaged)
        with pytest.raises(ResultFolderError) as e:
            _io.read_npz(p, SPEC, way_out="start again with --overwrite")
        msg = str(e.value)
        assert "\n" not in msg and str(p) in msg and "--overwrite" in msg, msg
    with pytest.raises(ResultFolderError, match="is missing"):
        _io.read_npz(tmp_path / "none.npz", SPEC)


def test_pickles_are_not_loaded(tmp_path):
    p = tmp_path / "obj.npz"
    np.savez(p, mean=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ResultFolderError, match="obj.npz"):
        _io.read_npz(p, {"mean": ("f", None)})


def test_read_json_corrupt(tmp_path):
    p = tmp_path / "c.json"
    p.write_text('{"names": ["a", ')
    with pytest.raises(ResultFolderError, match="corrupt or truncated") as e:
        _io.read_json(p, way_out="run again with --overwrite")
    assert "\n" not in str(e.value)


# -------------------------------------------------------------------- lock
def test_lock_refuses_a_second_run_and_names_it(tmp_path):
    with _io.FolderLock(tmp_path, command="tubecorr correspond a b --out X"):
        with pytest.raises(FolderLockedError) as e:
            _io.FolderLock(tmp_path).acquire()
        msg = str(e.value)
        assert f"pid {os.getpid()}" in msg and "tubecorr correspond a b --out X" in msg
        assert "started 20" in msg and "\n" not in msg
    assert not (tmp_path / _io.LOCK_NAME).exists()
    _io.FolderLock(tmp_path).acquire().release()


def test_stale_lock_is_taken_over_with_a_message(tmp_path, caplog):
    # a lock file left by a run that was killed: nobody holds its flock
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    dead = int(proc.stdout)
    (tmp_path / _io.LOCK_NAME).write_text(json.dumps(
        {"pid": dead, "host": "here", "command": "tubecorr correspond killed",
         "started": "2026-01-01T00:00:00+00:00"}))
    with caplog.at_level("WARNING"):
        lock = _io.FolderLock(tmp_path).acquire()
    assert "taking over the lock" in caplog.text and f"pid {dead}" in caplog.text
    assert json.loads((tmp_path / _io.LOCK_NAME).read_text())["pid"] == os.getpid()
    lock.release()


HOLDER = textwrap.dedent("""
    import sys, time
    from igl_tubecorr import _io
    with _io.OutputFolder(sys.argv[1], kind="correspond", places=["model.npz"],
                          command="tubecorr correspond first --out X"):
        print("locked", flush=True)
        time.sleep(30)
""")


def test_two_processes_one_folder(tmp_path):
    """The second process refuses at once, naming the first; once the first is
    killed (kill -9: no clean-up at all), the next run takes the lock over."""
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": PKG_PARENT}
    first = subprocess.Popen([sys.executable, "-c", HOLDER, str(out)], stdout=subprocess.PIPE,
                             text=True, env=env)
    try:
        assert first.stdout.readline().strip() == "locked"
        second = subprocess.run(
            [sys.executable, "-c", HOLDER, str(out)], capture_output=True, text=True, env=env,
            timeout=60)
        # refused at once, not after the first let go: the first still holds the lock
        assert first.poll() is None
        assert second.returncode != 0 and "locked" not in second.stdout
        last = second.stderr.strip().splitlines()[-1]
        assert "FolderLockedError" in last and f"pid {first.pid}" in last
        assert "tubecorr correspond first --out X" in last
    finally:
        first.kill()
        first.wait()
    assert (out / _io.LOCK_NAME).exists()  # left behind by kill -9
    with _io.OutputFolder(out, kind="correspond", places=["model.npz"]):
        pass
    assert not (out / _io.LOCK_NAME).exists()


# ---------------------------------------------------------- output folders
def _write(folder, rel, text):
    _io.write_text(folder.path(rel), text)


PLACES = ["inputs/", "model.npz", "correspondence.json"]


def test_new_folder_manifest_lists_what_was_written(tmp_path):
    out = tmp_path / "a" / "b" / "run"
    with _io.OutputFolder(out, kind="correspond", places=PLACES) as f:
        _write(f, "inputs/x.ply", "x")
        _write(f, "model.npz", "m")
        assert set(_io.read_manifest(out)) == {"inputs/x.ply", "model.npz"}
    assert _io.read_manifest(out) == {"inputs/x.ply": "correspond", "model.npz": "correspond"}
    assert sorted(snapshot(out)) == ["inputs/x.ply", "manifest.json", "model.npz"]


def test_failed_run_in_a_new_folder_leaves_nothing(tmp_path):
    out = tmp_path / "a" / "run"
    with pytest.raises(TubecorrError):
        with _io.OutputFolder(out, kind="correspond", places=PLACES) as f:
            f.claim("inputs/x.ply", "model.npz")
            raise TubecorrError("bad input")
    assert not (tmp_path / "a").exists()


def test_non_empty_folder_refused_without_overwrite(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    before = snapshot(tmp_path)
    with _io.cli_option_names():
        with pytest.raises(OutputConflictError, match="--overwrite") as e:
            _io.OutputFolder(tmp_path, kind="x", places=PLACES, can_resume=True).open()
    assert "--resume" in str(e.value)
    with pytest.raises(OutputConflictError, match=r"overwrite=True"):
        _io.OutputFolder(tmp_path, kind="x", places=PLACES).open()
    assert snapshot(tmp_path) == before and not (tmp_path / _io.LOCK_NAME).exists()
    with pytest.raises(OutputConflictError, match="contradict"):
        _io.OutputFolder(tmp_path, kind="x", places=PLACES, overwrite=True, resume=True).open()


def test_out_is_a_file(tmp_path):
    p = tmp_path / "file.txt"
    p.write_text("x")
    with pytest.raises(OutputConflictError, match="is not a folder"):
        _io.OutputFolder(p, kind="x", places=PLACES).open()
    assert p.read_text() == "x"


def test_overwrite_replaces_exactly_its_files(tmp_path):
    out = tmp_path / "run"
    with _io.OutputFolder(out, kind="correspond", places=PLACES) as f:
        for n in ("a", "b", "c"):
            _write(f, f"inputs/{n}.ply", n)
        _write(f, "model.npz", "m1")
    (out / "notes.txt").write_text("mine")  # not where the run writes: left alone
    with _io.OutputFolder(out, kind="correspond", places=PLACES, overwrite=True) as f:
        _write(f, "inputs/a.ply", "A")
        _write(f, "model.npz", "m2")
    assert snapshot(out) == {"inputs/a.ply": b"A", "model.npz": b"m2", "notes.txt": b"mine",
                             "manifest.json": (out / "manifest.json").read_bytes()}
    assert set(_io.read_manifest(out)) == {"inputs/a.ply", "model.npz"}


def test_overwrite_refuses_files_it_did_not_write(tmp_path):
    out = tmp_path / "run"
    with _io.OutputFolder(out, kind="correspond", places=PLACES) as f:
        _write(f, "inputs/a.ply", "a")
    (out / "inputs" / "raw_colon.vtk").write_text("the user's")
    (out / "correspondence.json").write_text("{}")  # a place, not listed
    before = snapshot(out)
    with pytest.raises(OutputConflictError) as e:
        _io.OutputFolder(out, kind="correspond", places=PLACES, overwrite=True).open()
    msg = str(e.value)
    assert "inputs/raw_colon.vtk" in msg and "correspondence.json" in msg
    assert "inputs/a.ply" not in msg and "\n" not in msg
    assert snapshot(out) == before


def test_folder_without_manifest_is_not_ours(tmp_path):
    (tmp_path / "inputs").mkdir()
    (tmp_path / "inputs" / "a.ply").write_text("old version's or the user's")
    with pytest.raises(OutputConflictError, match="inputs/a.ply"):
        _io.OutputFolder(tmp_path, kind="correspond", places=PLACES, overwrite=True).open()


def test_inputs_are_never_written(tmp_path):
    out = tmp_path / "run"
    with _io.OutputFolder(out, kind="correspond", places=PLACES) as f:
        _write(f, "inputs/a.ply", "ours")
    # our own earlier output passed as an input of the next run
    inp = out / "inputs" / "a.ply"
    before = snapshot(out)
    with pytest.raises(OutputConflictError, match="is an input of this run"):
        _io.OutputFolder(out, kind="correspond", places=PLACES, inputs=[inp],
                         overwrite=True).open()
    # an input in a flat output folder: refused when claimed as a target
    flat = tmp_path / "flat"
    flat.mkdir()
    (flat / "x.ply").write_text("raw")
    with pytest.raises(OutputConflictError, match="is an input of this run"):
        _io.OutputFolder(flat, kind="filter", places=["x.ply"], inputs=[flat / "x.ply"],
                         overwrite=True).open()
    # ... and when claimed as a target it was not declared as a place for
    with _io.OutputFolder(flat, kind="filter", places=["y.ply"], overwrite=True) as f:
        _write(f, "y.ply", "ours")
    link = tmp_path / "link.ply"
    os.link(flat / "y.ply", link)  # a hard link: the same file under another name
    with _io.OutputFolder(flat, kind="filter", places=["y.ply"], inputs=[link],
                          overwrite=True) as f:
        with pytest.raises(OutputConflictError, match="would be replaced"):
            f.claim("y.ply")
    assert link.read_text() == "ours"
    assert (flat / "x.ply").read_text() == "raw" and snapshot(out) == before


def test_symlinked_place_refused(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = tmp_path / "run"
    with _io.OutputFolder(out, kind="correspond", places=PLACES) as f:
        _write(f, "model.npz", "m")
    (out / "inputs").symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(OutputConflictError, match="inputs"):
        _io.OutputFolder(out, kind="correspond", places=PLACES, overwrite=True).open()


@pytest.mark.parametrize("files", [
    {"../../outside/secret": "correspond"}, {"/etc/passwd": "correspond"},
    {"inputs/../../x": "correspond"}])
def test_hostile_manifest_refused(tmp_path, files):
    (tmp_path / _io.MANIFEST_NAME).write_text(json.dumps({"format": 1, "files": files}))
    before = snapshot(tmp_path)
    with pytest.raises(ResultFolderError, match="plain file name"):
        _io.OutputFolder(tmp_path, kind="correspond", places=PLACES, overwrite=True).open()
    assert snapshot(tmp_path) == before


def test_corrupt_manifest_refused(tmp_path):
    (tmp_path / _io.MANIFEST_NAME).write_text('{"files": {"a"')
    with pytest.raises(ResultFolderError, match="corrupt or truncated"):
        _io.OutputFolder(tmp_path, kind="correspond", places=PLACES, overwrite=True).open()


# ------------------------------------------------------------ all or none
def test_batch_all_or_none(tmp_path):
    (tmp_path / "b.txt").write_text("old b")
    with pytest.raises(RuntimeError):
        with _io.AtomicBatch() as batch:
            batch.write_text(tmp_path / "a.txt", "a")
            batch.write_text(tmp_path / "b.txt", "b")
            raise RuntimeError("the third file fails")
    assert snapshot(tmp_path) == {"b.txt": b"old b"}
    with _io.AtomicBatch() as batch:
        batch.write_text(tmp_path / "a.txt", "a")
        batch.write_text(tmp_path / "b.txt", "b")
    assert snapshot(tmp_path) == {"a.txt": b"a", "b.txt": b"b"}


def test_ctrl_c_is_held_back_during_a_commit(tmp_path):
    batch = _io.AtomicBatch()
    for k in range(5):
        batch.write_text(tmp_path / f"{k}.txt", str(k))
    real_replace = os.replace

    def replace(a, b):
        real_replace(a, b)
        if b.name == "1.txt":
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C in the middle of the renames

    with pytest.raises(KeyboardInterrupt):
        import unittest.mock as mock

        with mock.patch("os.replace", replace):
            batch.commit()
    assert snapshot(tmp_path) == {f"{k}.txt": str(k).encode() for k in range(5)}


# ------------------------------------------------------ the property test
_RUNS = itertools.count()
files_strategy = st.dictionaries(
    st.sampled_from(["notes.txt", "inputs/raw.vtk", "inputs/a.ply", "model.npz",
                     "correspondence.json", "report.html", "inputs/sub/deep.txt"]),
    st.binary(max_size=20), max_size=4)


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(user=files_strategy, ours=st.sets(st.sampled_from(["inputs/a.ply", "inputs/b.ply",
                                                          "model.npz"])),
       overwrite=st.booleans(), stop_after=st.integers(0, 4))
def test_property_nothing_of_the_users_is_lost(tmp_path, user, ours, overwrite, stop_after):
    """After any refused or interrupted run, every file that was in the folder
    and is not the run's own is still there, byte for byte; after a refused
    run, the folder is exactly as before."""
    out = tmp_path / f"run{next(_RUNS)}"
    with _io.OutputFolder(out, kind="correspond", places=PLACES) as f:  # an earlier run
        for rel in sorted(ours):
            _write(f, rel, "earlier run")
    for rel, data in user.items():
        if rel in ours:
            continue
        p = out / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    before = snapshot(out)
    mine = {k: v for k, v in before.items() if k not in ours and k != "manifest.json"}
    outcome = "done"
    try:
        with _io.OutputFolder(out, kind="correspond", places=PLACES,
                              overwrite=overwrite) as f:
            for k, rel in enumerate(["inputs/a.ply", "inputs/c.ply", "model.npz",
                                     "correspondence.json"]):
                if k == stop_after:
                    raise KeyboardInterrupt
                _write(f, rel, "new run")
    except OutputConflictError:
        outcome = "refused"
    except KeyboardInterrupt:
        outcome = "interrupted"
    after = snapshot(out)
    for rel, data in mine.items():
        assert after.get(rel) == data, (outcome, rel)
    if outcome == "refused":
        assert after == before
    assert not (out / _io.LOCK_NAME).exists()
    # the manifest lists every file of ours that is there
    listed = set(_io.read_manifest(out) or {})
    assert {k for k in after if k not in mine and k != "manifest.json"} <= listed


def test_zip_error_classes_are_caught(tmp_path):
    # a member whose compressed data is damaged: zlib.error or BadZipFile inside np.load
    p = tmp_path / "c.npz"
    np.savez_compressed(p, mean=np.arange(3000, dtype=float).reshape(1000, 3))
    with zipfile.ZipFile(p) as z:
        info = z.infolist()[0]
    data = bytearray(p.read_bytes())
    start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 10
    data[start:start + 50] = bytes(50)
    p.write_bytes(bytes(data))
    with pytest.raises(ResultFolderError, match="corrupt or truncated"):
        _io.read_npz(p, {"mean": ("f", (None, 3))})


def test_overwrite_removes_the_report_of_the_result_it_replaces(tmp_path):
    """An evaluate report describes one result: ``correspond --overwrite`` removes it with
    that result (a stale report.html would look right and be wrong); the user's own files
    stay byte for byte."""
    from igl_tubecorr._io import OutputFolder, read_manifest, record_outputs

    root = tmp_path / "run"
    with OutputFolder(root, kind="correspond", places=("model.npz",)) as f:
        f.path("model.npz").write_text("first")
    (root / "report.html").write_text("report of the first result")
    (root / "notes.txt").write_text("mine")
    assert record_outputs(root, ["report.html", "missing.png"], kind="evaluate") == [
        "report.html"]
    assert read_manifest(root)["report.html"] == "evaluate"
    # a file the manifest gives to another kind is not taken over
    assert record_outputs(root, ["model.npz"], kind="evaluate") == []
    with OutputFolder(root, kind="correspond", places=("model.npz",), overwrite=True) as f:
        f.path("model.npz").write_text("second")
    assert not (root / "report.html").exists()
    assert (root / "notes.txt").read_text() == "mine"
    assert (root / "model.npz").read_text() == "second"
    assert "report.html" not in read_manifest(root)
