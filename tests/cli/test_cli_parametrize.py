"""``tubecorr parametrize`` and ``tubecorr phantoms``: --out checks and option checks."""

import json

import pytest
from support.files import _tube

from igl_tubecorr.cli.main import main


def _error_line(capsys, command):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"tubecorr {command}: error: ")
    assert "Errno" not in err[0]
    return err[0]


@pytest.mark.parametrize("command", [["parametrize", "IN"], ["phantoms", "disks"]])
def test_out_is_an_existing_file(tmp_path, capsys, command):
    src = _tube(tmp_path / "tube.ply")
    afile = tmp_path / "afile"
    afile.write_text("mine")
    argv = [str(src) if a == "IN" else a for a in command]
    assert main([*argv, "--out", str(afile), "--n" if command[0] == "phantoms" else "--no-png",
                 *(["2"] if command[0] == "phantoms" else [])]) == 1
    line = _error_line(capsys, command[0])
    assert f"--out {afile} exists and is not a folder; give a folder path" in line
    assert afile.read_text() == "mine"


def test_parametrize_refuses_a_non_empty_out_unless_overwrite(tmp_path, capsys):
    src = _tube(tmp_path / "tube.ply")
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["parametrize", str(src), "--out", str(out), "--no-png"]) == 1
    line = _error_line(capsys, "parametrize")
    assert "already exists and is not empty" in line and "--overwrite" in line
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert main(["parametrize", str(src), "--out", str(out), "--no-png", "--overwrite"]) == 0
    assert set(json.loads((out / "parametrization.json").read_text())) == {"tube"}
    assert (out / "notes.txt").read_text() == "mine"


def test_parametrize_cap_fraction_needs_puncture(tmp_path, capsys):
    src = _tube(tmp_path / "tube.ply")
    out = tmp_path / "out"
    assert main(["parametrize", str(src), "--out", str(out), "--cap-fraction", "0.1"]) == 1
    assert "--cap-fraction only applies with --puncture" in _error_line(capsys, "parametrize")
    assert main(["parametrize", str(src), "--out", str(out), "--puncture",
                 "--cap-fraction", "0.7"]) == 1
    assert "--cap-fraction must be a number in (0, 0.5)" in _error_line(capsys, "parametrize")
    assert not out.exists()


@pytest.mark.parametrize("opts, expected", [
    (["--seed", "-1"], "--seed must be a non-negative integer"),
    (["--vertices", "10"], "--vertices must be at least 100"),
])
def test_phantoms_bad_options(tmp_path, capsys, opts, expected):
    out = tmp_path / "p"
    assert main(["phantoms", "disks", "--out", str(out), "--n", "2", *opts]) == 1
    assert expected in _error_line(capsys, "phantoms")
    assert not out.exists()


def test_phantoms_refuse_a_non_empty_out(tmp_path, capsys):
    out = tmp_path / "p"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["phantoms", "disks", "--out", str(out), "--n", "2"]) == 1
    assert "--overwrite" in _error_line(capsys, "phantoms")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
