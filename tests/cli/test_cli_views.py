"""The command-line items of the views issue, each with its exact command line."""

import json
import re

import pytest

from igl_tubecorr.cli.main import _subcommand_modules, main
from igl_tubecorr.mesh import write_mesh
from igl_tubecorr.mesh._testing import torus

COMMANDS = [name for name, _ in _subcommand_modules()]


def _help(command, capsys):
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


# ------------------------------------------------------------------- --remesh
def test_remesh_flag_does_not_swallow_the_mesh(small_tubes, tmp_path, capsys):
    # tubecorr parametrize --remesh t0.ply --out d
    out = tmp_path / "d"
    rc = main(["parametrize", "--remesh", str(small_tubes[0]), "--out", str(out), "--no-png"])
    assert rc == 0, capsys.readouterr().err
    assert (out / "t0.ply").is_file()
    rec = json.loads((out / "parametrization.json").read_text())
    assert list(rec) == ["t0"]


def test_remesh_edge_takes_the_length(small_tubes, tmp_path, capsys):
    # tubecorr parametrize --remesh-edge 0.3 t0.ply --out d
    out = tmp_path / "d"
    assert main(["parametrize", "--remesh-edge", "0.3", str(small_tubes[0]), "--out", str(out),
                 "--no-png"]) == 0
    coarse = tmp_path / "c"
    assert main(["parametrize", "--remesh-edge", "0.6", str(small_tubes[0]), "--out",
                 str(coarse), "--no-png"]) == 0
    fine = json.loads((out / "parametrization.json").read_text())["t0"]["n_vertices"]
    rough = json.loads((coarse / "parametrization.json").read_text())["t0"]["n_vertices"]
    assert fine > 2 * rough  # the edge length was used, not swallowed or ignored


def test_remesh_edge_refuses_a_bad_length(small_tubes, tmp_path, capsys):
    # tubecorr check --remesh-edge -1 t0.ply
    assert main(["check", "--remesh-edge", "-1", str(small_tubes[0])]) == 1
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err]
    assert "--remesh-edge must be a positive edge length" in err


# ------------------------------------------------------- parametrize's QC
def test_parametrize_prints_the_qc_and_warnings_of_check(small_tubes, tmp_path, capsys,
                                                         caplog):
    # the same file twice: check warns that they are duplicates; so must parametrize
    twin = tmp_path / "twin" / "t0.ply"
    twin.parent.mkdir()
    twin.write_bytes(small_tubes[0].read_bytes())
    assert main(["check", str(small_tubes[0]), str(twin)]) == 0
    check_qc = [ln.strip() for ln in capsys.readouterr().out.splitlines()
                if ln.strip().startswith("qc:")]
    check_warn = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(check_qc) == 2 and any("duplicate" in w for w in check_warn)
    caplog.clear()
    # tubecorr parametrize t0.ply twin/t0.ply --out d --no-png
    assert main(["parametrize", str(small_tubes[0]), str(twin), "--out", str(tmp_path / "d"),
                 "--no-png"]) == 0
    par_qc = [ln.strip() for ln in capsys.readouterr().out.splitlines()
              if ln.strip().startswith("qc:")]
    assert par_qc == check_qc
    assert [r.getMessage() for r in caplog.records if r.levelname == "WARNING"] == check_warn


# ---------------------------------------------------------------- genus 1
def test_genus_one_error_suggests_fix_topology(tmp_path, capsys):
    # tubecorr check torus.ply
    path = tmp_path / "torus.ply"
    write_mesh(path, *torus())
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr().out
    assert "genus 1" in out and "--fix-topology" in out


# ------------------------------------------------------- unreadable inputs
def test_two_unreadable_inputs_print_no_count_first(tmp_path, capsys):
    # tubecorr correspond a.ply b.ply --out run
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    a.write_text("not a mesh")
    b.write_text("nor this")
    assert main(["correspond", str(a), str(b), "--out", str(tmp_path / "run")]) == 1
    got = capsys.readouterr()
    assert "corresponded" not in got.out + got.err
    assert "error" in got.err


# ------------------------------------------------------------- usage errors
def test_levels_list_is_one_line(tmp_path, capsys):
    # tubecorr correspond a.ply b.ply --out run --levels 2,3
    with pytest.raises(SystemExit) as e:
        main(["correspond", "a.ply", "b.ply", "--out", str(tmp_path / "run"), "--levels",
              "2,3"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err]
    assert "--levels" in err and "'2,3'" in err and "usage:" not in err


# -------------------------------------------------------------------- help
@pytest.mark.parametrize("command", ["correspond", "demo", "evaluate", "fit", "export"])
def test_result_folder_is_run_in_every_help(command, capsys):
    text = _help(command, capsys)
    assert "RUN" in text
    assert not re.search(r"\b(OUT_DIR|MODEL_DIR)\b", text)


def test_quiet_is_shown_in_every_help(capsys):
    for command in COMMANDS:
        text = _help(command, capsys)
        assert re.search(r"-q, --quiet", text), command


def test_every_format_list_has_vtu(capsys):
    lists = 0
    for command in COMMANDS:
        for found in re.findall(r"PLY, OBJ[^)]*\)", " ".join(_help(command, capsys).split())):
            lists += 1
            assert "VTU" in found, (command, found)
    assert lists >= 3


def test_export_help_says_variances_and_frames(capsys):
    text = " ".join(_help("export", capsys).split())
    assert "pcaVariance is model.npz's per-landmark variances x n_points" in text
    assert "modes in the model frame" in text
    assert "mean.vtp and modes/*.vtp (all three in the model frame" in text


# --------------------------------------------------------- evaluate --units
def test_evaluate_units_relabels_without_touching_the_run(small_run, capsys):
    # tubecorr evaluate RUN --units mm --samples 10 --points 200 --quiet
    before = (small_run / "correspondence.json").read_bytes()
    model = (small_run / "model.npz").read_bytes()
    rc = main(["evaluate", str(small_run), "--units", "mm", "--samples", "10", "--points",
               "200", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    m = json.loads((small_run / "metrics.json").read_text())
    assert m["units"] == "mm" and m["units_source"] == "evaluate"
    page = (small_run / "report.html").read_text()
    assert "Lengths are in <b>mm</b> (as given to 'tubecorr evaluate --units'" in page
    assert "[mm]" in page and "mesh units" not in page
    assert (small_run / "correspondence.json").read_bytes() == before
    assert (small_run / "model.npz").read_bytes() == model
    # the modes stay within the training scores, unless asked
    for r in m["mode_range"]["modes"]["nonrigid"]:
        lo, hi = r["range_sd"]
        tlo, thi = r["training_sd"]
        assert tlo - 1e-9 <= lo < 0 < hi <= thi + 1e-9 and max(-lo, hi) <= 2 + 1e-9


def test_evaluate_mode_range_is_exact_when_asked(small_run, capsys):
    # tubecorr evaluate RUN --mode-range 3 --samples 10 --points 200 --quiet --no-export
    assert main(["evaluate", str(small_run), "--mode-range", "3", "--samples", "10",
                 "--points", "200", "--quiet", "--no-export"]) == 0
    m = json.loads((small_run / "metrics.json").read_text())
    assert m["mode_range"]["within_training_scores"] is False
    assert all(r["range_sd"] == [-3.0, 3.0] for r in m["mode_range"]["modes"]["nonrigid"])


def test_evaluate_refuses_a_bad_mode_range(small_run, capsys):
    # tubecorr evaluate RUN --mode-range 0
    assert main(["evaluate", str(small_run), "--mode-range", "0"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err] and "--mode-range must be a positive" in err
