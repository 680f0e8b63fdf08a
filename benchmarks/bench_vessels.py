"""Truth error on round, bent vessels: ours stage by stage beside template NRICP (issue 27).

The population is ``make_population("vessels", n)`` (round tubes on a
helical arch; the angle is fixed only by two side bumps and a dimple at fixed
angles of a rotation-minimizing frame). Every correspondence is given as the
common template's points on every mesh (``cylinder_template(2 pi)``), as in
``compare_baselines.py``, whose builders and measures this script calls:

- ``param``: the harmonic parametrization alone (the initial map);
- ``rigid``: ``correspond``'s rigid stage (ends and turn about the axis);
- ``level1``.. ``level3``: after each nonrigid level (``level3`` = ours);
- ``nricp``: the first shape's ``param`` points registered to every shape
  by trimesh's optimal-step nonrigid ICP (Amberg), principal-axes start;
- ``ideal``: the phantom's truth;
- variants of ours (``--variants``, ``--part variant --only``): another
  ``lambda_c`` or ``alpha_rho``, or the regularizer weighted by the
  sections' roundness (``round_gains=(20, 9)``,
  :mod:`igl_tubecorr.correspondence.roundness`).

Truth measures of a correspondence ``P (n, m, 3)``:

- each corresponded point ``P[i, k]`` is located on its mesh (closest point,
  barycentric interpolation of the vertices' exact ideal parameters), giving
  its true ``(u0, t)`` on shape ``i``;
- *pairwise truth distance*: for every pair ``i != j`` and template point
  ``k``, ``|P[j, k] - x_j(u0_ik, t_ik)|``, the distance from our partner on
  shape ``j`` to the true partner of ``P[i, k]``; median and p95 over all;
- *spread* of each template point's true coordinates across the shapes:
  angular (circular standard deviation of ``u0_ik`` over ``i``, degrees)
  and axial (standard deviation of ``t_ik``, % of the length); median and
  p95 over the template points;
- the angular error split into a *gauge* (one angle per shape), a *twist*
  (per shape, varying along the tube: the mean of each template ring minus
  the gauge) and the rest (RMS over shapes and points, degrees);
- MDL, G(1..5), S(1..5) as in ``compare_baselines.measure``.

    python benchmarks/bench_vessels.py --n 20 --part nricp     # the baseline (slow)
    python benchmarks/bench_vessels.py --n 20 --part ours      # our stages (+ --variants)
    python benchmarks/bench_vessels.py --n 20 --part variant --only round_20_9
    python benchmarks/bench_vessels.py --n 20 --part report    # table -> results/vessels.md

Each part stores its correspondences in ``results/vessels_<part>.npz``; the
report measures them all and writes ``results/vessels.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import compare_baselines as cb  # noqa: E402

from igl_tubecorr import _io  # noqa: E402

log = logging.getLogger("bench_vessels")
RESULTS = HERE / "results"
TWO_PI = 2 * np.pi


# ------------------------------------------------------------- truth metric
def true_params(pop, i, P):
    """True ``(u0, t)`` of points ``P (m, 3)`` lying on mesh ``i``: ``(m, 2)``."""
    import igl

    V, F = pop.meshes[i]
    T = pop.vertex_params[i]
    _, fid, C = igl.point_mesh_squared_distance(np.ascontiguousarray(P), V, F)
    tri = V[F[fid]]
    B = igl.barycentric_coordinates(C, tri[:, 0].copy(), tri[:, 1].copy(), tri[:, 2].copy())
    B = np.clip(B, 0, None)
    B /= B.sum(axis=1, keepdims=True)
    u = T[F[fid], 0]
    u = u[:, :1] + np.angle(np.exp(1j * (u - u[:, :1])))  # unwrap within the face
    u0 = np.mod(np.einsum("mk,mk->m", B, u), TWO_PI)
    t = np.einsum("mk,mk->m", B, T[F[fid], 1])
    return np.column_stack([u0, t])


def truth_measures(pop, P, template_u):
    """The truth measures of the module docstring for ``P (n, m, 3)`` (a dict)."""
    n = len(P)
    Q = np.stack([true_params(pop, i, P[i]) for i in range(n)])  # (n, m, 2)
    d = []
    for i in range(n):
        U = np.column_stack([Q[i, :, 0], Q[i, :, 1] * TWO_PI])
        for j in range(n):
            if j != i:
                d.append(np.linalg.norm(P[j] - pop.ideal_points(j, U), axis=1))
    d = np.concatenate(d)
    z = np.exp(1j * Q[:, :, 0])
    zbar = z.mean(axis=0)
    ang_sd = np.degrees(np.sqrt(-2 * np.log(np.clip(np.abs(zbar), 1e-12, 1))))
    ax_sd = 100 * Q[:, :, 1].std(axis=0)
    delta = np.degrees(np.angle(z * np.conj(zbar / np.abs(zbar))))  # (n, m)
    gauge = delta.mean(axis=1, keepdims=True)
    # rings: 32 bands of the common axial coordinate
    ring = np.minimum((template_u[:, 1] / template_u[:, 1].max() * 32).astype(int), 31)
    rings = np.unique(ring)
    ring_mean = np.zeros_like(delta)
    for r in rings:
        sel = ring == r
        ring_mean[:, sel] = delta[:, sel].mean(axis=1, keepdims=True)
    twist = ring_mean - gauge
    rest = delta - ring_mean
    rms = lambda a: float(np.sqrt(np.mean(np.broadcast_to(a, delta.shape) ** 2)))  # noqa: E731
    return {
        "dist_median": float(np.median(d)), "dist_p95": float(np.percentile(d, 95)),
        "ang_median": float(np.median(ang_sd)), "ang_p95": float(np.percentile(ang_sd, 95)),
        "ax_median": float(np.median(ax_sd)), "ax_p95": float(np.percentile(ax_sd, 95)),
        "gauge_rms": rms(gauge), "twist_rms": rms(twist), "rest_rms": rms(rest),
        "per_shape_dist_median": [float(np.median(np.linalg.norm(
            P[j] - np.mean([pop.ideal_points(j, np.column_stack(
                [Q[i, :, 0], Q[i, :, 1] * TWO_PI])) for i in range(n) if i != j], axis=0),
            axis=1))) for j in range(n)],
    }


# ------------------------------------------------------------------ parts
def population(args):
    from igl_tubecorr.mesh import load_mesh
    from igl_tubecorr.phantoms import make_population

    pop = make_population("vessels", args.n, seed=args.seed, n_vertices=args.n_vertices)
    return pop, [load_mesh(m) for m in pop.meshes]


def part_nricp(args, pop, meshes, U, TF):
    """The parametrization alone and template NRICP, on the shapes of ``--chunk k/m``.

    The template is shape 0's ``param`` points in every chunk.
    """
    k, m = (int(x) for x in args.chunk.split("/"))
    idx = np.array_split(np.arange(len(meshes)), m)[k]
    template = cb.run_param(meshes[:1], U)[0][0]
    param = cb.run_param([meshes[i] for i in idx], U)
    t = time.perf_counter()
    nr = cb.run_template("nricp", [meshes[i] for i in idx], template, TF,
                         cb.template_options(False)["nricp"])
    log.info("nricp on shapes %d..%d: %.0f s", idx[0], idx[-1], time.perf_counter() - t)
    return ({f"param@{k}": param[0], f"nricp@{k}": nr[0]},
            {f"param@{k}": param[1], f"nricp@{k}": nr[1]})


def run_ours(meshes, names, tag, U, *, levels, **options):
    from igl_tubecorr.correspondence import CorrespondenceResult, correspond

    stages = {}

    def keep(stage, states, info):
        stages[stage] = [s.copy() for s in states]

    t = time.perf_counter()
    res = correspond(meshes, names=names, callback=keep, levels=levels, **options)
    seconds = time.perf_counter() - t
    pts, secs = {}, {}
    for stage, states in stages.items():
        r = CorrespondenceResult(res.names, res.shapes, states, res.info, template=res.template)
        key = f"{tag}-rigid" if stage == "rigid" else f"{tag}-level{stage.split('_')[-1]}"
        if key == f"{tag}-level{levels}":
            continue  # the final level is the result itself
        pts[key] = np.stack([r.sample(i, U) for i in range(len(r))])
    pts[tag] = np.stack([res.sample(i, U) for i in range(len(res))])
    secs[tag] = seconds
    log.info("%s: %.0f s, stages %s", tag, seconds, list(stages))
    return pts, secs


VARIANTS = {
    "lc_quarter": {"lambda_c_factor": 0.25},
    "alpha_rho_1": {"alpha_rho": 1.0},
    "round_20_9": {"round_gains": (20.0, 9.0)},
}


def run_variant(tag, meshes, names, U, levels):
    """Our correspondence with one of :data:`VARIANTS`: ``({key: points}, {key: seconds})``."""
    from igl_tubecorr.model import default_lambda_c
    from igl_tubecorr.model.mdl import mesh_population_size

    opt = dict(VARIANTS[tag])
    if "lambda_c_factor" in opt:
        opt = {"lambda_c": default_lambda_c(mesh_population_size(meshes))
               * opt.pop("lambda_c_factor")}
    key = f"ours_{tag}"
    p, s = run_ours(meshes, names, key, U, levels=levels, **opt)
    keep = {k: v for k, v in p.items() if k in (key, f"{key}-rigid")}
    return keep, s


def part_ours(args, pop, meshes, U, TF):
    names = pop.names
    pts, secs = run_ours(meshes, names, "ours", U, levels=args.levels)
    if args.variants:
        for tag in ("lc_quarter", "alpha_rho_1"):
            p, s = run_variant(tag, meshes, names, U, args.levels)
            pts.update({k: v for k, v in p.items() if k == f"ours_{tag}"})
            secs.update(s)
    return pts, secs


def part_variant(args, pop, meshes, U, TF):
    pts, secs = {}, {}
    for tag in args.only.split(","):
        if tag not in VARIANTS:
            raise SystemExit(f"unknown variant {tag!r}; choose from {', '.join(VARIANTS)}")
        p, s = run_variant(tag, meshes, pop.names, U, args.levels)
        pts.update({k: v for k, v in p.items() if k == f"ours_{tag}"})
        secs.update(s)
    return pts, secs


def part_report(args, pop, meshes, U, TF):
    data = {}
    for path in sorted(RESULTS.glob("vessels_*.npz")):
        with np.load(path, allow_pickle=False) as z:
            secs = json.loads(str(z["seconds"]))
            for k in z.files:
                if k != "seconds":
                    data[k] = (z[k], secs.get(k))
    for name in ("param", "nricp"):  # chunks in order
        keys = sorted((k for k in data if k.startswith(f"{name}@")), key=lambda k: int(k[-1]))
        if keys:
            data[name] = (np.concatenate([data[k][0] for k in keys]),
                          sum(data[k][1] for k in keys))
            for k in keys:
                del data[k]
    data["ideal"] = (np.stack([pop.ideal_points(i, U) for i in range(len(pop))]), None)
    lambda_c, _ = cb.population_lambda_c(meshes)
    rows = {}
    for k, (P, sec) in data.items():
        r = truth_measures(pop, P, U)
        r.update(cb.measure(P, TF, meshes, lambda_c, n_samples=args.n_samples, rng=args.seed))
        r["seconds"] = sec
        rows[k] = r
        log.info("%s: truth %.2f / %.2f mm, ang %.2f / %.2f deg, MDL %.1f", k, r["dist_median"],
                 r["dist_p95"], r["ang_median"], r["ang_p95"], r["mdl"])
    write_report(rows, args)
    return None, None


DIAGNOSIS = "## Diagnosis"
ORDER = ["ideal", "param", "ours-rigid", "ours-level0", "ours-level1", "ours-level2", "ours",
         "nricp"]


def write_report(rows, args):
    keys = [k for k in ORDER if k in rows] + sorted(k for k in rows if k not in ORDER)
    lines = [
        "# Truth error on round vessels (issue 27)",
        "",
        f"`python benchmarks/bench_vessels.py --n {args.n} --part nricp|ours|report"
        f"{' --variants' if args.variants else ''}`: {args.n} vessels "
        f"(`make_population('vessels')`, seed {args.seed}, ~{args.n_vertices} vertices), "
        f"correspond with --levels {args.levels}, template NRICP as in compare_baselines.py. "
        "Distances in mm over all pairs i != j and template points; spreads over the "
        "template points; gauge/twist/rest: RMS of the angular error's parts (degrees).",
        "",
        "| correspondence | truth median | truth p95 | ang. spread median | ang. p95 | "
        "axial spread median (% L) | axial p95 | gauge | twist | rest | MDL | G(1) | G(5) | "
        "S(1) | S(5) | time |",
        "|---|" + "---|" * 15,
    ]
    for k in keys:
        r = rows[k]
        g, s = r["generalization"], r["specificity"]
        sec = "–" if r["seconds"] is None else f"{r['seconds']:.0f} s"
        lines.append(
            f"| {k} | {r['dist_median']:.2f} | {r['dist_p95']:.2f} | {r['ang_median']:.2f} | "
            f"{r['ang_p95']:.2f} | {r['ax_median']:.2f} | {r['ax_p95']:.2f} | "
            f"{r['gauge_rms']:.2f} | {r['twist_rms']:.2f} | {r['rest_rms']:.2f} | "
            f"{r['mdl']:.1f} | {g['value'][0]:.3f}±{g['se'][0]:.3f} | "
            f"{g['value'][-1]:.3f}±{g['se'][-1]:.3f} | {s['value'][0]:.3f}±{s['se'][0]:.3f} | "
            f"{s['value'][-1]:.3f}±{s['se'][-1]:.3f} | {sec} |")
    lines += ["", "Per-shape truth distance (median over template points, mm):", ""]
    for k in keys:
        lines.append(f"- {k}: " + ", ".join(f"{v:.2f}" for v in rows[k]["per_shape_dist_median"]))
    md = "\n".join(lines) + "\n"
    old = RESULTS / "vessels.md"
    if old.is_file() and DIAGNOSIS in old.read_text():
        # the hand-written diagnosis below the table is kept when the table is rewritten
        md += "\n" + DIAGNOSIS + old.read_text().split(DIAGNOSIS, 1)[1]
    _io.write_text(RESULTS / "vessels.md", md)
    _io.write_json(RESULTS / "vessels.json", rows)
    print(md)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-vertices", type=int, default=2400)
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--n-samples", type=int, default=200)
    ap.add_argument("--variants", action="store_true")
    ap.add_argument("--part", choices=("nricp", "ours", "variant", "report"), required=True)
    ap.add_argument("--chunk", default="0/1", metavar="K/M",
                    help="--part nricp: the K-th of M equal chunks of the shapes (from 0)")
    ap.add_argument("--only", default="round_20_9",
                    help="--part variant: comma-separated names of VARIANTS")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    from igl_tubecorr.correspondence import cylinder_template

    pop, meshes = population(args)
    U, TF = cylinder_template(2 * np.pi)
    parts = {"nricp": part_nricp, "ours": part_ours, "variant": part_variant,
             "report": part_report}
    pts, secs = parts[args.part](args, pop, meshes, U, TF)
    if pts is not None:
        RESULTS.mkdir(exist_ok=True)
        tag = {"variant": f"variant_{args.only.replace(',', '_')}",
               "nricp": f"nricp_{args.chunk.replace('/', 'of')}"}.get(args.part, args.part)
        _io.write_npz(RESULTS / f"vessels_{tag}.npz", seconds=json.dumps(secs), **pts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
