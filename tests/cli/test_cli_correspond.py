"""``tubecorr correspond``: errors before any output, refusing to mix results, a run, resume."""

import json

import numpy as np
import pytest

from igl_tubecorr.cli.main import main


def _one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("tubecorr correspond: error: ")
    return err[0]


def test_missing_file_nothing_written(mesh_files, tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["correspond", *mesh_files, str(tmp_path / "nope.ply"), "--out", str(out)])
    assert code == 1
    assert "nope.ply: file not found" in _one_error_line(capsys)
    assert not out.exists()


def test_unreadable_file_nothing_written(mesh_files, tmp_path, capsys):
    bad = tmp_path / "garbage.ply"
    bad.write_text("this is not a mesh\n")
    out = tmp_path / "run"
    code = main(["correspond", *mesh_files, str(bad), "--out", str(out), "--quiet"])
    assert code == 1
    assert "garbage.ply" in _one_error_line(capsys)
    assert not out.exists()


def test_existing_folder_refused(mesh_files, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["correspond", *mesh_files, "--out", str(out)]) == 1
    line = _one_error_line(capsys)
    assert "already exists and is not empty" in line and "--overwrite" in line
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert main(["correspond", *mesh_files, "--out", str(out), "--resume",
                 "--overwrite"]) == 1
    assert "contradict" in _one_error_line(capsys)


def test_bad_option_values(mesh_files, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["correspond", *mesh_files, "--out", str(out), "--levels", "-1"]) == 1
    assert "levels must be" in _one_error_line(capsys)
    assert main(["correspond", *mesh_files, "--out", str(out), "--lambda-c", "0"]) == 1
    assert "--lambda-c must be a positive number" in _one_error_line(capsys)
    assert not out.exists()


def test_run_summary_resume_overwrite(mesh_files, tmp_path, capsys):
    out = tmp_path / "run"
    args = ["correspond", *mesh_files, "--out", str(out), "--levels", "0", "--landmarks", "300",
            "--template", "16"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "initial" in text and "rigid" in text and str(out) in text
    names = [f"tube{i}" for i in range(4)]
    assert sorted(p.stem for p in (out / "corresponded").iterdir()) == names
    info = json.loads((out / "correspondence.json").read_text())
    assert info["options"]["n_landmarks"] == 300
    assert info["resumed"] == []
    # a finished run resumes from its checkpoints without recomputing
    assert main([*args, "--resume"]) == 0
    assert "resumed: preprocess, rigid" in capsys.readouterr().out
    # other options on resume are refused, with what differs
    assert main([*args[:-2], "--template", "16", "--alpha-rho", "0.3", "--resume"]) == 1
    assert "option alpha_rho" in _one_error_line(capsys)
    # --overwrite replaces the results, dropping shapes no longer given
    assert main(["correspond", *mesh_files[:3], "--out", str(out), "--levels", "0",
                 "--landmarks", "300", "--template", "16", "--overwrite", "--quiet"]) == 0
    assert sorted(p.stem for p in (out / "corresponded").iterdir()) == names[:3]
    assert json.loads((out / "correspondence.json").read_text())["names"] == names[:3]


@pytest.mark.parametrize("opts, expected", [
    (["--lambda-c", "-1"], "--lambda-c must be a positive number"),
    (["--alpha-rho", "-0.1"], "--alpha-rho must be a number >= 0"),
    (["--round-gains", "20"], "--round-gains must be two numbers >= 0"),
    (["--round-gains", "20,-1"], "--round-gains must be two numbers >= 0"),
    (["--round-gains", "a,b"], "--round-gains must be two numbers >= 0"),
    (["--landmarks", "5"], "--landmarks must be at least 10"),
    (["--template", "2"], "--template must be at least 3"),
    (["--height", "0"], "--height must be a positive number"),
    (["--jobs", "0"], "--jobs must be at least 1"),
    (["--cap-fraction", "0.1"], "--cap-fraction only applies with --puncture"),
    (["--puncture", "--cap-fraction", "0.7"], "--cap-fraction must be a number in (0, 0.5)"),
])
def test_option_errors_name_the_cli_options(mesh_files, tmp_path, capsys, opts, expected):
    out = tmp_path / "run"
    assert main(["correspond", *mesh_files, "--out", str(out), *opts]) == 1
    line = _one_error_line(capsys)
    assert expected in line
    for python_name in ("lambda_c", "alpha_rho", "n_landmarks", "n_around"):
        assert python_name not in line
    assert not out.exists()


def test_round_gains_reach_the_nonrigid_options(mesh_files, tmp_path, capsys, monkeypatch):
    import igl_tubecorr.correspondence.pipeline as pipeline
    from igl_tubecorr.correspondence.options import CorrespondOptions
    from igl_tubecorr.errors import OptionError

    seen = {}

    def spy(meshes, **kw):
        seen["gains"] = CorrespondOptions.from_keywords(
            round_gains=kw["round_gains"]).nonrigid.round_gains
        raise OptionError("stopped by the test")

    monkeypatch.setattr(pipeline, "correspond", spy)
    assert main(["correspond", *mesh_files, "--out", str(tmp_path / "run"),
                 "--round-gains", "20,9"]) == 1
    assert "stopped by the test" in _one_error_line(capsys)
    assert seen["gains"] == (20.0, 9.0)


def test_folder_as_mesh(mesh_files, tmp_path, capsys):
    somedir = tmp_path / "somedir"
    somedir.mkdir()
    out = tmp_path / "run"
    assert main(["correspond", *mesh_files, str(somedir), "--out", str(out)]) == 1
    assert "is a folder, not a mesh file" in _one_error_line(capsys)
    assert not out.exists()


def test_two_shapes_run_with_a_note(mesh_files, tmp_path, capsys, monkeypatch):
    import igl_tubecorr.correspondence.pipeline as pipeline

    calls = []
    # the result: one entry per shape corresponded (the note counts them)
    monkeypatch.setattr(pipeline, "correspond",
                        lambda meshes, **kw: calls.append(meshes) or list(meshes))
    out = tmp_path / "run"
    assert main(["correspond", *mesh_files[:2], "--out", str(out), "--quiet"]) == 0
    assert calls == [mesh_files[:2]]
    err = capsys.readouterr().err
    assert "note: 2 shapes" in err and "need at least 3" in err
    assert main(["correspond", *mesh_files[:3], "--out", str(tmp_path / "r3"), "--quiet"]) == 0
    assert "note:" not in capsys.readouterr().err


def _area(V, F):
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]),
                                axis=1).sum()


def test_cap_fraction_reaches_the_puncture(tmp_path, capsys):
    from igl_tubecorr.mesh import read_mesh, write_mesh
    from igl_tubecorr.mesh._testing import closed_tube

    paths = []
    for k in range(3):
        V, F = closed_tube(24, 20, radius=1.0 + 0.1 * k)
        p = tmp_path / f"closed{k}.ply"
        write_mesh(p, V * 10.0, F)
        paths.append(str(p))
    counts = {}
    for frac in ("0.03", "0.15"):
        out = tmp_path / f"run{frac}"
        assert main(["correspond", *paths, "--out", str(out), "--puncture", "--cap-fraction",
                     frac, "--levels", "0", "--landmarks", "200", "--template", "12",
                     "--quiet"]) == 0
        # inputs/ holds the whole closed input (the tube is its first n_tube_vertices),
        # with the two cut loops inserted: the same surface, a few more vertices
        V, Fs = read_mesh(out / "inputs" / "closed0.ply")
        V0, F0 = closed_tube(24, 20, radius=1.0)
        assert len(V) > len(V0)
        assert _area(V, Fs) == pytest.approx(_area(10.0 * V0, F0), rel=1e-3)
        with np.load(out / "coords" / "closed0.npz") as z:
            counts[frac] = int(z["n_tube_vertices"])
        opts = json.loads((out / "correspondence.json").read_text())["options"]
        assert opts["cap_fraction"] == float(frac)
    # a larger cap removes more of the surface
    assert counts["0.15"] < counts["0.03"]


def test_units_reach_the_library(mesh_files, tmp_path, capsys, monkeypatch):
    import igl_tubecorr.correspondence.pipeline as pipeline

    calls = []
    monkeypatch.setattr(pipeline, "correspond",
                        lambda meshes, **kw: calls.append(kw) or list(meshes))
    out = tmp_path / "run"
    assert main(["correspond", *mesh_files, "--out", str(out), "--quiet", "--units", "mm"]) == 0
    assert calls[0]["units"] == "mm"
    assert main(["correspond", *mesh_files, "--out", str(out), "--quiet"]) == 0
    assert calls[1]["units"] is None
    assert main(["correspond", *mesh_files, "--out", str(tmp_path / "r2"), "--units", " "]) == 1
    assert "--units must name a length unit" in _one_error_line(capsys)
