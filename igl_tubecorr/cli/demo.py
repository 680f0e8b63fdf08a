"""Run the whole pipeline on a built-in example: the disks phantom population.

Generates the paper's disks phantoms (§7.1: tubes carrying a thin flange
whose position along the tube varies, each in a random pose), builds their
rigid and nonrigid MDL correspondence with the default options (an
interrupted demo continues from its checkpoints when run again), and writes
the result folder (see 'tubecorr correspond --help'), the phantoms
themselves under phantoms/ (with their ideal correspondence) and, when the
evaluation module is installed, the quality report (report.html).

  tubecorr demo                       # ./tubecorr_demo, 30 shapes, 3 levels
  tubecorr demo --n 10 --levels 2 --out /tmp/demo
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from pathlib import Path

from igl_tubecorr.errors import OptionError

HELP = "run the whole pipeline on the disks phantom population (the built-in example)"

#: files that mark a folder written by an earlier ``tubecorr demo``
_DEMO_MARKERS = ("phantoms", "correspondence.json", "checkpoints")


def add_args(parser):
    parser.add_argument("--out", default="tubecorr_demo", metavar="DIR",
                        help="result folder (default ./tubecorr_demo)")
    parser.add_argument("--n", type=int, default=30, help="number of phantoms (default 30)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--levels", type=int, default=3,
                        help="nonrigid resolution levels (default 3)")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="processes for loading and parametrizing (default 1)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a non-empty DIR that is not an earlier demo's folder")
    parser.add_argument("--quiet", action="store_true", help="no progress bars and no summary")


def _check_out(out, overwrite):
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OptionError(f"--out {out} exists and is not a folder; choose another path")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        earlier_demo = any((out / m).exists() for m in _DEMO_MARKERS)
        if not earlier_demo:
            raise OptionError(
                f"--out {out} already exists, is not empty and is not an earlier demo's "
                f"folder; add --overwrite to write into it, or choose another folder")


def find_report_writer():
    """``igl_tubecorr.evaluation``'s report writer, or None if it is not installed."""
    if importlib.util.find_spec("igl_tubecorr.evaluation") is None:
        return None
    try:
        ev = importlib.import_module("igl_tubecorr.evaluation")
    except ImportError:
        return None
    for name in ("write_report", "evaluate_folder", "report"):
        fn = getattr(ev, name, None)
        if callable(fn):
            return fn
    return None


def run(args) -> int:
    from igl_tubecorr.cli.correspond import summary
    from igl_tubecorr.correspondence.pipeline import CheckpointMismatchError, correspond
    from igl_tubecorr.phantoms import make_population

    if args.n < 2:
        raise OptionError(f"--n must be at least 2 (a population); got {args.n}")
    _check_out(args.out, args.overwrite)
    out = Path(args.out)
    progress = (not args.quiet) and sys.stderr.isatty()
    pop = make_population("disks", args.n, seed=args.seed)
    names = [f"disk_{i:02d}" for i in range(len(pop.meshes))]
    kwargs = dict(names=names, levels=args.levels, out=out, jobs=args.jobs, progress=progress)
    try:
        # an interrupted demo continues where it stopped
        result = correspond(pop.meshes, resume=True, **kwargs)
    except CheckpointMismatchError:
        if not args.quiet:
            print(f"(the checkpoints in {out} are from another demo run: starting over)")
        result = correspond(pop.meshes, resume=False, **kwargs)
    pop.save(out / "phantoms")
    if not args.quiet:
        print("\n".join(summary(result, out)))
    writer = find_report_writer()
    if writer is None:
        if not args.quiet:
            print("(the evaluation module is not installed: no report written)")
        return 0
    kwargs = {}
    if "progress" in inspect.signature(writer).parameters:
        kwargs["progress"] = progress
    report = writer(out, **kwargs)
    path = Path(report) if isinstance(report, (str, Path)) else out / "report.html"
    if not args.quiet:
        print(f"report: {path}")
    return 0
