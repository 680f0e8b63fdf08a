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
    assert "--n must be at least 2" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_demo_end_to_end(tmp_path, capsys):
    """4 disks phantoms, one nonrigid level (about 30 s on the 2-core machine)."""
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--n", "4", "--levels", "1"]) == 0
    text = capsys.readouterr().out
    assert "level_1" in text and str(out) in text
    info = json.loads((out / "correspondence.json").read_text())
    assert info["names"] == [f"disk_{i:02d}" for i in range(4)]
    assert info["mdl"]["level_1"] < info["mdl"]["initial"]
    assert (out / "phantoms").is_dir()
    assert len(list((out / "corresponded").glob("*.ply"))) == 4
    # running it again continues from the finished checkpoints
    assert main(["demo", "--out", str(out), "--n", "4", "--levels", "1", "--quiet"]) == 0
    info = json.loads((out / "correspondence.json").read_text())
    assert info["resumed"] == ["preprocess", "rigid", "level_1"]
