"""The paper's Table 1 (and Fig. 7) on the phantom populations, reproduced.

For disks, beams and cylinders (30 shapes each by default): the MDL of the
ideal, rigid and nonrigid correspondences, their modes for 99 % of the
variance, the four model quality measures at the first modes (eqs. 37-40,
distances to the original meshes) and the run times; written as a Markdown
table to ``benchmarks/results/paper_table1.md`` next to the paper's values.

Run ``python benchmarks/paper_table1.py`` (the paper's setup: 30 shapes, 3
levels, 4000 landmarks; long) or e.g. ``--n 10 --levels 2 --landmarks 1000``
for a quicker, smaller version (the setup is written into the table).
The result folders (with report.html) go to ``--work`` (default a temporary
folder; keep them with ``--work DIR``).

How the three MDLs are made comparable (METHOD_NOTES: same landmarks, same
``lambda_c``, same normalization): the rigid and nonrigid values are the
pipeline's own ``info["mdl"]`` (``population_mdl`` of the optimizer on
``uniform_parameters(n_landmarks)``), the ideal one is eq. (15) on the
phantom's analytic points at the same landmark parameters, rigidly aligned
by generalized Procrustes, with the run's ``lambda_c`` (``population_mdl``
needs a per-shape state of the pipeline's parametrization, which the ideal
correspondence does not have; its last step, ``mdl_gradient`` of the aligned
landmarks, is the same).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from igl_tubecorr._io import write_json, write_text

HERE = Path(__file__).resolve().parent
KINDS = ("disks", "beams", "cylinders")
#: Table 1 of the paper: MDL ideal / rigid / nonrigid and the run time in minutes
PAPER = {
    "disks": (6.2, 17.2, 4.6, 66),
    "beams": (9.6, 9.8, 9.5, 19),
    "cylinders": (13.6, 11.7, 10.9, 82),
}


def ideal_mdl(pop, n_landmarks, height, lambda_c):
    from igl_tubecorr.bspline import uniform_parameters
    from igl_tubecorr.evaluation._geometry import generalized_procrustes
    from igl_tubecorr.model import mdl_gradient

    U = uniform_parameters(n_landmarks, height)
    P = np.stack([pop.ideal_points(i, U, height=height) for i in range(len(pop.meshes))])
    X, _ = generalized_procrustes(P)
    return float(mdl_gradient(X, lambda_c)[0])


def run_kind(kind, args, work):
    from igl_tubecorr.correspondence import correspond
    from igl_tubecorr.evaluation import evaluate_folder
    from igl_tubecorr.phantoms import make_population

    height = 2 * np.pi
    t0 = time.perf_counter()
    pop = make_population(kind, args.n, seed=args.seed)
    t_pop = time.perf_counter() - t0
    out = work / kind
    t0 = time.perf_counter()
    res = correspond(pop.meshes, names=pop.names, levels=args.levels,
                     n_landmarks=args.landmarks, out=out, progress=args.progress)
    t_corr = time.perf_counter() - t0
    mdl = res.info["mdl"]
    lambda_c = float(res.info["lambda_c"])
    last = f"level_{args.levels}" if args.levels else "rigid"
    t0 = time.perf_counter()
    metrics = evaluate_folder(out, ideal=pop, n_samples=args.samples, max_modes=args.max_modes,
                              progress=args.progress)
    t_eval = time.perf_counter() - t0
    row = {
        "kind": kind,
        "n": args.n,
        "lambda_c": lambda_c,
        "mdl": {"ideal": ideal_mdl(pop, args.landmarks, height, lambda_c),
                "rigid": mdl.get("rigid"), "nonrigid": mdl.get(last),
                "initial": mdl.get("initial")},
        "timings": {"phantoms": t_pop, "correspondence": t_corr, "evaluation": t_eval,
                    **{f"eval_{k}": v["timings"]["total"]
                       for k, v in metrics["models"].items()},
                    "stages": res.info.get("timings", {})},
        "models": {},
        "report": str(out / "report.html"),
    }
    for name, r in metrics["models"].items():
        row["models"][name] = {
            "modes_99": r["modes_99"],
            "m": r["m"],
            **{k: r[k] for k in ("compactness", "reconstruction", "generalization",
                                 "specificity")},
        }
    return row


def _at(r, measure, m):
    if m == "all":
        m = r["m"][-1]
    if m not in r["m"]:
        return "–"
    a = r["m"].index(m)
    return f"{r[measure]['value'][a]:.3g} ± {r[measure]['se'][a]:.2g}"


def markdown(rows, args):
    lines = [
        "# Paper Table 1 on the phantoms (igl_tubecorr)",
        "",
        f"Setup: {args.n} shapes per population (paper: 30), {args.levels} nonrigid levels "
        f"(paper: 3), {args.landmarks} landmarks (paper: 4000), seed {args.seed}; "
        f"specificity from {args.samples} samples. Machine: {platform.processor() or '?'} "
        f"({os.cpu_count()} cores, shared), Python {sys.version.split()[0]}.",
        "",
        "MDL (eq. 15, same landmarks and lambda_c for the three; see the script's docstring "
        "for the ideal one) and run time of the correspondence (paper: after the "
        "parametrization; ours: everything, parametrization included).",
        "",
        "| population | n_s | MDL ideal | MDL rigid | MDL nonrigid | paper ideal / rigid / "
        "nonrigid | time (min) | paper time (min) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = PAPER[r["kind"]]
        md = r["mdl"]
        lines.append(
            f"| {r['kind']} | {r['n']} | {md['ideal']:.1f} | {md['rigid']:.1f} | "
            f"{md['nonrigid']:.1f} | {p[0]} / {p[1]} / {p[2]} | "
            f"{r['timings']['correspondence'] / 60:.1f} | {p[3]} |")
    lines += [
        "",
        "Model quality at the first mode and with all modes (value ± standard error; C in "
        "mm², the others mean distances in mm to the original meshes; modes99 on the "
        "common triangulation). The full curves against m are in each report.html.",
        "",
        "| population | correspondence | modes99 | C(1) | R(1) | G(1) | S(1) | R(all) | "
        "G(all) | S(all) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for name in ("ideal", "rigid", "nonrigid"):
            if name not in r["models"]:
                continue
            mm = r["models"][name]
            lines.append(
                f"| {r['kind']} | {name} | {mm['modes_99']} | {_at(mm, 'compactness', 1)} | "
                f"{_at(mm, 'reconstruction', 1)} | {_at(mm, 'generalization', 1)} | "
                f"{_at(mm, 'specificity', 1)} | {_at(mm, 'reconstruction', 'all')} | "
                f"{_at(mm, 'generalization', 'all')} | {_at(mm, 'specificity', 'all')} |")
    lines += ["", "Evaluation times (s): " + "; ".join(
        f"{r['kind']}: {r['timings']['evaluation']:.0f}" for r in rows), ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--landmarks", type=int, default=4000)
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--max-modes", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", default=None, help="folder for the result folders")
    ap.add_argument("--out", default=str(HERE / "results" / "paper_table1.md"))
    ap.add_argument("--progress", action="store_true")
    args = ap.parse_args(argv)
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="table1_"))
    rows = []
    for kind in args.kinds:
        print(f"{kind}: ...", flush=True)
        rows.append(run_kind(kind, args, work))
        r = rows[-1]
        print(f"{kind}: MDL ideal {r['mdl']['ideal']:.2f} rigid {r['mdl']['rigid']:.2f} "
              f"nonrigid {r['mdl']['nonrigid']:.2f}; correspondence "
              f"{r['timings']['correspondence']:.0f} s, evaluation "
              f"{r['timings']['evaluation']:.0f} s", flush=True)
    text = markdown(rows, args)
    write_text(args.out, text)
    write_json(Path(args.out).with_suffix(".json"), {"args": vars(args), "rows": rows})
    print(text)
    print(f"wrote {args.out}; result folders in {work}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
