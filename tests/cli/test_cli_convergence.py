"""Convergence you can see (issue 15): caps and time limits warn, name the level, and are
recorded; --maxiter, --gtol and --time-limit reach the stages; the API's maxiter too."""

import json
import re

import pytest

from igl_tubecorr.cli.main import main

FAST = ["--landmarks", "400"]


def test_a_capped_level_warns_once_on_one_line_and_is_recorded(mesh_files, tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["correspond", *mesh_files, "--out", str(out), "--levels", "2",
                 "--maxiter", "2,1", *FAST])
    assert code == 0
    cap = capsys.readouterr()
    warn = [ln for ln in cap.err.splitlines() if "warning" in ln]
    assert len(warn) == 2, cap.err
    assert re.match(r"tubecorr correspond: warning: nonrigid level 1 stopped at its iteration "
                    r"cap \(2\) before converging; largest gradient component [0-9.e-]+ against "
                    r"the tolerance 0.005; raise the cap with --maxiter", warn[0]), warn[0]
    assert "nonrigid level 2 stopped at its iteration cap (1)" in warn[1]
    assert "NOT converged: level_1, level_2" in cap.out
    info = json.loads((out / "correspondence.json").read_text())
    conv = info["convergence"]
    assert conv["level_1"]["stop"] == "maxiter" and conv["level_1"]["converged"] is False
    assert conv["level_1"]["maxiter"] == 2 and conv["level_2"]["maxiter"] == 1
    assert info["stages"]["level_1"]["iterations"] == 2


def test_default_levels_end_by_their_convergence_test(mesh_files, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["correspond", *mesh_files, "--out", str(out), "--levels", "2", *FAST]) == 0
    cap = capsys.readouterr()
    assert "warning" not in cap.err, cap.err
    conv = json.loads((out / "correspondence.json").read_text())["convergence"]
    for key in ("level_1", "level_2"):
        assert conv[key]["stop"] in ("gtol", "flat") and conv[key]["converged"], conv
        assert conv[key]["iterations"] < conv[key]["maxiter"]


def test_gtol_reaches_the_nonrigid_stage(mesh_files, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["correspond", *mesh_files, "--out", str(out), "--levels", "1",
                 "--gtol", "0.5", *FAST]) == 0
    info = json.loads((out / "correspondence.json").read_text())
    # level 1 stops at G * 2^-1 (4 shapes: no population scaling below 30)
    assert info["stages"]["level_1"]["gtol"] == pytest.approx(0.25)


def test_time_limit_stops_the_run_and_says_so(mesh_files, tmp_path, capsys):
    out = tmp_path / "run"
    # a limit that has passed when the rigid stage ends: every level is skipped
    assert main(["correspond", *mesh_files, "--out", str(out), "--levels", "2",
                 "--time-limit", "0.001", *FAST]) == 0
    cap = capsys.readouterr()
    assert ("warning: the time limit of 0.001 s was reached: nonrigid levels 1, 2 skipped; "
            "the result is that of the rigid stage") in cap.err
    info = json.loads((out / "correspondence.json").read_text())
    assert info["skipped_levels"] == [1, 2] and info["time_limit"] == 0.001
    assert "level_1" not in info["mdl"]


@pytest.mark.parametrize("opts,expected", [
    (["--maxiter", "0"], "--maxiter must be whole numbers >= 1"),
    (["--maxiter", "4,x"], "--maxiter must be whole numbers >= 1"),
    (["--gtol", "-1"], "--gtol must be a positive number"),
    (["--time-limit", "soon"], "--time-limit must be a positive duration"),
    (["--time-limit", "0s"], "--time-limit must be a positive duration"),
])
def test_bad_convergence_options_are_refused_before_any_work(mesh_files, tmp_path, capsys,
                                                             opts, expected):
    out = tmp_path / "run"
    assert main(["correspond", *mesh_files, "--out", str(out), *opts]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0], err
    assert not out.exists()


def test_durations_parse_with_units():
    from igl_tubecorr.cli.correspond import parse_duration, parse_maxiter

    assert parse_duration("90") == 90 and parse_duration("90s") == 90
    assert parse_duration("20m") == 1200 and parse_duration("2h") == 7200
    assert parse_maxiter("400,200,100") == (400, 200, 100) and parse_maxiter("7") == 7


def test_api_maxiter_is_the_nonrigid_caps(mesh_files):
    import warnings

    from igl_tubecorr.correspondence import correspond
    from igl_tubecorr.errors import ConvergenceWarning

    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = correspond(mesh_files, levels=2, maxiter=(3, 2), n_landmarks=400)
    assert [r["iterations"] for k, r in res.info["stages"].items() if k != "rigid"] == [3, 2]
    msgs = [str(x.message) for x in w if issubclass(x.category, ConvergenceWarning)]
    assert len(msgs) == 2 and "nonrigid level 1" in msgs[0]
