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

import sys
from pathlib import Path

from igl_tubecorr.errors import OptionError

HELP = "run the whole pipeline on the disks phantom population (the built-in example)"

#: the record ``tubecorr demo`` writes first into its folder (with its options); together
#: with ``phantoms/phantoms.json`` it marks a folder an earlier demo may continue
MARKER = "demo.json"
_MADE_BY = "tubecorr demo"


def add_args(parser):
    parser.add_argument("--out", default="tubecorr_demo", metavar="RUN",
                        help="result folder (default ./tubecorr_demo)")
    parser.add_argument("--n", type=int, default=30, help="number of phantoms (default 30)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--levels", type=int, default=3,
                        help="nonrigid resolution levels (default 3)")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="processes for loading and parametrizing, and for the "
                             "evaluation's per-shape fits (default 1)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a non-empty RUN that is not an earlier demo's folder")


def is_demo_folder(out):
    """True if ``out`` was written by ``tubecorr demo``: it has the demo's record
    (``demo.json`` saying ``made_by: tubecorr demo``) and its ``phantoms/phantoms.json``.

    A result folder of ``tubecorr correspond`` (correspondence.json, checkpoints/) is
    not one: the demo must not continue into, or overwrite, someone else's results.
    """
    import json

    out = Path(out)
    if not (out / "phantoms" / "phantoms.json").is_file():
        return False
    try:
        record = json.loads((out / MARKER).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(record, dict) and record.get("made_by") == _MADE_BY


def _check_out(out, overwrite):
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OptionError(f"--out {out} exists and is not a folder; give a folder path")
    if out.is_dir() and any(out.iterdir()) and not overwrite and not is_demo_folder(out):
        raise OptionError(
            f"--out {out} already exists, is not empty and is not an earlier demo's "
            f"folder (no {MARKER} and phantoms/phantoms.json); add --overwrite to write "
            f"into it, or choose another folder")


def run(args) -> int:
    from igl_tubecorr._io import write_json
    from igl_tubecorr.cli.correspond import summary
    from igl_tubecorr.correspondence.pipeline import CheckpointMismatchError, correspond
    from igl_tubecorr.phantoms import make_population

    if args.n < 3:
        raise OptionError(
            f"--n must be at least 3 (the model evaluation needs 3 shapes); got {args.n}; "
            f"give e.g. --n 10")
    if args.seed < 0:
        raise OptionError(f"--seed must be a non-negative integer; got {args.seed}")
    if args.levels < 0:
        raise OptionError(f"--levels must be 0 (rigid only) or more; got {args.levels}")
    if args.jobs < 1:
        raise OptionError(f"--jobs must be at least 1; got {args.jobs}")
    _check_out(args.out, args.overwrite)
    out = Path(args.out)
    # only an earlier demo's own checkpoints are continued (never a forced foreign folder's)
    resume = is_demo_folder(out) and (out / "checkpoints" / "manifest.json").is_file()
    progress = (not args.quiet) and sys.stderr.isatty()
    pop = make_population("disks", args.n, seed=args.seed)
    # the phantoms' own names, so that the result's shapes match phantoms/phantoms.json
    names = list(pop.names)
    # the record and the phantoms first: an interrupted demo is recognised and continued
    write_json(out / MARKER, {"made_by": _MADE_BY, "kind": "disks", "n": args.n,
                              "seed": args.seed, "levels": args.levels})
    pop.save(out / "phantoms")
    kwargs = dict(names=names, levels=args.levels, out=out, jobs=args.jobs, progress=progress)
    try:
        # an interrupted demo continues where it stopped
        # (the folder holds the demo's record and phantoms/: not where correspond writes;
        # overwrite replaces only files an earlier run wrote, as its manifest lists them)
        result = correspond(pop.meshes, resume=resume, overwrite=not resume, **kwargs)
    except CheckpointMismatchError:
        if not args.quiet:
            print(f"(the checkpoints in {out} are from another demo run: starting over)")
        result = correspond(pop.meshes, resume=False, overwrite=True, **kwargs)
    if not args.quiet:
        print("\n".join(summary(result, out)))
    from igl_tubecorr.evaluation import write_report

    if not args.quiet:
        print("evaluating the model (ideal, rigid, nonrigid) ...", flush=True)
    # tqdm on stderr (a terminal only): this takes minutes
    path = write_report(out, progress=progress, ideal=str(out / "phantoms"), jobs=args.jobs)
    if not args.quiet:
        print(f"report: {path}")
    return 0
