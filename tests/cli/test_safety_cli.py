"""Data safety of the commands that write folders of files (parametrize, filter) and
Ctrl-C at any moment (one line, exit code 130)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support.files import _tube, snapshot

import igl_tubecorr
from igl_tubecorr import _io
from igl_tubecorr.cli.main import main

PKG_PARENT = str(Path(igl_tubecorr.__file__).parents[1])


def _error_line(capsys, command):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"tubecorr {command}: error: ")
    return err[0]


# ------------------------------------------------------------ parametrize
def test_parametrize_good_and_bad_files_write_nothing(tmp_path, capsys):
    good = _tube(tmp_path / "good.ply")
    bad = tmp_path / "bad.ply"
    bad.write_text("not a mesh\n")
    out = tmp_path / "out"
    assert main(["parametrize", str(good), str(bad), "--out", str(out), "--no-png"]) == 1
    captured = capsys.readouterr()
    assert "OK   good" in captured.out and "FAIL" in captured.out
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "nothing written" in err[0] and str(bad) in err[0]
    assert not out.exists()
    # into an existing folder (with --overwrite): the folder is exactly as before
    assert main(["parametrize", str(good), "--out", str(out), "--no-png"]) == 0
    capsys.readouterr()
    before = snapshot(out)
    assert main(["parametrize", str(good), str(bad), "--out", str(out), "--no-png",
                 "--overwrite"]) == 1
    assert "nothing written" in capsys.readouterr().err
    assert snapshot(out) == before


def test_parametrize_never_writes_over_an_input(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    src = _tube(out / "tube.ply")  # the input lies where its output would go
    before = snapshot(out)
    assert main(["parametrize", str(src), "--out", str(out), "--no-png"]) == 1
    assert "not empty" in _error_line(capsys, "parametrize")
    assert main(["parametrize", str(src), "--out", str(out), "--no-png", "--overwrite"]) == 1
    line = _error_line(capsys, "parametrize")
    assert f"{src} is an input of this run" in line
    assert snapshot(out) == before


def test_parametrize_overwrite_replaces_only_its_own_files(tmp_path, capsys):
    a, b = _tube(tmp_path / "a.ply"), _tube(tmp_path / "b.ply", n_around=12)
    out = tmp_path / "out"
    assert main(["parametrize", str(a), str(b), "--out", str(out), "--no-png"]) == 0
    (out / "notes.txt").write_text("mine")
    assert main(["parametrize", str(a), "--out", str(out), "--no-png", "--overwrite"]) == 0
    # b's files were the earlier run's: removed; the user's notes stay
    assert sorted(snapshot(out)) == ["a.obj", "a.ply", "manifest.json", "notes.txt",
                                     "parametrization.json"]
    assert (out / "notes.txt").read_text() == "mine"
    # a file of an output's name that tubecorr did not write is refused, named
    (out / "a.obj").unlink()
    (out / "a.obj").write_text("the user's own a.obj")
    manifest = (out / "manifest.json").read_text()
    (out / "manifest.json").write_text(manifest.replace('"a.obj": "parametrize",', ""))
    before = snapshot(out)
    capsys.readouterr()
    assert main(["parametrize", str(a), "--out", str(out), "--no-png", "--overwrite"]) == 1
    line = _error_line(capsys, "parametrize")
    assert "did not write" in line and "a.obj" in line
    assert snapshot(out) == before


# ----------------------------------------------------------------- filter
def _script(tmp_path):
    from igl_tubecorr.meshlab import FilterScript

    s = FilterScript()
    s.add("compute_texcoord_cylindrical_parametrization_per_vertex")
    path = tmp_path / "s.mlx"
    s.save(path)
    return path


def test_filter_out_is_the_inputs_folder(tmp_path, capsys):
    """It used to overwrite the input mesh."""
    data = tmp_path / "data"
    data.mkdir()
    src = _tube(data / "tube.ply")
    script = _script(tmp_path)
    before = snapshot(data)
    assert main(["filter", str(script), str(src), "--out", str(data), "--quiet"]) == 1
    assert "not empty" in _error_line(capsys, "filter")
    assert main(["filter", str(script), str(src), "--out", str(data), "--quiet",
                 "--overwrite"]) == 1
    assert f"{src} is an input of this run" in _error_line(capsys, "filter")
    assert snapshot(data) == before


def test_filter_writes_a_manifest_and_overwrites_its_own(tmp_path, capsys):
    src = _tube(tmp_path / "tube.ply")
    script = _script(tmp_path)
    out = tmp_path / "out"
    assert main(["filter", str(script), str(src), "--out", str(out), "--quiet"]) == 0
    assert set(_io.read_manifest(out)) == {"tube.ply", "results.json"}
    assert main(["filter", str(script), str(src), "--out", str(out), "--quiet"]) == 1
    assert "--overwrite" in _error_line(capsys, "filter")
    assert main(["filter", str(script), str(src), "--out", str(out), "--quiet",
                 "--overwrite"]) == 0


# ----------------------------------------------------------------- Ctrl-C
def test_ctrl_c_while_starting_up_is_one_line(monkeypatch, capsys):
    import igl_tubecorr.cli.main as cli_main

    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_main, "build_parser", interrupted)
    assert main(["check", "x.ply"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["tubecorr: interrupted"]


RUN = ("import sys; from igl_tubecorr.cli.main import main; print('up', flush=True); "
       "sys.exit(main())")


@pytest.fixture(scope="module")
def four_tubes(tube_files):
    # the first 4 of 8: bumps at 0.25-0.46 of the length, no two the mirror image of each
    # other (4 of 4 would pair 0.25 with 0.75 end for end, which the QC warns of as duplicates
    # once a run gets that far, and the test reads stderr)
    return tube_files(8, seed=5)[:4]


@pytest.mark.parametrize("delay, jobs", [(0.0, 1), (0.15, 1), (0.6, 1), (1.5, 2), (3.0, 2),
                                         (5.0, 1)])
def test_ctrl_c_at_any_moment(four_tubes, tmp_path, delay, jobs):
    """SIGINT to the whole process group (as a terminal's Ctrl-C), while the
    subcommands are imported, the arguments parsed, the meshes loaded (in
    worker processes with --jobs 2) or the optimization runs: one line on
    stderr, exit code 130, and the folder holds only whole files of ours."""
    out = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-c", RUN, "correspond", *four_tubes, "--out", str(out), "--levels",
         "1", "--template", "16", "--landmarks", "300", "--jobs", str(jobs), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        env={**os.environ, "PYTHONPATH": PKG_PARENT})
    assert p.stdout.readline().strip() == "up"
    time.sleep(delay)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=120)
    if p.returncode == 0:  # the run was faster than the delay: nothing to check
        pytest.skip("the run ended before the interrupt")
    if (p.returncode == -signal.SIGINT and (out / "correspondence.json").exists()
            and not (out / _io.LOCK_NAME).exists()):
        # the run had finished and the signal came while the interpreter exited (Python
        # restores the default SIGINT action at shutdown): a complete result, no message
        pytest.skip("the interrupt came after the run, while the interpreter exited")
    lines = err.strip().splitlines()
    assert p.returncode == 130 and len(lines) == 1, err
    assert lines[0].startswith("tubecorr") and "interrupted" in lines[0]
    if out.exists():
        assert not (out / _io.LOCK_NAME).exists()
        listed = set(_io.read_manifest(out) or {})
        assert {k for k in snapshot(out) if k != "manifest.json"} <= listed
