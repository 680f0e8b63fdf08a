"""Entry point of the ``tubecorr`` command (also ``python -m igl_tubecorr``)."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import pkgutil
import sys
from pathlib import Path

from igl_tubecorr import __version__
from igl_tubecorr.errors import TubecorrError

#: order in which subcommands are listed in ``--help`` (the pipeline's order);
#: modules not named here are listed after these, alphabetically.
ORDER = [
    "demo",
    "check",
    "phantoms",
    "parametrize",
    "correspond",
    "evaluate",
    "fit",
    "filter",
]

DESCRIPTION = """\
Dense point correspondences and statistical shape models for populations of
tubular surfaces (vessels, airways, colons, punctured bones).

Typical use:
  tubecorr demo                          run the whole pipeline on a phantom
  tubecorr check meshes/*.vtk            is every file a valid tube?
  tubecorr correspond meshes/*.vtk --out run1
  tubecorr evaluate run1                 quality measures and report.html

Every command takes -v/--verbose (log what each stage does) and -q/--quiet
(no progress bars and no summary), before or after the command's name.
Progress bars are drawn only when stderr is a terminal, never into a log file.

Run 'tubecorr <command> --help' for the options of one command.
"""

#: the options every subcommand accepts, before or after its name: (flags, dest, help)
COMMON_OPTIONS = (
    (("-v", "--verbose"), "verbose", "log what each stage does (to stderr)"),
    (("-q", "--quiet"), "quiet", "no progress bars and no summary (only errors and warnings)"),
)

#: the deprecated spelling of --quiet (phantoms had it); accepted everywhere, hidden
DEPRECATED_ALIASES = {"--no-progress": "--quiet"}


def _subcommand_modules():
    import igl_tubecorr.cli as pkg

    names = [m.name for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_")]
    names = [n for n in names if n != "main"]
    names.sort(key=lambda n: (ORDER.index(n) if n in ORDER else len(ORDER), n))
    for name in names:
        module = importlib.import_module(f"igl_tubecorr.cli.{name}")
        if hasattr(module, "add_args") and hasattr(module, "run"):
            yield name.replace("_", "-"), module


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tubecorr",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"tubecorr {__version__}")
    # before the command: stored under their own names, merged in _common_options()
    for flags, dest, help_ in COMMON_OPTIONS:
        parser.add_argument(*flags, dest=f"_global_{dest}", action="store_true", help=help_)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module in _subcommand_modules():
        doc = (module.__doc__ or "").strip()
        p = sub.add_parser(
            name,
            help=getattr(module, "HELP", doc.splitlines()[0] if doc else ""),
            description=doc or None,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_args(p)
        _add_common_options(p)
        p.set_defaults(_run=module.run)
    return parser


def _add_common_options(p):
    """-v/--verbose, -q/--quiet and the deprecated --no-progress on a subcommand's parser,
    those it does not define itself (its own definition, same meaning, is kept)."""
    have = p._option_string_actions
    for flags, dest, help_ in COMMON_OPTIONS:
        flags = [f for f in flags if f not in have]
        if flags and dest not in {a.dest for a in p._actions}:
            p.add_argument(*flags, dest=dest, action="store_true", help=help_)
        elif flags:
            # the module defines --quiet but not -q: add the short spelling to the same dest
            p.add_argument(*flags, dest=dest, action="store_true", help=argparse.SUPPRESS)
    for old in DEPRECATED_ALIASES:
        if old not in have:
            p.add_argument(old, dest="no_progress", action="store_true", help=argparse.SUPPRESS)


def _common_options(args):
    """Merge the options given before and after the command; set ``args.progress``.

    ``args.quiet`` and ``args.verbose`` are True if given on either side; the
    deprecated ``--no-progress`` means ``--quiet`` (with a warning on stderr);
    ``args.progress`` is True only if not quiet and stderr is a terminal, the
    one rule for progress bars of every command.
    """
    for _, dest, _ in COMMON_OPTIONS:
        setattr(args, dest, bool(getattr(args, dest, False) or
                                 getattr(args, f"_global_{dest}", False)))
    if getattr(args, "no_progress", False):
        print("tubecorr: warning: --no-progress is deprecated; use --quiet", file=sys.stderr)
        args.quiet = True
    # commands that read the old spelling see the same choice
    args.no_progress = args.quiet
    args.progress = (not args.quiet) and _stderr_is_terminal()
    return args


def _stderr_is_terminal():
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed stderr
        return False


def main(argv=None) -> int:
    """Run ``tubecorr`` with ``argv`` (default ``sys.argv[1:]``); return the exit code.

    Ctrl-C at any moment (also while the subcommands are imported or the
    arguments parsed) prints one line and returns 130.
    """
    try:
        return _main(argv)
    except KeyboardInterrupt:
        return _interrupted(None, process_exit=argv is None)


def _interrupted(args, *, process_exit):
    command = getattr(args, "command", None)
    resumable = hasattr(args, "resume") and (Path(args.out) / "checkpoints").is_dir()
    hint = " (run it again with --resume to continue)" if resumable else ""
    if process_exit:
        # the process is ending: a second Ctrl-C during its clean-up must not print
        # a traceback either
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)
    print(f"tubecorr{' ' + command if command else ''}: interrupted{hint}", file=sys.stderr,
          flush=True)
    return 130


@contextlib.contextmanager
def _one_line_warnings(command):
    """The library's warnings (e.g. ConvergenceWarning) as one line each on stderr."""
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"tubecorr {command}: warning: {message}", file=sys.stderr, flush=True)

    from igl_tubecorr.errors import TubecorrWarning

    with warnings.catch_warnings():
        warnings.filterwarnings("always", category=TubecorrWarning)
        warnings.showwarning = show
        yield


def _main(argv):
    from igl_tubecorr._interrupt import deferred_interrupt

    with deferred_interrupt():  # imports are never cut in half by Ctrl-C
        parser = build_parser()
    args = _common_options(parser.parse_args(argv))
    if getattr(args, "_run", None) is not None:
        with deferred_interrupt():
            # trimesh catches BaseException around its imports: a Ctrl-C there would
            # be swallowed, leaving it half-imported; it is needed by every command
            import trimesh  # noqa: F401
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 2
    from igl_tubecorr._io import cli_option_names

    try:
        with cli_option_names(), _one_line_warnings(args.command):
            return int(args._run(args) or 0)
    except TubecorrError as e:
        print(f"tubecorr {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return _interrupted(args, process_exit=argv is None)
    except OSError as e:
        # output folders that cannot be written, disks that are full, ...
        print(f"tubecorr {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
