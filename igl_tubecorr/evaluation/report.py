"""Evaluate a result folder and write ``metrics.json``, the PNGs and ``report.html``.

The report is one self-contained HTML file: images are embedded as base64
``data:`` URIs and there is no external JavaScript or CSS, so it opens
offline and can be mailed as is.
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
from igl_tubecorr.errors import TubecorrError
from igl_tubecorr.evaluation.export import export_model
from igl_tubecorr.evaluation.folder import (
    as_extra_model,
    find_rigid,
    ideal_correspondence,
    ideal_points,
    load_result,
    to_model_frame,
)
from igl_tubecorr.evaluation.measures import MEASURES, evaluate_correspondence
from igl_tubecorr.evaluation.plots import plot_measures, plot_modes, plot_spectrum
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
                    n_points=2000, export=True, mode_pictures=3, progress=False, **options):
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
              progress=progress, **options)
    inputs = {"nonrigid": (X, to_model_frame(res["meshes"], poses))}
    if rigid is None:
        rigid = find_rigid(out)
    if rigid is not None:
        Xr, Pr = as_extra_model(rigid, ns, nt)
        inputs["rigid"] = (Xr, to_model_frame(res["meshes"], Pr))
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
        inputs["ideal"] = ideal_correspondence(P, res["meshes"], reference=X.mean(axis=0))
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
    plot_measures(models, out / files["measures"], title=out.name)
    spectrum_png = {}
    modes_png = {}
    for name, (Xm, _) in inputs.items():
        sm = ShapeModel(faces=faces).fit(Xm)
        modes_png[name] = f"modes_{name}.png"
        plot_modes(sm.mean_, sm.modes_, sm.eigenvalues_, faces, out / modes_png[name],
                   n_modes=mode_pictures,
                   title=f"{name} correspondence: first modes (±3 sd)")
        spectrum_png[name] = f"spectrum_{name}.png"
        plot_spectrum(sm.variances_, out / spectrum_png[name], title=f"{name}: mode variances")
    files["modes"] = modes_png
    files["spectrum"] = spectrum_png
    if export:
        model = ShapeModel(faces=faces).fit(X)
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
        "mdl": mdl_per_stage(res["info"]),
        "models": models,
        "files": files,
        "elapsed": time.perf_counter() - t0,
    }
    write_json(out / "metrics.json", metrics)
    write_text(out / "report.html", render_html(metrics, out))
    log.info("report written to %s in %.1f s", out / "report.html", metrics["elapsed"])
    return metrics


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


def write_report(out_dir, *, progress=False, **kwargs):
    """Evaluate ``out_dir`` and write its ``report.html``; return the report's path."""
    evaluate_folder(out_dir, progress=progress, **kwargs)
    return Path(out_dir) / "report.html"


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
body{font-family:system-ui,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1100px;
color:#222;line-height:1.4;padding:0 1em}
h1{font-size:1.6em}h2{font-size:1.25em;border-bottom:1px solid #ccc;padding-bottom:.2em;
margin-top:1.6em}table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}th{background:#f3f3f3}
td:first-child,th:first-child{text-align:left}img{max-width:100%;height:auto;border:1px solid #eee}
.note{color:#555;font-size:.9em}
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


def render_html(metrics, out_dir):
    """The report's HTML text (images read from ``out_dir`` and embedded)."""
    out = Path(out_dir)
    models = metrics["models"]
    files = metrics["files"]
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>tubecorr report: {html.escape(out.name)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>Shape model report: {html.escape(out.name)}</h1>",
        f"<p>{metrics['n_shapes']} shapes, {metrics['n_points']} corresponded points on the "
        f"common triangulation; created {html.escape(metrics['created'])}.</p>",
        "<h2>Description length per stage</h2>",
    ]
    mdl = metrics.get("mdl") or []
    if mdl:
        keys = ["stage"] + sorted({k for r in mdl for k in r if k != "stage"},
                                  key=lambda k: (k != "mdl", k))
        parts.append(_table(keys, [[r.get(k) for k in keys] for r in mdl]))
    else:
        parts.append("<p class='note'>correspondence.json has no MDL per stage.</p>")
    rows = []
    for name, r in models.items():
        rows.append([name, r["n_modes"], r["modes_99"], r["total_variance"],
                     r.get("mdl_template")])
    parts.append("<p class='note'>Per evaluated correspondence (the MDL column is eq. 15 on "
                 "the common triangulation's vertices with the run's λ<sub>c</sub>; "
                 "compare it between rows, not with the optimizer's values, which use "
                 "its landmark set):</p>")
    parts.append(_table(["correspondence", "modes", "modes for 99%", "total variance",
                         "MDL (template points)"], rows))
    parts += [
        "<h2>Model quality against the number of modes (eqs. 37–40)</h2>",
        _img(out / files["measures"], "compactness, reconstruction, generalization, "
             "specificity against the number of modes"),
        "<p class='note'>Error bars: standard errors. Reconstruction and generalization: mean "
        "distance from the input mesh to the fitted model surface; specificity: mean "
        "distance from a random model sample to the nearest input mesh (rigidly fitted). "
        "Distances are to the original input meshes, never to landmarks.</p>",
    ]
    for name, r in models.items():
        header = ["m"] + [f"{mm} ± se" for mm in ("C", "R", "G", "S")]
        trs = []
        for a, m in enumerate(r["m"]):
            row = [m]
            for mm in MEASURES:
                if mm in r:
                    row.append(f"{r[mm]['value'][a]:.4g} ± {r[mm]['se'][a]:.2g}")
                else:
                    row.append("–")
            trs.append(row)
        parts.append(f"<h3>{html.escape(name)}</h3>")
        parts.append(_table(header, trs))
    parts.append("<h2>Modes (Fig. 6)</h2><p class='note'>Mean and mean ± 3√λ<sub>i</sub> "
                 "along the first modes, coloured by the Frobenius norm of the model's "
                 "per-point covariance (local variability).</p>")
    for name, png in files.get("modes", {}).items():
        parts.append(f"<h3>{html.escape(name)}</h3>" + _img(out / png, f"modes of {name}"))
    parts.append("<h2>Eigenvalue spectrum</h2>")
    for name, png in files.get("spectrum", {}).items():
        r = models[name]
        lam = np.asarray(r["variances"])
        cum = np.cumsum(lam) / max(lam.sum(), 1e-300)
        parts.append(f"<h3>{html.escape(name)}</h3>" + _img(out / png, f"spectrum of {name}"))
        parts.append(_table(["mode", "eigenvalue", "variance per point", "cumulative"],
                            [[i + 1, e, v, c] for i, (e, v, c) in
                             enumerate(zip(r["eigenvalues"], lam, cum, strict=False)) if i < 15]))
    if files.get("export"):
        parts.append("<h2>Exported files</h2><ul>" + "".join(
            f"<li>{html.escape(p)}</li>" for p in files["export"]) + "</ul>")
    tim = "; ".join(f"{n}: {r['timings']['total']:.1f} s" for n, r in models.items())
    parts.append(f"<p class='note'>Evaluation time: {html.escape(tim)}.</p></body></html>")
    return "\n".join(parts)
