"""Fit a shape model to a new mesh: rigid pose and mode coefficients.

RUN is a result folder of 'tubecorr correspond' (its model.npz); MESH
any mesh file. The model (on the common triangulation) is fitted by
alternating least squares on pose and coefficients, as for the
reconstruction measure (paper eq. 38). Prints the coefficients in standard
deviations and the mean distance from the mesh to the fitted surface;
--out writes the fitted surface (in the mesh's frame) as PLY.

MESH is loaded and validated as the pipeline loads its inputs: by default
with the load options the run recorded in RUN/correspondence.json
(--repair, --largest-component, --puncture, --cap-fraction), so that a new
colon is cleaned exactly as the training colons were; options given here are
added to those (--run-options ignored uses only the ones given here). It must
then be a tube (an open surface with two boundary loops). A mesh whose fitted
coefficient lies beyond +-3 standard deviations gets a warning (it is far from
the model). Distances are in the meshes' units (mm when the run says so).

With --partial, MESH may be a crop (an open surface with any number of
boundary loops, of a tube or of a closed shape; it need not be a tube): the
model is fitted to the observed part only and completes the rest, with a
posterior standard deviation per vertex (igl_tubecorr.evaluation.partial).
MESH is then read as it is (no load options); --out names a folder that gets
completed.vtp and completed.ply (point data posterior_sd, posterior_sd_normal,
observed; PLY quality = posterior_sd), partial.json and partial.png. --sigma
sets the observation noise sd (default: estimated from the residual), --scale
fits a similarity. The posterior sd adds to the model's own posterior what
it cannot know: each training shape completed from the same observed part
by the model of the others, the spread of its error (the leave-one-out
completion residual). A crop too small to fix the pose or the shape gets a
warning on stderr.

Examples:

  tubecorr fit run1 new_colon.vtk
  tubecorr fit run1 distal_tibia.ply --partial --out completed_tibia
  tubecorr fit run1 new_colon.vtk --modes 3 --bound 3 --out fitted.ply
  tubecorr fit run1 new_colon.vtk --json --run-options ignored --largest-component
"""

from __future__ import annotations

import json
import math
import os

from igl_tubecorr.cli._mesh_options import add_mesh_args, load_options

HELP = "fit the shape model to a new mesh (pose and mode coefficients)"


def add_args(parser):
    parser.add_argument("model_dir", metavar="RUN", help="result folder with model.npz")
    parser.add_argument("mesh", metavar="MESH", help="mesh file to fit")
    parser.add_argument("--modes", type=int, default=None, metavar="M",
                        help="number of modes (default all)")
    parser.add_argument("--bound", type=float, default=None, metavar="SD",
                        help="bound the coefficients to +-SD standard deviations (e.g. 3)")
    parser.add_argument("--out", default=None, metavar="FILE.ply",
                        help="write the fitted model surface (mesh frame); with --partial a folder")
    add_mesh_args(parser)
    parser.add_argument("--run-options", choices=("used", "ignored"), default="used",
                        help="'used' (default): load MESH with the run's recorded load "
                             "options plus those given; 'ignored': only those given")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument("--partial", action="store_true",
                        help="MESH is a crop (any open or closed surface): fit the observed "
                             "part, complete the rest with its uncertainty; --out is a folder")
    parser.add_argument("--sigma", type=float, default=None, metavar="MM",
                        help="with --partial: observation noise sd in mesh units (default "
                             "estimated from the residual)")
    parser.add_argument("--scale", action="store_true",
                        help="with --partial: fit a similarity (pose and scale)")


#: beyond this many standard deviations a coefficient is reported as far from the model
FAR_SD = 3.0


def far_from_model_warning(z, limit=FAR_SD):
    """The warning line for coefficients ``z`` (in sd) beyond ``+-limit``, or None."""
    import numpy as np

    z = np.asarray(z, dtype=float)
    far = np.flatnonzero(np.abs(z) > limit)
    if far.size == 0:
        return None
    modes = ", ".join(f"mode {i + 1}: {z[i]:+.2f} sd" for i in far)
    return (f"warning: the mesh is far from the model: {modes} (beyond +-{limit:g} sd); "
            f"the model may not describe this shape")


def read_run_record(model_dir):
    """The parsed ``correspondence.json`` of ``model_dir``, or ``{}`` if it has none."""
    from pathlib import Path

    try:
        info = json.loads((Path(model_dir) / "correspondence.json").read_text())
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


#: the run's recorded load options fit reuses, as (option key, flag)
RUN_LOAD_OPTIONS = (("repair", "--repair"), ("largest_component", "--largest-component"),
                    ("puncture", "--puncture"), ("fix_topology", "--fix-topology"))


def merged_load_options(args, info):
    """``(load_mesh kwargs, flags taken from the run)``: the options given on the command
    line plus, unless ``--run-options ignored``, those the run recorded (a flag the run
    used is used here too; ``--cap-fraction`` given here wins over the recorded one)."""
    import argparse

    recorded = info.get("options") if isinstance(info.get("options"), dict) else {}
    merged = argparse.Namespace(**vars(args))
    from_run = []
    if getattr(args, "run_options", "used") == "used":
        for key, flag in RUN_LOAD_OPTIONS:
            if recorded.get(key) is True and not getattr(args, key):
                setattr(merged, key, True)
                from_run.append(flag)
        cap = recorded.get("cap_fraction")
        if (merged.puncture and args.cap_fraction is None and isinstance(cap, (int, float))
                and not isinstance(cap, bool) and 0 < cap < 0.5):
            merged.cap_fraction = float(cap)
            from_run.append(f"--cap-fraction {cap:g}")
        rem = recorded.get("remesh")
        if getattr(args, "remesh", None) is None and rem is not None and rem is not False:
            merged.remesh = "auto" if rem is True else str(float(rem))
            from_run.append("--remesh" if rem is True else f"--remesh {float(rem):g}")
    return load_options(merged), from_run


def run(args) -> int:
    import sys
    from pathlib import Path

    import numpy as np

    from igl_tubecorr.cli.evaluate import check_enough_shapes
    from igl_tubecorr.errors import ClosedSurfaceError, NotATubeError, OptionError
    from igl_tubecorr.evaluation import fit_mesh_to_model
    from igl_tubecorr.evaluation.folder import load_model_npz
    from igl_tubecorr.evaluation.report import units_of
    from igl_tubecorr.mesh import load_mesh, write_mesh
    from igl_tubecorr.model import ShapeModel

    if not args.partial and (args.sigma is not None or args.scale):
        raise OptionError("--sigma and --scale apply to --partial fits only; add --partial")
    if args.partial and args.bound is not None:
        raise OptionError("--bound does not apply to --partial (the posterior's prior bounds "
                          "the coefficients); drop --bound")
    if args.sigma is not None and not (math.isfinite(args.sigma) and args.sigma > 0):
        raise OptionError(f"--sigma must be a positive length (the noise sd); got {args.sigma}")
    if args.bound is not None and not (math.isfinite(args.bound) and args.bound > 0):
        raise OptionError(f"--bound must be a positive number of standard deviations "
                          f"(e.g. 3); got {args.bound}")
    if args.modes is not None and args.modes < 0:
        raise OptionError(f"--modes must be 0 or more; got {args.modes}")
    if Path(args.mesh).is_dir():
        raise OptionError(f"{args.mesh} is a folder, not a mesh file; give one mesh file "
                          f"(PLY, OBJ, STL, OFF, VTK, VTP, VTU)")
    model_dir = Path(args.model_dir)
    if args.out:  # an input is never written: not the mesh, not the result folder's files
        from igl_tubecorr._io import same_path as _same_path

        inside = Path(os.path.realpath(args.out)).is_relative_to(os.path.realpath(model_dir))
        if _same_path(args.out, args.mesh) or inside:
            what = "the mesh to fit" if not inside else f"inside the result folder {model_dir}"
            raise OptionError(f"--out {args.out} is {what}, an input of this run; give "
                              f"another file name")
    if model_dir.is_file():
        raise OptionError(f"{model_dir} is a file, not a result folder; give the folder "
                          f"written by 'tubecorr correspond' (with model.npz)")
    check_enough_shapes(model_dir, "fit")
    d = load_model_npz(model_dir / "model.npz")
    model = ShapeModel(faces=d["faces"]).fit(d["aligned"])
    k = len(model.variances_)
    if args.modes is not None and not 0 <= args.modes <= k:
        raise OptionError(f"--modes must be in [0, {k}] (the model's modes); got {args.modes}")
    info = read_run_record(model_dir)
    if args.partial:
        return _run_partial(args, model, d["faces"], info)
    # validated and cleaned like any input of the pipeline: a non-tube is refused by
    # load_mesh (one line saying which option fixes it), unless the options make it one
    opts, from_run = merged_load_options(args, info)
    try:
        V, F = load_mesh(args.mesh, **opts)
    except NotATubeError as e:
        if isinstance(e, ClosedSurfaceError):
            raise
        raise type(e)(f"{e}; if MESH is a crop of a shape, fit it with --partial") from e
    if info.get("closed") and opts.get("puncture"):
        # the run kept the caps (a closed model): fit the whole closed mesh, caps included
        V, F = load_mesh(args.mesh, **{**opts, "puncture": False, "require_tube": False})
    b, pose, X, err = fit_mesh_to_model(model, d["faces"], V, F, n_modes=args.modes,
                                        bound=args.bound)
    lam = np.asarray(model.eigenvalues_[: len(b)], dtype=float)
    # modes without variance (a rank-deficient population) keep a coefficient of 0
    z = np.divide(b, np.sqrt(lam), out=np.zeros_like(b), where=lam > 0)
    warning = far_from_model_warning(z)
    if warning:
        print(warning, file=sys.stderr)
    if args.out:
        write_mesh(args.out, X, d["faces"])
    units = units_of(info)
    if args.json:
        print(json.dumps({"coefficients_sd": z.tolist(), "coefficients": b.tolist(),
                          "pose": pose.tolist(), "mean_distance": err, "units": units,
                          "load_options": opts, "load_options_from_run": from_run}))
    else:
        if from_run and not args.quiet:
            print("load options from the run: " + " ".join(from_run))
        print(f"mean distance mesh -> fitted model: {err:.6g} {units}")
        print("coefficients (sd): " + " ".join(f"{v:+.3f}" for v in z))
        if args.out:
            print(f"wrote {args.out}")
    return 0


def _run_partial(args, model, faces, info):
    """``fit --partial``: fit the crop, complete it, write the folder ``--out``."""
    import sys
    from pathlib import Path

    from igl_tubecorr.errors import OptionError
    from igl_tubecorr.evaluation.partial import fit_partial, write_partial
    from igl_tubecorr.evaluation.report import units_of
    from igl_tubecorr.mesh.io import read_mesh

    if args.out and Path(args.out).is_file():
        raise OptionError(f"--out {args.out} is a file; with --partial --out names a folder "
                          f"(completed.vtp, completed.ply, partial.json, partial.png)")
    V, F = read_mesh(args.mesh)
    sigma2 = None if args.sigma is None else float(args.sigma) ** 2
    fit = fit_partial(model, V, F, faces=faces, sigma2=sigma2, scale=args.scale,
                      n_modes=args.modes)
    for w in fit.warnings:
        print(f"warning: {w}", file=sys.stderr)
    units = units_of(info)
    if args.out:
        write_partial(fit, args.out, V, F, units=units, title=Path(args.mesh).name)
    summary = fit.summary()
    if args.json:
        print(json.dumps({**summary, "units": units, "out": args.out}))
    elif not args.quiet:
        print(f"residual over the observed part: RMS {fit.residual_rms:.4g}, p95 "
              f"{fit.residual_p95:.4g} {units}; observed {100 * summary['observed_fraction']:.0f} "
              f"% of the model")
        print(f"posterior sd (median): observed {summary['sd_observed_median'] or 0:.4g}, "
              f"missing {summary['sd_missing_median'] or 0:.4g} {units}")
        print("coefficients (sd): " + " ".join(f"{v:+.3f}" for v in fit.coefficients_sd))
        if args.out:
            print(f"wrote {args.out}")
    return 0
