"""``tubecorr demo``: the whole pipeline on the disks phantoms."""

import json

import pytest

from igl_tubecorr.cli.main import main


def test_demo_refuses_a_foreign_folder(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    assert main(["demo", "--out", str(out), "--n", "4"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an earlier demo's folder" in err[0]
    assert sorted(p.name for p in out.iterdir()) == ["thesis.tex"]


def test_demo_needs_a_population(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--n", "1"]) == 1
    assert "--n must be at least 3" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_demo_refuses_a_correspond_result_folder(tmp_path, capsys):
    """correspondence.json and checkpoints/ do not make a folder an earlier demo."""
    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    (out / "correspondence.json").write_text('{"names": ["a", "b", "c"]}')
    assert main(["demo", "--out", str(out), "--n", "4"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an earlier demo's folder" in err[0] and "--overwrite" in err[0]
    assert sorted(p.name for p in out.iterdir()) == ["checkpoints", "correspondence.json"]
    assert (out / "correspondence.json").read_text() == '{"names": ["a", "b", "c"]}'


def test_demo_folder_needs_marker_and_phantoms(tmp_path):
    from igl_tubecorr.cli.demo import MARKER, is_demo_folder

    out = tmp_path / "d"
    (out / "phantoms").mkdir(parents=True)
    (out / "phantoms" / "phantoms.json").write_text("{}")
    assert not is_demo_folder(out)  # phantoms alone: could be 'tubecorr phantoms' output
    (out / MARKER).write_text(json.dumps({"made_by": "someone else"}))
    assert not is_demo_folder(out)
    (out / MARKER).write_text(json.dumps({"made_by": "tubecorr demo"}))
    assert is_demo_folder(out)
    (out / "phantoms" / "phantoms.json").unlink()
    assert not is_demo_folder(out)


@pytest.mark.parametrize("opts, expected", [
    (["--n", "2"], "--n must be at least 3"),
    (["--seed", "-1"], "--seed must be a non-negative"),
    (["--jobs", "0"], "--jobs must be at least 1"),
    (["--levels", "-1"], "--levels must be 0"),
])
def test_demo_bad_options_nothing_written(tmp_path, capsys, opts, expected):
    out = tmp_path / "d"
    assert main(["demo", "--out", str(out), *opts]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0]
    assert not out.exists()


def test_demo_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    assert main(["demo", "--out", str(f)]) == 1
    assert "exists and is not a folder; give a folder path" in capsys.readouterr().err
    assert f.read_text() == "x"


@pytest.mark.slow
def test_demo_end_to_end(tmp_path, capsys):
    """4 disks phantoms, one nonrigid level (about 30 s on the 2-core machine)."""
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--n", "4", "--levels", "1"]) == 0
    text = capsys.readouterr().out
    assert "level_1" in text and str(out) in text
    info = json.loads((out / "correspondence.json").read_text())
    assert info["names"] == [f"disks_{i:03d}" for i in range(4)]
    assert "evaluating the model (ideal, rigid, nonrigid) ..." in text
    assert info["mdl"]["level_1"] < info["mdl"]["initial"]
    assert (out / "phantoms").is_dir()
    assert len(list((out / "corresponded").glob("*.ply"))) == 4
    # running it again continues from the finished checkpoints
    assert main(["demo", "--out", str(out), "--n", "4", "--levels", "1", "--quiet"]) == 0
    info = json.loads((out / "correspondence.json").read_text())
    assert info["resumed"] == ["preprocess", "rigid", "level_1"]
