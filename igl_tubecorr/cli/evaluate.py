"""Evaluate a correspondence result folder and write its report.

Reads OUT_DIR (a folder written by 'tubecorr correspond'), measures the model
quality against the number of modes m (paper §7.2, eqs. 37-40: compactness,
reconstruction, generalization, specificity, with standard errors; distances
always to the original input meshes) and writes into OUT_DIR:

  metrics.json        every measure per m with its standard error
  measures.png        the four measures against m (several correspondences)
  modes_<name>.png    mean and mean +- 3 sd along the first three modes
  spectrum_<name>.png the eigenvalue spectrum
  model/              mean.ply, mode<i>_<sd>sd.ply, scores.csv, eigenvalues.csv
  report.html         one self-contained page (opens offline)

The rigid stage (from OUT_DIR/checkpoints) is compared when present; for
phantoms give the phantom folder with --ideal to add the ideal correspondence.
"""

from __future__ import annotations

from pathlib import Path

HELP = "model quality (compactness, reconstruction, generalization, specificity) and report.html"


def add_args(parser):
    parser.add_argument("out_dir", metavar="OUT_DIR", help="result folder of 'tubecorr correspond'")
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
                             "(default: found in OUT_DIR/checkpoints)")
    parser.add_argument("--no-export", action="store_true",
                        help="do not write OUT_DIR/model/ (mean and mode meshes, CSVs)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    from igl_tubecorr.errors import OptionError
    from igl_tubecorr.evaluation import evaluate_folder

    if args.samples < 2:
        raise OptionError(f"--samples must be at least 2; got {args.samples}")
    if args.max_modes is not None and args.max_modes < 1:
        raise OptionError(f"--max-modes must be at least 1; got {args.max_modes}")
    metrics = evaluate_folder(
        args.out_dir, ideal=args.ideal, rigid=args.rigid, max_modes=args.max_modes,
        n_samples=args.samples, rng=args.seed, n_points=args.points,
        export=not args.no_export, progress=not args.quiet,
    )
    out = Path(args.out_dir)
    for name, r in metrics["models"].items():
        m = r["m"]
        g = r.get("generalization", {}).get("value", [])
        s = r.get("specificity", {}).get("value", [])
        print(f"{name}: {r['n_modes']} modes, {r['modes_99']} for 99%; "
              f"G(1)={g[0]:.4g} G({m[-1]})={g[-1]:.4g}; S(1)={s[0]:.4g}" if g and s else name)
    print(f"wrote {out / 'metrics.json'} and {out / 'report.html'}")
    return 0
