"""Ends chosen on the whole shape (issue 11): flipped shapes before and after.

Run ``python benchmarks/bench_ends.py [--seeds 0,1,2,3,4] [--n 8] [--no-real]``;
prints Markdown tables and writes them to ``benchmarks/results/ends.md``.

Populations (``igl_tubecorr.phantoms.bones``, the defaults: closed long bones
whose bulbs differ by 20 %, a condyle lobe at the foot, a random shaft taper,
``--n`` shapes of 2000 vertices, half stored upside down):

- ``random``: uniformly random rotations;
- ``scanner``: a shared head-foot axis +z tilted by up to 20 degrees, with
  ``--start-direction 0,0,1`` (here no shape is upside down, so +z is the head);
- ``twins``: ``--n - 1`` bones and a remeshed twin of the first (same surface,
  other triangulation).

Each population is corresponded with ``--puncture`` twice: ``ends="rigid"``
(the rigid stage alone chooses the ends, the code before issue 11) and the
default ``ends="whole-shape"``; one nonrigid level, coarse settings. A shape
is *flipped* when vertex ``k`` of its corresponded mesh (``k`` the template
vertex nearest shape 0's head) is nearer its foot than its head. For the twins
the table gives the distance between the twin's and the original's
corresponded vertices, in the bone's own frame (mm; the meshes' chord error
is about 0.05 mm at this resolution).

Unless ``--no-real``: the five descending colons (``--puncture
--largest-component``) and the two spinal cords (t1w, t2) of ``../shared/data``,
with both settings: MDL per stage and the ends chosen (there is no truth; the
colons' and cords' start ends should be the same anatomical end, which the
table shows as the z of the start tips: the scanner frames share a head-foot
axis). Timings are wall seconds on a shared 2-core machine (noisy).
"""

from __future__ import annotations

import argparse
import logging
import platform
import sys
import time
from pathlib import Path

import numpy as np

from igl_tubecorr._io import write_text
from igl_tubecorr.correspondence.pipeline import correspond
from igl_tubecorr.phantoms.bones import make_bones

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[1] / "shared" / "data"
FAST = dict(levels=1, n_landmarks=1000, template=(32, None), n_init=400, maxiter=60)
DESCENDING = [
    "EdinGCA_3D_00020/large-intestine-DSJ-SF-.vtk",
    "EdinGCA_3D_00060/large-intestine-DSJ-SF-.vtk",
    "EdinGCA_3D_00090/large_intestine_DSJ-SF-.vtk",
    "HuBMAPVHF_3D_00080/large-intestine-Descending.vtk",
    "HuBMAPVHM_3D_00070/large-intestine-Descending.vtk",
]


def flipped(res, pop):
    k = int(np.argmin(np.linalg.norm(res.corresponded(0) - pop.heads[0], axis=1)))
    return sum(np.linalg.norm(res.corresponded(i)[k] - pop.heads[i]) >
               np.linalg.norm(res.corresponded(i)[k] - pop.feet[i]) for i in range(len(pop)))


def twin_distance(res, pop):
    i = int(np.flatnonzero(pop.twin_of >= 0)[0])
    j = int(pop.twin_of[i])
    local = [(res.corresponded(k) - pop.translations[k]) @ pop.rotations[k] for k in (i, j)]
    d = np.linalg.norm(local[0] - local[1], axis=1)
    return float(np.median(d)), float(np.percentile(d, 95)), float(d.max())


def run_bones(seeds, n, settings=("rigid", "whole", "direction")):
    rows = []
    for kind in ("random", "scanner", "twins"):
        for seed in seeds:
            if kind == "twins":
                pop = make_bones(n - 1, seed=seed, n_vertices=2000, twins=1)
            elif kind == "scanner":
                pop = make_bones(n, seed=seed, n_vertices=2000, poses="scanner",
                                 upside_down=0)
            else:
                pop = make_bones(n, seed=seed, n_vertices=2000)
            row = {"population": kind, "seed": seed, "n": len(pop)}
            for label, kw in (("rigid", {"ends": "rigid"}), ("whole", {}),
                              *((("direction", {"start_direction": (0, 0, 1)}),)
                                if kind == "scanner" else ())):
                if label not in settings:
                    continue
                t = time.perf_counter()
                res = correspond(pop.meshes, names=pop.names, puncture=True, **FAST, **kw)
                row[f"{label}_s"] = time.perf_counter() - t
                row[f"{label}_flipped"] = int(flipped(res, pop))
                if label == "whole":
                    row["ambiguous"] = sum(e["ambiguous"] for e in res.info["ends"])
                if kind == "twins":
                    row[f"{label}_twin"] = twin_distance(res, pop)
            rows.append(row)
            print(row, file=sys.stderr, flush=True)
    return rows


def run_real():
    sets = {
        "descending colon (5)": ([DATA / "gca-colon" / p for p in DESCENDING],
                                 dict(puncture=True, largest_component=True)),
        "spinal cord t1w, t2": ([DATA / "sct-spinalcord" / "t1w_cord.ply",
                                 DATA / "sct-spinalcord" / "t2_cord.ply"], dict(puncture=True)),
    }
    rows = []
    for name, (paths, kw) in sets.items():
        if not all(p.is_file() for p in paths):
            print(f"skipping {name}: data not found", file=sys.stderr)
            continue
        for label, ekw in (("rigid", {"ends": "rigid"}), ("whole", {})):
            t = time.perf_counter()
            res = correspond(paths, **kw, **FAST, **ekw)
            row = {"set": name, "ends": label, "seconds": time.perf_counter() - t,
                   "mdl": res.info["mdl"]}
            # the z of each shape's start end (the scanner frames share a head-foot axis)
            row["start_z"] = [float(res.sample(i, np.array([[a, 0.0] for a in
                                                             np.linspace(0, 6, 12)]))[:, 2]
                                    .mean()) for i in range(len(res))]
            row["end_z"] = [float(res.sample(i, np.array([[a, res.height] for a in
                                                           np.linspace(0, 6, 12)]))[:, 2]
                                  .mean()) for i in range(len(res))]
            if "ends" in res.info:
                row["methods"] = [e["method"] for e in res.info["ends"]]
            rows.append(row)
            print(row, file=sys.stderr, flush=True)
    return rows


def table(rows, real):
    out = ["# Ends chosen on the whole shape (issue 11)", "",
           f"python {platform.python_version()}, {platform.machine()}; coarse settings "
           f"{FAST}; wall seconds on a shared 2-core machine (noisy).", "",
           "## Flipped shapes (vertex k nearer the foot than the head)", "",
           "| population | seed | shapes | rigid stage alone (before) | whole shape (after) "
           "| ambiguous | --start-direction 0,0,1 | twin: median / p95 / max (mm), before "
           "-> after | seconds before / after |",
           "|---|---|---|---|---|---|---|---|---|"]
    tot = {}
    for r in rows:
        tw = ""
        if "whole_twin" in r:
            tw = (" / ".join(f"{x:.3f}" for x in r["rigid_twin"]) + " -> "
                  if "rigid_twin" in r else "– -> ") + " / ".join(
                f"{x:.3f}" for x in r["whole_twin"])
        d = r.get("direction_flipped", "")
        rf, rs = r.get("rigid_flipped", "–"), r.get("rigid_s")
        out.append(f"| {r['population']} | {r['seed']} | {r['n']} | {rf} | "
                   f"{r['whole_flipped']} | {r['ambiguous']} | {d} | {tw} | "
                   f"{'–' if rs is None else f'{rs:.0f}'} / {r['whole_s']:.0f} |")
        t = tot.setdefault(r["population"], [0, 0, 0, 0])
        t[0] += r.get("rigid_flipped", 0)
        t[1] += r["whole_flipped"]
        t[2] += r["n"]
        t[3] += r.get("direction_flipped", 0) or 0
    rigid_run = any("rigid_flipped" in r for r in rows)
    out += ["", "Totals: " + "; ".join(
        (f"{k}: {v[0]} of {v[2]} flipped before, {v[1]} of {v[2]} after" if rigid_run
         else f"{k}: {v[1]} of {v[2]} flipped")
        + (f", {v[3]} with --start-direction" if k == "scanner" else "")
        for k, v in tot.items()), ""]
    if real:
        out += ["## Real data (no truth): MDL and the start ends' z", "",
                "| set | ends | MDL initial / rigid / level 1 | start z (mm) | end z (mm) | "
                "how | seconds |", "|---|---|---|---|---|---|---|"]
        for r in real:
            m = r["mdl"]
            out.append(
                f"| {r['set']} | {r['ends']} | {m.get('initial', float('nan')):.2f} / "
                f"{m['rigid']:.2f} / {m.get('level_1', float('nan')):.2f} | "
                f"{', '.join(f'{z:.0f}' for z in r['start_z'])} | "
                f"{', '.join(f'{z:.0f}' for z in r['end_z'])} | "
                f"{', '.join(r.get('methods', ['rigid stage']))} | {r['seconds']:.0f} |")
    return "\n".join(out) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--settings", default="rigid,whole,direction",
                    help="which end settings to run (comma list of rigid, whole, direction)")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    seeds = [int(s) for s in a.seeds.split(",")]
    rows = run_bones(seeds, a.n, tuple(a.settings.split(",")))
    real = [] if a.no_real else run_real()
    text = table(rows, real)
    print(text)
    write_text(HERE / "results" / "ends.md", text)


if __name__ == "__main__":
    main()
