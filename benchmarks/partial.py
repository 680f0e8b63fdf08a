"""Partial fits (issue 26): leave-one-out completion of cropped phantoms.

For each shape i of a population: the model is built without i (PCA of the
other shapes' ideal correspondence, rigidly aligned by generalized
Procrustes; no correspondence optimization is run, so this measures the
partial fit, not the correspondence), shape i's INPUT MESH (the irregular
phantom mesh in its random pose) is cropped (keep 30, 50, 70 % of its length
from either end, and the middle 50 %), fitted with ``fit_partial`` and the
completion compared with the uncropped input mesh:

- ``completion``: mean distance of the completion's missing vertices (not
  ``observed``) to the full input mesh;
- ``mean shape``: the same for the model's mean placed by the same pose;
- ``whole fit``: the same vertices, for a fit to the whole uncropped mesh;
- ``within 2 sd``: fraction of missing vertices whose distance to the true
  surface is at most 2 ``sd_normal``;
- ``wrong end``: crops whose completion puts the model's first end where the
  truth's other end is;
- ``corr. oracle``: the conditional Gaussian of the same model given the
  crop's vertices WITH their true correspondence (the ideal points of the
  kept stretch, rigidly aligned on them; noise the model's leave-one-out
  residual). It knows where the crop's edge lies on the model (at 70 % of the
  length), which no crop tells: a lower bound that leaks the length;
- ``gen. oracle`` (bones): the best prediction from the generator itself,
  knowing every parameter of the bone except its length, which is predicted
  from the shaft radius, the bulb and the lobe by the Gaussian conditional of
  the generator's own covariance (``bone_parameter_covariance``), the observed
  end kept in place. No method can do better from the crop's geometry on
  average: when it is far above 1.5x the whole fit, the 1.5x bound cannot be
  met on that population.

``first`` crops keep the stretch from the foot (bones: the smaller bulb with
the condyle lobe) or from ``u1 = 0`` (disks, beams), ``last`` crops from the
head.

Reading the bounds: the completion / whole fit bound (1.5x) can only be met
where the generator oracle is itself within 1.5x the whole fit, and the
completion / mean shape bound (0.8) only where the oracle is below 0.8x the
mean shape; the lines under each table give both ratios. A crop that removes
a whole end leaves the position of that end (the bone's length) to what the
observed part predicts of it: on the bone phantoms the missing end lies
where its conditional spread puts it, a few mm on a 100 mm bone, while a fit
to the whole shape is within a few hundredths of a mm.

Populations: the bone phantoms (closed, nearly end-symmetric; their length
and shaft radius share the overall size, correlation 0.88, the bulb and lobe
independent), their allometric variant (``make_bones(correlation=0.85)``:
length, shaft radius, bulb and lobe pairwise correlated by 0.85, typical of
long bones) and open bone tubes (the allometric bones with 3 % of the length
cut off each tip: a tube whose ends differ, the head bulb at one rim and the
foot bulb with its lobe at the other). ``--populations disks beams`` adds the
paper's end-symmetric tubes (disks: the flange's position is independent of
everything else, beams: straight and featureless, so a crop cannot fix where
along the beam it is). Means with standard errors over the left-out shapes.
All distances are to the input mesh, whose faceting (a few hundredths of a
mm) is below the oracles' sd only where that sd is tiny: the corr. oracle's
"within 2 sd" is low for that reason.

    PYTHONPATH=$PWD nice -n 5 python benchmarks/partial.py [--n 8]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import igl
import numpy as np

from igl_tubecorr._geometry import kabsch
from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.evaluation._geometry import apply, generalized_procrustes
from igl_tubecorr.evaluation.partial import crop_mesh, fit_partial, model_noise_variance
from igl_tubecorr.model import ShapeModel
from igl_tubecorr.phantoms import make_population
from igl_tubecorr.phantoms.bones import (
    BONE_DEFAULTS,
    bone_parameter_covariance,
    ideal_faces,
    ideal_local_points,
    make_bones,
)

CROPS = {"first 30%": (0.0, 0.3), "first 50%": (0.0, 0.5), "first 70%": (0.0, 0.7),
         "last 30%": (0.7, 1.0), "last 50%": (0.5, 1.0), "last 70%": (0.3, 1.0),
         "middle 50%": (0.25, 0.75)}
FAST = {"n_positions": 3, "n_rotations": 4, "n_points": 1000, "n_iter": 25}


#: the allometric variant's pairwise correlation (typical of long bones: 0.7 to 0.9)
CORRELATION = 0.85
#: the open bone tubes: this fraction of the length cut off each tip
OPEN_TIPS = 0.03


def bones(n, correlation=None, open_tips=0.0):
    pop = make_bones(n, seed=3, n_vertices=3000, correlation=correlation, open_tips=open_tips)
    faces = ideal_faces(24, 30, open_tips)
    truth = np.stack([pop.ideal_points(i, 24, 30) for i in range(n)])

    def tube_fraction(i, V):  # 0 at the foot-side end of the surface, 1 at the head-side end
        return (pop.axis_fraction(i, V) - open_tips) / (1 - 2 * open_tips)

    frac = [tube_fraction(i, V) for i, (V, _) in enumerate(pop.meshes)]
    tfrac = [tube_fraction(i, truth[i]) for i in range(n)]
    if open_tips:  # the ends: the rims' centres (first and last ring)
        lo, hi = np.zeros(len(truth[0]), bool), np.zeros(len(truth[0]), bool)
        lo[:24], hi[-24:] = True, True
        ends = [(truth[i][lo].mean(axis=0), truth[i][hi].mean(axis=0)) for i in range(n)]
        name = f"open bone tubes, correlation {correlation}"
    else:
        lo = None
        ends = [(truth[i][0], truth[i][-1]) for i in range(n)]
        name = ("bones (closed, default)" if correlation is None
                else f"bones (closed, allometric, correlation {correlation})")
    return {"name": name, "meshes": pop.meshes, "faces": faces, "truth": truth,
            "frac": frac, "tfrac": tfrac, "ends": ends, "lo": lo,
            "gen": lambda i, a, b: generator_oracle(pop, i, a, b, correlation, open_tips)}


def generator_oracle(pop, i, a, b, correlation, open_tips):
    """Bone ``i`` with its true parameters but the length predicted from the others (the
    shaft radius, the bulb and the lobe: the Gaussian conditional of the generator's own
    covariance, ``bone_parameter_covariance``), the observed end in place: mean distance
    of its missing part to the input mesh (None for a middle crop)."""
    if 0 < a and b < 1:
        return None
    o, s = BONE_DEFAULTS, pop.shapes[i]
    C = bone_parameter_covariance(correlation)
    dev = np.array([s.shaft_radius / o["shaft_radius"], s.bulb / o["bulb"],
                    s.condyle / o["condyle"]]) - 1
    length = o["length"] * (1 + C[0, 1:] @ np.linalg.solve(C[1:, 1:], dev))
    P = ideal_local_points(dataclasses.replace(s, length=length), 24, 30, open_tips)
    # the observed end in place: the foot-side end (a = 0) or the head-side end
    end = (0.5 - open_tips) * (length - s.length)
    P[:, 2] += end if a == 0 else -end
    zf = (P[:, 2] / s.length + 0.5 - open_tips) / (1 - 2 * open_tips)
    miss = (zf > b) | (zf < a)
    X = P @ pop.rotations[i].T + pop.translations[i]
    V, F = pop.meshes[i]
    return float(np.sqrt(igl.point_mesh_squared_distance(X[miss], V, F)[0]).mean())


def corr_oracle(model, Y, obs, V, F, n_iter=20):
    """Conditional Gaussian of ``model`` given the points ``Y[obs]`` in correspondence:
    (mean distance of the missing vertices to ``(V, F)``, fraction within 2 sd)."""
    s2 = max(model_noise_variance(model), 1e-12)
    Phi = model.modes_ * np.sqrt(model.eigenvalues_)[:, None, None]
    m = len(Phi)
    A = Phi[:, obs].reshape(m, -1).T
    X = model.mean_
    Lam = np.eye(m) + A.T @ A / s2
    for _ in range(n_iter):
        R, t = kabsch(Y[obs], X[obs])
        r = ((Y @ R.T + t)[obs] - model.mean_[obs]).ravel()
        beta = np.linalg.solve(Lam, A.T @ r / s2)
        X = model.mean_ + np.einsum("m,mpk->pk", beta, Phi)
    Sig = np.einsum("mpk,mn,npl->pkl", Phi, np.linalg.inv(Lam), Phi) + s2 * np.eye(3)
    Xi = (X - t) @ R
    d = np.sqrt(igl.point_mesh_squared_distance(Xi, V, F)[0])
    N = igl.per_vertex_normals(Xi, model.faces_) @ R
    sdn = np.sqrt(np.einsum("pk,pkl,pl->p", N, Sig, N))
    return float(d[~obs].mean()), float(np.mean(d[~obs] <= 2 * sdn[~obs]))


def tubes(kind, n):
    pop = make_population(kind, n, seed=0, n_vertices=2500)
    U, faces = cylinder_template(2 * np.pi, n_around=32, n_along=21)
    truth = np.stack([pop.ideal_points(i, U) for i in range(n)])
    frac = [pop.vertex_params[i][:, 1] for i in range(n)]
    lo, hi = U[:, 1] == U[:, 1].min(), U[:, 1] == U[:, 1].max()
    ends = [(truth[i][lo].mean(axis=0), truth[i][hi].mean(axis=0)) for i in range(n)]
    return {"name": f"{kind} (open tubes)", "meshes": pop.meshes, "faces": faces,
            "truth": truth, "frac": frac, "tfrac": [U[:, 1] / U[:, 1].max()] * n, "ends": ends,
            "lo": lo, "hi": hi, "gen": lambda i, a, b: None}


def run(data, crops):
    name, meshes, faces, truth = data["name"], data["meshes"], data["faces"], data["truth"]
    frac, tfrac, ends = data["frac"], data["tfrac"], data["ends"]
    lo = data.get("lo")
    rows = {c: [] for c in crops}
    t0 = time.time()
    for i in range(len(meshes)):
        others = np.delete(truth, i, axis=0)
        aligned, _ = generalized_procrustes(others)
        model = ShapeModel(faces=faces).fit(aligned)
        V, F = meshes[i]
        whole = fit_partial(model, V, F, **FAST)
        for c in crops:
            a, b = CROPS[c]
            Vc, Fc = crop_mesh(V, F, (frac[i] >= a) & (frac[i] <= b))
            fit = fit_partial(model, Vc, Fc, **FAST)
            miss = ~fit.observed
            d = np.sqrt(igl.point_mesh_squared_distance(fit.points, V, F)[0])
            dm = np.sqrt(igl.point_mesh_squared_distance(apply(fit.pose, model.mean_), V, F)[0])
            dw = np.sqrt(igl.point_mesh_squared_distance(whole.points, V, F)[0])
            obs_t = (tfrac[i] >= a) & (tfrac[i] <= b)
            oc, ocal = corr_oracle(model, truth[i], obs_t, V, F)
            gen = data["gen"](i, a, b)
            first = fit.points[0] if lo is None else fit.points[lo].mean(axis=0)
            wrong = np.linalg.norm(first - ends[i][1]) < np.linalg.norm(first - ends[i][0])
            rows[c].append({
                "completion": d[miss].mean(), "mean": dm[miss].mean(), "whole": dw[miss].mean(),
                "cal": float(np.mean(d[miss] <= 2 * fit.sd_normal[miss])),
                "wrong": bool(wrong), "warned": bool(fit.warnings),
                "sd_miss": float(np.median(fit.sd[miss])),
                "sd_obs": float(np.median(fit.sd[~miss])),
                "oracle": oc, "oracle_cal": ocal, "gen": gen,
            })
        print(f"{name}: shape {i + 1}/{len(meshes)} done ({time.time() - t0:.0f} s)", flush=True)
    return rows


def table(name, rows):
    def ms(x):
        x = np.asarray(x, dtype=float)
        return f"{x.mean():.2f} ± {x.std(ddof=1) / np.sqrt(len(x)):.2f}"

    def gen_ms(r):
        g = [x["gen"] for x in r]
        return "–" if any(v is None for v in g) else ms(g)

    out = [f"### {name}", "",
           "| crop | completion (mm) | mean shape (mm) | whole fit (mm) | corr. oracle (mm) | "
           "gen. oracle (mm) | completion / mean | completion / whole | within 2 sd | "
           "oracle within 2 sd | wrong end | warned | sd missing / observed |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c, r in rows.items():
        comp = np.array([x["completion"] for x in r])
        mean = np.array([x["mean"] for x in r])
        whole = np.array([x["whole"] for x in r])
        out.append(
            f"| {c} | {ms(comp)} | {ms(mean)} | {ms(whole)} | {ms([x['oracle'] for x in r])} | "
            f"{gen_ms(r)} | {comp.mean() / mean.mean():.2f} | "
            f"{comp.mean() / max(whole.mean(), 1e-12):.2f} | {ms([x['cal'] for x in r])} | "
            f"{ms([x['oracle_cal'] for x in r])} | "
            f"{sum(x['wrong'] for x in r)}/{len(r)} | {sum(x['warned'] for x in r)}/{len(r)} | "
            f"{np.median([x['sd_miss'] for x in r]):.2f} / "
            f"{np.median([x['sd_obs'] for x in r]):.2f} |")
    out += ["", "Bounds on the 70 % crops (completion / mean shape below 0.8, completion / whole "
            "fit at most 1.5, within 2 sd about 0.95, no wrong end):", ""]
    for c in ("first 70%", "last 70%"):
        if c not in rows:
            continue
        r = rows[c]
        comp = np.mean([x["completion"] for x in r])
        ratio_m = comp / np.mean([x["mean"] for x in r])
        ratio_w = comp / max(np.mean([x["whole"] for x in r]), 1e-12)
        cal = np.mean([x["cal"] for x in r])
        wrong = sum(x["wrong"] for x in r)
        gen = [x["gen"] for x in r]
        gen = "" if any(v is None for v in gen) else (
            f"; the generator oracle {np.mean(gen):.2f} mm is "
            f"{np.mean(gen) / max(np.mean([x['whole'] for x in r]), 1e-12):.0f}x the whole fit "
            f"and {np.mean(gen) / np.mean([x['mean'] for x in r]):.2f}x the mean shape, "
            f"the completion {comp / np.mean(gen):.2f}x the generator oracle")
        verdict = lambda ok: "met" if ok else "NOT met"  # noqa: E731
        out.append(f"- {c}: below the mean shape {ratio_m:.2f} ({verdict(ratio_m < 0.8)}); "
                   f"against the whole fit {ratio_w:.1f}x ({verdict(ratio_w <= 1.5)}); within "
                   f"2 sd {cal:.2f} ({verdict(cal >= 0.9)}); wrong end {wrong} "
                   f"({verdict(wrong == 0)}){gen}")
    return "\n".join(out) + "\n"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--crops", nargs="*", default=list(CROPS), choices=list(CROPS),
                    help="the crops to run (default all)")
    ap.add_argument("--populations", nargs="*", default=["bones", "allometric", "tubes"],
                    choices=["bones", "allometric", "tubes", "disks", "beams"],
                    help="the populations (default the bone phantoms, their allometric "
                         "variant and the open bone tubes)")
    ap.add_argument("--more-n", type=int, default=16,
                    help="then the 70 %% crops of the allometric bones and the tubes again with "
                         "this many shapes (0: not)")
    args = ap.parse_args()
    parts = [__doc__.split("    PYTHONPATH")[0].strip().replace("\n\n", "\n\n", 1), ""]
    makers = {"bones": bones,
              "allometric": lambda n: bones(n, CORRELATION),
              "tubes": lambda n: bones(n, CORRELATION, OPEN_TIPS),
              "disks": lambda n: tubes("disks", n), "beams": lambda n: tubes("beams", n)}
    for pop in args.populations:
        data = makers[pop](args.n)
        rows = run(data, args.crops)
        parts.append(table(data["name"], rows))
        print(parts[-1], flush=True)
    parts.append(f"n = {args.n} shapes per population (leave-one-out: models of {args.n - 1}); "
                 f"fit options {FAST}.\n")
    if args.more_n:
        parts += [f"## More training shapes: the 70 % crops with n = {args.more_n}", "",
                  "The same crops and measures, with models of "
                  f"{args.more_n - 1} shapes: a model learns from its shapes how the "
                  "missing end goes with the observed part, and with few shapes it "
                  "learns it poorly.", ""]
        for pop in ("allometric", "tubes"):
            data = makers[pop](args.more_n)
            rows = run(data, ["first 70%", "last 70%"])
            parts.append(table(f"{data['name']}, n = {args.more_n}", rows))
            print(parts[-1], flush=True)
    out = Path(__file__).resolve().parent / "results" / "partial.md"
    head = "# Partial fits: leave-one-out completion of crops\n\n"
    out.write_text(head + "\n".join(parts) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
