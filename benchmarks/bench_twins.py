"""A shape and its remeshed twin in one population: do their corresponded vertices coincide?

Issue 11 asks that they coincide to within 0.1 mm. Populations:

- ``bones N/V seed``: ``make_bones(N, seed, n_vertices=V, twins=1)``, closed
  long-bone phantoms (bulbs 20 % apart, a condyle lobe, random poses, half
  upside down) plus a twin of shape 0 (the same analytic surface, every
  vertex on it, another mesh seed and 0.8-1.25 x the vertices), punctured;
  distances in the bone's own frame;
- ``disks 6`` and ``cylinders 6`` (open tubes, ``make_population``) plus a
  MeshLab isotropic remeshing of shape 0 at 1.1 x its median edge (three
  different remeshings: MeshLab draws from a global random state);
- ``colon 00090 + twin``: the closed descending colon of ``../shared/data``
  and its MeshLab remeshing, punctured (real anatomy; the remeshed surface is
  not exactly the original, so part of the distance is the remeshing's own).

Each population runs ``correspond`` with the defaults (3 levels) once; the
table gives the median, 95th percentile and largest distance (mm) between
the twin's and the original's corresponded vertices, and the twin tangential
/ axial / normal split for the bones (median absolute component). The
bones' chord error is about 0.04 mm at 3000 vertices and 0.01 at 6000.

    python benchmarks/bench_twins.py --label after
    PYTHONPATH=/path/to/old/checkout python benchmarks/bench_twins.py --label before

Rows accumulate in ``benchmarks/results/twins.json`` (per label); the table
``benchmarks/results/twins.md`` is rewritten from it.
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
SHARED = HERE.parents[1] / "shared" / "data"
sys.path.insert(0, str(HERE))


def _stats(d):
    return {"median": float(np.median(d)), "p95": float(np.percentile(d, 95)),
            "max": float(d.max())}


def bones_row(n, nv, seed):
    from igl_tubecorr.correspondence.pipeline import correspond
    from igl_tubecorr.phantoms.bones import make_bones

    pop = make_bones(n, seed=seed, n_vertices=nv, twins=1)
    t = time.perf_counter()
    res = correspond(pop.meshes, names=pop.names, puncture=True)
    sec = time.perf_counter() - t
    i = int(np.flatnonzero(pop.twin_of >= 0)[0])
    j = int(pop.twin_of[i])
    loc = [(res.corresponded(k) - pop.translations[k]) @ pop.rotations[k] for k in (i, j)]
    D = loc[0] - loc[1]
    # split along the bone's axis (local z), around it, and radially
    X = loc[1] - loc[1].mean(axis=0)
    ax = np.array([0.0, 0.0, 1.0])
    rad = X - np.outer(X @ ax, ax)
    rad /= np.maximum(np.linalg.norm(rad, axis=1), 1e-300)[:, None]
    tang = np.cross(ax, rad)
    row = _stats(np.linalg.norm(D, axis=1))
    row.update(axial=float(np.median(np.abs(D @ ax))),
               tangential=float(np.median(np.abs((D * tang).sum(1)))),
               radial=float(np.median(np.abs((D * rad).sum(1)))), seconds=sec,
               population=f"bones {n}+twin, {nv} vertices, seed {seed}")
    return row


def phantom_row(kind, n, seed, variant=0):
    """``variant`` k: the twin is MeshLab's remeshing after k other remeshings (its
    isotropic remeshing draws from a global random state, so each is another mesh)."""
    from bench_template import remeshed_twin

    from igl_tubecorr.correspondence.pipeline import correspond
    from igl_tubecorr.phantoms import make_population

    pop = make_population(kind, n, seed=seed)
    for _ in range(variant):
        remeshed_twin(pop.meshes[1])
    meshes = list(pop.meshes) + [remeshed_twin(pop.meshes[0])]
    t = time.perf_counter()
    res = correspond(meshes)
    row = _stats(np.linalg.norm(res.corresponded(0) - res.corresponded(n), axis=1))
    row.update(seconds=time.perf_counter() - t,
               population=f"{kind} {n} + remeshed twin" + (f" ({variant + 1})" if variant
                                                             else ""))
    return row


def colon_row():
    from bench_template import remeshed_twin

    from igl_tubecorr.correspondence.pipeline import correspond

    closed = next((SHARED / "gca-colon").rglob("large_intestine_DSJ-SF-.vtk"))
    t = time.perf_counter()
    res = correspond([str(closed), remeshed_twin(str(closed))], names=["colon", "twin"],
                     puncture=True)
    row = _stats(np.linalg.norm(res.corresponded(0) - res.corresponded(1), axis=1))
    row.update(seconds=time.perf_counter() - t, population="colon 00090 (closed) + remeshed twin")
    return row


def write_table(rows):
    lines = ["# Remeshed twins (issue 11: corresponded vertices coincide to within 0.1 mm)", "",
             f"`python benchmarks/bench_twins.py` on {platform.node()} ({platform.machine()}); "
             "one `correspond` run per population with the defaults (3 levels). Distances "
             "in mm between the twin's and the original's corresponded vertices; "
             "'before' is the code before this change (e8645a7), 'after' this one.", "",
             "| population | before: median / p95 / max | after: median / p95 / max "
             "| after: axial / tangential / radial (median) | seconds before / after |",
             "|---|---|---|---|---|"]
    keys = sorted({k for lab in rows.values() for k in lab})
    for k in keys:
        b, a = rows.get("before", {}).get(k), rows.get("after", {}).get(k)
        pop = (a or b)["population"]

        def f(r):
            return "–" if r is None else f"{r['median']:.3f} / {r['p95']:.3f} / {r['max']:.3f}"

        split = (f"{a['axial']:.3f} / {a['tangential']:.3f} / {a['radial']:.3f}"
                 if a is not None and "axial" in a else "")
        sec = " / ".join("–" if r is None else f"{r['seconds']:.0f}" for r in (b, a))
        lines.append(f"| {pop} | {f(b)} | {f(a)} | {split} | {sec} |")
    (RESULTS / "twins.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--label", default="after")
    ap.add_argument("--only", nargs="+", default=None, help="bones disks cylinders colon")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    import warnings

    warnings.simplefilter("ignore")
    js = RESULTS / "twins.json"
    rows = json.loads(js.read_text()) if js.is_file() else {}
    lab = rows.setdefault(args.label, {})
    # the remeshed twins first: MeshLab's remeshing (also inside correspond's template)
    # draws from a global random state, so the order of the rows decides their meshes
    todo = args.only or ["disks", "cylinders", "colon", "bones"]
    if not args.report_only:
        for what in todo:
            if what == "bones":
                for nv in (3000, 6000):
                    for s in (int(x) for x in args.seeds.split(",")):
                        lab[f"bones_{nv}_{s}"] = bones_row(5, nv, s)
                        print(lab[f"bones_{nv}_{s}"], flush=True)
            elif what in ("disks", "cylinders"):
                for v in (0, 1, 2):
                    key = what if v == 0 else f"{what}_{v}"
                    lab[key] = phantom_row(what, 6, 0, variant=v)
                    print(lab[key], flush=True)
            elif what == "colon":
                lab["colon"] = colon_row()
                print(lab["colon"], flush=True)
            js.write_text(json.dumps(rows, indent=1))
    write_table(rows)


if __name__ == "__main__":
    main()
