"""Shape statistics on populations with a known answer (issue 25).

Bulge tubes (:mod:`igl_tubecorr.phantoms.bulges`) in their ideal
correspondence (equal cylinder parameters, the common template's vertices),
radius 10 mm with shape-to-shape noise everywhere (radius sd 0.2 mm, a wave
of sd 0.2 mm, bulge sd 0.2 mm); the generator changes the radius only on
``0.4 < u1/h < 0.6`` (the true region):

(a) two groups of 15, bulge 3.0 mm against 3.6 mm (20 % larger): Dice of the
    significant region against the true region, significant points outside it,
    the global test's p-value, LDA leave-one-out accuracy; FDR and max;
(b) one population of 30 with bulge 3.0 mm split at random 20 times: how many
    splits the global test rejects at 0.05, and how many corrected maps are
    empty;
(c) a covariate (age, uniform 20-80) driving the bulge by +0.03 mm per year:
    Dice of the significant slope map, its sign and size inside, the largest
    slope outside; and 20 random covariates on a null population;

and the time of the per-point test (points x permutations), serial and with
``jobs=2``, interleaved, medians. Prints the table and writes
``benchmarks/results/stats.md``.

    python benchmarks/stats.py                  # 1000 permutations
    python benchmarks/stats.py --permutations 2000
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from igl_tubecorr._engine import make_engine
from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.phantoms.bulges import bulge_shapes
from igl_tubecorr.stats import covariate_test, group_test, population
from igl_tubecorr.stats.permutation import field_test, permutations

HERE = Path(__file__).resolve().parent
SPLITS = 20


def dice(a, b):
    return 2 * np.sum(a & b) / max(np.sum(a) + np.sum(b), 1)


def calibration(X, F, labels, P, n_global, n_maps):
    """The rejection rates of (b) on many more random splits: the global test on the
    scores alone (cheap), the per-point maps (one field test gives both corrections)."""
    from igl_tubecorr.model import ShapeModel, modes_for_fraction
    from igl_tubecorr.stats import MODE_FRACTION
    from igl_tubecorr.stats.permutation import corrected

    model = ShapeModel().fit(X)
    Z = model.scores_[:, :modes_for_fraction(model.variances_, MODE_FRACTION)]
    rej = 0
    for k in range(n_global):
        lab = np.random.default_rng(10_000 + k).permutation(labels) == labels[-1]
        rej += field_test(Z[:, None, :], lab, permutations(len(lab), P, k),
                          shrinkage=0.0)["p"][0] < 0.05
    nonempty = {"fdr": 0, "max": 0}
    for k in range(n_maps):
        lab = np.random.default_rng(20_000 + k).permutation(labels) == labels[-1]
        r = field_test(X, lab, permutations(len(lab), P, k))
        for c in nonempty:
            nonempty[c] += np.any(corrected(r["t2"], r["p"], r["max_null"], c) < 0.05)
    return (f"\nOn more random splits of the same population (other seeds): the global test "
            f"rejects at 0.05 in {rej} of {n_global} ({rej / n_global:.1%}); the per-point "
            f"maps are non-empty in {nonempty['fdr']} of {n_maps} (FDR, "
            f"{nonempty['fdr'] / n_maps:.1%}) and {nonempty['max']} of {n_maps} (max, "
            f"{nonempty['max'] / n_maps:.1%}) splits. A permutation test is exact: the "
            f"expected rates are at most 5 %, and 20 splits give a count of 3 or more with "
            f"probability 7.5 % at exactly 5 %.")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--permutations", type=int, default=1000)
    ap.add_argument("--around", type=int, default=32)
    ap.add_argument("--along", type=int, default=51)
    ap.add_argument("--splits", type=int, default=400,
                    help="random splits of the global test's calibration")
    ap.add_argument("--map-splits", type=int, default=100,
                    help="random splits of the per-point maps' calibration")
    ap.add_argument("--output", default=str(HERE / "results" / "stats.md"))
    args = ap.parse_args(argv)
    P = args.permutations
    U, F = cylinder_template(n_around=args.around, n_along=args.along)
    t = U[:, 1] / (2 * np.pi)
    truth = (t > 0.4) & (t < 0.6)
    shapes = lambda b, seed: np.stack([s.evaluate(U) for s in bulge_shapes(b, seed=seed)])  # noqa: E731
    lines = ["# Shape statistics (benchmarks/stats.py)\n",
             f"Bulge tubes in ideal correspondence, {len(U)} points ({args.around} around, "
             f"{args.along} along), true region 0.4 < u1/h < 0.6 ({int(truth.sum())} points). "
             f"{P} permutations per test, seed 0 unless stated. Machine: {os.cpu_count()} "
             f"cores, load {os.getloadavg()[0]:.1f}.\n"]
    # ---- (a)
    X = shapes([3.0] * 15 + [3.6] * 15, 1)
    labels = ["control"] * 15 + ["patient"] * 15
    lines += ["## (a) Two groups of 15, bulge 20 % larger in group B\n",
              "| correction | global p (T², k modes) | significant points | Dice vs true region "
              "| significant outside | median normal difference inside [mm] | LDA LOO accuracy "
              "| seconds |", "|---|---|---|---|---|---|---|---|"]
    for corr in ("fdr", "max"):
        t0 = time.perf_counter()
        r = group_test(population(X, faces=F), labels, n_permutations=P, correction=corr)
        dt = time.perf_counter() - t0
        s, f = r["summary"], r["pairs"][0]["fields"]
        sig = f["significant"] > 0
        lines.append(
            f"| {corr} | {s['global']['p']:.4g} (T² = {s['global']['value']:.1f}, k = "
            f"{s['global']['n_modes']}, {s['global']['variance_fraction']:.1%} of variance) | "
            f"{int(sig.sum())} | {dice(sig, truth):.3f} | {int(np.sum(sig & ~truth))} of "
            f"{int(np.sum(~truth))} | {np.median(f['normal_difference'][sig & truth]):.3f} "
            f"(generator: 0.6) | {s['lda']['accuracy_loo']:.1%} | {dt:.1f} |")
        print(lines[-1], flush=True)
    # ---- (b)
    X0 = shapes([3.0] * 30, 2)
    pop0 = population(X0, faces=F)
    counts = {c: [0, 0] for c in ("fdr", "max")}
    ps = []
    for k in range(SPLITS):
        lab = np.random.default_rng(100 + k).permutation(labels)
        for corr in ("fdr", "max"):
            s = group_test(pop0, lab, n_permutations=P, rng=k, correction=corr)["summary"]
            counts[corr][0] += s["global"]["p"] < 0.05
            counts[corr][1] += s["per_point"]["pairs"][0]["n_significant"] == 0
        ps.append(s["global"]["p"])
    lines += ["\n## (b) Null population of 30 split at random 20 times\n",
              "| correction | global test rejects at 0.05 | corrected maps empty |",
              "|---|---|---|"]
    for corr, (rej, emp) in counts.items():
        lines.append(f"| {corr} | {rej} of {SPLITS} ({rej / SPLITS:.0%}) | {emp} of {SPLITS} "
                     f"({emp / SPLITS:.0%}) |")
    lines.append(f"\nGlobal p-values of the splits: {', '.join(f'{p:.3f}' for p in ps)}.")
    print("\n".join(lines[-4:]), flush=True)
    lines.append(calibration(X0, F, labels, P, args.splits, args.map_splits))
    print(lines[-1], flush=True)
    # ---- (c)
    age = np.random.default_rng(5).uniform(20, 80, 30)
    lines += ["\n## (c) A covariate driving the radius linearly (bulge 2 mm ± 0.03 mm per "
              "year of age)\n",
              "| effect | global p (R²) | significant points | Dice vs true region | "
              "significant outside | median normal slope inside [mm/year] | largest abs(slope) "
              "outside [mm/year] |", "|---|---|---|---|---|---|---|"]
    for sign in (1.0, -1.0):
        Xc = shapes(2.0 + sign * 0.03 * (age - 50), 3)
        pc = population(Xc, faces=F)
        (r,) = covariate_test(pc, dict(zip(pc.names, age, strict=True)), n_permutations=P)
        f, s = r["fields"], r["summary"]
        sig = f["significant"] > 0
        lines.append(
            f"| {sign * 0.03:+.2f} mm/year | {s['global']['p']:.4g} ({s['global']['r2']:.3f}) | "
            f"{int(sig.sum())} | {dice(sig, truth):.3f} | {int(np.sum(sig & ~truth))} | "
            f"{np.median(f['normal_slope'][sig & truth]):+.4f} | "
            f"{np.abs(f['normal_slope'][~truth]).max():.4f} |")
        print(lines[-1], flush=True)
    rej = emp = 0
    for k in range(SPLITS):
        noise = np.random.default_rng(200 + k).standard_normal(30)
        (r,) = covariate_test(pop0, dict(zip(pop0.names, noise, strict=True)),
                              n_permutations=P, rng=k)
        rej += r["summary"]["global"]["p"] < 0.05
        emp += r["summary"]["per_point"]["n_significant"] == 0
    lines.append(f"\n20 random covariates on the null population of (b): the global test "
                 f"rejects at 0.05 in {rej} of {SPLITS}; the FDR maps are empty in {emp} of "
                 f"{SPLITS}.")
    print(lines[-1], flush=True)
    # ---- time
    lines += ["\n## Time of the per-point test (30 shapes), serial and jobs=2, interleaved\n",
              "| points | permutations | serial [s] | jobs=2 [s] | ratio |",
              "|---|---|---|---|---|"]
    for around, along in ((args.around, args.along), (64, 129)):
        Ut, _ = cylinder_template(n_around=around, n_along=along)
        Xt = np.stack([s.evaluate(Ut) for s in bulge_shapes([3.0] * 15 + [3.6] * 15, seed=1)])
        g = np.r_[np.zeros(15), np.ones(15)]
        perms = permutations(30, P, 0)
        ts, tj = [], []
        with make_engine(2) as eng:
            for _ in range(3):
                t0 = time.perf_counter()
                field_test(Xt, g, perms)
                ts.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                field_test(Xt, g, perms, engine=eng)
                tj.append(time.perf_counter() - t0)
        a, b = np.median(ts), np.median(tj)
        lines.append(f"| {len(Ut)} | {P} | {a:.2f} | {b:.2f} | {a / b:.2f} |")
        print(lines[-1], flush=True)
    lines.append(f"\nLoad average after: {os.getloadavg()[0]:.1f} (2 cores shared by several "
                 f"jobs: wall times are noisy).")
    text = "\n".join(lines) + "\n"
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
