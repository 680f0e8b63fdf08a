"""Benchmark of CT-resolution closed bones: ``check --puncture`` and ``correspond``.

Run ``python benchmarks/bench_large.py [--repeats 3] [--bones 10] [--base /work/wt/base]``;
prints a Markdown table and writes it to ``benchmarks/results/large.md``.

The meshes are bone phantoms (:func:`igl_tubecorr.phantoms.bones.make_bones`,
about 21k vertices) refined by Loop subdivision, two rounds (~690k faces)
or three (~2.7M faces, 1.35M vertices: a femur segmented at 0.5 mm), with
a little noise along the normals (5 % of the edge length), written as
binary PLY under ``--work`` (default ``/tmp/tubecorr_large``; built once,
reused).

Every measure is one ``python -m igl_tubecorr`` process (whole process:
import, read, validate, simplify, puncture, QC), run from the tree's folder
(so that it imports that tree); its time is the wall clock, its CPU the
user + system seconds of the process and its workers, its peak memory the
largest process's ``ru_maxrss`` (``RUSAGE_CHILDREN`` of a fresh child that
only runs it, so the children of one measure do not pollute the next) and,
for ``--jobs 2``, the peak of the summed RSS of the process and its workers
(sampled every 0.2 s with psutil). Base (``--base``, the tree before the
change) and this tree are run interleaved, ``--repeats`` times each, and
medians are reported. ``correspond`` on ``--bones`` bones is run with this
tree at the default ``--jobs`` and ``--jobs 2``; the base tree is run on 2
bones only (it needs minutes per bone) and its time extrapolated
linearly, which the table says.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import igl
import numpy as np

HERE = Path(__file__).resolve().parent
TREE = HERE.parent
#: base mesh vertex count asked of make_bones: ~21k vertices, ~42k faces
BASE_VERTICES = 24400
NOISE = 0.05

_MEASURE = r"""
import json, os, resource, subprocess, sys, time
import psutil
t = time.perf_counter()
p = subprocess.Popen(sys.argv[2:], cwd=sys.argv[1], stdout=subprocess.DEVNULL,
                     stderr=subprocess.PIPE, text=True)
root, tree_mb = psutil.Process(p.pid), 0.0
while p.poll() is None:  # the summed RSS of the process and its workers, every 0.2 s
    total = 0
    try:
        for q in [root, *root.children(recursive=True)]:
            try:
                total += q.memory_info().rss
            except psutil.Error:
                pass
    except psutil.Error:
        pass
    tree_mb = max(tree_mb, total / 2**20)
    time.sleep(0.2)
err = p.stderr.read()
dt = time.perf_counter() - t
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"seconds": dt, "rss_mb": ru.ru_maxrss / 1024.0, "tree_mb": tree_mb,
                  "cpu": ru.ru_utime + ru.ru_stime, "rc": p.returncode,
                  "stderr": err[-2000:]}))
"""


def large_bone(seed, rounds):
    """One bone phantom refined by ``rounds`` Loop subdivisions, with normal noise."""
    from igl_tubecorr.phantoms.bones import make_bones

    pop = make_bones(1, seed=seed, n_vertices=BASE_VERTICES, upside_down=seed % 2)
    V, F = pop.meshes[0]
    for _ in range(rounds):
        V, F = igl.loop(V, F)
    N = igl.per_vertex_normals(V, F)
    h = float(igl.avg_edge_length(V, F))
    rng = np.random.default_rng(seed)
    V = V + (NOISE * h * rng.standard_normal(len(V)))[:, None] * N
    return np.ascontiguousarray(V), np.ascontiguousarray(F, dtype=np.int64)


def build(work, n, rounds):
    """``n`` bone files with ``rounds`` subdivisions under ``work`` (kept between runs)."""
    from igl_tubecorr.mesh import write_mesh

    folder = Path(work) / f"bones_r{rounds}"
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        p = folder / f"bone_{i:03d}.ply"
        if not p.exists():
            V, F = large_bone(i, rounds)
            tmp = p.with_name(p.stem + ".tmp.ply")
            write_mesh(tmp, V, F)
            os.replace(tmp, p)
        paths.append(p)
    return paths


def measure(tree, args):
    """``{"seconds", "rss_mb", "rc"}`` of one CLI run of ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, "-c", _MEASURE, str(tree), "nice", "-n", "5", sys.executable,
           "-m", "igl_tubecorr", *args]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    rec = json.loads(out.stdout)
    if rec["rc"] != 0:
        print(f"  (exit {rec['rc']}: {rec['stderr'].strip().splitlines()[-1:]})", flush=True)
    return rec


def _median(recs, key):
    return float(np.median([r[key] for r in recs]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--bones", type=int, default=10)
    ap.add_argument("--base", default="/work/wt/base")
    ap.add_argument("--work", default="/tmp/tubecorr_large")
    ap.add_argument("--tree", default=str(TREE),
                    help="the tree measured against --base (default: this one; e.g. a "
                         "`git archive` snapshot, so that editing here does not change a run)")
    ap.add_argument("--skip-base-correspond", action="store_true")
    ap.add_argument("--skip-correspond", action="store_true")
    ap.add_argument("--skip-check", action="store_true")
    ap.add_argument("--base-check", default="2,3",
                    help="subdivision rounds (2: ~690k faces, 3: ~2.7M) whose check the base "
                         "tree runs too (it needs minutes per 2.7M-face bone)")
    ap.add_argument("--jobs", default="default,2",
                    help="comma-separated --jobs of the correspond runs ('default': none given)")
    ap.add_argument("--results", default=str(HERE / "results" / "large.md"))
    a = ap.parse_args(argv)
    base, mine = Path(a.base), Path(a.tree)
    big = build(a.work, max(a.bones, 2), 3)
    mid = build(a.work, 1, 2)
    faces = {p: None for p in (big[0], mid[0])}
    for p in faces:
        V, F = _read_counts(p)
        faces[p] = (V, F)

    lines = [
        "# Large closed bones: check --puncture and correspond",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}. Command: `python benchmarks/bench_large.py "
        f"--repeats {a.repeats} --bones {a.bones}`. Whole process per measure; peak RSS of "
        "the process tree (ru_maxrss of the children); base and this tree interleaved, "
        "medians.",
        "",
        "## check --puncture --largest-component (with QC)",
        "",
        "| mesh | vertices | faces | tree | seconds (median) | CPU s (median) | "
        "peak RSS MB (median) | time ratio | CPU ratio |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p, (nv, nf) in ({} if a.skip_check else faces).items():
        recs = {"base": [], "this": []}
        for _ in range(a.repeats):
            pairs = (("base", base), ("this", mine))
            if p.parent.name[-1] not in a.base_check.split(","):
                pairs = pairs[1:]
            for label, tree in pairs:
                r = measure(tree, ["check", "--puncture", "--largest-component", str(p)])
                print(f"check {p.name} ({nf:,} faces) {label}: {r['seconds']:.1f} s, "
                      f"{r['cpu']:.1f} s CPU, {r['rss_mb']:.0f} MB", flush=True)
                recs[label].append(r)
        def ratio(label, key, recs=recs):
            if label == "base":
                return "1.00"
            if not recs["base"]:
                return "-"
            return f"{_median(recs['this'], key) / _median(recs['base'], key):.3f}"

        for label in [k for k in ("base", "this") if recs[k]]:
            t, c = _median(recs[label], "seconds"), _median(recs[label], "cpu")
            lines.append(f"| {p.parent.name}/{p.name} | {nv:,} | {nf:,} | {label} | {t:.1f} | "
                         f"{c:.1f} | {_median(recs[label], 'rss_mb'):.0f} | "
                         f"{ratio(label, 'seconds')} | {ratio(label, 'cpu')} |")
    if not a.skip_correspond:
        lines += ["", f"## correspond --puncture on {a.bones} bones of ~2.7M faces", "",
                  "| tree | bones | jobs | seconds | CPU s | peak RSS MB (largest process) | "
                  "peak MB (process + workers) | note |",
                  "|---|---|---|---|---|---|---|---|"]
        out = Path(a.work) / "out"
        for jobs in [None if j == "default" else int(j) for j in a.jobs.split(",")]:
            extra = [] if jobs is None else ["--jobs", str(jobs)]
            r = measure(mine, ["correspond", "--puncture", "--largest-component", "--overwrite",
                               "-q", "--out", str(out), *map(str, big[:a.bones]), *extra])
            print(f"correspond {a.bones} this jobs={jobs}: {r['seconds']:.1f} s, "
                  f"{r['rss_mb']:.0f} MB", flush=True)
            lines.append(f"| this | {a.bones} | {jobs or 'default'} | {r['seconds']:.1f} | "
                         f"{r['cpu']:.1f} | {r['rss_mb']:.0f} | {r['tree_mb']:.0f} | "
                         f"{'ok' if r['rc'] == 0 else 'exit ' + str(r['rc'])} |")
        if not a.skip_base_correspond:
            r = measure(base, ["correspond", "--puncture", "--largest-component", "--overwrite",
                               "-q", "--out", str(out) + "_base", *map(str, big[:2])])
            print(f"correspond 2 base: {r['seconds']:.1f} s, {r['rss_mb']:.0f} MB", flush=True)
            lines.append(f"| base | 2 | default | {r['seconds']:.1f} | {r['cpu']:.1f} | "
                         f"{r['rss_mb']:.0f} | {r['tree_mb']:.0f} | "
                         f"{'ok' if r['rc'] == 0 else 'exit ' + str(r['rc'])}; {a.bones} bones "
                         f"extrapolated: ~{r['seconds'] * a.bones / 2:.0f} s |")
    text = "\n".join(lines) + "\n"
    print(text)
    sys.path.insert(0, str(TREE))
    from igl_tubecorr._io import write_text

    write_text(Path(a.results), text)
    return 0


def _read_counts(p):
    from igl_tubecorr.mesh import read_mesh

    V, F = read_mesh(p)
    return len(V), len(F)


if __name__ == "__main__":
    sys.exit(main())
