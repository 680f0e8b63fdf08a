"""The common triangulation before and after issue 11: caps and a mesh that follows the shape.

For every population this runs ``correspond`` ONCE (the optimization does not
depend on the template) and then builds the corresponded shapes on

- ``regular``: the old default, the 64 x 33 grid of ``cylinder_template``,
  uniform in the parameter domain, an open tube (caps dropped);
- ``regular+caps``: the same grid closed by the two cap patches (closed inputs);
- ``auto``: the new default, spread evenly over the mean shape's surface
  with 3/4 of the inputs' median edge length (cap patches for closed inputs).

and measures, on each:

- phantoms (disks, beams, cylinders; ``--n`` shapes): the reconstruction error
  with all modes (``evaluate_correspondence``, mean distance from the input
  meshes to the fitted model surface, mm) of the nonrigid result and of the
  ideal correspondence on the same template, and their ratio (issue 11:
  nonrigid <= 1.25 x ideal on the disks);
- closed inputs (generated bone-like shapes, the shared spinal cords and the
  closed 00090 descending colon): whether every corresponded mesh is closed
  (``check_mesh`` says closed genus 0), and the 95th percentile of the
  distance from the input's vertices to its corresponded mesh, over the
  inputs' median edge length (issue 11: <= 1.5);
- twins (a shape and a remeshed copy of it in one population): the largest
  and the median distance between their corresponded vertices.

    python benchmarks/bench_template.py                          # everything
    python benchmarks/bench_template.py --only disks --n 12

Results accumulate per row in ``benchmarks/results/template.json``; the table
``benchmarks/results/template.md`` is rewritten from it. Timings are not the
point here (2 shared cores: noisy).
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import time
from pathlib import Path

import igl
import numpy as np

from igl_tubecorr import _io
from igl_tubecorr.correspondence import CorrespondenceResult, correspond
from igl_tubecorr.correspondence.transforms import ParamShape

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
SHARED = HERE.parents[1] / "shared" / "data"
log = logging.getLogger("bench_template")


def median_edge(V, F):
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return float(np.median(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)))


def variant(res, kind):
    """The result on another template (same shapes and states)."""
    shapes = res.shapes
    if kind == "regular":
        shapes = [ParamShape(V=s.V, F=s.F, u=s.u, height=s.height, name=s.name,
                             surface=s.surface) for s in shapes]
        return CorrespondenceResult(res.names, shapes, res.states, res.info, template=(64, None))
    if kind == "regular+caps":
        return CorrespondenceResult(res.names, shapes, res.states, res.info, template=(64, None))
    return CorrespondenceResult(res.names, shapes, res.states, res.info, template="auto")


def closed_and_p95(r, closed_inputs):
    """(all corresponded meshes closed genus 0, p95 distances / median edge per shape)."""
    from igl_tubecorr.errors import ClosedSurfaceError
    from igl_tubecorr.mesh import check_mesh

    closed, ratios, p95s = [], [], []
    for i, (V, F) in enumerate(closed_inputs):
        X = r.corresponded(i)
        try:
            check_mesh(X, r.template_faces)
            closed.append(False)
        except ClosedSurfaceError as e:
            closed.append("genus 0" in str(e))
        except Exception:  # noqa: BLE001 - anything else is "not closed"
            closed.append(False)
        d = np.sqrt(igl.point_mesh_squared_distance(V, X, r.template_faces)[0])
        p95 = float(np.percentile(d, 95))
        p95s.append(p95)
        ratios.append(p95 / median_edge(V, F))
    return all(closed), ratios, p95s


def reconstruction_all(aligned, faces, meshes):
    from igl_tubecorr.evaluation import evaluate_correspondence

    m = evaluate_correspondence(aligned, faces, meshes, measures=("reconstruction",),
                                n_samples=10, max_modes=1)
    return float(m["reconstruction"]["value"][-1])


def phantom_row(kind, n, seed, levels):
    from igl_tubecorr.evaluation.folder import ideal_correspondence, ideal_points, to_model_frame
    from igl_tubecorr.phantoms import make_population

    pop = make_population(kind, n, seed=seed)
    t = time.perf_counter()
    res = correspond(pop.meshes, levels=levels, template=(64, None))
    t_run = time.perf_counter() - t
    row = {"population": f"{kind} {n}", "correspond_s": t_run}
    for name in ("regular", "auto"):
        t = time.perf_counter()
        r = variant(res, name)
        X = r.aligned()
        faces = r.template_faces
        meshes = to_model_frame(pop.meshes, r.poses())
        nonrigid = reconstruction_all(X, faces, meshes)
        P = ideal_points(pop, r.template_u, r.height)
        Xi, mi = ideal_correspondence(P, pop.meshes, reference=X.mean(axis=0))
        ideal = reconstruction_all(Xi, faces, mi)
        row[name] = {"n_vertices": len(r.template_u), "nonrigid": nonrigid, "ideal": ideal,
                     "ratio": nonrigid / ideal, "seconds": time.perf_counter() - t}
        print(f"{kind} {n} {name}: {len(r.template_u)} vertices, R(all) nonrigid "
              f"{nonrigid:.4f} ideal {ideal:.4f} ratio {nonrigid / ideal:.2f}", flush=True)
    return row


def closed_row(label, meshes, **kw):
    """Closedness, p95 / edge (closed inputs) and R(all modes) against the whole inputs."""
    from igl_tubecorr.evaluation.folder import to_model_frame
    from igl_tubecorr.mesh import load_mesh

    inputs = [load_mesh(m, require_tube=False, largest_component=kw.get(
        "largest_component", False)) for m in meshes]
    t = time.perf_counter()
    res = correspond(meshes, template=(64, None), puncture=True, **kw)
    row = {"population": label, "correspond_s": time.perf_counter() - t,
           "median_edge": float(np.median([median_edge(*m) for m in inputs]))}
    which = [i for i, s in enumerate(res.shapes) if s.caps is not None]
    for name in ("regular", "regular+caps", "auto"):
        if name == "regular+caps" and not which:
            continue
        r = variant(res, name)
        ok, ratios, p95s = closed_and_p95(r, [inputs[i] for i in which]) if which else \
            (None, [], [])
        rec = reconstruction_all(r.aligned(), r.template_faces, to_model_frame(inputs, r.poses()))
        row[name] = {"n_vertices": len(r.template_u), "closed": ok,
                     "p95_over_edge": ratios, "p95": p95s, "reconstruction": rec,
                     "median_p95_over_edge": float(np.median(ratios)) if ratios else None,
                     "max_p95_over_edge": float(np.max(ratios)) if ratios else None}
        print(f"{label} {name}: {len(r.template_u)} vertices, closed {ok}, p95/edge "
              f"{[round(x, 2) for x in ratios]}, R(all) {rec:.4f}", flush=True)
    return row


def remeshed_twin(path, **kw):
    """A remeshed copy of a mesh (MeshLab isotropic remeshing at its median edge length)."""
    import pymeshlab

    from igl_tubecorr.mesh import load_mesh

    V, F = load_mesh(path, require_tube=False, **kw)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.apply_filter("meshing_isotropic_explicit_remeshing", iterations=5,
                    targetlen=pymeshlab.PureValue(1.1 * median_edge(V, F)))
    ms.apply_filter("meshing_remove_unreferenced_vertices")
    m = ms.current_mesh()
    return np.array(m.vertex_matrix()), np.array(m.face_matrix())


def bones(n=6, seed=0):
    """Closed bone-like shapes: a bent shaft with two different end bulbs, random poses."""
    from igl_tubecorr.mesh._testing import bent, closed_tube

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a, b = 1.1 + 0.2 * rng.uniform(), 1.4 + 0.2 * rng.uniform()

        def radius(t, a=a, b=b):
            return 0.5 + (a - 0.5) * np.exp(-(t / 0.12) ** 2) + \
                (b - 0.5) * np.exp(-((1 - t) / 0.12) ** 2)

        V, F = closed_tube(48, 60, radius=radius, curve=bent(bend=0.5 + rng.uniform()))
        V, F = remeshed_twin((V, F))  # ends meshed like the shaft, no pole fans
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        out.append((10.0 * V @ R.T + rng.normal(scale=5.0, size=3), F))
    return out


def twins_row(kind, n, seed, levels):
    """Shape 0 of a phantom population and a remeshed twin of it (same surface and pose,
    MeshLab isotropic remeshing), in one population."""
    from igl_tubecorr.phantoms import make_population

    pop = make_population(kind, n, seed=seed)
    meshes = list(pop.meshes) + [remeshed_twin(pop.meshes[0])]
    res = correspond(meshes, levels=levels, template=(64, None))
    row = {"population": f"{kind} {n} + remeshed twin of shape 0"}
    for name in ("regular", "auto"):
        r = variant(res, name)
        d = np.linalg.norm(r.corresponded(0) - r.corresponded(n), axis=1)
        row[name] = {"n_vertices": len(r.template_u), "twin_max": float(d.max()),
                     "twin_median": float(np.median(d)), "twin_p95": float(np.percentile(d, 95))}
        print(f"twins {name}: max {d.max():.3f} median {np.median(d):.3f}", flush=True)
    return row


def write_table(rows):
    lines = ["# The common triangulation before and after (issue 11)", "",
             f"`python benchmarks/bench_template.py` on {platform.node()} "
             f"({platform.machine()}); one `correspond` run per population (3 levels, "
             "defaults), the templates compared on its result. `regular` is the old default "
             "(64 x 33 grid uniform in the parameter domain, open tube), `regular+caps` the "
             "same closed by the cap patches, `auto` the new default (spread over the mean "
             "surface, 3/4 of the inputs' median edge length, caps for closed inputs). "
             "Reconstruction: mean distance from area samples of the input meshes to the "
             "model fitted with all modes (evaluate_correspondence).", "",
             "## Phantoms: reconstruction error with all modes (mm)", "",
             "| population | template | vertices | nonrigid | ideal | nonrigid / ideal |",
             "|---|---|---|---|---|---|"]
    for r in rows.values():
        if "ratio" not in r.get("auto", {}):
            continue
        for name in ("regular", "auto"):
            v = r[name]
            lines.append(f"| {r['population']} | {name} | {v['n_vertices']} | "
                         f"{v['nonrigid']:.4f} | {v['ideal']:.4f} | {v['ratio']:.2f} |")
    lines += ["", "## Closed inputs: corresponded meshes closed? p95 input-to-corresponded "
              "distance / inputs' median edge length", "",
              "| population | median edge | template | vertices | closed | p95 / edge per shape "
              "| median | max | R(all modes), to the whole inputs |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in rows.values():
        if "median_edge" not in r:
            continue
        for name in ("regular", "regular+caps", "auto"):
            if name not in r:
                continue
            v = r[name]
            per = ", ".join(f"{x:.2f}" for x in v["p95_over_edge"]) or "(open inputs)"
            med = "–" if v["median_p95_over_edge"] is None else f"{v['median_p95_over_edge']:.2f}"
            mx = "–" if v["max_p95_over_edge"] is None else f"{v['max_p95_over_edge']:.2f}"
            lines.append(f"| {r['population']} | {r['median_edge']:.3g} | {name} | "
                         f"{v['n_vertices']} | {v['closed']} | {per} | {med} | {mx} | "
                         f"{v['reconstruction']:.3f} |")
    lines += ["", "## Twins: distance between the corresponded vertices of a shape and its "
              "remeshed twin (mm)", "", "| population | template | vertices | median | p95 | max |",
              "|---|---|---|---|---|---|"]
    for r in rows.values():
        if "twin_max" not in r.get("auto", {}):
            continue
        for name in ("regular", "auto"):
            v = r[name]
            lines.append(f"| {r['population']} | {name} | {v['n_vertices']} | "
                         f"{v['twin_median']:.3f} | {v['twin_p95']:.3f} | {v['twin_max']:.3f} |")
    lines += ["", "Notes:", "",
              "- The ideal's points lie on the analytic surface, ours on the input meshes: "
              "projected onto the input meshes the ideal's disks 12 error rises from 0.0197 "
              "to 0.0224, ours (0.0224); what is left of the ratio is that sampling.",
              "- The disks twin does not coincide because the rigid stage gives the twin "
              "another parameter-space rotation phi (0.47 vs 1.34 rad) on this nearly "
              "rotation-symmetric phantom; the template plays no part (the cylinders' twin "
              "coincides to 0.1 mm with either template). That is the end/start-pose choice.",
              "- The generated bones' caps (5 % of the length) hold few of their vertices, so "
              "the open tube already covers them to 0.4-0.5 edge at p95; the shared closed "
              "meshes show the missing caps (colon 00090: 2.2 edge lengths)."]
    _io.write_text(RESULTS / "template.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", default=None,
                    help="rows to run: disks beams cylinders bones cords colon twins")
    ap.add_argument("--n", type=int, nargs="+", default=[12, 30])
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    js = RESULTS / "template.json"
    rows = json.loads(js.read_text()) if js.is_file() else {}
    todo = args.only or ["disks", "beams", "cylinders", "bones", "cords", "colon", "twins"]
    if not args.report_only:
        for what in todo:
            if what in ("disks", "beams", "cylinders"):
                for n in args.n if what == "disks" else [min(args.n)]:
                    rows[f"{what}_{n}"] = phantom_row(what, n, args.seed, args.levels)
            elif what == "bones":
                rows["bones"] = closed_row("bone-like (6, generated)", bones())
            elif what == "cords":
                d = SHARED / "sct-spinalcord"
                rows["cords"] = closed_row("spinal cords t1w + t2",
                                           [str(d / "t1w_cord.ply"), str(d / "t2_cord.ply")])
            elif what == "colon":
                d = SHARED / "gca-colon"
                closed = next(d.rglob("large_intestine_DSJ-SF-.vtk"))
                rows["colon_closed"] = closed_row(
                    "colon 00090 descending + remeshed twin (closed)",
                    [str(closed), remeshed_twin(str(closed))])
                files = sorted(str(p) for p in d.rglob("large-intestine-DSJ-SF-.vtk"))
                files += sorted(str(p) for p in d.rglob("large-intestine-Descending.vtk"))
                rows["colon_open"] = closed_row("colon descending (4 open tubes)", files,
                                                largest_component=True)
            elif what == "twins":
                rows["twins"] = twins_row("disks", 6, args.seed, args.levels)
                rows["twins_cylinders"] = twins_row("cylinders", 6, args.seed, args.levels)
            _io.write_json(js, rows)
    write_table(rows)


if __name__ == "__main__":
    main()
