"""How every stage stops, and what convergence costs (issue 15).

For each population this runs :func:`igl_tubecorr.correspondence.correspond`
with its defaults, once with the code in this checkout and, with ``--old
PATH``, once with another checkout (e.g. the commit before the convergence
fix, exported with ``git archive 7b1b344 | tar x -C PATH``), each in a fresh
subprocess, and tabulates per run: the wall time of the whole pipeline and of
the nonrigid levels, how each level stopped (``gtol``/``flat`` = its
convergence test, ``maxiter`` = the cap, ``line_search``) with its iteration
count, and the MDL per stage (same landmarks and lambda_c within a run).

    python benchmarks/bench_convergence.py --old /tmp/old                 # phantoms, 30 shapes
    python benchmarks/bench_convergence.py --kinds disks --n 8 --colons   # quick, + colons

The old code records no stop reason; its levels are classified from
scipy's message (``TOTAL NO. OF ITERATIONS`` = the cap). The machine is
shared: times are single runs, so compare ratios measured in one run of the
script. The table goes to ``benchmarks/results/convergence.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
RESULTS = HERE / "benchmarks" / "results" / "convergence.md"
DATA = HERE.parent / "shared" / "data" / "gca-colon"
COLONS = [
    "EdinGCA_3D_00020/large-intestine-DSJ-SF-.vtk",
    "EdinGCA_3D_00060/large-intestine-DSJ-SF-.vtk",
    "EdinGCA_3D_00090/large_intestine_DSJ-SF-.vtk",
    "HuBMAPVHF_3D_00080/large-intestine-Descending.vtk",
    "HuBMAPVHM_3D_00070/large-intestine-Descending.vtk",
]

CHILD = r"""
import json, sys, time, warnings
warnings.simplefilter("ignore")
from igl_tubecorr.correspondence import correspond
spec = json.loads(sys.argv[1])
if spec["kind"] == "colons":
    meshes, kw = spec["files"], dict(puncture=True, largest_component=True)
else:
    from igl_tubecorr.phantoms import make_population
    meshes, kw = make_population(spec["kind"], spec["n"], seed=spec["seed"]).meshes, {}
t = time.perf_counter()
res = correspond(meshes, levels=spec["levels"], **kw)
total = time.perf_counter() - t
info = res.info
levels = []
for key, rec in sorted(info.get("stages", {}).items()):
    if not key.startswith("level"):  # "rigid"; the old code's "nonrigid" summary
        continue
    msg = str(rec.get("message", ""))
    stop = rec.get("stop") or ("maxiter" if "ITERATIONS" in msg.upper() else
                               "gtol" if "GRADIENT" in msg.upper() else "other")
    levels.append({"level": key, "stop": stop, "iterations": rec.get("iterations"),
                   "seconds": rec.get("seconds")})
print(json.dumps({"total": total, "mdl": info["mdl"], "levels": levels,
                  "timings": info["timings"]}))
"""


def run(code_root, spec):
    env = dict(os.environ, PYTHONPATH=str(code_root))
    # cwd = the checkout: "python -c" puts the current folder first on sys.path
    out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(spec)], env=env, cwd=code_root,
                         capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"run failed ({code_root}, {spec['kind']}): {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _stops(r):
    return ", ".join(f"{lv['stop']} {lv['iterations']}" for lv in r["levels"])


def _nonrigid_seconds(r):
    return sum(lv["seconds"] or 0.0 for lv in r["levels"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", default=["disks", "beams", "cylinders"])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--colons", action="store_true",
                    help="also the 5 shared descending colons (--puncture --largest-component)")
    ap.add_argument("--old", type=Path, default=None, help="another checkout to compare with")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    specs = [{"kind": k, "n": a.n, "seed": a.seed, "levels": a.levels} for k in a.kinds]
    if a.colons:
        files = [str(DATA / f) for f in COLONS]
        if all(Path(f).exists() for f in files):
            specs.append({"kind": "colons", "files": files, "n": len(files), "levels": a.levels})
        else:
            print("colons: shared data not found, skipped", file=sys.stderr)
    rows = []
    for spec in specs:
        new = run(HERE, spec)
        old = run(a.old, spec) if a.old is not None else None
        rows.append((spec, old, new))
        print(spec["kind"], "old" if old else "", old and round(old["total"], 1),
              "new", round(new["total"], 1), _stops(new), flush=True)
    load = os.getloadavg()
    lines = [
        "# Convergence of the nonrigid levels (issue 15)",
        "",
        f"Machine: {platform.node()}, {os.cpu_count()} cores, load average "
        f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} at the end (shared: single runs).",
        f"`python benchmarks/bench_convergence.py {' '.join(argv or sys.argv[1:])}`",
        "",
        "Stops per level: `gtol`/`flat` = the level's convergence test, `maxiter` = the cap.",
        "",
        "| population | n | code | total s | nonrigid s | stops (iterations) | MDL rigid | "
        "MDL final |",
        "|---|---:|---|---:|---:|---|---:|---:|",
    ]
    for spec, old, new in rows:
        for label, r in (("before", old), ("after", new)):
            if r is None:
                continue
            final = list(r["mdl"].values())[-1]
            lines.append(
                f"| {spec['kind']} | {spec['n']} | {label} | {r['total']:.1f} | "
                f"{_nonrigid_seconds(r):.1f} | {_stops(r)} | {r['mdl']['rigid']:.3f} | "
                f"{final:.3f} |")
        if old is not None:
            lines.append(f"| | | ratio after/before | {new['total'] / old['total']:.2f} | "
                         f"{_nonrigid_seconds(new) / max(_nonrigid_seconds(old), 1e-9):.2f} | "
                         f"| | |")
    text = "\n".join(lines) + "\n"
    print(text)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)


if __name__ == "__main__":
    main()
