"""One level-3 objective + gradient evaluation on 30 disks: this tree against another.

Usage: python benchmarks/bench_objective.py [--base /work/wt/base] [--rounds 5] [--calls 5]

The nonrigid level-3 objective (the nonrigid defaults: 4000 landmarks, 16x17 rho
grid, fold guard and barrier) of 30 disk phantoms, with surfaces fitted to the
analytic shapes, random poses, end swaps and small rho displacements (fixed seed).
Each round runs one child process per tree (PYTHONPATH set to the tree), the two
interleaved so both see the same load; a child times ``--calls`` evaluations after
one warm-up (one BLAS thread). Prints the medians and writes
benchmarks/results/objective.md.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
TREE = HERE.parent


def _first(name, modules):
    """``name`` from the first of ``modules`` that defines it (the trees differ in layout)."""
    for m in modules:
        if importlib.util.find_spec(m) is None:
            continue
        mod = importlib.import_module(m)
        if hasattr(mod, name):
            return getattr(mod, name)
    raise AttributeError(name)


def level3_objective(n, seed=0, kind="disks"):
    """The nonrigid level-3 objective (nonrigid defaults) of ``n`` analytic phantoms of ``kind``.

    The surfaces are fitted to the analytic shapes (no meshes: this measures the
    optimizer's evaluation alone), with random poses, end swaps and small rho
    displacements; the options are the nonrigid defaults (fold guard, barrier).
    """
    import numpy as np

    from igl_tubecorr.bspline import Reparametrization, dirichlet_matrix, fit_surface
    from igl_tubecorr.correspondence.nonrigid import rho_grid_for_level
    from igl_tubecorr.correspondence.options import NonrigidOptions
    from igl_tubecorr.correspondence.transforms import ShapeState
    from igl_tubecorr.phantoms import population

    c = "igl_tubecorr.correspondence."
    Objective = _first("Objective", [c + "objective", c + "optimize"])
    default_surface_grid = _first("default_surface_grid", [c + "surfaces", c + "optimize"])
    landmark_params = _first("landmark_params", [c + "surfaces", c + "optimize"])
    two_pi = 2 * np.pi
    o = NonrigidOptions()
    rng = np.random.default_rng(seed)
    opts = population._options(kind, {})
    g = default_surface_grid(two_pi)
    Us = landmark_params(6000, two_pi)
    rg = rho_grid_for_level(3, two_pi)
    surfs, states = [], []
    for i in range(n):
        X = population.SHAPES[kind](**population._draw_params(kind, opts, rng)).evaluate(
            Us, height=two_pi)
        X = X + rng.normal(size=3) * 5
        surfs.append(fit_surface(Us, X, g))
        q = rng.normal(size=4) * 0.05
        q[0] = 1.0
        r0 = Reparametrization(rg)
        th = np.asarray(r0.theta) + rng.normal(size=len(r0.theta)) * 0.02 * np.asarray(
            r0.theta_scale())
        states.append(ShapeState(bool(i % 3 == 0), X.mean(0), q, rng.normal(size=3), 0.0,
                                 Reparametrization(rg, th), two_pi))
    U = landmark_params(o.n_p0 * o.n_p_growth ** 2, two_pi)
    fs = o.fold_samples
    return Objective(surfs, states, U, lambda_c=(0.01 * 15) ** 2, scale=15.0,
                     free=("q", "t", "theta"), alpha_tau=o.alpha_tau, alpha_rho=o.alpha_rho,
                     H=dirichlet_matrix(rg), gauge_weight=o.gauge_weight,
                     fold_check=lambda r, U=U: r.is_one_to_one(fs, U=U), fold_samples=fs,
                     fold_barrier=(o.barrier_weight, o.barrier_delta))


def child(n, calls):
    import numpy as np

    from igl_tubecorr import _threads

    obj = level3_objective(n)
    x = obj.pack()
    with _threads.blas_threads(1):
        f0, g0 = obj(x)
        wall = []
        for _ in range(calls):
            t = time.perf_counter()
            obj(x)
            wall.append(time.perf_counter() - t)
    print(json.dumps({"wall": float(np.median(wall)), "f": float(f0),
                      "g": float(np.abs(g0).sum()), "n_landmarks": len(obj.U)}))


def run_child(tree, n, calls):
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", str(n),
                          "--calls", str(calls)], env=env, cwd=str(tree), check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="/work/wt/base", help="the other tree (before)")
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=5)
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        child(args.child, args.calls)
        return
    import numpy as np

    trees = {"before": Path(args.base).resolve(), "after": TREE}
    res = {k: [] for k in trees}
    for r in range(args.rounds):
        for k in (("before", "after") if r % 2 == 0 else ("after", "before")):
            res[k].append(run_child(trees[k], args.n, args.calls))
    same = (res["before"][0]["f"] == res["after"][0]["f"]
            and res["before"][0]["g"] == res["after"][0]["g"])
    med = {k: float(np.median([x["wall"] for x in v])) for k, v in res.items()}
    lines = [
        "# One level-3 objective + gradient evaluation, before and after",
        "",
        f"`python benchmarks/bench_objective.py --rounds {args.rounds} --calls {args.calls}`: "
        f"{args.n} disks, {res['after'][0]['n_landmarks']} landmarks, 16x17 rho grid, fold "
        "guard and barrier on, one BLAS thread. Each round runs both trees in child "
        "processes, interleaved; a child's figure is the median of its calls, the table's the "
        "median over rounds.",
        "",
        "| tree | median s per evaluation | rounds (s) |",
        "|---|---:|---|",
    ]
    for k in trees:
        rounds = ", ".join(f"{x['wall']:.4f}" for x in res[k])
        lines.append(f"| {k} (`{trees[k]}`) | {med[k]:.4f} | {rounds} |")
    lines += ["", f"after / before = {med['after'] / med['before']:.3f}; objective value and "
              f"gradient bit-identical: {same}", ""]
    text = "\n".join(lines)
    print(text)
    (HERE / "results" / "objective.md").write_text(text)


if __name__ == "__main__":
    main()
