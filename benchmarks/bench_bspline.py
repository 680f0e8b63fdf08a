"""Benchmark of igl_tubecorr.bspline: fit time and error vs grid size, evaluation throughput.

Run ``python benchmarks/bench_bspline.py [--repeats 3] [--no-real]``; prints a
Markdown table and writes it to ``benchmarks/results/bspline.md``.

Meshes: an analytic bent elliptic tube triangulated with 20,000 vertices (its
exact per-vertex parameters, so only the B-spline stage is measured), and,
unless ``--no-real``, the real descending colon EdinGCA 00060 (18k vertices,
``../shared/data``) with the project's harmonic parametrization.
Times are medians over ``--repeats`` runs.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from igl_tubecorr._io import write_text
from igl_tubecorr.bspline import (
    CylinderGrid,
    Reparametrization,
    fit_mesh,
    fit_surface,
    uniform_parameters,
)
from igl_tubecorr.parametrization import sample_surface

TWO_PI = 2 * np.pi
HERE = Path(__file__).resolve().parent
REAL = HERE.parents[1] / "shared" / "data" / "gca-colon" / "EdinGCA_3D_00060"
GRIDS = [(8, 8), (16, 16), (32, 32), (64, 64)]


def analytic_tube(n_around=200, n_along=100, h=TWO_PI):
    i, j = np.meshgrid(np.arange(n_around), np.arange(n_along), indexing="ij")
    u = np.column_stack([TWO_PI * i.ravel() / n_around, h * j.ravel() / (n_along - 1)])
    s = u[:, 1] / h
    phi = 1.2 * s
    r = 10.0 * (1.0 + 0.25 * np.sin(TWO_PI * s) + 0.05 * np.cos(3 * u[:, 0]))
    c = np.column_stack([30 * (1 - np.cos(phi)), np.zeros_like(phi), 30 * np.sin(phi)])
    N = np.column_stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)])
    V = c + (r * np.cos(u[:, 0]))[:, None] * N
    V[:, 1] += 0.6 * r * np.sin(u[:, 0])
    ii, jj = np.meshgrid(np.arange(n_around), np.arange(n_along - 1), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    i1 = (ii + 1) % n_around
    a, b = ii * n_along + jj, i1 * n_along + jj
    cc, d = i1 * n_along + jj + 1, ii * n_along + jj + 1
    F = np.concatenate([np.column_stack([a, b, cc]), np.column_stack([a, cc, d])])
    return V, F.astype(np.int64), u


def median_time(fn, repeats):
    ts, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), out


def fit_table(name, V, F, u, h, repeats, n_samples=10000):
    rows = [
        f"### Fit on {name} ({V.shape[0]} vertices, {F.shape[0]} faces), "
        f"{n_samples} samples",
        "",
        "| grid m0 x m1 | control points | sample (s) | solve (s) | fit_mesh total (s) "
        "| RMS dist | max dist | RMS dist / bbox diag |",
        "|---|---|---|---|---|---|---|---|",
    ]
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    Uq = uniform_parameters(n_samples, h)
    t_sample, Xq = median_time(lambda: sample_surface(V, F, u, Uq, height=h), repeats)
    for m0, m1 in GRIDS:
        g = CylinderGrid(m0, m1, h)
        t_solve, _ = median_time(lambda g=g: fit_surface(Uq, Xq, g), repeats)
        t_total, (_, err) = median_time(
            lambda g=g: fit_mesh(V, F, u, g, n_samples=n_samples), repeats
        )
        rows.append(
            f"| {m0} x {m1} | {g.n_ctrl} | {t_sample:.3f} | {t_solve:.3f} | {t_total:.3f} "
            f"| {err['rms']:.4g} | {err['max']:.4g} | {err['rms'] / diag:.2e} |"
        )
    return rows


def throughput_table(repeats, n=100_000):
    rng = np.random.default_rng(0)
    U = np.column_stack([rng.uniform(0, TWO_PI, n), rng.uniform(0, TWO_PI, n)])
    rows = [
        f"### Evaluation throughput ({n} random points)",
        "",
        "| grid | surface evaluate (pts/s) | evaluate + derivatives (pts/s) "
        "| rho evaluate + jacobian_u (pts/s) | rho vjp_theta (pts/s) "
        "| is_one_to_one sampled / certified (ms) |",
        "|---|---|---|---|---|---|",
    ]
    for m0, m1 in [(12, 9), (32, 32), (64, 64)]:
        g = CylinderGrid(m0, m1)
        from igl_tubecorr.bspline import BSplineSurface

        s = BSplineSurface(g, rng.normal(size=(g.n_ctrl, 3)))
        t_e, _ = median_time(lambda s=s: s.evaluate(U), repeats)
        t_d, _ = median_time(lambda s=s: s.evaluate_with_derivatives(U), repeats)
        rho = Reparametrization(g)
        rho = rho.with_theta(0.02 * rng.normal(size=rho.n_theta) * rho.theta_scale())
        # fresh points each repeat for rho so the basis cache does not flatter it
        t_r, _ = median_time(
            lambda rho=rho: (rho.evaluate(U + 1e-9 * rng.random()), rho.jacobian_u(U)), repeats
        )
        G = rng.normal(size=U.shape)
        t_v, _ = median_time(
            lambda rho=rho, G=G: rho.vjp_theta(U + 1e-9 * rng.random(), G), repeats
        )
        rho.is_one_to_one()
        t_s, _ = median_time(lambda rho=rho: rho.is_one_to_one(certify=False), max(repeats, 5))
        t_o, _ = median_time(lambda rho=rho: rho.is_one_to_one(), max(repeats, 5))
        rows.append(
            f"| {m0} x {m1} | {n / t_e:.3g} | {n / t_d:.3g} | {n / t_r:.3g} | {n / t_v:.3g} "
            f"| {1e3 * t_s:.2f} / {1e3 * t_o:.2f} |"
        )
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-real", action="store_true", help="skip the real colon mesh")
    ap.add_argument("--out", default=str(HERE / "results" / "bspline.md"))
    args = ap.parse_args(argv)

    lines = [
        "# bspline benchmark",
        "",
        f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
        f"median of {args.repeats}; load average at start {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} cores (shared machine: times are upper bounds); "
        "`python benchmarks/bench_bspline.py`",
        "",
        "Distances are from the B-spline surface (evaluated at 20,000 other uniform "
        "parameters) to the mesh (libigl point_mesh_squared_distance), in mesh units. "
        "'sample' is sample_surface at the interior samples, 'solve' fit_surface on them, "
        "'fit_mesh total' includes the boundary samples and the distance queries.",
        "",
    ]
    V, F, u = analytic_tube()
    lines += fit_table("an analytic bent elliptic tube (radius 10)", V, F, u, TWO_PI, args.repeats)
    lines.append("")
    src = REAL / "large-intestine-DSJ-SF-.vtk"
    if not args.no_real and src.is_file():
        from igl_tubecorr.mesh import load_mesh
        from igl_tubecorr.parametrization import parametrize

        V, F = load_mesh(src)
        p = parametrize(V, F)
        lines += fit_table(
            "the real descending colon EdinGCA 00060 (mm, harmonic parametrization)",
            V, F, p.u, p.height, args.repeats,
        )
        lines.append("")
    lines += throughput_table(args.repeats)
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
