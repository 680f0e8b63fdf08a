"""Benchmark of the cylindrical parametrizations (issue 3): time and distortion.

Bent tubes with bulges (radius varying by a factor of 3 along the tube),
irregularly triangulated (periodic Delaunay of random points), at about 5k,
20k and 80k vertices. For each method the median wall time over repeats and
the distortion summary are written as a Markdown table to
``benchmarks/results/parametrization.md``.

Run: ``python benchmarks/bench_parametrization.py [--repeats 3] [--sizes 5000 20000 80000]
[--progressive-max 20000]``
(the progressive map is only run up to ``--progressive-max`` vertices).
Aims: harmonic under 1 s, progressive under 30 s at 20k vertices, one core.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay

from igl_tubecorr._io import write_text
from igl_tubecorr.parametrization import face_u, parametrize, signed_areas
from igl_tubecorr.parametrization.distortion import distortion
from igl_tubecorr.parametrization.locate import Locator

TWO_PI = 2 * np.pi


def bulgy_tube(n_vertices, seed=0):
    """A bent tube with two bulges, irregular triangles; about ``n_vertices`` vertices."""
    rng = np.random.default_rng(seed)
    n_bnd = int(round(2.2 * np.sqrt(n_vertices)))
    n_in = n_vertices - 2 * n_bnd
    P = np.column_stack([rng.uniform(0, TWO_PI, n_in), rng.uniform(0.01, 0.99, n_in) * TWO_PI])
    b0 = np.column_stack([np.sort(rng.uniform(0, TWO_PI, n_bnd)), np.zeros(n_bnd)])
    b1 = np.column_stack([np.sort(rng.uniform(0, TWO_PI, n_bnd)), np.full(n_bnd, TWO_PI)])
    U = np.concatenate([b0, b1, P])
    n = len(U)
    X = np.concatenate([U - [TWO_PI, 0], U, U + [TWO_PI, 0]])
    T = Delaunay(X).simplices
    c = X[T].mean(axis=1)[:, 0]
    F = (T[(c >= 0) & (c < TWO_PI)] % n).astype(np.int64)
    a = signed_areas(face_u(F, U))
    F[a < 0] = F[a < 0][:, ::-1]
    F = F[np.abs(a) > 1e-14]
    s = U[:, 1] / TWO_PI
    r = 1.0 + 2.0 * np.exp(-((s - 0.3) / 0.08) ** 2) + 1.0 * np.exp(-((s - 0.7) / 0.1) ** 2)
    t = 2.0 * s
    w = 4.0 + r * np.cos(U[:, 0])
    V = np.column_stack([w * np.cos(t), w * np.sin(t), -r * np.sin(U[:, 0])])
    return V, F


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5000, 20000, 80000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--progressive-max", type=int, default=20000)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "parametrization.md"))
    args = ap.parse_args(argv)

    rows = []
    loc_rows = []
    for n in args.sizes:
        V, F = bulgy_tube(n)
        for method in ("harmonic", "progressive"):
            if method == "progressive" and n > args.progressive_max:
                continue
            reps = args.repeats if method == "harmonic" else 1
            times, cpu = [], []
            for _ in range(reps):
                t0, c0 = time.perf_counter(), time.process_time()
                p = parametrize(V, F, method=method)
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            d = distortion(V, F, p.u)
            if method == "harmonic":
                Q = np.random.default_rng(1).uniform([0, 0], [TWO_PI, TWO_PI], (100_000, 2))
                tb, tq = [], []
                for _ in range(reps):
                    t0 = time.perf_counter()
                    loc = Locator(F, p.u)
                    t1 = time.perf_counter()
                    loc.locate(Q)
                    tq.append(time.perf_counter() - t1)
                    tb.append(t1 - t0)
                loc_rows.append((len(F), len(loc.face_id), statistics.median(tb),
                                 statistics.median(tq)))
            rows.append((len(V), len(F), method, statistics.median(times),
                         statistics.median(cpu), d, p.info.get("fallback")))
            print(f"{len(V):>7} {method:<12} {statistics.median(times):7.2f} s "
                  f"(cpu {statistics.median(cpu):.2f} s)  "
                  f"QC mean {d['qc_mean']:.3f} p95 {d['qc_p95']:.3f}  "
                  f"log-area std {d['log_area_std']:.3f}  flipped {d['n_flipped']}", flush=True)

    lines = [
        "# Cylindrical parametrization benchmark",
        "",
        "Bent tube with two bulges (radius up to 3x), irregular periodic-Delaunay "
        "triangulation; `python benchmarks/bench_parametrization.py`. Median wall time over "
        f"{args.repeats} runs (harmonic) / 1 run (progressive), default options, "
        "including validation. The machine is shared with other jobs: the CPU time of the "
        "process (`time.process_time`) is the figure to compare with the aims; wall time "
        "grows with the load.",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores "
        f"(shared; load average {os.getloadavg()[0]:.1f} at the end of the run), Python "
        + platform.python_version() + ".",
        "",
        "| vertices | faces | method | wall (s) | CPU (s) | QC mean | QC p95 | log-area std | "
        "log-area p95 abs | flipped | fallback |",
        "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for nv, nf, method, t, c, d, fb in rows:
        lines.append(f"| {nv:,} | {nf:,} | {method} | {t:.2f} | {c:.2f} | {d['qc_mean']:.3f} | "
                     f"{d['qc_p95']:.3f} | {d['log_area_std']:.3f} | {d['log_area_p95']:.3f} | "
                     f"{d['n_flipped']} | {fb or '-'} |")
    lines += ["", "Aims (issue 3): harmonic < 1 s and progressive < 30 s at 20k vertices.", "",
              "## Seam-aware point location (`Locator`, 100,000 random queries)", "",
              "| faces | triangles with seam copies | build (s) | 1e5 queries (s) |",
              "|---:|---:|---:|---:|"]
    for nf, nt, tb, tq in loc_rows:
        lines.append(f"| {nf:,} | {nt:,} | {tb:.3f} | {tq:.3f} |")
    lines.append("")
    write_text(args.out, "\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
