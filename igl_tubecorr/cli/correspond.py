"""Build a dense MDL correspondence and shape model of a population of tubes.

Every mesh is loaded and validated, parametrized on the cylinder, aligned
rigidly (paper §5) and then improved by the multiresolution nonrigid MDL
optimization (§6). The result folder RUN gets:

  inputs/<name>.ply        the tube-ready mesh used, with its parametrization (u, v)
  corresponded/<name>.ply  the common triangulation on every shape (vertex k corresponds)
  coords/<name>.npz        per-vertex correspondence coordinates of each input mesh
  model.npz                mean, modes, variances, aligned shapes, poses, triangulation
  rigid.npz                the rigid stage's aligned shapes, poses and per-shape states
  correspondence.json      options, MDL per stage, iterations, timings, versions
                           (format_version 2), per-shape quality control ("qc") and
                           skipped inputs
  checkpoints/             per-stage state, so that --resume continues a stopped run

Every input is checked before anything is written. RUN is locked while the
run writes it (a second run on RUN refuses, naming the first), and every file
written is listed in RUN/manifest.json. A non-empty RUN needs --resume or
--overwrite; --overwrite replaces only the files the manifest lists, and
refuses, naming them, files in RUN's inputs/, corresponded/, coords/ or
checkpoints/ that tubecorr did not write. An input file is never written
over. <name> is the file's stem; when two inputs share a stem, every name
gets its folder in front (EdinGCA_3D_00020_colon); names still equal are
numbered (_2, _3). Examples:

  tubecorr correspond meshes/*.ply --out run1
  tubecorr correspond colon/*.vtk --out run2 --puncture --largest-component --units mm
  tubecorr correspond meshes/*.ply --out run1 --resume      # after an interruption
  tubecorr correspond meshes/*.ply --out run3 --maxiter 800,400,200 --time-limit 20m
  tubecorr correspond bones/*.ply --out run4 --puncture --start-direction 0,0,1

Each nonrigid level stops by its convergence test (gradient tolerance, or an
objective that no longer falls); a level stopped by its iteration cap or the
time limit gets a warning, and correspondence.json records how every stage
stopped.

Ends: which end of every shape is the start (u1 = 0) is chosen on the whole
surfaces (closed ones before puncturing) by rigid alignment to the population
(--ends whole-shape, the default); --start-direction or --start-points
decide instead. A shape whose two ends the alignment cannot tell apart gets a
warning and is left to the rigid stage; correspondence.json records every
shape's chosen end and how it was chosen ("ends").
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from igl_tubecorr.cli._dask_options import add_dask_args, check_dask_args, dask_client
from igl_tubecorr.cli._mesh_options import add_mesh_args, load_options
from igl_tubecorr.errors import OptionError

HELP = "dense MDL correspondence and shape model of a population of tubes"


def add_args(parser):
    parser.add_argument("meshes", nargs="+", metavar="MESH",
                        help="tube meshes (PLY, OBJ, STL, OFF, VTK, VTP, VTU); at least 2")
    parser.add_argument("--out", required=True, metavar="RUN", help="result folder")
    parser.add_argument("--height", type=float, default=2 * math.pi, metavar="H",
                        help="height of the parameter cylinder (default 2*pi)")
    parser.add_argument("--levels", type=int, default=3,
                        help="nonrigid resolution levels; 0 = rigid only (default 3)")
    parser.add_argument("--lambda-c", type=float, default=None, metavar="L",
                        help="MDL cut-off variance in squared mesh units (default: "
                             "(0.01 x the population's RMS radius)^2)")
    parser.add_argument("--alpha-rho", type=float, default=0.2, metavar="A",
                        help="weight of the reparametrization regularizer (default 0.2)")
    parser.add_argument("--round-gains", default="0,0", metavar="ANG,AX",
                        help="stiffen the regularizer on round cross-sections: angular and "
                             "axial gains (default 0,0 = the paper's; 20,9 for round, "
                             "featureless vessels, see README 'Where ours stands')")
    parser.add_argument("--method", choices=["harmonic", "progressive"], default="harmonic",
                        help="cylindrical parametrization (default harmonic)")
    add_mesh_args(parser)
    parser.add_argument("--landmarks", type=int, default=4000, metavar="N",
                        help="landmarks of the rigid stage and of the reported MDL "
                             "(default 4000)")
    parser.add_argument("--template", type=int, default=None, metavar="N",
                        help="common triangulation: a regular grid with N vertices around "
                             "(e.g. 64). Default: spread evenly over the mean shape's "
                             "surface with 3/4 of the inputs' median edge length (at most 20,000 "
                             "vertices). Closed inputs (--puncture) get cap patches either way")
    parser.add_argument("--units", default=None, metavar="UNIT",
                        help="length unit of the meshes (e.g. mm), recorded in "
                             "correspondence.json for the report; changes no computation")
    parser.add_argument("--ends", default="whole-shape", metavar="{whole-shape,rigid}",
                        help="who chooses each shape's start end: 'whole-shape' (default): "
                             "rigid alignment of the whole surfaces, closed ones before "
                             "puncturing; 'rigid': the rigid stage alone, from the principal axes "
                             "of the parametrized tubes")
    parser.add_argument("--start-direction", default=None, metavar="X,Y,Z",
                        help="the start end of every shape is the one farther along this "
                             "direction in its file's frame (e.g. 0,0,1 when the scanner "
                             "frames share a head-foot axis)")
    parser.add_argument("--start-points", default=None, metavar="FILE.csv",
                        help="CSV of name,x,y,z rows: one point near the start end of every "
                             "shape (names as the file stems)")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="processes for loading and parametrizing (default 1); with "
                             "--dask local, the number of Dask workers")
    add_dask_args(parser, what="load, clean up and parametrize the meshes")
    parser.add_argument("--skip-invalid", action="store_true",
                        help="go on without the meshes that cannot be used (one line each "
                             "with its reason, listed in correspondence.json); by default any "
                             "bad mesh stops the run")
    parser.add_argument("--resume", action="store_true",
                        help="continue a stopped run from the checkpoints in RUN")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the result already in RUN (only files tubecorr wrote "
                             "there, as RUN/manifest.json lists them)")
    parser.add_argument("--maxiter", default=None, metavar="L1,L2,...",
                        help="iteration cap of each nonrigid level, a safety limit (the levels "
                             "stop by their convergence test first); one number for every "
                             "level or one per level (default 400,200,100)")
    parser.add_argument("--gtol", type=float, default=None, metavar="G",
                        help="gradient tolerance of the nonrigid stage: level L stops when the "
                             "largest gradient component is below G*2^-L (default 0.01, the "
                             "paper's)")
    parser.add_argument("--time-limit", default=None, metavar="T",
                        help="bound the run's wall-clock time: seconds, or with a unit (90s, "
                             "20m, 2h); the level running then stops and later levels are "
                             "skipped, with a warning")


#: the fewest shapes 'tubecorr evaluate' and 'tubecorr fit' accept
MIN_EVALUATE_SHAPES = 3


def _positive(x):
    return math.isfinite(x) and x > 0


def round_gains(text):
    """``--round-gains ANG,AX`` as two numbers >= 0 (the options check them again)."""
    try:
        gains = tuple(float(g) for g in text.split(","))
    except ValueError:
        gains = ()
    if len(gains) != 2 or not all(math.isfinite(g) and g >= 0 for g in gains):
        raise OptionError(f"--round-gains must be two numbers >= 0 separated by a comma "
                          f"(angular,axial; e.g. 20,9); got {text!r}")
    return gains


def check_options(args):
    """Every option and MESH argument, named as on the command line, before any work.

    (The library checks the same, but names its Python parameters.)
    """
    for m in args.meshes:
        p = Path(m)
        if p.is_dir():
            raise OptionError(f"{m} is a folder, not a mesh file; give the mesh files "
                              f"themselves, e.g. {p / '*.ply'}")
        if not p.exists():
            raise OptionError(f"{m}: file not found; give the path of a mesh file "
                              f"(PLY, OBJ, STL, OFF, VTK, VTP, VTU)")
    if len(args.meshes) < 2:
        raise OptionError(f"a correspondence needs at least 2 meshes; got {len(args.meshes)}; "
                          f"give 2 or more MESH files (3 or more to evaluate the model)")
    if not _positive(args.height):
        raise OptionError(f"--height must be a positive number; got {args.height}")
    if args.levels < 0:
        raise OptionError(f"--levels must be 0 (rigid only) or more; got {args.levels}")
    if args.lambda_c is not None:
        # the model's import costs a second: only when a run starts
        from igl_tubecorr.model.mdl import check_lambda_c

        check_lambda_c(args.lambda_c, name="--lambda-c")
    round_gains(args.round_gains)
    if not (math.isfinite(args.alpha_rho) and args.alpha_rho >= 0):
        raise OptionError(f"--alpha-rho must be a number >= 0 (e.g. 0.2); got {args.alpha_rho}")
    if args.landmarks < 10:
        raise OptionError(f"--landmarks must be at least 10 (e.g. 4000); got {args.landmarks}")
    if args.template is not None and args.template < 3:
        raise OptionError(f"--template must be at least 3 (vertices around the common "
                          f"triangulation, e.g. 64); got {args.template}")
    if args.jobs < 1:
        raise OptionError(f"--jobs must be at least 1; got {args.jobs}")
    check_dask_args(args)
    if args.units is not None and not args.units.strip():
        raise OptionError("--units must name a length unit (e.g. mm); got an empty string")
    end_options(args)
    load_options(args)
    optimizer_options(args)
    if args.time_limit is not None:
        parse_duration(args.time_limit)


def parse_maxiter(text):
    """``"400,200,100"`` -> ``(400, 200, 100)``; ``"300"`` -> ``300``."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        caps = [int(p) for p in parts]
    except ValueError:
        caps = []
    if not caps or any(c < 1 for c in caps):
        raise OptionError(f"--maxiter must be whole numbers >= 1 separated by commas, one per "
                          f"nonrigid level (e.g. 400,200,100) or one for all; got {text!r}")
    return caps[0] if len(caps) == 1 else tuple(caps)


def parse_duration(text):
    """``"90"``/``"90s"`` -> 90.0, ``"20m"`` -> 1200.0, ``"2h"`` -> 7200.0 (seconds)."""
    t = str(text).strip().lower()
    factor = {"s": 1.0, "m": 60.0, "h": 3600.0}.get(t[-1:], None)
    number = t[:-1] if factor is not None else t
    try:
        value = float(number) * (factor or 1.0)
    except ValueError:
        value = math.nan
    if not _positive(value):
        raise OptionError(f"--time-limit must be a positive duration in seconds or with a "
                          f"unit (e.g. 600, 90s, 20m, 2h); got {text!r}")
    return value


def optimizer_options(args):
    """The optimizer keywords of ``correspond`` given on the command line."""
    out = {}
    if args.maxiter is not None:
        out["maxiter"] = parse_maxiter(args.maxiter)
    if args.gtol is not None:
        if not _positive(args.gtol):
            raise OptionError(f"--gtol must be a positive number (e.g. 0.01); got {args.gtol}")
        out["gtol0"] = args.gtol
    return out


def end_options(args):
    """The :class:`~igl_tubecorr.correspondence.options.EndOptions` of the command line.

    The options object checks the rules (one of the two, and only with
    ``--ends whole-shape``; the direction's and the CSV file's format); its
    message gets the flags' names.
    """
    # the correspondence stages cost seconds to import: only when a run starts
    from igl_tubecorr.correspondence.options import EndOptions

    given = [o for o, v in (("--start-direction", args.start_direction),
                            ("--start-points", args.start_points)) if v is not None]
    try:
        return EndOptions(mode=args.ends, start_direction=args.start_direction,
                          start_points=args.start_points)
    except OptionError as e:
        msg = str(e)
        for python, flag in (("ends='whole-shape'", "--ends whole-shape"),
                             ("ends='rigid'", "--ends rigid"), ("ends must", "--ends must")):
            msg = msg.replace(python, flag)
        raise OptionError(f"{' and '.join(given)}: {msg}" if given else msg) from e


def summary(result, out):
    """Lines of the final report: MDL per stage, timings and where the results are."""
    info = result.info
    lines = [f"{len(result)} shapes corresponded; MDL per stage "
             f"({info.get('mdl_landmarks')} landmarks, lambda_c = {info.get('lambda_c'):.4g}):"]
    timings = info.get("timings", {})
    for stage, value in info.get("mdl", {}).items():
        t = timings.get(stage)
        lines.append(f"  {stage:<10s} {value:12.4f}" + (f"   ({t:.1f} s)" if t else ""))
    if "preprocess" in timings:
        lines.append(f"  load + parametrize: {timings['preprocess']:.1f} s")
    lines.append(f"  total: {timings.get('total', float('nan')):.1f} s"
                 + (f" (resumed: {', '.join(info['resumed'])})" if info.get("resumed") else ""))
    simp = info.get("simplified")
    if simp:
        worst = max(r["hausdorff"] for r in simp.values())
        lines.append(f"  simplified: {len(simp)} input{'s' if len(simp) != 1 else ''} over "
                     f"--max-faces, Hausdorff distance to the input up to {worst:.3g} "
                     "(per shape in correspondence.json)")
    ends = info.get("ends")
    if ends:
        from collections import Counter

        how = Counter(r["method"] for r in ends)
        lines.append("  ends: " + ", ".join(f"{k} {v}" for k, v in sorted(how.items()))
                     + f" of {len(ends)} shapes (chosen ends in correspondence.json)")
    m = info.get("model")
    if m is None:
        model = result.model()
        m = {"n_modes_99": model.n_modes_for(0.99)}
    lines.append(f"  modes for 99% of the variance: {m['n_modes_99']}")
    conv = info.get("convergence", {})
    if conv:
        parts = []
        for stage, c in conv.items():
            its = c.get("iterations")
            parts.append(f"{stage} {c.get('stop')}" + (f" ({its} it)" if its is not None else ""))
        bad = [s for s, c in conv.items() if c.get("converged") is False]
        lines.append("  convergence: " + ", ".join(parts)
                     + (f"  -- NOT converged: {', '.join(bad)}" if bad else ""))
    if info.get("skipped_levels"):
        lines.append(f"  time limit reached: levels {info['skipped_levels']} skipped")
    lines.append(f"results in {out}/ (corresponded/, coords/, model.npz, correspondence.json)")
    return lines


def run(args) -> int:
    from igl_tubecorr.correspondence.pipeline import correspond

    check_options(args)
    ends = end_options(args)
    progress = (not args.quiet) and sys.stderr.isatty()
    with dask_client(args) as client:  # started before anything is written
        result = correspond(
            args.meshes, height=args.height, levels=args.levels, lambda_c=args.lambda_c,
            alpha_rho=args.alpha_rho, round_gains=round_gains(args.round_gains),
            method=args.method,
            **load_options(args),
            n_landmarks=args.landmarks,
            template="auto" if args.template is None else (args.template, None),
            out=args.out, resume=args.resume, overwrite=args.overwrite, jobs=args.jobs,
            progress=progress, units=args.units,
            time_limit=None if args.time_limit is None else parse_duration(args.time_limit),
            skip_invalid=args.skip_invalid, ends=ends.mode,
            start_direction=ends.start_direction, start_points=ends.start_points,
            client=client, **optimizer_options(args))
    if not args.quiet:
        print("\n".join(summary(result, args.out) + qc_lines(result)))
    if len(result) < MIN_EVALUATE_SHAPES:  # after the run: unreadable inputs stop it first
        print(f"note: {len(result)} shapes were corresponded, but 'tubecorr evaluate' and "
              f"'tubecorr fit' need at least {MIN_EVALUATE_SHAPES}; add meshes to evaluate "
              f"the model", file=sys.stderr, flush=True)
    return 0


def qc_lines(result):
    """The per-shape QC table and the skipped inputs, after the summary."""
    from igl_tubecorr.correspondence.qc import format_table

    info = result.info
    lines = []
    qc = info.get("qc") or {}
    if qc:
        lines.append("quality control (area/angle p95: map distortion; fit: B-spline x~; "
                     "residual to the mean, robust z):")
        lines += format_table(list(qc), list(qc.values()))
    for s in info.get("skipped", []):
        lines.append(f"skipped {s['input']}: {s['reason']}")
    return lines
