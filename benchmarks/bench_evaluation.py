"""Timing of :func:`igl_tubecorr.evaluation.evaluate_correspondence` on one 30-shape model.

The disks phantom population (``make_population("disks", n=30)``) and its ideal
correspondence on the default 64-around template; all four measures with the
defaults (m = 1 .. modes99 and all modes, 200 specificity samples). Prints the
CPU time (``time.process_time``, reliable on a shared machine) and the wall time
per measure, median of ``--repeats``; ``--profile`` prints the cProfile top
functions instead; ``--save`` writes the metrics (to compare before/after).
``--jobs N`` runs the per-shape fits in N worker processes (their CPU time is
counted too). ``--folder DIR`` times the whole ``evaluate_folder`` (measures,
pictures, report) on a result folder instead, e.g. the five descending colons
(``tubecorr correspond ... --puncture --largest-component``), on a copy.

    python benchmarks/bench_evaluation.py --repeats 3
    python benchmarks/bench_evaluation.py --folder /tmp/colons --jobs 2
"""

from __future__ import annotations

import argparse
import cProfile
import inspect
import json
import pstats
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results"
CACHE = Path("/tmp/tubecorr_bench_evaluation_disks30")


def population(n=30, seed=0, perturb=0.0):
    from igl_tubecorr.correspondence.template import cylinder_template
    from igl_tubecorr.evaluation import ideal_correspondence
    from igl_tubecorr.phantoms import PhantomPopulation, make_population

    if (CACHE / "done").exists():
        pop = PhantomPopulation.load(CACHE)
    else:
        pop = make_population("disks", n, seed=seed)
        pop.save(CACHE)
        (CACHE / "done").write_text("ok")
    H = 2 * np.pi
    U, F = cylinder_template(H)
    if perturb:
        # a deliberately imperfect correspondence (as a rigid or nonrigid stage gives):
        # each shape's points at a smoothly, randomly reparametrized template, so the
        # model has many modes; the points still lie on the meshes
        rng = np.random.default_rng(1)
        P = []
        for i in range(len(pop.meshes)):
            c = rng.normal(scale=perturb, size=(2, 3, 2))
            s = U[:, 1] / H
            du0 = sum(c[0, k, 0] * np.sin((k + 1) * np.pi * s) + c[0, k, 1] * np.cos(k * U[:, 0])
                      for k in range(3))
            du1 = sum(c[1, k, 0] * np.sin((k + 1) * np.pi * s) * np.cos(k * U[:, 0])
                      for k in range(3)) * H * 0.3
            Ui = np.column_stack([U[:, 0] + du0, np.clip(U[:, 1] + du1 * s * (1 - s), 0, H)])
            P.append(pop.ideal_points(i, Ui, height=H))
        P = np.asarray(P, dtype=np.float64)
    else:
        P = np.asarray(pop.ideal_landmarks(U, height=H), dtype=np.float64)
    aligned, meshes = ideal_correspondence(P, pop.meshes)
    return aligned, F, meshes


def _cpu():
    """CPU seconds of this process and its (finished) worker processes."""
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


def _jobs_kw(fn, jobs):
    # the version before --jobs had no such argument
    return {"jobs": jobs} if "jobs" in inspect.signature(fn).parameters else {}


def one_run(aligned, F, meshes, jobs=1):
    from igl_tubecorr.evaluation.measures import evaluate_correspondence

    c0, w0 = _cpu(), time.perf_counter()
    res = evaluate_correspondence(aligned, F, meshes, rng=0,
                                  **_jobs_kw(evaluate_correspondence, jobs))
    return res, _cpu() - c0, time.perf_counter() - w0


def folder_run(folder, jobs=1):
    """``evaluate_folder`` on a fresh copy of ``folder``: (metrics, CPU s, wall s)."""
    from igl_tubecorr.evaluation import evaluate_folder

    with tempfile.TemporaryDirectory() as tmp:
        dst = Path(tmp) / Path(folder).name
        shutil.copytree(folder, dst, ignore=shutil.ignore_patterns(
            "metrics.json", "report.html", "*.png", "model", "parametrizations"))
        c0, w0 = _cpu(), time.perf_counter()
        metrics = evaluate_folder(dst, **_jobs_kw(evaluate_folder, jobs))
        return metrics, _cpu() - c0, time.perf_counter() - w0


def folder_main(args):
    cpus, walls = [], []
    for _ in range(args.repeats):
        metrics, cpu, wall = folder_run(args.folder, args.jobs)
        cpus.append(cpu)
        walls.append(wall)
    models = metrics["models"]
    spec = " | ".join(f"{np.median([models[n]['timings'].get('specificity', 0)]):.1f}"
                      for n in models)
    print(f"{Path(args.folder).name}: {metrics['n_shapes']} shapes, models {list(models)}")
    print("| version | jobs | CPU s | wall s | S wall s per model |")
    print("|---|---|---|---|---|")
    print(f"| {args.label} | {args.jobs} | {np.median(cpus):.1f} | {np.median(walls):.1f} | "
          f"{spec} |")
    if args.save:
        args.save.write_text(json.dumps({n: {k: r[k] for k in (
            "m", "compactness", "reconstruction", "generalization", "specificity")}
            for n, r in models.items()}))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--save", type=Path, help="write the metrics JSON here")
    ap.add_argument("--label", default="current")
    ap.add_argument("--perturb", type=float, default=0.15,
                    help="reparametrization noise (0: the ideal correspondence, few modes)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--folder", type=Path, help="time evaluate_folder on this result folder")
    args = ap.parse_args()
    if args.folder:
        return folder_main(args)
    aligned, F, meshes = population(perturb=args.perturb)
    print(f"{len(aligned)} shapes, {aligned.shape[1]} template points, {len(F)} faces")
    if args.profile:
        pr = cProfile.Profile()
        pr.enable()
        res, cpu, wall = one_run(aligned, F, meshes, args.jobs)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(25)
        print(f"cpu {cpu:.1f} s, wall {wall:.1f} s, m = {res['m']}")
        if args.save:
            args.save.write_text(json.dumps(res))
        return
    cpus, walls, runs = [], [], []
    for _ in range(args.repeats):
        res, cpu, wall = one_run(aligned, F, meshes, args.jobs)
        cpus.append(cpu)
        walls.append(wall)
        runs.append(res["timings"])
    rows = [f"| {args.label} | {args.jobs} | {len(aligned)} | {len(res['m'])} | "
            f"{np.median(cpus):.1f} | {np.median(walls):.1f} | "
            + " | ".join(f"{np.median([r.get(k, 0.0) for r in runs]):.1f}"
                         for k in ("reconstruction", "generalization", "specificity")) + " |"]
    table = ["| version | jobs | shapes | m values | CPU s | wall s | R s | G s | S wall s |",
             "|---|---|---|---|---|---|---|---|---|"] + rows
    print("\n".join(table))
    if args.save:
        args.save.write_text(json.dumps(res))


if __name__ == "__main__":
    main()
