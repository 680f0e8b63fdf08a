"""Side by side with what users would pick instead (issue 8).

For each population this builds correspondences on the SAME common template
vertices (``cylinder_template(2 pi)``, 64 x 33 = 2112 vertices) with

- ``param``   the cylindrical parametrization alone (harmonic, the template's
  parameters sampled on every mesh, no MDL, no end/rotation search);
- ``nricp``   the template registered to every shape by optimal-step nonrigid
  ICP (``trimesh.registration.nricp_amberg``);
- ``cpd``     coherent point drift (``pycpd.DeformableRegistration``);
- ``gias3``   gias3's iterative RBF registration (``rbfRegIterative``);
- ``ours-rigid`` / ``ours``  ``igl_tubecorr.correspondence.correspond`` with
  its defaults: its rigid stage alone, and the full multiresolution result;
- ``ideal``   (phantoms only) the phantoms' known correspondence, as the
  reference;

where the template of the three registrations is the first shape's
``param`` correspondence (a real shape on the common triangulation, the
usual "pick one subject as the atlas"), placed on each shape by a rigid
initialization (principal axes, sign and turn search, rigid ICP). Then
every correspondence is aligned by generalized Procrustes (the same
function for all, ``evaluation.ideal_correspondence``) and measured with the
same functions: the MDL (eq. 15) on the template vertices with ONE
``lambda_c`` per population (``default_lambda_c(population_size(...))`` of
area-uniform samples of the meshes, so it does not depend on any method),
generalization ``G(m)`` and specificity ``S(m)`` for ``m = 1..5``
(``evaluation.evaluate_correspondence``, distances to the input meshes), and
the wall time of building the correspondence (parametrization included for
``param`` / ``ours``; template registration: rigid initialization plus
registration, all shapes).

    python benchmarks/compare_baselines.py --populations disks,beams,cylinders,colon --n 30
    python benchmarks/compare_baselines.py --quick            # 8 shapes, 100 samples
    python benchmarks/compare_baselines.py --report-only      # rewrite md/png from the json

Results accumulate per population in ``benchmarks/results/baselines.json``
(a later run replaces only the populations it ran); ``baselines.md`` and
``baselines.png`` are rewritten from it every time.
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
sys.path.insert(0, str(HERE))

from baselines import builders  # noqa: E402

from igl_tubecorr import _io  # noqa: E402

log = logging.getLogger("compare_baselines")

RESULTS = HERE / "results"
SHARED = HERE.parent.parent / "shared" / "data"

#: the descending-colon population: (file, load_mesh options)
COLON = [
    ("gca-colon/EdinGCA_3D_00020/large-intestine-DSJ-SF-.vtk", {}),
    ("gca-colon/EdinGCA_3D_00060/large-intestine-DSJ-SF-.vtk", {}),
    ("gca-colon/EdinGCA_3D_00090/large_intestine_DSJ-SF-.vtk", {"puncture": True}),
    ("gca-colon/HuBMAPVHF_3D_00080/large-intestine-Descending.vtk", {"largest_component": True}),
    ("gca-colon/HuBMAPVHM_3D_00070/large-intestine-Descending.vtk", {"largest_component": True}),
]
PHANTOMS = ("disks", "beams", "cylinders", "vessels")
METHODS = ("param", "nricp", "cpd", "gias3", "ours-rigid", "ours")
LABELS = {
    "ideal": "ideal (phantom truth)",
    "param": "(a) parametrization + Procrustes",
    "nricp": "(b) template NRICP (trimesh)",
    "cpd": "(c) template CPD (pycpd)",
    "gias3": "(d) template RBF (gias3)",
    "ours-rigid": "(e) ours, rigid stage",
    "ours": "(e) ours (correspond, defaults)",
}
MAX_M = 5
WHERE = "## Where ours stands"


# ------------------------------------------------------------ populations
def load_population(name, n, seed, n_vertices):
    """``(names, meshes, phantom population or None)``; meshes tube-ready (load_mesh)."""
    from igl_tubecorr.mesh import load_mesh

    if name in PHANTOMS:
        from igl_tubecorr.phantoms import make_population

        pop = make_population(name, n, seed=seed, n_vertices=n_vertices)
        meshes = [load_mesh(m) for m in pop.meshes]
        return [f"{name}_{i:03d}" for i in range(n)], meshes, pop
    if name == "colon":
        names, meshes = [], []
        for rel, opts in COLON:
            path = SHARED / rel
            meshes.append(load_mesh(str(path), **opts))
            names.append(path.parent.name)
        return names, meshes, None
    raise SystemExit(f"unknown population {name!r}; choose from {PHANTOMS + ('colon',)}")


def area_samples(V, F, n, rng):
    """``n`` area-uniform points on a mesh (seeded)."""
    rng = np.random.default_rng(rng)
    A = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    fid = rng.choice(len(F), size=n, p=A / A.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.column_stack([1 - s, s * (1 - r2), s * r2])
    return np.einsum("nk,nkd->nd", w, V[F[fid]])


def population_lambda_c(meshes, n=4000, seed=0):
    """One ``lambda_c`` per population, from the meshes alone (no correspondence)."""
    from igl_tubecorr.model import default_lambda_c, population_size

    X = np.stack([area_samples(V, F, n, seed + i) for i, (V, F) in enumerate(meshes)])
    size = population_size(X)
    return default_lambda_c(size), size


# ---------------------------------------------------------------- methods
def run_param(meshes, U):
    t = time.perf_counter()
    pts = np.stack([builders.parametrization_points(V, F, U) for V, F in meshes])
    return pts, time.perf_counter() - t, {}


def run_template(method, meshes, template_V, TF, options):
    t = time.perf_counter()
    pts, infos = [], []
    for i, (V, F) in enumerate(meshes):
        P, info = builders.register_template(method, template_V, TF, V, F, rng=i, **options)
        pts.append(P)
        infos.append(info)
        log.info("%s shape %d: %.1f s, rms to surface %.3g", method, i,
                 info["seconds_rigid"] + info["seconds_nonrigid"], info["rms_to_surface"])
    extra = {"options": options,
             "mean_rms_to_surface_before_projection":
                 float(np.mean([d["rms_to_surface"] for d in infos])),
             "seconds_rigid_init": float(sum(d["seconds_rigid"] for d in infos))}
    return np.stack(pts), time.perf_counter() - t, extra


def run_ours(meshes, names):
    """``correspond`` with defaults; also its rigid stage alone (captured by callback)."""
    from igl_tubecorr.correspondence import CorrespondenceResult, correspond

    captured = {}

    def keep(stage, states, info):
        if stage == "rigid":
            captured["rigid"] = list(states)

    t = time.perf_counter()
    res = correspond(meshes, names=names, callback=keep)
    seconds = time.perf_counter() - t
    pts = np.stack([res.corresponded(i) for i in range(len(res))])
    tm = res.info.get("timings", {})
    out = {"ours": (pts, seconds, {"mdl_per_stage_own": res.info.get("mdl"),
                                   "lambda_c_own": res.info.get("lambda_c"),
                                   "timings": tm})}
    if "rigid" in captured:
        rig = CorrespondenceResult(res.names, res.shapes, captured["rigid"], res.info,
                                   template=res.template)
        rpts = np.stack([rig.corresponded(i) for i in range(len(rig))])
        out["ours-rigid"] = (rpts, float(tm.get("preprocess", 0.0) + tm.get("rigid", 0.0)),
                             {"note": "time = load/parametrize/fit + rigid stage"})
    return out, (res.template_u, res.template_faces)


# ----------------------------------------------------------------- measure
def measure(points, TF, meshes, lambda_c, *, n_samples, rng):
    """Procrustes-align, then MDL, G(m), S(m) with the evaluation module's functions."""
    from igl_tubecorr.evaluation import evaluate_correspondence, ideal_correspondence
    from igl_tubecorr.model import description_length, pca

    aligned, mm = ideal_correspondence(points, meshes)
    variances = pca(aligned)[2]
    mdl = description_length(variances, lambda_c)
    t = time.perf_counter()
    ev = evaluate_correspondence(aligned, TF, mm, max_modes=MAX_M, n_samples=n_samples, rng=rng,
                                 measures=("compactness", "generalization", "specificity"))
    keep = [k for k, m in enumerate(ev["m"]) if m <= MAX_M]
    out = {"mdl": float(mdl), "modes_99": ev["modes_99"], "m": [ev["m"][k] for k in keep],
           "seconds_evaluate": time.perf_counter() - t}
    for name in ("compactness", "generalization", "specificity"):
        out[name] = {"value": [ev[name]["value"][k] for k in keep],
                     "se": [ev[name]["se"][k] for k in keep]}
    return out


def gias3_status():
    try:
        from gias3.registration import RBF  # noqa: F401
    except Exception as e:  # any import failure is a result to report, not a crash
        return f"does not install/import: {type(e).__name__}: {e}"
    return None


def template_options(quick):
    if quick:
        return {
            "nricp": {"steps": [[0.01, 10, 0.5, 4], [0.02, 5, 0.5, 4], [0.03, 2.5, 0.5, 4],
                                [0.01, 0, 0.0, 4]]},
            "cpd": {"n_source": 400, "n_target": 1000, "max_iterations": 40},
            "gias3": {"n_target": 1000, "max_it": 8, "max_knots": 120},
        }
    return {
        "nricp": {"steps": [[0.01, 10, 0.5, 6], [0.02, 5, 0.5, 6], [0.03, 2.5, 0.5, 6],
                            [0.01, 0, 0.0, 6]]},
        "cpd": {"n_source": 600, "n_target": 1500, "max_iterations": 60},
        "gias3": {"n_target": 1500, "max_it": 12, "max_knots": 200},
    }


def run_population(name, args):
    from igl_tubecorr.correspondence import cylinder_template

    t0 = time.perf_counter()
    n = 5 if name == "colon" else args.n
    names, meshes, pop = load_population(name, n, args.seed, args.n_vertices)
    lambda_c, size = population_lambda_c(meshes)
    U, TF = cylinder_template(2 * np.pi)
    log.info("%s: %d shapes, size %.3g, lambda_c %.3g", name, len(meshes), size, lambda_c)
    entry = {"n_shapes": len(meshes), "names": names, "size": size, "lambda_c": lambda_c,
             "n_template": int(len(U)), "n_samples": args.n_samples, "methods": {},
             "status": {}, "mesh_vertices": [int(len(V)) for V, _ in meshes]}
    built = {}
    if pop is not None:
        built["ideal"] = (np.stack([pop.ideal_points(i, U) for i in range(len(meshes))]), 0.0,
                          {})
    wanted = [m for m in METHODS if m in args.methods]
    if "param" in wanted or any(m in wanted for m in builders.METHODS):
        built["param"] = run_param(meshes, U)
        log.info("param: %.1f s", built["param"][1])
    opts = template_options(args.quick)
    template_V = built["param"][0][0] if "param" in built else None
    for m in builders.METHODS:
        if m not in wanted:
            continue
        if m == "gias3":
            st = gias3_status()
            if st is not None:
                entry["status"][m] = st
                continue
        try:
            built[m] = run_template(m, meshes, template_V, TF, opts[m])
            log.info("%s: %.1f s", m, built[m][1])
        except Exception as e:  # a baseline that crashes is a result, recorded in the table
            entry["status"][m] = f"failed: {type(e).__name__}: {e}"
            log.warning("%s failed: %s", m, e)
    if "ours" in wanted or "ours-rigid" in wanted:
        ours, (U2, TF2) = run_ours(meshes, names)
        if not (np.allclose(U2, U) and np.array_equal(TF2, TF)):
            raise SystemExit("correspond's template differs from cylinder_template(2 pi)")
        built.update(ours)
        log.info("ours: %.1f s", built["ours"][1])
    for m, (pts, seconds, extra) in built.items():
        if m not in wanted and m != "ideal":
            continue
        r = measure(pts, TF, meshes, lambda_c, n_samples=args.n_samples, rng=args.seed)
        r.update({"seconds": float(seconds), "extra": extra})
        entry["methods"][m] = r
        log.info("%s %s: MDL %.2f, G %s, S %s", name, m, r["mdl"],
                 np.round(r["generalization"]["value"], 3),
                 np.round(r["specificity"]["value"], 3))
    entry["seconds_total"] = time.perf_counter() - t0
    entry["args"] = {"n": n, "seed": args.seed, "n_vertices": args.n_vertices,
                     "quick": args.quick, "n_samples": args.n_samples}
    return entry


# ------------------------------------------------------------------ output
def _fmt(v, d=2):
    return "–" if v is None else f"{v:.{d}f}"


def _curve(r, key, m, d=3):
    vals = dict(zip(r["m"], r[key]["value"], strict=True))
    ses = dict(zip(r["m"], r[key]["se"], strict=True))
    if m not in vals:
        return "–"
    return f"{vals[m]:.{d}f} ± {ses[m]:.{d}f}" if ses[m] else f"{vals[m]:.{d}f}"


def render_markdown(data, where_ours_stands):
    lines = [
        "# Side by side with the baselines users would pick (issue 8)",
        "",
        "Every method writes the same 2112 template vertices (`cylinder_template(2 pi)`, "
        "64 x 33) on every input mesh; all are aligned by the same generalized Procrustes and "
        "measured with the same functions: MDL (eq. 15, template vertices as landmarks, one "
        "`lambda_c` per population from area samples of the meshes), generalization G(m) and "
        "specificity S(m) (eqs. 39-40, `igl_tubecorr.evaluation.evaluate_correspondence`, "
        "mean closest-point distances to the input meshes, ± standard error), and the wall "
        "time of building the correspondence. Lower is better everywhere. Made by "
        "`benchmarks/compare_baselines.py` (see its docstring for every choice).",
        "",
    ]
    for pname, e in data["populations"].items():
        a = e.get("args", {})
        lines += [
            f"## {pname}: {e['n_shapes']} shapes, lambda_c = {e['lambda_c']:.4g} "
            f"(size {e['size']:.3g}), {e['n_samples']} specificity samples"
            + (" (quick settings)" if a.get("quick") and not set(builders.METHODS)
               <= set(e.get("method_runs") or {}) else ""),
            "",
            "| method | MDL | modes 99% | " + " | ".join(f"G({m})" for m in range(1, MAX_M + 1))
            + " | " + " | ".join(f"S({m})" for m in range(1, MAX_M + 1)) + " | time (s) |",
            "|---|---|---|" + "---|" * (2 * MAX_M) + "---|",
        ]
        for m in ("ideal",) + METHODS:
            if m in e["methods"]:
                r = e["methods"][m]
                row = [LABELS[m], _fmt(r["mdl"]), str(r["modes_99"])]
                row += [_curve(r, "generalization", k) for k in range(1, MAX_M + 1)]
                row += [_curve(r, "specificity", k) for k in range(1, MAX_M + 1)]
                row.append("–" if m == "ideal" else f"{r['seconds']:.0f}")
                lines.append("| " + " | ".join(row) + " |")
            elif m in e.get("status", {}):
                lines.append(f"| {LABELS[m]} | {e['status'][m]} |" + " |" * (2 * MAX_M + 2))
        lines.append("")
    runs = data.get("runs") or {"all": data}
    lines += ["Runs (units: mm):", ""]
    lines += [f"- {p}: `{r.get('command', '')}` on {r.get('machine', '')}, {r.get('date', '')}"
              for p, r in runs.items()]
    for p, e in data["populations"].items():
        for m, r in (e.get("method_runs") or {}).items():
            if m != "ideal":
                lines.append(f"- {p}, row {m} replaced by: `{r.get('command', '')}`, "
                             f"{r.get('date', '')}")
    lines += [
        "",
        WHERE,
        "",
        where_ours_stands.strip() or "(to be written after the full run)",
        "",
    ]
    return "\n".join(lines)


def plot(data, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    pops = list(data["populations"])
    fig, axes = plt.subplots(2, len(pops), figsize=(4.2 * len(pops), 6.6), squeeze=False)
    colors = {"ideal": "green", "param": "tab:orange", "nricp": "tab:blue", "cpd": "tab:purple",
              "gias3": "tab:brown", "ours-rigid": "red", "ours": "black"}
    for j, p in enumerate(pops):
        e = data["populations"][p]
        for row, key in enumerate(("generalization", "specificity")):
            ax = axes[row, j]
            for m in ("ideal",) + METHODS:
                r = e["methods"].get(m)
                if r is None:
                    continue
                ax.errorbar(r["m"], r[key]["value"], yerr=r[key]["se"], marker="o", ms=3,
                            capsize=2, lw=1.2, color=colors[m], label=LABELS[m],
                            ls="--" if m == "ideal" else "-")
            ax.set_title(f"{p}: {key[0].upper()}(m)")
            ax.set_xlabel("modes m")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set_ylabel("mm")
            ax.grid(alpha=0.3)
    h, lab = axes[0, 0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", ncol=4 if len(pops) >= 3 else 2, fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    with _io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def write_outputs(data, out_dir):
    out_dir.mkdir(parents=True, exist_ok=True)
    _io.write_json(out_dir / "baselines.json", data)
    # the hand-written verdict survives regeneration of the tables
    md = out_dir / "baselines.md"
    where = ""
    if md.is_file():
        text = md.read_text(encoding="utf-8")
        if WHERE in text:
            where = text.split(WHERE, 1)[1]
    _io.write_text(out_dir / "baselines.md", render_markdown(data, where))
    if data["populations"]:
        plot(data, out_dir / "baselines.png")


def _same_population(a, b):
    """Two runs on the same shapes, landmarks, lambda_c and specificity samples."""
    return (a["names"] == b["names"] and a["n_samples"] == b["n_samples"]
            and np.isclose(a["lambda_c"], b["lambda_c"]) and a["n_template"] == b["n_template"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--populations", default="disks,beams,cylinders,colon")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--n", type=int, default=None, help="phantom shapes (default 30, quick 8)")
    ap.add_argument("--n-vertices", type=int, default=3000)
    ap.add_argument("--n-samples", type=int, default=None,
                    help="specificity samples (default 200, quick 100)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="small sizes for a fast run")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--merge", type=Path, nargs="*", default=[],
                    help="baselines.json files of other runs whose populations to take over")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    args.n = args.n or (8 if args.quick else 30)
    args.n_samples = args.n_samples or (100 if args.quick else 200)
    args.methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s",
                        stream=sys.stderr)
    for name in ("igl_tubecorr", "trimesh", "gias3"):
        logging.getLogger(name).setLevel(logging.WARNING)

    path = args.out / "baselines.json"
    data = json.loads(path.read_text()) if path.is_file() else {"populations": {}}
    data.setdefault("runs", {})
    for other in args.merge:
        o = json.loads(other.read_text())
        for p, e in o["populations"].items():
            run = {k: o.get(k) for k in ("command", "machine", "date")}
            mine = data["populations"].get(p)
            if mine is not None and _same_population(mine, e) and set(e["methods"]) < set(
                    mine["methods"]):
                # a run of some methods only: replace those rows, keep the others
                mine["methods"].update(e["methods"])
                mine["status"].update(e.get("status", {}))
                mine.setdefault("method_runs", {}).update({m: run for m in e["methods"]})
            else:
                data["populations"][p] = e
                data["runs"][p] = run
    if not args.report_only:
        for p in [s.strip() for s in args.populations.split(",") if s.strip()]:
            data["populations"][p] = run_population(p, args)
            run = {"command": "python benchmarks/compare_baselines.py "
                              + " ".join(argv if argv is not None else sys.argv[1:]),
                   "machine": f"{platform.node()} ({platform.machine()}, "
                              f"{platform.python_version()})",
                   "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
            data.update(run)
            data["runs"][p] = run
            write_outputs(data, args.out)
    write_outputs(data, args.out)
    for p, e in data["populations"].items():
        for m, r in e["methods"].items():
            g = np.round(r["generalization"]["value"], 3)
            print(f"{p:10s} {m:11s} MDL {r['mdl']:7.2f}  G {g}"
                  f"  S {np.round(r['specificity']['value'], 3)}  t {r['seconds']:.0f}s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
