"""tubecorr stats: one line per bad input, nothing written; a run end to end."""

import json

import numpy as np
import pytest

from igl_tubecorr._io import write_json, write_npz
from igl_tubecorr.cli.main import main
from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.phantoms.bulges import bulge_meshes, bulge_shapes

NAMES = [f"s{i:02d}" for i in range(12)]


@pytest.fixture
def run(tmp_path):
    """A minimal result folder of 12 bulge tubes in ideal correspondence."""
    U, F = cylinder_template(n_around=16, n_along=21)
    X = np.stack([s.evaluate(U) for s in bulge_shapes([3.0] * 6 + [3.8] * 6, seed=1)])
    folder = tmp_path / "run"
    folder.mkdir()
    write_npz(folder / "model.npz", aligned=X, poses=np.tile(np.eye(4), (12, 1, 1)), faces=F,
              names=np.array(NAMES), template_u=U)
    write_json(folder / "correspondence.json", {"format_version": 2, "names": NAMES})
    write_json(folder / "manifest.json", {"format": 1, "files": {
        "model.npz": "correspond", "correspondence.json": "correspond"}})
    return folder


def _csv(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def _groups(tmp_path, names=NAMES):
    return _csv(tmp_path, "groups.csv", "name,group\n" + "".join(
        f"{n},{'ctl' if i < 6 else 'pat'}\n" for i, n in enumerate(names)))


def test_run_writes_stats(run, tmp_path, capsys):
    g = _groups(tmp_path)
    c = _csv(tmp_path, "cov.csv", "name,age,height\n" + "".join(
        f"{n},{20 + i},{170 + (i * 7) % 5}\n" for i, n in enumerate(NAMES)))
    rc = main(["stats", str(run), "--groups", str(g), "--covariate", str(c),
               "--permutations", "99", "--seed", "3"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "LDA leave-one-out accuracy" in out.out and "covariate height" in out.out
    assert "run 'tubecorr evaluate" in out.out
    stats = json.loads((run / "stats" / "stats.json").read_text())
    assert stats["groups"]["seed"] == 3 and stats["groups"]["n_permutations"] == 99
    assert [c["covariate"] for c in stats["covariates"]] == ["age", "height"]
    for f in stats["files"]:
        assert (run / "stats" / f).is_file()
    # the same seed gives the same figures
    before = (run / "stats" / "stats.json").read_text()
    assert main(["stats", str(run), "--groups", str(g), "--covariate", str(c),
                 "--permutations", "99", "--seed", "3", "-q"]) == 0
    after = json.loads((run / "stats" / "stats.json").read_text())
    assert after["groups"]["global"] == json.loads(before)["groups"]["global"]


BAD = {
    "no header": ("groups", "s00,ctl\ns01,pat\n", "expected the header 'name,group'"),
    "wrong columns": ("groups", "name,label\ns00,ctl\n", "expected the header 'name,group'"),
    "single group": ("groups", "name,group\n" + "".join(f"{n},ctl\n" for n in NAMES),
                     "has 1 group (ctl); a group test needs at least two"),
    "duplicate": ("groups", "name,group\ns00,a\ns01,b\ns00,b\n",
                  "name 's00' appears twice (lines 2 and 4)"),
    "line length": ("groups", "name,group\ns00,a,x\n", "line 2: 3 values for the 2 columns"),
    "non-numeric": ("covariate", "name,age\ns00,12\ns01,old\n",
                    "line 3: age of 's01' is 'old'; expected a finite number"),
    "covariate header": ("covariate", "s00,12\ns01,13\n",
                         "expected the header 'name,<covariate>"),
    "empty": ("groups", "\n", "is empty"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_files_one_line_nothing_written(run, tmp_path, capsys, case):
    option, text, message = BAD[case]
    p = _csv(tmp_path, "bad.csv", text)
    manifest = (run / "manifest.json").read_text()
    rc = main(["stats", str(run), f"--{option}", str(p), "--permutations", "99"])
    err = capsys.readouterr().err
    assert rc == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tubecorr stats: error: "), err
    assert message in lines[0] and "Traceback" not in err
    assert not (run / "stats").exists()
    assert (run / "manifest.json").read_text() == manifest


def test_too_few_per_group_and_name_mismatch(run, tmp_path, capsys):
    g = _csv(tmp_path, "g.csv", "name,group\n" + "".join(
        f"{n},{'ctl' if i < 10 else 'pat'}\n" for i, n in enumerate(NAMES)))
    assert main(["stats", str(run), "--groups", str(g), "--permutations", "99"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "too few shapes per group: pat has 2" in err[0]
    assert "at least 3" in err[0]
    assert not (run / "stats").exists()
    g = _groups(tmp_path, NAMES[:-1] + ["stranger"])
    assert main(["stats", str(run), "--groups", str(g), "--permutations", "99", "-q"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert any("shape 's11' of the run is not in the group file" in e for e in err)
    assert any("'stranger', which is not a shape of the run" in e for e in err)
    assert all(e.startswith("tubecorr stats: warning: ") for e in err)


def test_options_refused(run, tmp_path, capsys):
    g = _groups(tmp_path)
    assert main(["stats", str(run)]) == 1
    assert "give --groups CSV" in capsys.readouterr().err
    assert main(["stats", str(run), "--groups", str(g), "--alpha", "2"]) == 1
    assert "alpha must be in (0, 1)" in capsys.readouterr().err
    assert main(["stats", str(tmp_path / "nowhere"), "--groups", str(g)]) == 1
    assert "not found" in capsys.readouterr().err


@pytest.mark.slow
def test_end_to_end_on_a_real_correspondence(tmp_path, capsys):
    from igl_tubecorr.mesh import write_mesh

    shapes = bulge_shapes([2.0] * 4 + [4.0] * 4, seed=2)
    files = []
    for i, (V, F) in enumerate(bulge_meshes(shapes, n_vertices=700, seed=2)):
        files.append(tmp_path / f"t{i}.ply")
        write_mesh(files[-1], V, F)
    out = tmp_path / "run"
    assert main(["correspond", *map(str, files), "--out", str(out), "--levels", "0", "-q",
                 "--template", "24"]) == 0
    g = _csv(tmp_path, "g.csv", "name,group\n" + "".join(
        f"t{i},{'small' if i < 4 else 'large'}\n" for i in range(8)))
    capsys.readouterr()
    assert main(["stats", str(out), "--groups", str(g), "--permutations", "199"]) == 0
    stats = json.loads((out / "stats" / "stats.json").read_text())
    assert stats["groups"]["size_kept"] is True
    pair = stats["groups"]["per_point"]["pairs"][0]
    assert pair["max_normal_difference"] > 1.0  # the large bulge, outward
    assert stats["groups"]["global"]["p"] < 0.05
    manifest = json.loads((out / "manifest.json").read_text())["files"]
    assert manifest["stats/stats.json"] == "stats"
    # the report written afterwards holds the statistics section
    assert main(["evaluate", str(out), "--samples", "20", "--points", "300", "-q"]) == 0
    assert "id='statistics'" in (out / "report.html").read_text()
