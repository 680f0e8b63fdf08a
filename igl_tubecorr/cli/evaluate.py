"""Evaluate a correspondence result folder and write its report.

Reads RUN (a result folder written by 'tubecorr correspond'), measures the
model quality against the number of modes m (paper §7.2, eqs. 37-40:
compactness, reconstruction, generalization, specificity, with standard
errors; distances always to the original input meshes) and writes into RUN:

  metrics.json        every measure per m with its standard error
  measures.png        the four measures against m (several correspondences)
  modes_<name>.png    per mode: low end, mean, high end (+-2 sd within the
                      training scores), one scale, signed normal displacement
  correspondence.png  the shapes coloured by the common coordinates (and the
                      worst-fitting ones, correspondence_worst.png)
  scores.png          mode 1 against mode 2 and each shape's distance to the mean
  spectrum_<name>.png the eigenvalue spectrum
  model/              mean.ply, mode<i>_<sd>sd.ply, scores.csv, eigenvalues.csv
  report.html         one self-contained page (opens offline)

  parametrizations/   each input mesh with its optimized correspondence

The rigid stage (RUN/rigid.npz) is compared when present; for phantoms give
the phantom folder with --ideal to add the ideal correspondence. Lengths are
in the meshes' unit (mm when the run recorded --units mm; --units here labels
a run that did not, without a new correspondence). Compactness is the
fraction of the variance explained (higher is better), the distances R, G and
S are "lower is better", and the report says which correspondence is best.

Examples:

  tubecorr evaluate run1
  tubecorr evaluate run1 --jobs 2 --quiet
  tubecorr evaluate run1 --units mm --mode-range 3
  tubecorr evaluate demo --ideal demo/phantoms --samples 100
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from igl_tubecorr.cli._dask_options import add_dask_args, check_dask_args, dask_client
from igl_tubecorr.errors import OptionError

HELP = "model quality (compactness, reconstruction, generalization, specificity) and report.html"


def add_args(parser):
    parser.add_argument("out_dir", metavar="RUN", help="result folder of 'tubecorr correspond'")
    parser.add_argument("--samples", type=int, default=200,
                        help="random model samples for the specificity (default 200)")
    parser.add_argument("--max-modes", type=int, default=None, metavar="M",
                        help="evaluate m = 1..M (default: the modes for 99%% of the variance; "
                             "the full model is always added)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--points", type=int, default=2000,
                        help="sample points per input mesh for the distances (default 2000)")
    parser.add_argument("--ideal", metavar="PHANTOM_DIR", default=None,
                        help="phantom folder (written by 'tubecorr phantoms') whose ideal "
                             "correspondence is compared too")
    parser.add_argument("--rigid", metavar="NPZ", default=None,
                        help="an npz with the rigid stage's aligned (n_s,n_t,3) and poses "
                             "(default: RUN/rigid.npz, which correspond writes)")
    parser.add_argument("--no-export", action="store_true",
                        help="do not write RUN/model/ (mean and mode meshes, CSVs)")
    parser.add_argument("--units", default=None, metavar="UNIT",
                        help="length unit of the meshes (e.g. mm) for the report and "
                             "metrics.json, when the run did not record it: a label only "
                             "(nothing is recomputed, correspondence.json is not changed)")
    parser.add_argument("--mode-range", type=float, default=None, metavar="SD",
                        help="mode pictures and explorer sliders span +-SD standard "
                             "deviations exactly (default: +-2, but never beyond the training "
                             "shapes' scores on each mode)")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="worker processes for the per-shape fits and the specificity's "
                             "queries (default 1); the metrics do not depend on N")
    add_dask_args(parser, what="run the per-shape fits and the specificity's queries")


#: the fewest shapes a model can be evaluated on (leave-one-out needs >= 2 left)
MIN_SHAPES = 3


def result_shapes(out_dir):
    """Names of the shapes of the result folder ``out_dir``, or None if it has no
    readable model.npz (the evaluation module then reports what is missing).

    Read from ``correspondence.json["names"]``, else model.npz's ``names``, else
    numbered by model.npz's ``aligned`` (n_s, n_t, 3).
    """
    import zipfile

    import numpy as np

    out = Path(out_dir)
    try:
        with np.load(out / "model.npz", allow_pickle=False) as d:
            n = int(d["aligned"].shape[0]) if "aligned" in d.files else None
            names = [str(x) for x in d["names"]] if "names" in d.files else None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None  # a damaged model.npz: load_model_npz says so, in one line
    try:
        info = json.loads((out / "correspondence.json").read_text())
        if isinstance(info, dict) and isinstance(info.get("names"), list):
            names = [str(x) for x in info["names"]]
    except (OSError, ValueError):
        pass
    if names is None:
        names = None if n is None else [f"shape_{i}" for i in range(n)]
    return names


def check_enough_shapes(out_dir, command):
    """One clear line if the result in ``out_dir`` has fewer than 3 shapes."""
    from igl_tubecorr._io import check_plain_name

    names = result_shapes(out_dir)
    for name in names or []:  # a received folder is input: no name may leave it
        check_plain_name(name, what="shape name", where=Path(out_dir))
    if names is not None and len(names) < MIN_SHAPES:
        raise OptionError(
            f"{out_dir} holds a model of {len(names)} shapes; 'tubecorr {command}' needs at "
            f"least {MIN_SHAPES}; run 'tubecorr correspond' on {MIN_SHAPES} or more meshes")
    return names


def _short(names, k=3):
    return ", ".join(names[:k]) + (", ..." if len(names) > k else "")


def check_ideal(ideal, out_dir, names):
    """Refuse a phantom folder that is not the population the result was built from.

    The folder must hold ``phantoms.json`` (written by 'tubecorr phantoms' or
    'tubecorr demo'), and every shape of the result must be one of its phantoms
    (by name: the result's names are the phantom files' stems); an earlier demo's
    record (``demo.json``) must name the same phantom kind.
    """
    folder = Path(ideal)
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "not found"
        raise OptionError(f"--ideal {ideal}: {what}; give the folder written by "
                          f"'tubecorr phantoms' (with phantoms.json)")
    try:
        index = json.loads((folder / "phantoms.json").read_text())
        kind = str(index["kind"])
        pnames = [str(s["name"]) for s in index["shapes"]]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise OptionError(
            f"--ideal {ideal}: no readable phantoms.json ({type(e).__name__}); give the "
            f"folder written by 'tubecorr phantoms'") from None
    if names is None:
        return
    try:
        demo = json.loads((Path(out_dir) / "demo.json").read_text())
    except (OSError, ValueError):
        demo = None
    if isinstance(demo, dict) and demo.get("kind") not in (None, kind):
        raise OptionError(f"--ideal {ideal} holds {kind} phantoms but {out_dir} is a "
                          f"{demo['kind']} demo; give the demo's own phantoms/ folder")
    missing = [nm for nm in names if nm not in set(pnames)]
    if missing:
        raise OptionError(
            f"--ideal {ideal} holds {len(pnames)} {kind} phantoms ({_short(pnames)}) but the "
            f"result's {len(names)} shapes ({_short(names)}) are not among them; give the "
            f"phantom folder the result was built from")


def check_options(args):
    """Every option of 'tubecorr evaluate', before anything is computed."""
    if args.samples < 2:
        raise OptionError(f"--samples must be at least 2; got {args.samples}")
    if args.max_modes is not None and args.max_modes < 1:
        raise OptionError(f"--max-modes must be at least 1; got {args.max_modes}")
    if args.seed < 0:
        raise OptionError(f"--seed must be a non-negative integer; got {args.seed}")
    if args.jobs < 1:
        raise OptionError(f"--jobs must be at least 1; got {args.jobs}")
    check_dask_args(args)
    if args.points < 1:
        raise OptionError(f"--points must be a positive integer (e.g. 2000); got {args.points}")
    if args.rigid is not None and not Path(args.rigid).is_file():
        what = "is a folder, not an npz file" if Path(args.rigid).is_dir() else "not found"
        raise OptionError(f"--rigid {args.rigid}: {what}; give the npz with aligned and "
                          f"poses, or leave --rigid out to use RUN/rigid.npz")
    if args.units is not None and not args.units.strip():
        raise OptionError("--units must name a length unit (e.g. mm); got an empty string")
    if args.mode_range is not None and not (math.isfinite(args.mode_range)
                                            and args.mode_range > 0):
        raise OptionError(f"--mode-range must be a positive number of standard deviations "
                          f"(e.g. 3); got {args.mode_range}")


def run(args) -> int:
    from igl_tubecorr.evaluation import evaluate_folder

    check_options(args)
    out_dir = Path(args.out_dir)
    if not out_dir.exists():
        raise OptionError(f"{out_dir}: result folder not found; give a folder written by "
                          f"'tubecorr correspond'")
    if not out_dir.is_dir():
        raise OptionError(f"{out_dir} is a file, not a result folder; give a folder written "
                          f"by 'tubecorr correspond'")
    names = check_enough_shapes(out_dir, "evaluate")
    if args.ideal is not None:
        check_ideal(args.ideal, out_dir, names)
    from igl_tubecorr._io import FolderLock

    # one cluster/connection for every model evaluated; the folder's lock: no evaluation of
    # a result that a correspond run is writing (and no correspond run while the report is
    # written)
    with dask_client(args) as client, FolderLock(out_dir):
        metrics = evaluate_folder(
            args.out_dir, ideal=args.ideal, rigid=args.rigid, max_modes=args.max_modes,
            n_samples=args.samples, rng=args.seed, n_points=args.points,
            export=not args.no_export, progress=getattr(args, "progress", False),
            jobs=args.jobs, units=args.units, mode_sd=args.mode_range,
            **({} if client is None else {"client": client}),
        )
    out = Path(args.out_dir)
    if args.quiet:  # no summary: only what was written
        print(f"wrote {out / 'metrics.json'} and {out / 'report.html'}")
        return 0
    units = metrics.get("units", "mesh units")
    for name, r in metrics["models"].items():
        m = r["m"]
        g = r.get("generalization", {}).get("value", [])
        s = r.get("specificity", {}).get("value", [])
        print(f"{name}: {r['n_modes']} modes, {r['modes_99']} for 99%; "
              f"G(1)={g[0]:.4g} G({m[-1]})={g[-1]:.4g} {units}; S(1)={s[0]:.4g} {units} "
              f"(lower is better)" if g and s else name)
    for meas, v in metrics.get("verdicts", {}).items():
        print(f"{meas} at m={v['m']}: {v['text']}")
    for row in metrics.get("convergence", []):
        if row.get("at_cap"):
            print(f"warning: {row['stage']} stopped at its iteration cap "
                  f"({row.get('iterations')} iterations)", file=sys.stderr)
    print(f"wrote {out / 'metrics.json'} and {out / 'report.html'}")
    return 0
