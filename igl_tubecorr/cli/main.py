"""Entry point of the ``tubecorr`` command (also ``python -m igl_tubecorr``)."""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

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

Run 'tubecorr <command> --help' for the options of one command.
"""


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
    parser.add_argument(
        "-v", "--verbose", action="store_true", help="log what each stage does (to stderr)"
    )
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
        p.set_defaults(_run=module.run)
    return parser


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
    hint = " (run it again with --resume to continue)" if hasattr(args, "resume") else ""
    if process_exit:
        # the process is ending: a second Ctrl-C during its clean-up must not print
        # a traceback either
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)
    print(f"tubecorr{' ' + command if command else ''}: interrupted{hint}", file=sys.stderr,
          flush=True)
    return 130


def _main(argv):
    from igl_tubecorr._interrupt import deferred_interrupt

    with deferred_interrupt():  # imports are never cut in half by Ctrl-C
        parser = build_parser()
    args = parser.parse_args(argv)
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
        with cli_option_names():  # errors name --overwrite, not overwrite=True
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
