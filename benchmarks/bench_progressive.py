"""Benchmark of the progressive nonlinear cylindrical parametrization (issue 3).

Tubes with a bulge of 3x their diameter, irregularly triangulated (a grid
jittered by 40% of a cell, so many triangles are obtuse), slightly bent, at
about 5k, 20k and 80k vertices. For each size: the wall time of
``progressive_parametrization`` (median over repeats; split into the
simplification and the mapping phases from its log), the harmonic map's time,
and the distortion of both (``parametrization.distortion``: area-weighted
mean quasi-conformal ratio and std of the log area ratio), plus a sweep of
``area_weight`` at the smallest size. Writes ``benchmarks/results/progressive.md``.

Run: ``python benchmarks/bench_progressive.py [--sizes 5000 20000 80000] [--repeats 3]``.
Aim: under 30 s at 20k vertices on one core.
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import re
import statistics
import time
from pathlib import Path

import numpy as np

from igl_tubecorr._io import write_text
from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.parametrization import parametrize
from igl_tubecorr.parametrization.distortion import distortion
from igl_tubecorr.parametrization.progressive import progressive_parametrization

TWO_PI = 2 * np.pi


def bulge_tube(n_vertices, seed=0):
    """Radius 1 with a bulge to radius 3, length 12, bent by 1 rad, jittered grid."""
    n_around = int(round(np.sqrt(n_vertices / 2)))
    n_along = int(round(n_vertices / n_around))
    U, F = cylinder_template(n_around=n_around, n_along=n_along)
    rng = np.random.default_rng(seed)
    a = U[:, 0] + rng.uniform(-0.4, 0.4, len(U)) * TWO_PI / n_around
    t = U[:, 1] / TWO_PI
    inner = (t > 0) & (t < 1)
    t = t + inner * rng.uniform(-0.4, 0.4, len(t)) / (n_along - 1)
    z = 12.0 * t
    r = 1.0 + 2.0 * np.exp(-(((z - 5.0) / 1.5) ** 2))
    x, y = r * np.cos(a), r * np.sin(a)
    R = 12.0
    th = z / R
    V = np.column_stack([R - (R - x) * np.cos(th), y, (R - x) * np.sin(th)])
    return V, F


class _PhaseLog(logging.Handler):
    """Collects the 'simplify %.2fs, map %.2fs' record of the progressive map."""

    def __init__(self):
        super().__init__()
        self.phases = []

    def emit(self, record):
        m = re.search(r"simplify ([\d.]+)s, map ([\d.]+)s", record.getMessage())
        if m:
            self.phases.append((float(m.group(1)), float(m.group(2))))


def timed(fn, repeats):
    """Median wall and CPU (process) time of ``fn()`` over ``repeats`` runs, and its result."""
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(wall), statistics.median(cpu), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5000, 20000, 80000])
    ap.add_argument("--repeats", type=int, default=3,
                    help="repeats at sizes <= 20k (larger sizes run once)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "progressive.md"))
    args = ap.parse_args(argv)

    log = _PhaseLog()
    lg = logging.getLogger("igl_tubecorr.parametrization.progressive")
    lg.addHandler(log)
    lg.setLevel(logging.INFO)

    rows = []
    for n in args.sizes:
        V, F = bulge_tube(n)
        reps = args.repeats if n <= 20000 else 1
        log.phases.clear()
        tp, cp, u = timed(lambda V=V, F=F: progressive_parametrization(V, F), reps)
        simp = statistics.median(p[0] for p in log.phases)
        mp = statistics.median(p[1] for p in log.phases)
        th, ch, res = timed(lambda V=V, F=F: parametrize(V, F, method="harmonic"), reps)
        dp, dh = distortion(V, F, u), distortion(V, F, res.u)
        rows.append((len(V), len(F), tp, cp, simp, mp, th, ch, dp, dh, reps))
        print(f"{len(V)} vertices: progressive {tp:.1f}s wall {cp:.1f}s CPU (simplify {simp:.1f}s,"
              f" map {mp:.1f}s wall), harmonic {th:.2f}s wall {ch:.2f}s CPU;"
              f" log-area std {dp['log_area_std']:.3f} vs"
              f" {dh['log_area_std']:.3f}; QC mean {dp['qc_mean']:.3f} vs {dh['qc_mean']:.3f};"
              f" flipped {dp['n_flipped']}", flush=True)

    # the trade-off parameter, at the smallest size
    V, F = bulge_tube(min(args.sizes))
    sweep = []
    for w in (0.0, 0.3, 0.5, 0.7, 0.9):
        u = progressive_parametrization(V, F, area_weight=w)
        d = distortion(V, F, u)
        sweep.append((w, d))
        print(f"area_weight {w}: QC mean {d['qc_mean']:.3f}, log-area std"
              f" {d['log_area_std']:.3f}, flipped {d['n_flipped']}", flush=True)

    lines = [
        "# Progressive cylindrical parametrization benchmark",
        "",
        "Tube of radius 1 with a bulge to radius 3 (3x its diameter), length 12, bent by 1 rad,"
        " grid jittered by 40% of a cell (irregular, obtuse triangles);"
        " `python benchmarks/bench_progressive.py`. Default options (area_weight=0.7,"
        " base_vertices=100). Time: median over the repeats, including validation, as wall"
        " time and as CPU time of the process (the machine is shared: under load the wall"
        " time is inflated, the CPU time much less so); the phases (wall) come from the"
        " function's log. Distortion from"
        " `parametrization.distortion` (3D-area weighted).",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores (shared with other jobs),"
        f" Python {platform.python_version()}; load average at the end"
        f" {os.getloadavg()[0]:.1f}.",
        "",
        "| vertices | faces | repeats | progressive wall / CPU (s) | simplify (s) | map (s) |"
        " harmonic wall / CPU (s) | log-area std prog / harm | QC mean prog / harm |"
        " QC p95 prog / harm | flipped prog |",
        "|---:|---:|---:|---:|---:|---:|---:|---|---|---|---:|",
    ]
    for nv, nf, tp, cp, simp, mp, th, ch, dp, dh, reps in rows:
        lines.append(
            f"| {nv:,} | {nf:,} | {reps} | {tp:.1f} / {cp:.1f} | {simp:.1f} | {mp:.1f} |"
            f" {th:.2f} / {ch:.2f} |"
            f" {dp['log_area_std']:.3f} / {dh['log_area_std']:.3f} |"
            f" {dp['qc_mean']:.3f} / {dh['qc_mean']:.3f} |"
            f" {dp['qc_p95']:.3f} / {dh['qc_p95']:.3f} | {dp['n_flipped']} |"
        )
    lines += [
        "",
        f"Trade-off `area_weight` at {len(V):,} vertices (0 = angle-preserving-like,"
        " towards 1 = area-preserving):",
        "",
        "| area_weight | QC mean | QC p95 | log-area std | log-area p95 abs | flipped |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for w, d in sweep:
        lines.append(f"| {w} | {d['qc_mean']:.3f} | {d['qc_p95']:.3f} | {d['log_area_std']:.3f} |"
                     f" {d['log_area_p95']:.3f} | {d['n_flipped']} |")
    lines += ["", "Aim (issue 3): progressive under 30 s at 20k vertices on one core.", ""]
    write_text(args.out, "\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
