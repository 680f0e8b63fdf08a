"""The paper's parameter studies (§7.4, Fig. 9 and Table 2) on a phantom population.

Three studies, each a set of full runs of :func:`igl_tubecorr.correspondence.correspond`
on the same population (disks by default: the population where the paper
says the schemes differ most), with the defaults except the studied option:

1. the regularization ``alpha_rho`` (Fig. 9 left): 0.05 ... 1.6, and the rigid
   model (``alpha_rho = inf``, i.e. ``levels=0``);
2. the landmark count (Fig. 9 middle): ``n_p^L = n_p0 * 4^(L-1)`` for
   ``n_p0`` = 31, 62, 125, 250;
3. the multiresolution scheme (Fig. 9 right, Table 2) ``aD-bO-cL``: ``a``
   levels of the reparametrization, ``b`` of the surface approximation, ``c``
   of the landmarks. ``1D`` is one level on the finest rho grid (16 x 17);
   ``3O`` re-fits each shape's surface per level from a 4 x 5 grid
   (``surface_grid0``; ``1O`` keeps the one accurate 32 x 33 fit, our
   default); ``1L`` uses the final 4000 landmarks at every level
   (``n_p_growth=1``).

For each run: the MDL on the common 4000 landmarks (the run's own
``lambda_c``; one population, so the MDLs compare within a study), the
modes for 99 %, compactness C(1..3), generalization G(1..3) and
specificity S(1..3) (eqs. 37-40, distances to the input meshes, mesh
units), how each level stopped, and the time. The paper's values stand
beside ours where it gives numbers (Table 2, for its clavicles; Fig. 9 is
plots only: its findings are quoted). Written to
``benchmarks/results/paper_table2.md``.

    python benchmarks/paper_table2.py                    # 12 disks
    python benchmarks/paper_table2.py --n 30 --kind beams --studies schemes
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "paper_table2.md"

ALPHAS = (0.05, 0.1, 0.2, 0.4, 0.8, 1.6)
N_P0 = (31, 62, 125, 250)
#: scheme -> correspond keywords
SCHEMES = {
    "1D-1O-1L": dict(levels=1, rho_grid0=(16, 17), n_p0=4000),
    "3D-1O-1L": dict(levels=3, n_p0=4000, n_p_growth=1),
    "3D-3O-1L": dict(levels=3, n_p0=4000, n_p_growth=1, surface_grid0=(4, 5)),
    "3D-3O-3L": dict(levels=3, surface_grid0=(4, 5)),
}
#: Table 2 of the paper (clavicles): MDL and hours per scheme
PAPER_TABLE2 = {"1D-1O-1L": (42.6, 4.5), "3D-1O-1L": (41.3, 7.5), "3D-3O-1L": (41.3, 7.5),
                "3D-3O-3L": (41.5, 2.5)}
PAPER_FINDINGS = {
    "alpha": "lower regularization gives better models; no irregularities for alpha_rho <= 0.2",
    "landmarks": "performance insensitive to n_p (31..250 * 4^(L-1)) on the clavicles; too "
                 "few landmarks degraded the thrombi",
    "schemes": "1D-1O-1L degraded (on disks it failed to correspond the disk); the other "
               "three comparable, 3D-3O-3L the fastest",
}


def run(pop, kw, max_modes, samples):
    from igl_tubecorr.correspondence import correspond
    from igl_tubecorr.evaluation import evaluate_correspondence, to_model_frame

    t = time.perf_counter()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = correspond(pop.meshes, **kw)
    seconds = time.perf_counter() - t
    meshes = to_model_frame(pop.meshes, res.poses())
    m = evaluate_correspondence(res.aligned(), res.template_faces, meshes, max_modes=max_modes,
                                n_samples=samples)
    k = max_modes
    stops = [f"{rec.get('stop')} {rec.get('iterations')}"
             for key, rec in sorted(res.info["stages"].items()) if key != "rigid"]
    return {
        "mdl": list(res.info["mdl"].values())[-1],
        "modes_99": m["modes_99"],
        "C": m["compactness"]["value"][:k],
        "G": m["generalization"]["value"][:k], "G_se": m["generalization"]["se"][:k],
        "S": m["specificity"]["value"][:k],
        "stops": ", ".join(stops) or "rigid only",
        "warnings": sum(1 for x in w if "ConvergenceWarning" in type(x.message).__name__),
        "seconds": seconds,
    }


def _fmt(v):
    return " / ".join(f"{x:.3g}" for x in v)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="disks")
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--studies", nargs="+", default=["alpha", "landmarks", "schemes"])
    ap.add_argument("--max-modes", type=int, default=3)
    ap.add_argument("--samples", type=int, default=100, help="specificity samples")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    from igl_tubecorr.phantoms import make_population

    pop = make_population(a.kind, a.n, seed=a.seed)
    configs = []
    if "alpha" in a.studies:
        configs += [("alpha", f"alpha_rho = {x:g}", dict(alpha_rho=x)) for x in ALPHAS]
        configs.append(("alpha", "rigid (alpha_rho = inf)", dict(levels=0)))
    if "landmarks" in a.studies:
        configs += [("landmarks", f"n_p = {n} * 4^(L-1)", dict(n_p0=n)) for n in N_P0]
    if "schemes" in a.studies:
        configs += [("schemes", name, kw) for name, kw in SCHEMES.items()]
    rows = []
    for study, label, kw in configs:
        r = run(pop, kw, a.max_modes, a.samples)
        rows.append((study, label, r))
        print(f"{study:10s} {label:24s} MDL {r['mdl']:.3f}  G {_fmt(r['G'])}  "
              f"{r['seconds']:.0f} s  {r['stops']}", flush=True)
    load = os.getloadavg()
    lines = [
        "# The paper's parameter studies (§7.4, Fig. 9, Table 2)",
        "",
        f"Population: {a.n} {a.kind} (seed {a.seed}); otherwise the defaults (3 levels, "
        f"250 * 4^(L-1) landmarks, alpha_rho = 0.2). Measures for m = 1..{a.max_modes} modes, "
        f"mesh units (lower is better for G and S; C is the variance held). MDL on the common "
        f"4000 landmarks. Machine: {platform.node()}, {os.cpu_count()} cores, load "
        f"{load[0]:.1f} at the end (shared; single runs).",
        f"`python benchmarks/paper_table2.py {' '.join(argv or sys.argv[1:])}`",
        "",
    ]
    for study in a.studies:
        lines += [f"## {study}", "", f"Paper: {PAPER_FINDINGS[study]}.", ""]
        head = "| run | MDL | modes 99 % | C(m) | G(m) ± se | S(m) | stops | s |"
        if study == "schemes":
            head += " paper MDL (clavicles) | paper hours |"
        lines += [head, "|" + "---|" * (head.count("|") - 1)]
        for st, label, r in rows:
            if st != study:
                continue
            g = " / ".join(f"{x:.3g}±{e:.2g}" for x, e in zip(r["G"], r["G_se"], strict=True))
            line = (f"| {label} | {r['mdl']:.3f} | {r['modes_99']} | {_fmt(r['C'])} | {g} | "
                    f"{_fmt(r['S'])} | {r['stops']} | {r['seconds']:.0f} |")
            if study == "schemes":
                pm, ph = PAPER_TABLE2[label]
                line += f" {pm} | {ph} |"
            lines.append(line)
        lines.append("")
    text = "\n".join(lines)
    print(text)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text + "\n")
    return np.nan


if __name__ == "__main__":
    main()
