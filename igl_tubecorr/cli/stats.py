"""Shape statistics on a result folder: where groups differ, and how shape follows a covariate.

Reads RUN (a folder written by 'tubecorr correspond'; its aligned shapes, pose
removed rigidly by the correspondence, size kept) and a group file
(CSV with the header 'name,group', two or more groups, at least 3 shapes
each) and/or a covariate file (CSV 'name,<covariate>[,<covariate>...]', one
test per column). Names are matched to the run's shapes; a missing or extra
name is one warning line and the shape is left out.

Tests (every p-value from seeded permutations, (b + 1) / (P + 1)):

  global      Hotelling T^2 on the first k PCA scores (k: 95% of the variance, or
              --modes); Pillai's trace for more than two groups; for a covariate
              the linear model of the scores on it
  per point   T^2 of the 3-D displacement (shrunk covariance) for every pair of
              groups / the covariate's slope, corrected over the points by
              Benjamini-Hochberg (--correction fdr) or the max-statistic (max)
  LDA         the discriminant direction as a shape change, leave-one-out accuracy

Writes into --out (default RUN/stats): stats.json, VTP files of the mean with
the per-point differences and p-values as point data (ParaView, 3D Slicer),
the pictures and section.html; an existing RUN/report.html gets a
"Statistics" section (else run 'tubecorr evaluate RUN', which includes it).

Examples:

  tubecorr stats run1 --groups groups.csv
  tubecorr stats run1 --groups groups.csv --covariate age.csv --permutations 5000 --jobs 2
  tubecorr stats run1 --covariate age.csv --correction max --alpha 0.01
"""

from __future__ import annotations

from pathlib import Path

from igl_tubecorr.errors import OptionError

HELP = "group differences and covariate effects: permutation tests, LDA, VTP maps"


def add_args(parser):
    parser.add_argument("run", metavar="RUN", help="result folder of 'tubecorr correspond'")
    parser.add_argument("--groups", metavar="CSV", default=None,
                        help="group file with the header name,group (two or more groups)")
    parser.add_argument("--covariate", metavar="CSV", default=None,
                        help="covariate file with the header name,<covariate>[,...]; one "
                             "test per column")
    parser.add_argument("--permutations", type=int, default=1000, metavar="N",
                        help="permutations of every test (default 1000; the smallest "
                             "p-value is 1/(N+1))")
    parser.add_argument("--correction", choices=("fdr", "max"), default="fdr",
                        help="per-point correction: fdr (Benjamini-Hochberg, default) or max "
                             "(max-statistic, family-wise)")
    parser.add_argument("--alpha", type=float, default=0.05,
                        help="significance level of the maps (default 0.05)")
    parser.add_argument("--modes", type=int, default=None, metavar="K",
                        help="PCA modes of the global test and the LDA (default: those "
                             "holding 95%% of the variance)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the permutations")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="worker processes for the permutations (the result does not "
                             "depend on N)")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="output folder (default RUN/stats)")


def run(args) -> int:
    from igl_tubecorr._engine import make_engine
    from igl_tubecorr.stats import (
        StatsOptions,
        covariate_test,
        group_test,
        load_covariates_csv,
        load_groups_csv,
        population,
        write_stats,
    )

    if args.groups is None and args.covariate is None:
        raise OptionError("give --groups CSV (name,group) and/or --covariate CSV "
                          "(name,<covariate>)")
    if args.jobs < 1:
        raise OptionError(f"--jobs must be at least 1; got {args.jobs}")
    opts = StatsOptions(n_modes=args.modes, n_permutations=args.permutations,
                        correction=args.correction, alpha=args.alpha, rng=args.seed)
    run_dir = Path(args.run)
    if not run_dir.is_dir():
        what = "is a file, not a result folder" if run_dir.exists() else "not found"
        raise OptionError(f"{run_dir}: {what}; give a folder written by 'tubecorr correspond'")
    # every input read and checked before anything is computed or written
    groups = None if args.groups is None else load_groups_csv(args.groups)
    covs = None if args.covariate is None else load_covariates_csv(args.covariate)
    pop = population(run_dir)
    with make_engine(args.jobs) as engine:
        g = None if groups is None else group_test(pop, groups, options=opts, engine=engine)
        c = None if covs is None else covariate_test(pop, covs, options=opts, engine=engine)
    res = write_stats(run_dir, g, c, out=args.out)
    if not args.quiet:
        if g is not None:
            s = g["summary"]
            gl = s["global"]
            print(f"groups {', '.join(f'{k} ({v})' for k, v in s['groups'].items())}: "
                  f"{gl['test']}, {gl['n_modes']} modes: p = {gl['p']:.4g} "
                  f"({s['n_permutations']} permutations)")
            for p in s["per_point"]["pairs"]:
                print(f"  {p['b']} - {p['a']}: {p['n_significant']} of {p['n_points']} points "
                      f"significant ({s['correction']}, alpha {s['alpha']:g})")
            print(f"  LDA leave-one-out accuracy {s['lda']['accuracy_loo']:.1%} "
                  f"(chance {s['lda']['chance']:.1%})")
        for cv in c or []:
            s = cv["summary"]
            print(f"covariate {s['covariate']}: p = {s['global']['p']:.4g} "
                  f"(R2 {s['global']['r2']:.3f}); {s['per_point']['n_significant']} of "
                  f"{s['per_point']['n_points']} points significant")
    print(f"wrote {len(res['files'])} files to {res['out']}")
    if res["report"] is not None:
        print(f"updated {res['report']} (section 'Statistics')")
    elif args.out is None:
        print(f"no report yet: run 'tubecorr evaluate {run_dir}' to write report.html with "
              f"the statistics section")
    return 0
