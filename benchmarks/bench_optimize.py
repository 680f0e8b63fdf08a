"""MDL of the rigid and nonrigid correspondence against the ideal one, on the phantoms.

Usage: python benchmarks/bench_optimize.py [--n 30] [--kinds disks beams cylinders]
       [--levels 3] [--maxiter 300]

For each phantom population: harmonic parametrization of every mesh, rigid
stage (§5), nonrigid stage (§6), and the description length of the ideal,
rigid and nonrigid correspondences by one function on the same 4000
landmarks and the same lambda_c (the ideal one after its own MDL-optimal
rigid alignment). Prints a table (paper Table 1 beside it) and writes it to
benchmarks/results/optimize_<kinds>_n<n>.json.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from igl_tubecorr.bspline import uniform_parameters
from igl_tubecorr.correspondence.chain import population_landmarks
from igl_tubecorr.correspondence.nonrigid import nonrigid_correspondence
from igl_tubecorr.correspondence.objective import Objective, population_mdl
from igl_tubecorr.correspondence.optimize import minimize
from igl_tubecorr.correspondence.rigid import rigid_correspondence
from igl_tubecorr.correspondence.surfaces import fit_surfaces
from igl_tubecorr.correspondence.transforms import ParamShape, ShapeState
from igl_tubecorr.model import ShapeModel, mdl_gradient
from igl_tubecorr.parametrization import parametrize
from igl_tubecorr.phantoms import make_population

PAPER = {"disks": (6.2, 17.2, 4.6, 66), "beams": (None, None, None, 19),
         "cylinders": (None, None, None, 82)}
H = 2 * np.pi


class _Fixed:
    """Points of a shape at given parameters only (for the ideal: pose-only optimization)."""

    def __init__(self, pop, i):
        self.pop, self.i = pop, i

    def evaluate(self, W):
        return self.pop.ideal_points(self.i, W)

    def derivatives(self, W):
        return np.zeros((len(W), 3, 2))


def ideal_mdl(pop, U, lc, size):
    """MDL of the ideal correspondence after MDL-optimal rigid alignment (poses only)."""
    surfs = [_Fixed(pop, i) for i in range(len(pop))]
    states = []
    for i in range(len(pop)):
        P = pop.ideal_points(i, U)
        R = pop.poses[i][:3, :3].T  # posed -> analytic frame
        from igl_tubecorr.correspondence.transforms import matrix_to_quat

        states.append(ShapeState(False, P.mean(0), matrix_to_quat(R), np.zeros(3), 0.0))
    obj = Objective(surfs, states, U, lambda_c=lc, scale=size, free=("q", "t"))
    x0 = obj.pack()
    mu0 = obj.mu(x0)
    x, _ = minimize(obj, x0, gtol=1e-3, maxiter=300)
    st = obj.unpack(x)
    X = np.stack([s.to_model(pop.ideal_points(i, U)) for i, s in enumerate(st)])
    return float(mdl_gradient(X, lc)[0]), float(mu0), X


def modes99(X):
    return ShapeModel().fit(X).n_modes_for(0.99)


def run(kind, n, levels, maxiter=None, seed=0):
    t0 = time.perf_counter()
    pop = make_population(kind, n, seed=seed)
    t_pop = time.perf_counter() - t0
    t0 = time.perf_counter()
    shapes = []
    for i, (V, F) in enumerate(pop.meshes):
        p = parametrize(V, F, method="harmonic")
        shapes.append(ParamShape(V, p.F, p.u, H, name=pop.names[i]))
    t_param = time.perf_counter() - t0
    t0 = time.perf_counter()
    rs, ri = rigid_correspondence(shapes)
    t_rigid = time.perf_counter() - t0
    lc = ri["lambda_c"]
    t0 = time.perf_counter()
    kw = {} if maxiter is None else {"maxiter": maxiter}
    ns, ni = nonrigid_correspondence(shapes, rs, levels=levels, lambda_c=lc, **kw)
    t_nonrigid = time.perf_counter() - t0
    U = uniform_parameters(4000, H)
    surfs = fit_surfaces(shapes)
    Xr = population_landmarks(surfs, rs, U)
    Xn = population_landmarks(surfs, ns, U)
    mu_r = population_mdl(shapes, rs, U, lambda_c=lc)
    mu_n = population_mdl(shapes, ns, U, lambda_c=lc)
    mu_i, mu_i_raw, Xi = ideal_mdl(pop, U, lc, ri["size"])
    row = {
        "kind": kind, "n": n, "lambda_c": lc, "size": ri["size"],
        "mdl_ideal": mu_i, "mdl_ideal_analytic_frame": mu_i_raw,
        "mdl_initial": ri["mdl"]["initial"], "mdl_rigid": mu_r, "mdl_nonrigid": mu_n,
        "modes99_ideal": modes99(Xi), "modes99_rigid": modes99(Xr),
        "modes99_nonrigid": modes99(Xn),
        "swaps": sum(ri["swaps"]),
        "nonrigid_levels": ni["levels"], "nonrigid_mdl": ni["mdl"],
        "rigid_iterations": {k: v["iterations"] for k, v in ri["iterations"].items()},
        "seconds": {"phantoms": t_pop, "parametrization": t_param, "rigid": t_rigid,
                    "nonrigid": t_nonrigid, "after_parametrization": t_rigid + t_nonrigid},
        "paper": dict(zip(["ideal", "rigid", "nonrigid", "minutes"], PAPER[kind], strict=True)),
    }
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--kinds", nargs="+", default=["disks", "beams", "cylinders"])
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--maxiter", type=int, nargs="+", default=None,
                    help="iteration caps per level (default: the library's)")
    a = ap.parse_args()
    rows = [run(k, a.n, a.levels, a.maxiter) for k in a.kinds]
    hdr = f"{'kind':10s} {'n':>3s} {'ideal':>7s} {'rigid':>7s} {'nonrig':>7s} " \
          f"{'m99 i/r/n':>10s} {'rigid s':>8s} {'nonrig s':>8s} {'paper i/r/n, min':>18s}"
    print(hdr)
    for r in rows:
        p = r["paper"]
        print(f"{r['kind']:10s} {r['n']:3d} {r['mdl_ideal']:7.2f} {r['mdl_rigid']:7.2f} "
              f"{r['mdl_nonrigid']:7.2f} "
              f"{r['modes99_ideal']:>3d}/{r['modes99_rigid']}/{r['modes99_nonrigid']:<4d} "
              f"{r['seconds']['rigid']:8.1f} {r['seconds']['nonrigid']:8.1f} "
              f"{p['ideal']}/{p['rigid']}/{p['nonrigid']}, {p['minutes']}")
    out = Path(__file__).parent / "results" / f"optimize_{'_'.join(a.kinds)}_n{a.n}.json"
    out.parent.mkdir(exist_ok=True)
    from igl_tubecorr._io import write_json

    write_json(out, rows)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
