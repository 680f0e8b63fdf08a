"""Scaling of the whole correspondence pipeline with the number of shapes (issue 18).

Beams phantoms (the first ``N`` shapes of one population: shape ``i`` depends
only on ``(seed, kind, i)``), default options (3 nonrigid levels), written to
a result folder like a user's run. For every size ``N`` one fresh Python
process runs :func:`igl_tubecorr.correspondence.correspond` on the ``N`` PLY
files and reports the seconds per stage, the peak resident memory (its own,
``getrusage``, and the largest of its worker processes) and the nonrigid
stage's cost per evaluation; the table adds the ratio to linear growth
(``(t_N / t_N0) / (N / N0)``: 1 is linear, above 1 superlinear).

    python benchmarks/scale.py                       # 30 and 100 shapes (quick)
    python benchmarks/scale.py --large               # also 300 and 1000
    python benchmarks/scale.py --sizes 30 300 --jobs 2
    python benchmarks/scale.py --dask local          # per-shape work on a LocalCluster
    python benchmarks/scale.py --sizes --evals 240 1000   # one level-3 evaluation only

The phantoms are generated once into ``--phantoms DIR`` (default
``benchmarks/.scale_phantoms``, reused by later runs) and the result folders
go to a temporary directory. The table is printed and written to
``benchmarks/results/scale.md`` (with ``scale.json``), the machine named
(``nproc``, CPU model, load average before and after): on a shared machine
the wall times are noisy, the CPU seconds of the nonrigid evaluations less so.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import machine
from bench_objective import level3_objective

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
STAGES = ("preprocess", "rigid", "level_1", "level_2", "level_3", "qc")


def ensure_phantoms(folder, n, seed):
    """The first ``n`` beams of seed ``seed`` as PLY files in ``folder`` (generated once)."""
    folder = Path(folder)
    files = sorted(folder.glob("beams_*.ply"))
    if len(files) >= n:
        return files[:n]
    from igl_tubecorr.phantoms import make_population

    t = time.perf_counter()
    pop = make_population("beams", n, seed=seed, progress=sys.stderr.isatty())
    folder.mkdir(parents=True, exist_ok=True)
    pop.save(folder)
    print(f"generated {n} beams phantoms in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    return sorted(folder.glob("beams_*.ply"))[:n]


def child(args):
    """One size, in this (fresh) process: prints one JSON line."""
    import resource

    from igl_tubecorr.correspondence import correspond

    files = ensure_phantoms(args.phantoms, args.child, args.seed)
    kwargs = {}
    if args.dask:
        kwargs["dask"] = args.dask
    cpu0 = time.process_time()
    t = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=args.tmp) as tmp:
        res = correspond(files, jobs=args.jobs, levels=args.levels, out=Path(tmp) / "run",
                         **kwargs)
        wall = time.perf_counter() - t
    cpu = time.process_time() - cpu0
    info = res.info
    st = info["stages"]
    per_eval = {}
    for L in range(1, args.levels + 1):
        rec = st.get(f"level_{L}", {})
        ev = rec.get("evaluations") or 0
        if ev:
            per_eval[f"level_{L}"] = info["timings"][f"level_{L}"] / ev
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    out = {
        "n": args.child, "jobs": args.jobs, "dask": args.dask, "wall": wall, "cpu_main": cpu,
        "timings": info["timings"], "seconds_per_evaluation": per_eval,
        "evaluations": {k: v.get("evaluations") for k, v in st.items()
                        if isinstance(v, dict) and "evaluations" in v},
        "stops": {k: v.get("stop") for k, v in st.items()
                  if isinstance(v, dict) and "stop" in v},
        "peak_mb": self_kb / 1024.0, "peak_worker_mb": kids_kb / 1024.0,
        "mdl": info["mdl"], "n_kept": len(res.names),
    }
    print(json.dumps(out), flush=True)


def eval_child(n, repeats=3):
    """CPU and wall seconds and the traced peak memory of one level-3 evaluation."""
    import tracemalloc

    import numpy as np

    from igl_tubecorr import _threads
    from igl_tubecorr.model import mdl_gradient

    obj = level3_objective(n, kind="beams")
    x = obj.pack()
    with _threads.blas_threads(1):
        obj(x)
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        obj(x)
        peak = tracemalloc.get_traced_memory()[1] - base
        tracemalloc.stop()
        cpu, wall = [], []
        for _ in range(repeats):
            t, c = time.perf_counter(), time.process_time()
            obj(x)
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        arr = obj._arrays(x)
        X, _ = obj.chain.forward(arr["q"], arr["t"], obj._centers, arr["phi"], obj._swaps,
                                 arr["theta"])
        c = time.process_time()
        mdl_gradient(X, obj.lambda_c)
        mdl_cpu = time.process_time() - c
    return {"n": n, "cpu": float(np.median(cpu)), "wall": float(np.median(wall)),
            "peak_mb": peak / 2**20, "mdl_cpu": mdl_cpu}


def eval_table(rows):
    lines = ["", "## One level-3 evaluation (objective + gradient), by itself", "",
             "4000 landmarks, 16x17 rho grid, fold guard and barrier on, one BLAS thread; "
             "surfaces fitted to the analytic beams (`--evals`). Median of 3.", "",
             "| shapes | CPU s | wall s | CPU ms/shape | of which MDL (Gram) s "
             "| traced peak MB | MB/shape |",
             "|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['n']} | {r['cpu']:.2f} | {r['wall']:.2f} | "
                     f"{1000 * r['cpu'] / r['n']:.2f} | {r['mdl_cpu']:.2f} | "
                     f"{r['peak_mb']:.0f} | {r['peak_mb'] / r['n']:.2f} |")
    return "\n".join(lines) + "\n"


def table(rows, mach, note):
    n0 = rows[0]
    lines = [
        "# Scaling with the number of shapes (benchmarks/scale.py)",
        "",
        f"Machine: {mach['nproc']} cores, {mach['cpu']}, Python {mach['python']}; load average "
        f"{mach['load'][0]:.1f} before, {mach.get('load_after', [float('nan')])[0]:.1f} after "
        "(the machine is shared: wall times are noisy).",
        f"Beams phantoms, default options (3 levels), `--jobs {n0['jobs']}`"
        + (f", `--dask {n0['dask']}`" if n0.get("dask") else "") + ". " + note,
        "",
        "| shapes | preprocess s | rigid s | level 1 s | level 2 s | level 3 s | qc s "
        "| total s | s/shape | ratio to linear | level-3 s/eval | peak MB | worker MB "
        "| MB/shape |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        tm = r["timings"]
        ratio = (r["wall"] / n0["wall"]) / (r["n"] / n0["n"])
        mb_shape = "" if r is n0 else (
            f"{(r['peak_mb'] - n0['peak_mb']) / (r['n'] - n0['n']):.2f}")
        lines.append(
            f"| {r['n']} | " + " | ".join(f"{tm.get(s, float('nan')):.0f}" for s in STAGES)
            + f" | {r['wall']:.0f} | {r['wall'] / r['n']:.2f} | {ratio:.2f} "
            f"| {r['seconds_per_evaluation'].get('level_3', float('nan')):.2f} "
            f"| {r['peak_mb']:.0f} | {r['peak_worker_mb']:.0f} | {mb_shape} |")
    lines += ["", "MB/shape: growth of the main process's peak from the smallest size. "
              "Evaluations per level: " + "; ".join(
                  f"{r['n']}: " + ", ".join(f"{k} {v}" for k, v in r["evaluations"].items())
                  for r in rows), ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[30, 100])
    ap.add_argument("--large", action="store_true", help="also 300 and 1000 shapes")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dask", default=None, metavar="ADDRESS",
                    help="run the per-shape work on Dask ('local' or a scheduler address)")
    ap.add_argument("--phantoms", default=str(HERE / ".scale_phantoms"))
    ap.add_argument("--tmp", default=None, help="where the result folders go")
    ap.add_argument("--note", default="", help="a sentence added under the table")
    ap.add_argument("--output", default=str(RESULTS / "scale.md"))
    ap.add_argument("--evals", type=int, nargs="*", default=[], metavar="N",
                    help="also time one level-3 evaluation alone at these sizes (e.g. 240 1000)")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--eval-child", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        return child(args)
    if args.eval_child is not None:
        print(json.dumps(eval_child(args.eval_child)), flush=True)
        return 0
    sizes = sorted(set(args.sizes + ([300, 1000] if args.large else [])))
    mach = machine()
    if sizes:
        ensure_phantoms(args.phantoms, max(sizes), args.seed)
    rows, text = [], ""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(HERE.parent) + os.pathsep + env.get("PYTHONPATH", "")
    for n in sizes:
        cmd = [sys.executable, __file__, "--child", str(n), "--jobs", str(args.jobs),
               "--levels", str(args.levels), "--seed", str(args.seed),
               "--phantoms", args.phantoms]
        if args.dask:
            cmd += ["--dask", args.dask]
        if args.tmp:
            cmd += ["--tmp", args.tmp]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if p.returncode != 0:
            print(p.stderr[-3000:], file=sys.stderr)
            print(f"size {n} failed (exit {p.returncode}); the table stops at the sizes "
                  "before it", file=sys.stderr)
            break
        rows.append(json.loads(p.stdout.strip().splitlines()[-1]))
        print(f"{n} shapes: {rows[-1]['wall']:.0f} s, peak {rows[-1]['peak_mb']:.0f} MB",
              file=sys.stderr, flush=True)
        text = write(rows, mach, args)  # after every size: a stopped run keeps its rows
    evals = []
    for n in args.evals:
        p = subprocess.run([sys.executable, __file__, "--eval-child", str(n)], env=env,
                           capture_output=True, text=True)
        if p.returncode != 0:
            print(p.stderr[-3000:], file=sys.stderr)
            break
        evals.append(json.loads(p.stdout.strip().splitlines()[-1]))
        print(f"evaluation at {n} shapes: {evals[-1]['cpu']:.2f} s CPU", file=sys.stderr,
              flush=True)
        text = write(rows, mach, args, evals)
    if not rows and not evals:
        return 1
    print(text)
    return 0


def write(rows, mach, args, evals=()):
    mach["load_after"] = list(os.getloadavg())
    text = (table(rows, mach, args.note) if rows else
            f"# Scaling (benchmarks/scale.py)\n\nMachine: {mach['nproc']} cores, {mach['cpu']}\n")
    if evals:
        text += eval_table(evals)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps({"machine": mach, "rows": rows,
                                                    "evaluations": list(evals)}, indent=1))
    return text


if __name__ == "__main__":
    sys.exit(main())
