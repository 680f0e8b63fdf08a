"""Pictures of the statistics and the "Statistics" section of ``report.html``.

The pictures are PNG bytes (matplotlib, Agg) drawn with the report's own mesh
renderer (:mod:`igl_tubecorr.evaluation.plots`: principal frame, two
orthographic views); :func:`section_html` embeds them as base64 ``data:``
URIs, as the report does, so the fragment is self-contained. The fragment is
enclosed in :data:`BEGIN` / :data:`END` comments: ``tubecorr stats`` replaces
the part between them in an existing ``report.html``, and ``tubecorr
evaluate`` includes ``stats/section.html`` when it writes the report.
"""

from __future__ import annotations

import base64
import html
import io

import numpy as np

from igl_tubecorr._geometry import principal_frame
from igl_tubecorr.evaluation.plots import VIEWS, draw_projected, pyplot

__all__ = ["difference_png", "lda_png", "covariate_png", "section_html", "splice", "BEGIN",
           "END"]

BEGIN = "<!-- tubecorr stats: begin -->"
END = "<!-- tubecorr stats: end -->"


def _png(fig, dpi=100):
    plt = pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _panel(ax, W, faces, values, norm, cmap, axes, half, mid):
    draw_projected(ax, W, faces, values, norm, cmap, axes)
    h, v, _ = axes
    ax.set_xlim(mid[h] - half[0], mid[h] + half[0])
    ax.set_ylim(mid[v] - half[1], mid[v] + half[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    for sp in ax.spines.values():
        sp.set_visible(False)


def _shapes_figure(rows, faces, values, norm, cmap, label, *, extra=None, width=11.0):
    """Rows ``(title, V (n, 3), values (n,))`` in the principal frame of the first shape,
    two views each, one colour bar; ``extra`` a function drawing into one more axes."""
    plt = pyplot()
    from matplotlib import cm

    c, E, _ = principal_frame(rows[0][1])
    R = E.T
    Ws = [(V - c) @ R.T for _, V, _ in rows]
    lo = np.min([W.min(axis=0) for W in Ws], axis=0)
    hi = np.max([W.max(axis=0) for W in Ws], axis=0)
    mid, ext = 0.5 * (lo + hi), 0.52 * (hi - lo) * 1.04
    n = len(rows) + (1 if extra else 0)
    row_h = float(np.clip((width - 1) / 2 * max(ext[1], ext[2]) / max(ext[0], 1e-12), 0.8,
                          3.0)) + 0.35
    fig = plt.figure(figsize=(width, row_h * n + 0.4))
    gs = fig.add_gridspec(n, 3, width_ratios=[1, 1, 0.04], wspace=0.05, hspace=0.35)
    for r, ((title, _, vals), W) in enumerate(zip(rows, Ws, strict=True)):
        for col, (view, axes) in enumerate(VIEWS):
            ax = fig.add_subplot(gs[r, col])
            h, v, _ = axes
            half = (ext[h], max(ext[v], 1e-12))
            _panel(ax, W, faces, vals, norm, cmap, axes, half, mid)
            if col == 0:
                ax.set_title(title, fontsize=9, loc="left")
            ax.set_title(f"{view} view", fontsize=8, loc="right", color="0.4")
    sm = cm.ScalarMappable(norm=norm, cmap=cmap)
    sm.set_array([])
    fig.colorbar(sm, cax=fig.add_subplot(gs[: len(rows), 2]), label=label)
    if extra:
        extra(fig.add_subplot(gs[len(rows), :2]))
    return _png(fig)


def _diverging(values):
    from matplotlib import colors

    plt = pyplot()
    m = float(np.nanmax(np.abs(values))) if np.any(np.isfinite(values)) else 1.0
    cmap = plt.get_cmap("RdBu_r").with_extremes(bad="0.82")
    return colors.TwoSlopeNorm(vcenter=0.0, vmin=-max(m, 1e-12), vmax=max(m, 1e-12)), cmap


def difference_png(mean, faces, fields, *, a, b, units, correction, alpha):
    """The mean coloured by the signed normal difference (grey where not significant),
    and the significant region."""
    from matplotlib import colors

    sig = fields["significant"] > 0
    nd = fields["normal_difference"]
    masked = np.where(sig, nd, np.nan)
    norm, cmap = _diverging(nd)
    rows = [(f"{b} − {a}, normal difference where significant", mean, masked),
            ("all points (unmasked)", mean, nd)]
    png1 = _shapes_figure(rows, faces, None, norm, cmap,
                          f"signed normal difference [{units}] (+: {b} outward)")
    region = colors.ListedColormap(["0.82", "#c0392b"])
    png2 = _shapes_figure([(f"significant region ({correction}, α = {alpha:g}): "
                            f"{int(sig.sum())} of {len(sig)} points", mean,
                            sig.astype(np.float64))], faces, None,
                          colors.BoundaryNorm([-0.5, 0.5, 1.5], 2), region,
                          "grey: not significant, red: significant")
    return png1, png2


def lda_png(mean, faces, lda, normals, *, units):
    """The LDA shape change (mean -+ 2 sd along the discriminant) and the discriminant
    scores of the shapes per group."""
    rows = [("mean − 2 sd", lda["minus"], np.einsum("ij,ij->i", lda["minus"] - mean, normals)),
            ("mean", mean, np.zeros(len(mean))),
            ("mean + 2 sd", lda["plus"], np.einsum("ij,ij->i", lda["plus"] - mean, normals))]
    norm, cmap = _diverging(np.concatenate([rows[0][2], rows[2][2]]))
    groups, labels, z = lda["groups"], np.asarray(lda["labels"]), lda["scores"]

    def scatter(ax):
        rng = np.random.default_rng(0)
        for j, g in enumerate(groups):
            s = z[labels == g]
            if z.shape[1] >= 2:
                ax.scatter(s[:, 0], s[:, 1], label=f"{g} ({len(s)})", s=22)
            else:
                ax.scatter(s[:, 0], j + rng.uniform(-0.15, 0.15, len(s)),
                           label=f"{g} ({len(s)})", s=22)
        ax.set_xlabel("first discriminant score (PCA coefficients along the LDA direction)")
        if z.shape[1] >= 2:
            ax.set_ylabel("second discriminant score")
        else:
            ax.set_yticks(range(len(groups)))
            ax.set_yticklabels(groups)
        ax.legend(fontsize=8, loc="best")
        ax.set_title("discriminant scores per group", fontsize=9)

    return _shapes_figure(rows, faces, None, norm, cmap,
                          f"normal displacement from the mean [{units}]", extra=scatter)


def covariate_png(mean, faces, cov, *, units):
    """Predicted shapes at the covariate's low and high quantiles, coloured by the
    normal displacement from the mean, and the mean coloured by the normal slope
    where significant."""
    s = cov["summary"]
    name = s["covariate"]
    q = list(s["quantiles"].items())
    n = cov["normals"]
    lo = np.einsum("ij,ij->i", cov["low"] - mean, n)
    hi = np.einsum("ij,ij->i", cov["high"] - mean, n)
    norm, cmap = _diverging(np.concatenate([lo, hi]))
    png1 = _shapes_figure([(f"{name} = {q[0][1]:.4g} ({q[0][0]})", cov["low"], lo),
                           (f"{name} = {q[1][1]:.4g} ({q[1][0]})", cov["high"], hi)],
                          faces, None, norm, cmap,
                          f"normal displacement from the mean [{units}]")
    f = cov["fields"]
    norm2, cmap2 = _diverging(f["normal_slope"])
    png2 = _shapes_figure([("normal slope where significant", mean,
                            np.where(f["significant"] > 0, f["normal_slope"], np.nan))],
                          faces, None, norm2, cmap2,
                          f"signed normal slope [{units} per unit of {name}]")
    return png1, png2


def _img(png, alt):
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _e(x):
    return html.escape(str(x))


def _g(x, d=3):
    return "–" if x is None else f"{x:.{d}g}" if isinstance(x, float) else _e(x)


def section_html(stats, images):
    """The report's "Statistics" section: ``stats`` the content of ``stats.json``,
    ``images`` ``{key: PNG bytes}`` as :func:`igl_tubecorr.stats.output.write_stats`
    names them."""
    parts = [BEGIN, "<h2 id='statistics'>Statistics</h2>"]
    g = stats.get("groups")
    if g:
        gl = g["global"]
        counts = ", ".join(f"{_e(k)}: {v}" for k, v in g["groups"].items())
        parts.append(
            f"<p>Tested {_e(g['tested'])}, on {g['n_shapes']} shapes ({counts}). Pose: "
            f"{_e(g['pose'])}. {g['n_permutations']} seeded permutations (seed {g['seed']}); "
            f"per-point correction: <b>{_e(g['correction_name'])}</b>, α = {g['alpha']:g}.</p>")
        for w in g.get("warnings", []):
            parts.append(f"<p class='warn'>⚠ {_e(w)}</p>")
        parts.append(
            "<table><tr><th>test</th><th>statistic</th><th>p-value</th><th>modes</th>"
            "<th>variance held</th></tr>"
            f"<tr><td class='l'>{_e(gl['test'])}</td><td>{_g(gl['value'], 4)}</td>"
            f"<td><b>{_g(gl['p'])}</b></td><td>{gl['n_modes']} ({_e(gl['modes_rule'])})</td>"
            f"<td>{gl['variance_fraction']:.1%}</td></tr></table>")
        L = g["lda"]
        parts.append(f"<p>LDA on the {L['n_modes']} scores: leave-one-out accuracy "
                     f"<b>{L['accuracy_loo']:.1%}</b> ({L['n_correct_loo']} of "
                     f"{g['n_shapes']}; chance {L['chance']:.1%}).</p>")
        rows = "".join(
            f"<tr><td class='l'>{_e(p['b'])} − {_e(p['a'])}</td><td>{p['n_a']} / {p['n_b']}"
            f"</td><td>{p['n_significant']} of {p['n_points']} ({p['fraction_significant']:.1%})"
            f"</td><td>{_g(p['max_difference_norm'])}</td><td>{_g(p['min_p_corrected'])}</td>"
            f"</tr>" for p in g["per_point"]["pairs"])
        parts.append("<h3>Where the groups differ</h3><p class='note'>Per point: "
                     f"{_e(g['per_point']['test'])}. Colour: the difference of the group means "
                     f"along the mean's outward normal [{_e(g['units'])}], grey where the "
                     f"corrected p-value is not below α.</p>"
                     "<table><tr><th>difference</th><th>n</th><th>significant points</th>"
                     f"<th>largest |difference| [{_e(g['units'])}]</th>"
                     "<th>smallest corrected p</th></tr>" + rows + "</table>")
        for key in sorted(k for k in images if k.startswith("pair")):
            parts.append(_img(images[key], key))
        if "lda" in images:
            parts.append("<h3>Discriminant shape change</h3><p class='note'>The mean moved "
                         "∓2 standard deviations of the first discriminant score along the "
                         "LDA direction (+: towards the last group), coloured by the normal "
                         "displacement from the mean; below, each shape's discriminant "
                         "score.</p>" + _img(images["lda"], "LDA shape change"))
    for c in stats.get("covariates", []):
        gl, pp = c["global"], c["per_point"]
        name = c["covariate"]
        parts.append(
            f"<h3>Covariate {_e(name)}</h3><p>Tested {_e(c['tested'])}, on {c['n_shapes']} "
            f"shapes ({_e(name)} from {c['covariate_range'][0]:.4g} to "
            f"{c['covariate_range'][1]:.4g}). {_e(gl['test'])}: T² = {_g(gl['value'], 4)}, "
            f"R² = {gl['r2']:.3f}, <b>p = {_g(gl['p'])}</b> ({gl['n_modes']} modes, "
            f"{c['n_permutations']} permutations). Per point ({_e(c['correction_name'])}, "
            f"α = {c['alpha']:g}): {pp['n_significant']} of {pp['n_points']} points "
            f"significant; normal slope from {_g(pp['min_normal_slope'])} to "
            f"{_g(pp['max_normal_slope'])} {_e(pp['slope_units'])}.</p>")
        for w in c.get("warnings", []):
            parts.append(f"<p class='warn'>⚠ {_e(w)}</p>")
        for key in sorted(k for k in images if k.startswith(f"covariate:{name}:")):
            parts.append(_img(images[key], key))
    parts.append(END)
    return "\n".join(parts)


def splice(report_text, fragment):
    """``report_text`` with its statistics section replaced by ``fragment`` (or added
    before ``</body>``)."""
    i, j = report_text.find(BEGIN), report_text.find(END)
    if i >= 0 and j > i:
        return report_text[:i] + fragment + report_text[j + len(END):]
    k = report_text.rfind("</body>")
    if k < 0:
        return report_text + fragment
    return report_text[:k] + fragment + "\n" + report_text[k:]
