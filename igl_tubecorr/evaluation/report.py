"""Evaluate a result folder and write ``metrics.json``, the PNGs and ``report.html``.

The report is one self-contained HTML file: images are embedded as base64
``data:`` URIs, the mode explorer is an inline script with its data inline
(:mod:`igl_tubecorr.evaluation.explorer`) and there is no external
JavaScript or CSS, so it opens offline and can be mailed as is.

It is written for people: lengths carry the run's unit (``options.units`` of
``correspondence.json``, else "mesh units"), every measure says that lower is
better and gets a verdict (which correspondence is best at the reference
number of modes, and by how many combined standard errors), each optimization's
stop reason is listed with a warning when it stopped at its iteration cap,
and a per-shape table gathers what the run recorded (QC, ends, flags) and
what the evaluation finds (residual to the mean, scores, R and G, outliers).
"""

from __future__ import annotations

import base64
import datetime
import html
import logging
import time
from pathlib import Path

import numpy as np

from igl_tubecorr._io import write_json, write_text
from igl_tubecorr.correspondence.ends import ambiguity_text
from igl_tubecorr.correspondence.qc import OUTLIER_Z as QC_OUTLIER_Z
from igl_tubecorr.correspondence.qc import robust_z
from igl_tubecorr.correspondence.result import ResultFolder, read_npz
from igl_tubecorr.errors import OptionError, TubecorrError
from igl_tubecorr.evaluation.export import export_model
from igl_tubecorr.evaluation.folder import (
    as_extra_model,
    find_rigid,
    ideal_correspondence,
    ideal_points,
    load_result,
    to_model_frame,
)
from igl_tubecorr.evaluation.guards import nonrigid_vs_rigid
from igl_tubecorr.evaluation.measures import MEASURES, evaluate_correspondence
from igl_tubecorr.evaluation.plots import (
    BETTER,
    LABELS,
    MODE_SD,
    UNIT_POWER,
    live_modes,
    measure_values,
    mode_range,
    plot_correspondence,
    plot_measures,
    plot_modes,
    plot_scores,
    plot_spectrum,
    share_text,
    unit_label,
)
from igl_tubecorr.model import ShapeModel

log = logging.getLogger(__name__)

METRICS_VERSION = 1


def _lambda_c(info):
    for d in (info, info.get("options", {}) if isinstance(info, dict) else {}):
        if isinstance(d, dict) and isinstance(d.get("lambda_c"), (int, float)):
            return float(d["lambda_c"])
    return None


def _model_mdl(variances, lambda_c):
    """Eq. (15) on the evaluated points (the common triangulation's vertices)."""
    if lambda_c is None:
        return None
    from igl_tubecorr.model import description_length

    return description_length(variances, lambda_c)


def evaluate_folder(out_dir, *, ideal=None, rigid=None, max_modes=None, n_samples=200, rng=0,
                    n_points=2000, export=True, mode_pictures=3, progress=False, jobs=1,
                    thumbnails=24, explorer_modes=5, mode_sd=None, units=None, **options):
    """Evaluate a result folder; write ``metrics.json``, the PNGs and ``report.html``.

    Parameters
    ----------
    out_dir : str or Path
        A folder written by ``tubecorr correspond`` (layout in ARCHITECTURE.md).
    ideal : phantom population, phantom folder, (n_s, n_t, 3) array, optional
        The ideal correspondence of a phantom population (points at the
        template parameters, input frame); aligned by generalized Procrustes
        onto the result's mean and evaluated against the same input meshes.
        ``None`` (default): the phantoms saved in ``OUT/phantoms`` if there
        are (as ``tubecorr demo`` does), matched by name or else by order;
        ``False``: none.
    rigid : (aligned, poses), dict or path to an npz, optional
        The rigid stage's correspondence on the same template; by default
        looked up in the folder (:func:`~igl_tubecorr.evaluation.folder.find_rigid`).
    max_modes, n_samples, rng, n_points, **options
        Passed to :func:`~igl_tubecorr.evaluation.evaluate_correspondence`;
        ``max_modes`` defaults to the largest number of modes for 99 % of the
        variance among the evaluated correspondences (one ``m`` range for all;
        each model's own count is in its ``modes_99``).
    export : bool, default=True
        Also write ``OUT/model/`` (:func:`~igl_tubecorr.evaluation.export_model`).
    mode_pictures : int, default=3
        Modes drawn in each ``modes_<name>.png`` (Fig. 6).
    progress : bool, default=False
    jobs : int, default=1
        Worker processes for the per-shape fits (the result does not depend
        on it).
    thumbnails : int, default=24
        Parametrization pictures of at most this many shapes
        (``parametrizations/<name>.png``, from ``inputs/<name>.ply``'s u, v;
        the flagged shapes first).
    explorer_modes : int, default=5
        Modes of the nonrigid model in the report's interactive explorer (a
        slider each, rotation by dragging; inline script, no network); 0: none.
    mode_sd : float, optional
        Half-range of the mode pictures and the explorer's sliders in standard
        deviations, exactly (``evaluate --mode-range SD``). By default ``+-2``
        sd, but never beyond the training shapes' scores on each mode.
    units : str, optional
        The meshes' length unit for the report and ``metrics.json`` (``evaluate
        --units mm``), for a run that did not record it or recorded it wrongly:
        a relabelling (nothing is recomputed, the correspondence is not
        touched); recorded as ``units`` with ``units_source: "evaluate"``.

    Returns
    -------
    dict
        The content of ``metrics.json``: ``models`` (name -> metrics),
        ``mdl`` (per stage, from ``correspondence.json``), ``files``.
    """
    t0 = time.perf_counter()
    res = load_result(out_dir)
    out = res["dir"]
    X, faces, poses = res["aligned"], res["faces"], res["poses"]
    ns, nt = X.shape[:2]
    kw = dict(max_modes=max_modes, n_samples=n_samples, rng=rng, n_points=n_points,
              progress=progress, jobs=jobs, **options)
    units_source = "correspondence.json" if _recorded_units(res["info"]) else "none"
    if units is not None:
        if not str(units).strip():
            raise OptionError("units must name a length unit (e.g. mm); got an empty string")
        units, units_source = str(units).strip(), "evaluate"
    else:
        units = units_of(res["info"])
    if mode_sd is not None and not (np.isfinite(float(mode_sd)) and float(mode_sd) > 0):
        raise OptionError(f"the mode range must be a positive number of standard "
                          f"deviations (e.g. 3); got {mode_sd}")
    inputs = {"nonrigid": (X, to_model_frame(res["measure_meshes"], poses))}
    if rigid is None:
        rigid = find_rigid(out)
    if rigid is not None:
        Xr, Pr = as_extra_model(rigid, ns, nt)
        inputs["rigid"] = (Xr, to_model_frame(res["measure_meshes"], Pr))
    if ideal is None and (out / "phantoms").is_dir():
        ideal = _auto_phantoms(out / "phantoms", ns)
    if ideal is not None and ideal is not False:
        U = res.get("template_u")
        if U is None and not isinstance(ideal, np.ndarray):
            from igl_tubecorr.correspondence.template import cylinder_template

            U = cylinder_template(res["height"])[0]
            log.warning("model.npz has no template_u; assuming the default cylinder template")
        P = ideal_points(ideal, U, res["height"], names=res["names"])
        if P.shape != X.shape:
            raise TubecorrError(
                f"ideal points have shape {P.shape}; expected {X.shape} (one point per "
                f"template vertex for every shape)"
            )
        inputs["ideal"] = ideal_correspondence(P, res["measure_meshes"], reference=X.mean(axis=0))
    if max_modes is None:
        # one m range for every correspondence (the largest of their 99 % counts), so
        # their curves compare point by point in one figure
        kw["max_modes"] = max(ShapeModel().fit(Xm).n_modes_for(0.99) for Xm, _ in
                              inputs.values())
    lc = _lambda_c(res["info"])
    models = {}
    for name in ("ideal", "rigid", "nonrigid"):
        if name not in inputs:
            continue
        log.info("evaluating the %s correspondence", name)
        Xm, meshes = inputs[name]
        models[name] = evaluate_correspondence(Xm, faces, meshes, **kw)
        models[name]["mdl_template"] = _model_mdl(models[name]["variances"], lc)
    files = {}
    files["measures"] = "measures.png"
    plot_measures(models, out / files["measures"], title=out.name, units=units)
    spectrum_png = {}
    modes_png = {}
    ranges = {}
    sd_half = MODE_SD if mode_sd is None else float(mode_sd)
    for name, (Xm, _) in inputs.items():
        sm = ShapeModel(faces=faces).fit(Xm)
        Z = score_sd(sm)
        modes_png[name] = f"modes_{name}.png"
        plot_modes(sm.mean_, sm.modes_, sm.eigenvalues_, faces, out / modes_png[name],
                   scores=Z, n_modes=mode_pictures, sd=sd_half, clip=mode_sd is None,
                   units=units, title=f"{name} correspondence: first modes")
        ranges[name] = [
            {"mode": i + 1, "share": float(sm.variances_[i] / max(sm.variances_.sum(), 1e-300)),
             "range_sd": list(mode_range(Z[:, i], sd=sd_half, clip=mode_sd is None)),
             "training_sd": [float(Z[:, i].min()), float(Z[:, i].max())]}
            for i in live_modes(sm.eigenvalues_)[:mode_pictures]]
        spectrum_png[name] = f"spectrum_{name}.png"
        plot_spectrum(sm.variances_, out / spectrum_png[name], title=f"{name}: mode variances",
                      units=units)
    files["modes"] = modes_png
    files["spectrum"] = spectrum_png
    shapes = shape_table(res, models.get("nonrigid"), m=reference_m(models))
    files["parametrizations"] = _thumbnails(out, res, shapes, thumbnails)
    model = ShapeModel(faces=faces).fit(X)
    population = score_summary(model, res["names"])
    for row, name, d, z in zip(shapes, res["names"], population["distance"],
                               population["distance_z"], strict=False):
        row["distance to mean (sd)"] = d
        if name in population["outliers"]:
            row["flags"].append(f"outlier: distance to the mean {z:.1f} robust sd above the "
                                f"median")
    files.update(_population_pictures(out, res, model, shapes, population, units))
    if export:
        written = export_model(out, model=model, faces=faces, names=res["names"])
        files["export"] = [str(p.relative_to(out)) for p in written]
    metrics = {
        "version": METRICS_VERSION,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "folder": str(out),
        "names": res["names"],
        "n_shapes": ns,
        "n_points": nt,
        "lambda_c": lc,
        "units": units,
        "units_source": units_source,
        "mode_range": {"sd": sd_half, "within_training_scores": mode_sd is None,
                       "modes": ranges},
        "population": {k: v for k, v in population.items() if k != "scores"},
        "warnings": run_warnings(res["info"], res["names"]),
        "load_options": load_options_of(res["info"]),
        "mdl": mdl_per_stage(res["info"]),
        "convergence": convergence_records(res["info"]),
        "verdicts": verdicts(models),
        "nonrigid_vs_rigid": nonrigid_vs_rigid(models, units=units or ""),
        "shapes": shapes,
        "models": models,
        "files": files,
        "elapsed": time.perf_counter() - t0,
    }
    write_json(out / "metrics.json", metrics)
    explorer = None
    if explorer_modes:
        from igl_tubecorr.evaluation.explorer import explorer_html

        explorer = explorer_html(model.mean_, model.modes_, model.eigenvalues_, faces,
                                 n_modes=explorer_modes, units=units, scores=score_sd(model),
                                 sd=sd_half, clip=mode_sd is None)
    write_text(out / "report.html", render_html(metrics, out, explorer=explorer))
    _record_outputs(out, files)
    log.info("report written to %s in %.1f s", out / "report.html", metrics["elapsed"])
    return metrics


#: a shape's distance to the mean (Mahalanobis, over the modes of :func:`score_summary`)
#: is an outlier beyond this robust z-score (median, MAD), as the QC's residual
MAHALANOBIS_Z = QC_OUTLIER_Z

#: shapes in the correspondence view, and worst-fitting shapes shown beside it
GRID_SHAPES = 12
WORST_SHAPES = 4


def score_sd(model):
    """The training shapes' scores in standard deviations, ``(n_s, k)``."""
    return np.asarray(model.scores_) / np.sqrt(np.maximum(model.eigenvalues_, 1e-300))


def score_summary(model, names):
    """Each shape's distance to the mean and the outliers by it.

    The distance is Mahalanobis, ``sqrt(sum_i z_i^2)`` over the first ``k``
    modes, ``k`` the modes for 90 % of the variance but at most ``n_s - 2`` (over
    all ``n_s - 1`` modes every shape of a PCA lies at the same distance); a
    shape is an outlier when the robust z-score (median, MAD) of its distance
    exceeds :data:`MAHALANOBIS_Z` and the distance itself is beyond the 97.5 %
    quantile of the chi distribution with ``k`` degrees of freedom (a tight
    cluster's MAD alone would flag shapes well inside the model). Returns
    ``{"k", "distance", "distance_z", "threshold", "outliers", "scores"}`` (lists;
    ``threshold`` the distance beyond which a shape is an outlier).
    """
    # the chi quantile from scipy.special (chdtri(k, p) = chi2.ppf(1 - p, k)): scipy.stats
    # takes 1.5 to 5 s to import (-X importtime), scipy.special a third of that
    from scipy.special import chdtri

    Z = score_sd(model)
    ns = len(Z)
    live = live_modes(model.eigenvalues_)
    k = max(1, min(model.n_modes_for(0.90), max(ns - 2, 1), max(len(live), 1)))
    dist = np.sqrt(np.sum(Z[:, :k] ** 2, axis=1))
    z = robust_z(dist) if ns >= 3 else np.zeros(ns)
    med = float(np.median(dist))
    mad = float(np.median(np.abs(dist - med)))
    far = float(np.sqrt(chdtri(k, 0.025)))
    threshold = max(med + MAHALANOBIS_Z * mad / 0.6745, far) if mad > 0 else far
    return {"k": int(k), "distance": dist.tolist(), "distance_z": np.asarray(z).tolist(),
            "threshold": threshold,
            "outliers": [names[i] for i in range(ns) if z[i] > MAHALANOBIS_Z
                         and dist[i] > far],
            "scores": Z}


def _worst(shapes, n):
    """Up to ``n`` indices of the worst-fitting shapes and the measure used: the
    per-shape generalization error G(m) when evaluated, else the residual to the mean."""
    rows = [r for r in shapes if not r.get("skipped")]
    key = next((k for k in (rows[0] if rows else {}) if k.startswith("G(")), None)
    key = key or "residual to mean (RMS)"
    vals = np.array([float(r.get(key, np.nan)) for r in rows])
    if not np.isfinite(vals).any():
        return [], key
    order = np.argsort(-np.nan_to_num(vals, nan=-np.inf), kind="stable")
    return [int(i) for i in order[:n]], key


def _population_pictures(out, res, model, shapes, population, units):
    """``correspondence.png`` (the shapes coloured by the common coordinates),
    ``correspondence_worst.png`` (the worst-fitting shapes) and ``scores.png``."""
    files = {}
    names = res["names"]
    X = res["aligned"]
    faces = res["faces"]
    U = res.get("template_u")
    if U is not None:
        U = np.asarray(U, dtype=np.float64)
        grid = list(range(min(GRID_SHAPES, len(names))))
        files["correspondence"] = "correspondence.png"
        plot_correspondence([(names[i], X[i]) for i in grid], U, faces,
                            out / files["correspondence"], height=res["height"], units=units,
                            reference=model.mean_)
        worst, key = _worst(shapes, min(WORST_SHAPES, len(names)))
        if worst:
            files["correspondence_worst"] = "correspondence_worst.png"
            files["worst_by"] = key
            plot_correspondence(
                [(f"{names[i]}: {key} {float(shapes[i][key]):.3g} {unit_label(units)}", X[i])
                 for i in worst], U, faces, out / files["correspondence_worst"],
                height=res["height"], units=units, reference=model.mean_)
    files["scores"] = "scores.png"
    lam = model.variances_
    plot_scores(population["scores"], names, out / files["scores"],
                distance=population["distance"],
                outliers=[names.index(n) for n in population["outliers"]],
                threshold=population["threshold"], share=lam / max(float(lam.sum()), 1e-300))
    return files


def _record_outputs(out, files):
    """List the report's files in the result folder's manifest (kind ``evaluate``), so
    that ``correspond --overwrite`` removes them with the result they describe."""
    from igl_tubecorr._io import record_outputs

    rels = ["metrics.json", "report.html"]

    def walk(v):
        if isinstance(v, str):
            rels.append(v)
        elif isinstance(v, dict):
            for x in v.values():
                walk(x)
        elif isinstance(v, (list, tuple)):
            for x in v:
                walk(x)

    walk(files)
    for sub in ("model", "parametrizations"):
        d = out / sub
        if d.is_dir():
            rels += [p.relative_to(out).as_posix() for p in sorted(d.rglob("*")) if p.is_file()]
    record_outputs(out, sorted(set(r for r in rels if not r.startswith(("/", "..")))),
                   kind="evaluate")


def _auto_phantoms(folder, n):
    """The phantom population saved beside a result (``OUT/phantoms``, as the demo does)."""
    try:
        from igl_tubecorr.phantoms import PhantomPopulation

        pop = PhantomPopulation.load(folder)
    except (ImportError, OSError, ValueError, KeyError) as e:
        log.warning("cannot load the phantoms in %s (%s); no ideal correspondence", folder, e)
        return None
    if len(pop.meshes) != n:
        log.warning("%s holds %d phantoms for %d shapes; no ideal correspondence", folder,
                    len(pop.meshes), n)
        return None
    log.info("ideal correspondence from the phantoms in %s", folder)
    return pop


def _thumbnails(out, res, shapes, limit):
    """Pictures ``parametrizations/<name>.png`` of the optimized correspondence of up to
    ``limit`` shapes (flagged ones first): the input mesh with the iso-lines of its
    common coordinates (``coords/<name>.npz``'s ``coords``); ``{name: file}``."""
    from igl_tubecorr.evaluation.plots import plot_parametrization_thumbnail

    n = len(res["names"])
    order = sorted(range(n), key=lambda i: (not shapes[i]["flags"], i))
    done = {}
    for i in order[: max(0, int(limit))]:
        name = res["names"][i]
        W = shapes[i].pop("_coords", None)
        if W is None:
            continue
        V, F = res["meshes"][i]
        rel = f"parametrizations/{name}.png"
        try:
            plot_parametrization_thumbnail(V, F, W, out / rel, height=res["height"])
        except (TubecorrError, ValueError, IndexError) as e:  # a picture never stops the report
            log.warning("no correspondence picture of %s: %s", name, e)
            continue
        done[name] = rel
    for row in shapes:
        row.pop("_coords", None)
    return done


def write_report(out_dir, *, progress=False, **kwargs):
    """Evaluate ``out_dir`` and write its ``report.html``; return the report's path."""
    evaluate_folder(out_dir, progress=progress, **kwargs)
    return Path(out_dir) / "report.html"


# ------------------------------------------------ the run's record, read defensively ---
#
# correspondence.json grows as the pipeline does (per-shape QC, per-level convergence,
# chosen ends); everything below reads what is there and shows what is at hand.

#: the load options of a run, as recorded in correspondence.json["options"]
LOAD_OPTIONS = ("repair", "largest_component", "puncture", "cap_fraction")


def _options(info):
    opts = info.get("options") if isinstance(info, dict) else None
    return opts if isinstance(opts, dict) else {}


def _recorded_units(info):
    for d in (_options(info), info if isinstance(info, dict) else {}):
        u = d.get("units")
        if isinstance(u, str) and u.strip() and u.strip().lower() not in ("none", "unknown"):
            return u.strip()
    return None


def ends_warning_text(name, rec):
    """The ambiguous-ends warning of one shape from its ``ends`` record: the words of
    :func:`igl_tubecorr.correspondence.ends.ambiguity_text`, the run's own warning."""
    vals = [rec.get(k) for k in ("residual_start", "residual_swapped", "margin")]
    if not all(isinstance(v, (int, float)) for v in vals):
        return (f"{name}: the whole shape does not decide its ends; its end is chosen by "
                f"the rigid stage")
    return ambiguity_text(name, *(float(v) for v in vals))


def run_warnings(info, names):
    """The run's warnings, each once, from ``correspondence.json``: ``[{"kind", "shape",
    "text"}]``, kinds ``ends`` (ambiguous ends), ``caps`` (caps left out of the common
    triangulation), ``qc`` (the per-shape and population QC warnings), ``skipped``."""
    if not isinstance(info, dict):
        return []
    out = []
    ends = info.get("ends") if isinstance(info.get("ends"), list) else []
    for k, rec in enumerate(ends):
        if isinstance(rec, dict) and rec.get("ambiguous"):
            name = str(rec.get("name", names[k] if k < len(names) else k))
            out.append({"kind": "ends", "shape": name, "text": ends_warning_text(name, rec)})
    caps = info.get("caps_left_out")
    if isinstance(caps, dict):
        out.append({"kind": "caps", "shape": None, "text": (
            f"{caps.get('closed')} of {caps.get('closed', 0) + caps.get('open', 0)} shapes are "
            f"closed and {caps.get('open')} open: the common triangulation is an open tube, "
            f"the caps of the closed shapes are left out of the model (puncture or leave out "
            f"the open ones to model whole closed shapes)")})
    qc = info.get("qc") if isinstance(info.get("qc"), dict) else {}
    for name, rec in qc.items():
        for w in (rec.get("warnings") or []) if isinstance(rec, dict) else []:
            out.append({"kind": "qc", "shape": str(name), "text": str(w)})
    for sk in info.get("skipped") or []:
        if isinstance(sk, dict):
            out.append({"kind": "skipped", "shape": str(sk.get("name", sk.get("input"))),
                        "text": f"skipped {sk.get('input', sk.get('name'))}: "
                                f"{sk.get('reason', '')}"})
    seen, unique = set(), []
    for w in out:
        if w["text"] not in seen:
            seen.add(w["text"])
            unique.append(w)
    return unique


def units_of(info):
    """The length unit of a run's meshes: its recorded ``units`` option (e.g. ``"mm"``)
    or ``"mesh units"`` when the run does not say."""
    return _recorded_units(info) or "mesh units"


def load_options_of(info):
    """``{option: value}`` of the load options the run recorded (those present)."""
    opts = _options(info)
    return {k: opts[k] for k in LOAD_OPTIONS if k in opts}


_CAP_WORDS = ("ITERATIONS REACHED LIMIT", "MAXITER", "MAXIMUM NUMBER OF ITERATIONS",
              "ITERATION LIMIT", "MAX_ITER")


def _stopped_at_cap(rec):
    if rec.get("stop") == "maxiter":
        return True
    msg = str(rec.get("message", "")).upper()
    if any(w in msg for w in _CAP_WORDS):
        return True
    cap = rec.get("maxiter", rec.get("max_iterations"))
    it = rec.get("iterations")
    return isinstance(cap, int) and isinstance(it, int) and it >= cap


def convergence_records(info):
    """One row per optimization of the run: ``stage``, ``iterations``, ``evaluations``,
    ``mdl_before``/``mdl_after``, ``message``, ``converged`` (bool or None) and
    ``at_cap`` (stopped at its iteration cap: the optimum may not be reached).

    From ``stages.rigid.iterations`` (its sub-steps) and ``stages.nonrigid.levels``
    (else ``stages.level_<k>``) of ``correspondence.json``; unknown fields of a level
    record are kept as they are.
    """
    if not isinstance(info, dict):
        return []
    stages = info.get("stages") if isinstance(info.get("stages"), dict) else {}
    rows = []
    rigid = stages.get("rigid") if isinstance(stages.get("rigid"), dict) else {}
    its = rigid.get("iterations") if isinstance(rigid.get("iterations"), dict) else {}
    for name, rec in its.items():
        if isinstance(rec, dict):
            rows.append(_convergence_row(f"rigid: {name}", rec))
    nonrigid = stages.get("nonrigid") if isinstance(stages.get("nonrigid"), dict) else {}
    levels = nonrigid.get("levels")
    if not isinstance(levels, list):
        levels = [v for k, v in sorted(stages.items()) if k.startswith("level")]
    for k, rec in enumerate(levels):
        if isinstance(rec, dict):
            rows.append(_convergence_row(f"level {rec.get('level', k + 1)}", rec))
    if not rows and isinstance(info.get("convergence"), dict):  # only the summary is there
        for name, rec in info["convergence"].items():
            if isinstance(rec, dict):
                rows.append(_convergence_row(str(name).replace("_", " "), rec))
    for lev in info.get("skipped_levels") or []:
        rows.append({"stage": f"level {lev}", "message": "skipped (time limit)",
                     "at_cap": False, "converged": False, "skipped": True})
    return rows


def _convergence_row(stage, rec):
    row = {"stage": stage}
    for key in ("iterations", "maxiter", "evaluations", "mdl_before", "mdl_after", "n_landmarks",
                "rho_grid", "seconds", "stop", "message", "converged", "min_jacobian_det"):
        if key in rec:
            row[key] = rec[key]
    if "mdl_after" not in row and isinstance(rec.get("mu"), (int, float)):
        row["mdl_after"] = rec["mu"]
    for key, v in rec.items():  # what later versions add (scalars only)
        if key not in row and isinstance(v, (int, float, str, bool)) and key != "level":
            row[key] = v
    row["at_cap"] = _stopped_at_cap(rec)
    row["time_limit"] = rec.get("stop") == "time_limit"
    conv = rec.get("converged")
    row["converged"] = bool(conv) if isinstance(conv, bool) else (
        False if row["at_cap"] else ("CONVERGENCE" in str(rec.get("message", "")).upper()
                                     or None))
    return row


def _per_shape_records(info, names):
    """``[dict per shape]`` merged from whatever per-shape records the run holds (QC,
    ends, flags): lists of dicts in ``shapes``/``inputs``/``qc``/``ends`` (by order or
    by a ``name`` field) or dicts keyed by name."""
    out = [{} for _ in names]
    if not isinstance(info, dict):
        return out
    index = {n: i for i, n in enumerate(names)}
    for key in ("inputs", "shapes", "qc", "quality", "ends", "per_shape"):
        src = info.get(key)
        items = []
        if isinstance(src, list) and src and all(isinstance(x, dict) for x in src):
            for i, rec in enumerate(src):
                j = index.get(str(rec.get("name")), i if len(src) == len(names) else None)
                items.append((j, rec))
        elif isinstance(src, dict) and any(n in src for n in names):
            items = [(index.get(n), rec) for n, rec in src.items() if isinstance(rec, dict)]
        for j, rec in items:
            if j is None or j >= len(names):
                continue
            prefix = "" if key in ("inputs", "shapes", "qc", "quality", "per_shape") else \
                f"{key}_"
            for k, v in _flatten(rec).items():
                if k != "name":
                    out[j].setdefault(prefix + k, v)
    return out


def _flatten(rec, prefix=""):
    flat = {}
    for k, v in rec.items():
        if isinstance(v, dict):
            flat.update(_flatten(v, f"{prefix}{k}."))
        elif isinstance(v, (int, float, str, bool)) or v is None:
            flat[prefix + k] = v
        elif isinstance(v, list) and all(isinstance(x, str) for x in v):
            flat[prefix + k] = list(v)  # messages (warnings, flags): kept as a list
        # numeric lists (coordinates of the ends, ...) are not table cells
    return flat


#: readable names of the per-shape QC fields the pipeline records (correspondence.json
#: "qc"); fields not named here are shown under their own names
QC_NAMES = {"qc_p95": "angle distortion p95", "qc_max": "angle distortion max",
            "log_area_p95": "area distortion p95 (|log|)", "fit_rms": "surface fit RMS",
            "fit_max": "surface fit max", "n_flipped": "flipped faces", "input": "input"}
#: QC fields left out of the table (shown otherwise, or internal)
QC_HIDDEN = {"ends.swapped", "fit_rms_rel", "residual", "residual_z", "branch", "size"}


def read_coords(out, name):
    """``(u, coords)`` of ``coords/<name>.npz``: the input mesh's initial cylinder
    parameters and its common (optimized) coordinates, per vertex, each ``(n, 2)``;
    ``(None, None)`` if the folder has no such file (a folder assembled by hand: no
    distortion figures and no pictures); a damaged file raises
    :class:`~igl_tubecorr.errors.ResultFolderError`."""
    path = ResultFolder(out).coords_path(name)
    if not path.is_file():
        log.info("%s not found: no distortion figures or correspondence picture of %s", path,
                 name)
        return None, None
    z = read_npz(path)
    return (np.asarray(z["u"], dtype=np.float64),
            np.asarray(z["coords"], dtype=np.float64) if "coords" in z else None)


#: a shape is flagged when a robust z-score (median, 1.4826 MAD) of its residual to the
#: mean or of its generalization error exceeds this
OUTLIER_Z = 3.0


def shape_table(res, nonrigid=None, *, m=None):
    """One dict per shape: mesh size, the run's records (QC, ends, flags), residual to the
    mean, scores, per-shape errors and the ``flags`` a reader should look at.

    ``res`` is :func:`~igl_tubecorr.evaluation.folder.load_result`'s dict, ``nonrigid``
    the nonrigid model's metrics (their per-shape R and G at the reference ``m``).
    """
    info, names = res["info"], res["names"]
    X = res["aligned"]
    model = ShapeModel().fit(X)
    resid = np.sqrt(np.mean(np.sum((X - model.mean_) ** 2, axis=2), axis=1))
    sd = np.sqrt(np.maximum(model.eigenvalues_, 1e-300))
    Z = np.asarray(model.scores_) / sd
    states = info.get("states") if isinstance(info.get("states"), list) else []
    records = _per_shape_records(info, names)
    skipped = info.get("skipped") if isinstance(info.get("skipped"), list) else []
    a_ref = None
    if nonrigid is not None:
        m = reference_m({"nonrigid": nonrigid}) if m is None or m not in nonrigid["m"] else m
        a_ref = nonrigid["m"].index(m)
    rows = []
    rz = robust_z(resid)
    G = None
    if nonrigid is not None and "generalization" in nonrigid.get("per_shape", {}):
        G = np.asarray(nonrigid["per_shape"]["generalization"])[a_ref]
    gz = robust_z(G) if G is not None else np.zeros(len(names))
    out = res["dir"]
    for i, name in enumerate(names):
        V, F = res["meshes"][i]
        row = {"name": name, "vertices": int(len(V)), "faces": int(len(F))}
        uv, W = read_coords(out, name)
        if uv is not None and len(uv) == len(V):
            try:
                from igl_tubecorr.parametrization import distortion

                d = distortion(V, F, uv)
                row["angle distortion"] = float(d["qc_mean"])
                row["flipped faces"] = int(d["n_flipped"])
            except (TubecorrError, ValueError) as e:  # a closed input's (u, v): no figure
                log.info("no distortion of %s: %s", name, e)
        if W is not None and len(W) == len(V):
            row["_coords"] = W
        extra_flags = []
        for key, v in records[i].items():
            if isinstance(v, list):
                extra_flags += [f"{key.rstrip('s')}: {x}" if key != "flags" else x for x in v]
            elif key not in QC_HIDDEN and not (key == "branch" and v is None):
                row[QC_NAMES.get(key, key)] = v
        if i < len(states) and isinstance(states[i], dict) and "swap" in states[i]:
            row.setdefault("ends", "swapped" if states[i]["swap"] else "kept")
        row["residual to mean (RMS)"] = float(resid[i])
        k = min(3, Z.shape[1])
        row[f"scores, modes 1-{k} (sd)" if k > 1 else "score, mode 1 (sd)"] = \
            " ".join(f"{z:+.2f}" for z in Z[i, :k])
        if nonrigid is not None:
            for meas in ("reconstruction", "generalization"):
                ps = nonrigid.get("per_shape", {}).get(meas)
                if ps is not None:
                    row[f"{meas[0].upper()}({nonrigid['m'][a_ref]})"] = float(ps[a_ref][i])
        flags = []
        for key, word in (("punctured", "punctured"), ("repaired", "repaired"),
                          ("largest_component", "largest component kept"),
                          ("components_dropped", "components dropped")):
            v = row.get(key)
            if v is True or (isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0):
                flags.append(word)
        if rz[i] > OUTLIER_Z:
            flags.append(f"outlier: residual {rz[i]:.1f} robust sd above the median")
        if gz[i] > OUTLIER_Z:
            flags.append(f"outlier: G {gz[i]:.1f} robust sd above the median")
        if row.get("flipped faces"):
            flags.append(f"{row['flipped faces']} flipped faces in its parametrization")
        row["flags"] = flags + extra_flags
        rows.append(row)
    for sk in skipped:
        nm = sk.get("name") if isinstance(sk, dict) else str(sk)
        why = sk.get("reason", sk.get("error", "")) if isinstance(sk, dict) else ""
        rows.append({"name": str(nm), "flags": [f"skipped: {why}" if why else "skipped"],
                     "skipped": True})
    return rows


# ------------------------------------------------------------------ verdicts ---

def reference_m(models):
    """The number of modes the verdicts are given at: the nonrigid model's modes for 99 %
    of its variance (else the first model's), capped to the ``m`` every model has."""
    if not models:
        return None
    ref = models.get("nonrigid") or next(iter(models.values()))
    common = set.intersection(*(set(r["m"]) for r in models.values()))
    target = int(ref.get("modes_99", ref["m"][0]))
    below = [m for m in common if m <= target]
    return max(below) if below else min(common) if common else ref["m"][0]


def verdicts(models, m=None):
    """Per measure: which correspondence is best at ``m`` modes and by how much.

    ``{measure: {"m", "better", "ranking": [(name, value, se)], "best", "margin",
    "margin_se", "text"}}``: ``margin`` is the runner-up's value minus the best's,
    ``margin_se`` that difference in combined standard errors
    ``sqrt(se_best^2 + se_runner_up^2)`` (beyond 2: a clear difference).
    Compactness is ranked as the fraction of the variance the ``m`` modes
    explain (higher is better; :func:`~igl_tubecorr.evaluation.plots.measure_values`),
    the other measures as lengths (lower is better).
    """
    if not models:
        return {}
    m = reference_m(models) if m is None else m
    out = {}
    for meas in MEASURES:
        ranking = []
        for name, r in models.items():
            if meas in r and m in r["m"]:
                a = r["m"].index(m)
                vals, ses = measure_values(r, meas)
                ranking.append((name, float(vals[a]), float(ses[a])))
        if not ranking:
            continue
        sign = -1.0 if BETTER[meas] == "higher" else 1.0
        ranking.sort(key=lambda t: sign * t[1])
        best = ranking[0]
        v = {"m": m, "better": BETTER[meas], "ranking": ranking, "best": best[0]}
        if len(ranking) > 1:
            ru = ranking[1]
            margin = sign * (ru[1] - best[1])
            comb = float(np.hypot(best[2], ru[2]))
            v["margin"] = margin
            v["margin_se"] = margin / comb if comb > 0 else float("inf")
            k = v["margin_se"]
            side = "above" if sign < 0 else "below"
            if k >= 2:
                how = f"clearly best: {k:.1f} standard errors {side} {ru[0]}"
            elif k >= 1:
                how = f"best, {k:.1f} standard errors {side} {ru[0]} (a weak difference)"
            else:
                how = (f"{'highest' if sign < 0 else 'lowest'}, but only {k:.1f} standard "
                       f"errors {side} {ru[0]}: no clear winner")
            v["text"] = f"{best[0]} is {how}"
        else:
            v["text"] = f"only {best[0]} evaluated"
        out[meas] = v
    return out


# --------------------------------------------------------------------- MDL ---

def mdl_per_stage(info):
    """``[{"stage": str, "mdl": float, ...}]`` from a parsed ``correspondence.json``.

    Accepts ``"mdl": {stage: value | {"mdl": value, ...}}``, ``"mdl": [{"stage":
    .., "mdl": ..}, ...]`` or ``"stages": [{"name"|"stage": .., "mdl": ..}]``.
    """
    if not isinstance(info, dict):
        return []
    rows = []
    src = info.get("mdl", info.get("stages"))
    if isinstance(src, dict):
        for k, v in src.items():
            if isinstance(v, (int, float)):
                rows.append({"stage": str(k), "mdl": float(v)})
            elif isinstance(v, dict):
                row = {"stage": str(k)}
                row.update({a: b for a, b in v.items() if isinstance(b, (int, float, str))})
                rows.append(row)
            elif isinstance(v, list) and v and all(isinstance(x, (int, float)) for x in v):
                rows.append({"stage": str(k), "mdl": float(v[-1]), "start": float(v[0])})
    elif isinstance(src, list):
        for i, v in enumerate(src):
            if isinstance(v, dict):
                row = {"stage": str(v.get("stage", v.get("name", i)))}
                row.update({a: b for a, b in v.items()
                            if a not in ("stage", "name") and isinstance(b, (int, float, str))})
                rows.append(row)
            elif isinstance(v, (int, float)):
                rows.append({"stage": str(i), "mdl": float(v)})
    return rows


# -------------------------------------------------------------------- HTML ---

_CSS = """
body{font-family:system-ui,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1300px;
color:#222;line-height:1.4;padding:0 1em}
h1{font-size:1.6em}h2{font-size:1.25em;border-bottom:1px solid #ccc;padding-bottom:.2em;
margin-top:1.6em}table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}th{background:#f3f3f3}
td:first-child,th:first-child{text-align:left}img{max-width:100%;height:auto;border:1px solid #eee}
.note{color:#555;font-size:.9em}td.l{text-align:left}tr.bad td{background:#fff1f0}
.warn{background:#fff4e5;border-left:4px solid #f0a020;padding:.4em .8em}
.wide{overflow-x:auto;max-width:100%}.thumbs{display:flex;flex-wrap:wrap;gap:8px}
table.shapes{font-size:.85em}
table.shapes td.flags,table.shapes th.flags{position:sticky;left:0;background:#fffbe8;
min-width:10em;max-width:22em;text-align:left;white-space:normal}
table.shapes td{white-space:nowrap}table.shapes td.name{white-space:normal;
overflow-wrap:anywhere;max-width:16em;text-align:left}details summary{cursor:pointer;color:#245}
.warnlist li{margin:.2em 0}
.thumbs figure{margin:0;width:260px}.thumbs figcaption{font-size:.8em;color:#444;
overflow-wrap:anywhere}
"""


def _img(path, alt):
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _fmt(v, digits=4):
    if v is None:
        return "–"
    if isinstance(v, float):
        if not np.isfinite(v):
            return "–"
        return f"{v:.{digits}g}"
    return html.escape(str(v))


def _table(header, rows):
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _esc(x):
    return html.escape(str(x))


def _num(x, digits):
    """``x`` to ``digits`` significant digits, positional unless very large or small."""
    x = float(x)
    if x == 0 or not np.isfinite(x) or not 1e-4 <= abs(x) < 1e7:
        return f"{x:.{digits}g}"
    return np.format_float_positional(x, precision=digits, unique=False, fractional=False,
                                      trim="-")


def _pm(v, se, units=None):
    u = f" {_esc(units)}" if units else ""
    return f"{_num(v, 4)} ± {_num(se, 2)}{u}"


def _measure_td(c, best, n_values):
    """A cell ``(value, se, tooltip)`` of a measure's table, bold when best of several."""
    if c is None:
        return "<td>–</td>"
    tip = f" title='{_esc(c[2])}'" if c[2] else ""
    txt = _pm(c[0], c[1])
    return f"<td{tip}><b>{txt}</b></td>" if c[0] == best and n_values > 1 else \
        f"<td{tip}>{txt}</td>"


def _warn(text):
    return f"<p class='warn'>⚠ {text}</p>"


def render_html(metrics, out_dir, *, explorer=None):
    """The report's HTML text (images read from ``out_dir`` and embedded; ``explorer``
    the HTML of :func:`~igl_tubecorr.evaluation.explorer.explorer_html`, optional)."""
    out = Path(out_dir)
    models = metrics["models"]
    files = metrics["files"]
    units = metrics.get("units") or "mesh units"
    u2 = unit_label(units, 2)
    conv = metrics.get("convergence") or []
    shapes = metrics.get("shapes") or []
    verdict = metrics.get("verdicts") or {}
    lo = metrics.get("load_options") or {}
    at_cap = [r["stage"] for r in conv if r.get("at_cap")]
    flagged = [r for r in shapes if r.get("flags") and any(
        f.startswith(("outlier", "skipped")) or "flipped" in f for f in r["flags"])]
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>tubecorr report: {_esc(out.name)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>Shape model report: {_esc(out.name)}</h1>",
        f"<p>{metrics['n_shapes']} shapes, {metrics['n_points']} corresponded points on the "
        f"common triangulation. Lengths are in <b>{_esc(units)}</b>"
        + (" (the run did not record its unit; 'tubecorr evaluate RUN --units mm' labels "
           "it without a new correspondence)" if units == "mesh units" else
           " (as given to 'tubecorr evaluate --units'; a label only, nothing recomputed)"
           if metrics.get("units_source") == "evaluate" else "")
        + f". Created {_esc(metrics['created'])}.</p>",
    ]
    if lo:
        on = [k.replace("_", " ") for k in ("repair", "largest_component", "puncture")
              if lo.get(k)]
        txt = ", ".join(on) if on else "none"
        if lo.get("puncture") and "cap_fraction" in lo:
            txt += f" (cap fraction {lo['cap_fraction']:g})"
        parts.append(f"<p class='note'>Load options of the run: {_esc(txt)}.</p>")
    # ---- at a glance
    parts.append("<h2>At a glance</h2>")
    if at_cap:
        parts.append(_warn(f"{len(at_cap)} optimization(s) stopped at their iteration cap "
                           f"({_esc(', '.join(at_cap))}): the description length may not be "
                           f"at its minimum; see <a href='#convergence'>Convergence</a>."))
    nvr = metrics.get("nonrigid_vs_rigid") or {}
    if nvr.get("worse"):
        parts.append(_warn(
            f"The nonrigid model generalizes worse than the rigid one at {nvr['m']} modes "
            f"(95 % of its variance): G = {_pm(nvr['nonrigid'], nvr['nonrigid_se'])} against "
            f"{_pm(nvr['rigid'], nvr['rigid_se'])} {_esc(units)}. The description length "
            f"favours the nonrigid model, but for reconstructing new shapes the rigid one may "
            f"serve better: compare both below; a finer common mesh (--template) or a larger "
            f"--alpha-rho may help."))
    if flagged:
        parts.append(_warn(f"{len(flagged)} shape(s) flagged: "
                           + _esc(", ".join(r['name'] for r in flagged))
                           + "; see <a href='#shapes'>Shapes</a>."))
    warns = metrics.get("warnings") or []
    if warns:
        parts.append(_warn(f"{len(warns)} warning(s) from the run; see "
                           f"<a href='#warnings'>Warnings</a>."))
    if verdict:
        m_ref = next(iter(verdict.values()))["m"]
        parts.append(f"<p>Verdict at <b>m = {m_ref}</b> modes (the nonrigid model's modes for "
                     f"99 % of its variance). Compactness (the fraction of the variance the "
                     f"m modes explain): <b>higher is better</b>; the distances R, G and S: "
                     f"<b>lower is better</b>.</p>")
        rows = []
        for meas, v in verdict.items():
            unit = "fraction" if meas == "compactness" else (
                u2 if UNIT_POWER[meas] == 2 else units)
            vals = "; ".join(f"{_esc(n)} {_pm(val, se)}" for n, val, se in v["ranking"])
            rows.append(f"<tr><td>{_esc(LABELS[meas])}</td><td>{_esc(unit)}</td>"
                        f"<td>{_esc(v['better'])} is better</td><td class='l'>{vals}</td>"
                        f"<td class='l'><b>{_esc(v['text'])}</b></td></tr>")
        parts.append("<table><tr><th>measure</th><th>unit</th><th>direction</th>"
                     "<th>value ± standard error</th><th>verdict</th></tr>"
                     + "".join(rows) + "</table>")
    parts.append(_warnings_section(warns))
    # ---- MDL and convergence
    parts.append("<h2>Description length per stage</h2>")
    mdl = metrics.get("mdl") or []
    if mdl:
        keys = ["stage"] + sorted({k for r in mdl for k in r if k != "stage"},
                                  key=lambda k: (k != "mdl", k))
        parts.append("<p class='note'>The optimizer's objective (eq. 15 on its landmark "
                     "set): lower is better.</p>")
        parts.append(_table(keys, [[r.get(k) for k in keys] for r in mdl]))
    else:
        parts.append("<p class='note'>correspondence.json has no MDL per stage.</p>")
    parts.append("<h2 id='convergence'>Convergence</h2>")
    if conv:
        for st in at_cap:
            parts.append(_warn(f"{_esc(st)} stopped at its iteration cap: more iterations "
                               f"(or another level) might lower the MDL further."))
        for r in conv:
            if r.get("time_limit"):
                parts.append(_warn(f"{_esc(r['stage'])} stopped at the run's time limit."))
            if r.get("skipped"):
                parts.append(_warn(f"{_esc(r['stage'])} was skipped (the run's time limit)."))
        ckeys = ["stage", "iterations", "maxiter", "evaluations", "mdl_before", "mdl_after",
                 "n_landmarks", "rho_grid", "seconds", "stop", "message"]
        ckeys = [k for k in ckeys if any(k in r for r in conv)]
        if "stop" in ckeys and "message" in ckeys:  # the stop reason says it; message on hover
            ckeys.remove("message")
        trs = []
        for r in conv:
            bad = r.get("at_cap") or r.get("time_limit") or r.get("skipped")
            cls = " class='bad'" if bad else ""
            state = ("stopped at cap" if r.get("at_cap") else "time limit" if
                     r.get("time_limit") else "skipped" if r.get("skipped") else
                     "converged" if r.get("converged") else "–")
            tip = f" title='{_esc(r['message'])}'" if "message" in r else ""
            trs.append(f"<tr{cls}{tip}>" + "".join(
                f"<td{' class=l' if k == 'message' else ''}>{_fmt(r.get(k))}</td>"
                for k in ckeys) + f"<td>{state}</td></tr>")
        parts.append("<table><tr>" + "".join(f"<th>{_esc(k)}</th>" for k in ckeys)
                     + "<th>state</th></tr>" + "".join(trs) + "</table>")
    else:
        parts.append("<p class='note'>correspondence.json records no optimizer "
                     "convergence.</p>")
    # ---- model summary
    rows = []
    for name, r in models.items():
        rows.append([name, r["n_modes"], r["modes_99"], r["total_variance"],
                     r.get("mdl_template")])
    parts.append("<h2>Models</h2><p class='note'>Per evaluated correspondence (the MDL column "
                 "is eq. 15 on the common triangulation's vertices with the run's "
                 "λ<sub>c</sub>; compare it between rows, not with the optimizer's values, "
                 "which use its landmark set). Total variance: lower is better.</p>")
    parts.append(_table(["correspondence", "modes", "modes for 99%",
                         f"total variance [{u2}]", "MDL (template points)"], rows))
    # ---- measures
    parts += [
        "<h2>Model quality against the number of modes (eqs. 37–40)</h2>",
        _img(out / files["measures"], "compactness, reconstruction, generalization, "
             "specificity against the number of modes"),
        f"<p class='note'>Error bars: standard errors. Compactness: the cumulative "
        f"fraction of the model's total variance that the first m modes explain, "
        f"C(m) / Σλ (<b>higher is better</b>; C(m) in {_esc(u2)} in the table's tooltips). "
        f"The distances below: <b>lower is better</b>. "
        f"Reconstruction R(m) and generalization G(m) [{_esc(units)}]: mean distance from "
        f"the input mesh to the fitted model surface (G with the shape left out); "
        f"specificity S(m) [{_esc(units)}]: mean distance from a random model sample to "
        f"the nearest input mesh (rigidly fitted). Distances are to the original input "
        f"meshes, never to landmarks. In the tables the best value per row is bold.</p>",
    ]
    names = list(models)
    for meas in MEASURES:
        if not any(meas in r for r in models.values()):
            continue
        unit = u2 if UNIT_POWER[meas] == 2 else units
        ms = sorted(set().union(*(r["m"] for r in models.values())))
        trs = []
        for m in ms:
            cells, vals = [], []
            for n in names:
                r = models[n]
                if meas in r and m in r["m"]:
                    a = r["m"].index(m)
                    shown, shown_se = measure_values(r, meas)
                    vals.append(shown[a])
                    tip = (f"C({m}) = {_num(r[meas]['value'][a], 4)} ± "
                           f"{_num(r[meas]['se'][a], 2)} {u2}" if meas == "compactness"
                           else None)
                    cells.append((shown[a], shown_se[a], tip))
                else:
                    cells.append(None)
            best = (max(vals) if BETTER[meas] == "higher" else min(vals)) if vals else None
            tds = "".join(_measure_td(c, best, len(vals)) for c in cells)
            extra = ""
            if meas == "compactness":
                extra = "".join(
                    f"<td>{_num(models[n][meas]['value'][models[n]['m'].index(m)], 4)}</td>"
                    if meas in models[n] and m in models[n]["m"] else "<td>–</td>"
                    for n in names)
            trs.append(f"<tr><td>{m}</td>{tds}{extra}</tr>")
        if meas == "compactness":
            parts.append(f"<h3>{_esc(LABELS[meas])} (fraction of the total variance), "
                         f"higher is better</h3>")
            parts.append("<table><tr><th>m</th>" + "".join(
                f"<th>{_esc(n)}</th>" for n in names) + "".join(
                f"<th>C(m) {_esc(n)} [{_esc(u2)}]</th>" for n in names) + "</tr>"
                + "".join(trs) + "</table>")
            continue
        parts.append(f"<h3>{_esc(LABELS[meas])} [{_esc(unit)}], lower is better</h3>")
        parts.append("<table><tr><th>m</th>" + "".join(f"<th>{_esc(n)}</th>" for n in names)
                     + "</tr>" + "".join(trs) + "</table>")
    # ---- correspondence, scores, shapes
    parts.append(_correspondence_section(metrics, out, units))
    parts.append(_shapes_section(shapes, units, files.get("parametrizations") or {}, out,
                                 n_shapes=metrics["n_shapes"]))
    # ---- modes and spectrum
    mr = metrics.get("mode_range") or {}
    half = mr.get("sd", 2.0)
    within = mr.get("within_training_scores", True)
    rng_txt = (f"± {half:g} standard deviations, but never beyond the training shapes' "
               f"scores on that mode (their lowest and highest; 'tubecorr evaluate "
               f"--mode-range SD' shows ± SD exactly)" if within else
               f"± {half:g} standard deviations, as asked (--mode-range), also beyond the "
               f"training shapes' scores")
    parts.append(f"<h2 id='modes'>Modes (Fig. 6)</h2><p class='note'>One row per mode: the "
                 f"shape at the low end of the mode's range, the mean and the high end; the "
                 f"range is {rng_txt}. Every panel has the same scale (one scale bar per row), "
                 f"so a change of size shows as one. Colour: the signed normal displacement "
                 f"from the mean [{_esc(units)}] (red outward, blue inward; the mean shows "
                 f"that of +1 sd), with limits symmetric about 0. Modes with less than 0.1 % "
                 f"of the variance are left out.</p>")
    for name, rows in (mr.get("modes") or {}).items():
        if rows:
            parts.append(f"<p class='note'>{_esc(name)}: " + "; ".join(
                f"mode {r['mode']} ({share_text(r['share'])}): shown "
                f"{r['range_sd'][0]:+.2f} .. {r['range_sd'][1]:+.2f} sd, training scores "
                f"{r['training_sd'][0]:+.2f} .. {r['training_sd'][1]:+.2f} sd" for r in rows)
                + "</p>")
    if explorer:
        parts.append("<h3>Explore the nonrigid model</h3><p class='note'>Move a slider to "
                     "add that mode (in standard deviations; each slider spans the range "
                     "above); 'animate' sweeps the first mode through its range; drag the "
                     "picture to rotate it, scroll to zoom. Colour: the signed normal "
                     "displacement from the mean (colour bar).</p>" + explorer)
    for name, png in files.get("modes", {}).items():
        parts.append(f"<h3>{_esc(name)}</h3>" + _img(out / png, f"modes of {name}"))
    parts.append("<h2>Eigenvalue spectrum</h2><p class='note'>Variance per point of each "
                 f"mode [{_esc(u2)}] and the cumulative share (99 % dashed).</p>")
    for name, png in files.get("spectrum", {}).items():
        r = models[name]
        lam = np.asarray(r["variances"])
        cum = np.cumsum(lam) / max(lam.sum(), 1e-300)
        parts.append(f"<h3>{_esc(name)}</h3>" + _img(out / png, f"spectrum of {name}"))
        parts.append(_table(["mode", "eigenvalue", f"variance per point [{u2}]",
                             "cumulative"],
                            [[i + 1, e, v, c] for i, (e, v, c) in
                             enumerate(zip(r["eigenvalues"], lam, cum, strict=False)) if i < 15]))
    if files.get("export"):
        parts.append("<h2>Exported files</h2><ul>" + "".join(
            f"<li>{_esc(p)}</li>" for p in files["export"]) + "</ul>")
    # the statistics section written by 'tubecorr stats' (igl_tubecorr.stats.report)
    section = out / "stats" / "section.html"
    if (out / "stats" / "stats.json").is_file() and section.is_file():
        parts.append(section.read_text(encoding="utf-8"))
    tim = "; ".join(f"{n}: {r['timings']['total']:.1f} s" for n, r in models.items())
    parts.append(f"<p class='note'>Evaluation time: {_esc(tim)}.</p></body></html>")
    return "\n".join(parts)


def _warnings_section(warns):
    """Every warning of the run once, grouped by kind."""
    parts = ["<h2 id='warnings'>Warnings</h2>"]
    if not warns:
        parts.append("<p class='note'>The run recorded no warnings (ends, caps, quality "
                     "control, skipped inputs).</p>")
        return "\n".join(parts)
    heads = {"ends": "Ambiguous ends", "caps": "Caps", "qc": "Quality control",
             "skipped": "Skipped inputs"}
    for kind, head in heads.items():
        ws = [w for w in warns if w.get("kind") == kind]
        if ws:
            parts.append(f"<h3>{head}</h3><ul class='warnlist'>" + "".join(
                f"<li>{_esc(w['text'])}</li>" for w in ws) + "</ul>")
    return "\n".join(parts)


def _correspondence_section(metrics, out, units):
    files = metrics.get("files") or {}
    parts = ["<h2 id='correspondence'>Correspondence</h2>"]
    if files.get("correspondence"):
        n = min(GRID_SHAPES, metrics["n_shapes"])
        parts.append(f"<p class='note'>The corresponded shapes ({n} of "
                     f"{metrics['n_shapes']}), aligned in the model frame, in one view and at "
                     f"one scale, coloured by the common coordinates: one colour per tenth of "
                     f"the length (u<sub>1</sub>), lighter and darker in eighths around "
                     f"(u<sub>0</sub>); grey: caps. The same colour should land on the same "
                     f"anatomy on every shape.</p>")
        parts.append(_img(out / files["correspondence"], "corresponded shapes"))
    if files.get("correspondence_worst"):
        parts.append(f"<h3>Worst-fitting shapes</h3><p class='note'>The shapes with the "
                     f"largest {_esc(files.get('worst_by', 'residual'))} "
                     f"[{_esc(units)}], as above.</p>")
        parts.append(_img(out / files["correspondence_worst"], "worst-fitting shapes"))
    pop = metrics.get("population") or {}
    if files.get("scores"):
        out_txt = (f"Outliers (red): {_esc(', '.join(pop['outliers']))}." if
                   pop.get("outliers") else "No outlier.")
        parts.append(f"<h3 id='scores'>Scores</h3><p class='note'>Each shape's scores on "
                     f"modes 1 and 2 (standard deviations), and its distance to the mean "
                     f"(Mahalanobis over the first {pop.get('k', '?')} modes). A shape is "
                     f"an outlier when the robust z-score (median, MAD) of its distance "
                     f"exceeds {MAHALANOBIS_Z:g} and the distance is beyond the 97.5 % "
                     f"quantile of the chi distribution (dashed line): look for a bad "
                     f"segmentation there. "
                     f"{out_txt}</p>")
        parts.append(_img(out / files["scores"], "score scatter and distance to the mean"))
    return "\n".join(parts)


#: per-shape columns shown by default (when present), after the flags, in this order;
#: the rest is under "details"
_SHAPE_FIRST = ("name", "ends", "residual to mean (RMS)", "distance to mean (sd)")

#: headers of the per-shape columns: (label, unit kind), the unit kind "len" (the
#: run's length unit), "sd" or None
_SHAPE_HEADERS = {
    "name": ("shape", None), "vertices": ("vertices", None), "faces": ("faces", None),
    "ends": ("ends", None), "angle distortion": ("angle distortion (mean, 1 = none)", None),
    "flipped faces": ("flipped faces", None),
    "residual to mean (RMS)": ("residual to mean (RMS)", "len"),
    "distance to mean (sd)": ("distance to mean", "sd"),
    "angle distortion p95": ("angle distortion p95", None),
    "angle distortion max": ("angle distortion max", None),
    "area distortion p95 (|log|)": ("area distortion p95 (|log|)", None),
    "surface fit RMS": ("B-spline fit RMS", "len"), "surface fit max": ("B-spline fit max", "len"),
    "size": ("size (RMS radius)", "len"), "input": ("input file", None),
}


def _header(key, units):
    label, kind = _SHAPE_HEADERS.get(key, (key.replace("_", " ").replace(".", ": "), None))
    if key.startswith(("R(", "G(")):
        label, kind = (f"{'reconstruction' if key[0] == 'R' else 'generalization'} "
                       f"{key}"), "len"
    if key.startswith("score"):
        kind = None
    unit = {"len": units, "sd": "sd"}.get(kind)
    return f"{label} [{unit}]" if unit else label


def _cell(v):
    if isinstance(v, bool):
        return "Yes" if v else "No"
    return _fmt(v, 4)


def _shapes_section(shapes, units, thumbs, out, *, n_shapes=None):
    parts = ["<h2 id='shapes'>Shapes</h2>"]
    if not shapes:
        parts.append("<p class='note'>No per-shape records.</p>")
        return "\n".join(parts)
    first = [k for k in _SHAPE_FIRST if any(k in r for r in shapes)]
    first += [k for k in shapes[0] if k.startswith(("G(", "R("))]
    rest = []
    for r in shapes:
        for k in r:
            if k not in first and k not in rest and k not in ("flags", "skipped") and \
                    not k.startswith("_"):
                rest.append(k)
    parts.append(f"<p class='note'>One row per shape, the flags first. Ends: whether the "
                 f"rigid stage swapped the shape's ends (u<sub>1</sub> = 0 moved to the other "
                 f"opening). Residual to mean: RMS distance of the corresponded shape to the "
                 f"model's mean; distance to mean: Mahalanobis, in standard deviations (see "
                 f"<a href='#scores'>Scores</a>); R(m), G(m): its reconstruction and "
                 f"generalization errors (lower is better). A shape is flagged as an outlier "
                 f"beyond {OUTLIER_Z:g} robust standard deviations (median, MAD) of its "
                 f"residual or G, or {MAHALANOBIS_Z:g} of its distance to the mean. "
                 f"'Show all columns' adds the QC figures the run recorded.</p>")

    def table(keys, cls=""):
        head = "<th class='flags'>flags</th>" + "".join(
            f"<th>{_esc(_header(k, units))}</th>" for k in keys)
        trs = []
        for r in shapes:
            bad = any(f.startswith(("outlier", "skipped")) for f in r.get("flags", []))
            fl = "; ".join(r.get("flags", [])) or "–"
            tds = "".join(f"<td{' class=name' if k == 'name' else ''}>{_cell(r.get(k))}</td>"
                          for k in keys)
            trs.append(f"<tr{' class=bad' if bad else ''}><td class='l flags'>{_esc(fl)}</td>"
                       f"{tds}</tr>")
        return (f"<div class='wide'><table class='shapes{cls}'><tr>{head}</tr>"
                f"{''.join(trs)}</table></div>")

    parts.append(table(first))
    if rest:
        parts.append(f"<details><summary>Show all columns ({len(first) + len(rest) + 1})"
                     f"</summary>{table(first + rest, ' all')}</details>")
    if thumbs:
        total = n_shapes if n_shapes is not None else len(shapes)
        parts.append(f"<h3>Correspondence on each input mesh</h3><p class='note'>{len(thumbs)} "
                     f"of {total} shapes shown (the flagged shapes first): each input mesh as "
                     f"the pipeline used it, with the iso-lines of its <b>optimized</b> common "
                     f"coordinates (the correspondence after the nonrigid stage): "
                     f"iso-u<sub>0</sub> (blue, around) and iso-u<sub>1</sub> (red, along), "
                     f"as Fig. 2.</p><div class='thumbs'>")
        for name, rel in thumbs.items():
            parts.append(f"<figure>{_img(out / rel, f'correspondence of {name}')}"
                         f"<figcaption>{_esc(name)}</figcaption></figure>")
        parts.append("</div>")
    return "\n".join(parts)
