"""The rules every ``tubecorr`` subcommand follows (issue 16).

- ``-v/--verbose`` and ``-q/--quiet`` are accepted by every subcommand, before or after
  its name; ``--no-progress`` is a deprecated spelling of ``--quiet``.
- Progress bars only on a terminal (``args.progress``), never into a log file.
- The examples in every ``--help`` parse as shown.
- ``fit`` reuses the run's recorded load options by default.
"""

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support.folders import make_folder

import igl_tubecorr
from igl_tubecorr.cli.main import DESCRIPTION, _subcommand_modules, build_parser, main
from igl_tubecorr.evaluation._geometry import apply, to_matrix
from igl_tubecorr.mesh import write_mesh
from igl_tubecorr.mesh._testing import tube
from igl_tubecorr.model import ShapeModel

COMMANDS = [name for name, _ in _subcommand_modules()]


def _subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return parser, action.choices


def test_every_command_is_listed():
    # the rules below are checked on every subcommand, so make sure they are found
    assert {"check", "correspond", "evaluate", "fit", "demo", "phantoms"} <= set(COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_verbose_and_quiet_on_every_subcommand(command):
    _, subs = _subparsers()
    opts = subs[command]._option_string_actions
    for flag in ("-v", "--verbose", "-q", "--quiet", "--no-progress"):
        assert flag in opts, f"tubecorr {command} does not accept {flag}"


def _parse(argv):
    parser = build_parser()
    from igl_tubecorr.cli.main import _common_options

    return _common_options(parser.parse_args(argv))


@pytest.mark.parametrize("where", ["before", "after"])
@pytest.mark.parametrize("flag,dest", [("-v", "verbose"), ("--verbose", "verbose"),
                                       ("-q", "quiet"), ("--quiet", "quiet")])
def test_common_flags_before_or_after(where, flag, dest):
    base = ["check", "a.ply"]
    argv = [flag, *base] if where == "before" else [*base, flag]
    args = _parse(argv)
    assert getattr(args, dest) is True
    other = {"verbose": "quiet", "quiet": "verbose"}[dest]
    assert getattr(args, other) is False


def test_quiet_defined_by_a_command_itself_still_merges():
    # --quiet given before the command or -q after it: both count
    args = _parse(["--quiet", "correspond", "a.ply", "b.ply", "--out", "x"])
    assert args.quiet is True and args.progress is False
    args = _parse(["correspond", "a.ply", "b.ply", "--out", "x", "-q"])
    assert args.quiet is True


def test_no_progress_is_a_deprecated_alias(capsys):
    args = _parse(["evaluate", "run1", "--no-progress"])
    assert args.quiet is True and args.progress is False and args.no_progress is True
    assert "deprecated" in capsys.readouterr().err


def test_progress_only_on_a_terminal(monkeypatch):
    class FakeTTY:
        def isatty(self):
            return True

        def write(self, s):
            return len(s)

        def flush(self):
            pass

    args = _parse(["evaluate", "run1"])
    assert args.progress is False  # pytest's captured stderr is not a terminal
    monkeypatch.setattr(sys, "stderr", FakeTTY())
    assert _parse(["evaluate", "run1"]).progress is True
    assert _parse(["evaluate", "run1", "--quiet"]).progress is False


def test_check_with_verbose_after_the_file(tmp_path, capsys):
    # "tubecorr check f -v" used to fail: -v was only known before the command
    V, F = tube(n_around=8, n_along=4)
    p = tmp_path / "t.ply"
    write_mesh(p, V, F)
    assert main(["check", str(p), "-v"]) == 0
    assert "OK" in capsys.readouterr().out
    assert main(["check", str(p), "--quiet"]) == 0


# ------------------------------------------------------------- help examples ---

def _examples(text):
    """The example command lines of a help text: indented lines starting 'tubecorr '."""
    out = []
    for line in text.splitlines():
        m = re.match(r"^\s+(tubecorr\s.*)$", line)
        if m:
            # the main help puts a description after two or more spaces
            cmd = re.split(r"\s{3,}(?=[a-z])", m.group(1))[0] if "#" not in m.group(1) \
                else m.group(1)
            out.append(cmd)
    return out


def _all_examples():
    found = [("main", e) for e in _examples(DESCRIPTION)]
    for name, module in _subcommand_modules():
        found += [(name, e) for e in _examples(module.__doc__ or "")]
    return found


def test_help_has_examples():
    names = {n for n, _ in _all_examples()}
    assert {"main", "correspond", "evaluate", "fit", "demo"} <= names


@pytest.mark.parametrize("where,example", _all_examples())
def test_help_examples_parse(where, example):
    argv = shlex.split(example, comments=True)
    assert argv[0] == "tubecorr"
    try:
        args = build_parser().parse_args(argv[1:])
    except SystemExit as e:  # argparse refused it
        pytest.fail(f"example in {where} --help does not parse: {example!r} ({e})")
    assert getattr(args, "_run", None) is not None


def test_evaluate_help_example_runs(tmp_path, capsys):
    # an example run as shown (on a small folder named as in the example)
    out, *_ = make_folder(tmp_path)
    example = next(e for n, e in _all_examples() if n == "evaluate" and "--jobs" in e)
    argv = shlex.split(example, comments=True)[1:]
    argv[argv.index("run1")] = str(out)
    rc = main(argv + ["--samples", "6", "--points", "200", "--max-modes", "1"])
    assert rc == 0
    assert (out / "report.html").is_file()


# ------------------------------------------------------------- progress in logs ---

def test_no_progress_bars_in_a_log_file(tmp_path):
    out, *_ = make_folder(tmp_path)
    env = dict(os.environ, PYTHONPATH=str(Path(igl_tubecorr.__file__).parents[1]))
    log = tmp_path / "log.txt"
    with open(log, "w") as fh:
        rc = subprocess.run([sys.executable, "-m", "igl_tubecorr", "evaluate", str(out),
                             "--samples", "6", "--points", "200", "--max-modes", "1"],
                            stdout=fh, stderr=subprocess.STDOUT, env=env, timeout=600).returncode
    text = log.read_text()
    assert rc == 0, text
    assert "\r" not in text and "it/s" not in text and "%|" not in text
    assert "report.html" in text


# ------------------------------------------------------------- fit and the run ---

def _fit_folder(tmp_path, options):
    out, U, F, X, _ = make_folder(tmp_path)
    info = json.loads((out / "correspondence.json").read_text())
    info["options"] = options
    (out / "correspondence.json").write_text(json.dumps(info))
    model = ShapeModel().fit(X)
    shape = model.reconstruct(np.array([0.5]) * np.sqrt(model.eigenvalues_[:1]))
    V = apply(to_matrix(np.eye(3), [1.0, 2.0, 3.0]), shape)
    # a second, small component far away: only --largest-component makes this a tube
    Vs = V[:len(V)] * 0.05 + np.array([50.0, 0, 0])
    mesh = tmp_path / "two_parts.ply"
    write_mesh(mesh, np.vstack([V, Vs]), np.vstack([F, F + len(V)]))
    return out, mesh


def test_fit_reuses_the_runs_load_options(tmp_path, capsys):
    out, mesh = _fit_folder(tmp_path, {"largest_component": True, "units": "mm"})
    rc = main(["fit", str(out), str(mesh), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    res = json.loads(captured.out)
    assert res["load_options"]["largest_component"] is True
    assert res["load_options_from_run"] == ["--largest-component"]
    assert res["units"] == "mm"
    rc = main(["fit", str(out), str(mesh)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "load options from the run: --largest-component" in text
    assert re.search(r"mean distance mesh -> fitted model: \S+ mm", text)


def test_fit_run_options_ignored(tmp_path, capsys):
    out, mesh = _fit_folder(tmp_path, {"largest_component": True})
    rc = main(["fit", str(out), str(mesh), "--run-options", "ignored"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "component" in err and "Traceback" not in err
    # without a recorded option the same mesh is refused too: the option came from the run
    out2, mesh2 = _fit_folder(tmp_path / "b", {"largest_component": False})
    assert main(["fit", str(out2), str(mesh2)]) == 1
    capsys.readouterr()
