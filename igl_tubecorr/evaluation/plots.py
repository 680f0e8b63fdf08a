"""Pictures of the evaluation (matplotlib, Agg backend, written atomically).

- :func:`plot_measures`: the four measures against the number of modes, with
  standard-error bars, several correspondences in one figure (Figs. 7–8).
- :func:`plot_modes`: one row per mode (Fig. 6): ``mean + s sqrt(lambda_i) phi_i``
  at the low end, the mean and the high end of the mode's range (+-2 sd, within
  the training scores, :func:`mode_range`), one scale for every panel, coloured
  by the signed normal displacement of the mode (:func:`normal_displacement`).
- :func:`plot_correspondence`: corresponded shapes in a grid, one view and one
  scale, coloured by the common coordinates (:func:`coordinate_colors`).
- :func:`plot_scores`: the shapes' scores on modes 1 and 2, named, outliers
  marked, and each shape's distance to the mean.
- :func:`plot_spectrum`: the eigenvalue spectrum and cumulative variance.

Two per-point summaries of a model, under distinct names: :func:`point_sd`
(the local variability: each point's standard deviation, a length) and
:func:`covariance_norm` (the Frobenius norm of each point's 3x3 covariance, a
squared length).
"""

from __future__ import annotations

import textwrap

import numpy as np

from igl_tubecorr._geometry import principal_frame
from igl_tubecorr._io import atomic_path
from igl_tubecorr.evaluation.measures import MEASURES

#: colours of Fig. 7: ideal green, rigid red, nonrigid black
COLORS = {"ideal": "tab:green", "rigid": "tab:red", "nonrigid": "black"}

#: what each measure is; compactness is shown as the cumulative fraction of the
#: variance the first m modes explain (higher is better), the others as lengths
#: (lower is better)
LABELS = {
    "compactness": "compactness: variance explained by m modes",
    "reconstruction": "reconstruction R(m)",
    "generalization": "generalization G(m)",
    "specificity": "specificity S(m)",
}

#: the power of the length unit each measure carries (C is a variance)
UNIT_POWER = {"compactness": 2, "reconstruction": 1, "generalization": 1, "specificity": 1}

#: which way is better for each measure as shown (compactness as a fraction explained)
BETTER = {"compactness": "higher", "reconstruction": "lower", "generalization": "lower",
          "specificity": "lower"}

#: modes holding less than this fraction of the total variance get no picture and no
#: slider (a rank-deficient population's numerically zero modes)
MIN_MODE_SHARE = 1e-3

#: the default half-range of the mode pictures and sliders, in standard deviations
MODE_SD = 2.0


def unit_label(units, power=1):
    """``"mm"``, ``"mm²"``, ``"mesh units"`` or ``"(mesh units)²"``."""
    units = str(units or "mesh units")
    if power == 1:
        return units
    return f"{units}²" if " " not in units else f"({units})²"


def measure_label(measure, units=None):
    """Axis label of a measure with its unit and direction, e.g.
    ``"generalization G(m) [mm], lower is better"``."""
    if measure == "compactness":
        return f"{LABELS[measure]}\n(fraction of the total), higher is better"
    return (f"{LABELS[measure]} [{unit_label(units, UNIT_POWER[measure])}]\n"
            f"lower is better")


def measure_values(result, measure):
    """``(values, se)`` of ``measure`` as shown: compactness as the cumulative fraction
    of the model's total variance ``C(m) / sum(lambda)``, the others as they are."""
    v = np.asarray(result[measure]["value"], dtype=np.float64)
    se = np.asarray(result[measure]["se"], dtype=np.float64)
    if measure == "compactness":
        total = float(result.get("total_variance") or np.sum(result.get("variances", [])))
        if total > 0:
            return v / total, se / total
    return v, se


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (imported on first use: about 0.3 s)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path, dpi):
    plt = pyplot()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", bbox_inches="tight")
    plt.close(fig)
    return path


def plot_measures(results, path, *, title=None, dpi=110, only_99=False, units=None):
    """The four measures against ``m`` with error bars, one curve per model.

    Parameters
    ----------
    results : dict name -> metrics
        Each value as returned by
        :func:`~igl_tubecorr.evaluation.evaluate_correspondence`; names
        ``ideal``, ``rigid``, ``nonrigid`` get the paper's colours.
    path : str or Path
        PNG written atomically.
    only_99 : bool, default=False
        Plot only ``m`` up to the modes for 99 % of the variance (as Fig. 7);
        by default the full model's point is included too.
    units : str, optional
        Length unit of the meshes (default "mesh units").
    """
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    for ax, measure in zip(axes.ravel(), MEASURES, strict=False):
        for name, res in results.items():
            if measure not in res:
                continue
            m = np.asarray(res["m"])
            v, se = measure_values(res, measure)
            if only_99:
                keep = m <= max(1, res.get("modes_99", m.max()))
                m, v, se = m[keep], v[keep], se[keep]
            ax.errorbar(m, v, yerr=se, marker="o", ms=3.5, capsize=3, lw=1.3,
                        color=COLORS.get(name), label=name)
        ax.set_xlabel("number of modes m")
        ax.set_ylabel(measure_label(measure, units))
        ax.grid(alpha=0.3)
        ax.xaxis.get_major_locator().set_params(integer=True)
    axes[0, 0].legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path, dpi)


def covariance_norm(modes, eigenvalues, *, mode=None):
    """Frobenius norm of the per-landmark covariance, ``(n_t,)``.

    ``Sigma_k = sum_i lambda_i phi_ik phi_ik^T`` (``phi_ik`` the 3-vector of
    mode ``i`` at landmark ``k``, ``lambda_i`` the coefficient variance); for
    one ``mode`` only its term, whose Frobenius norm is ``lambda_i
    |phi_ik|^2``.
    """
    modes = np.asarray(modes, dtype=np.float64)
    lam = np.asarray(eigenvalues, dtype=np.float64)
    if mode is not None:
        return lam[mode] * np.sum(modes[mode] ** 2, axis=1)
    S = np.einsum("i,ika,ikb->kab", lam, modes, modes)
    return np.sqrt(np.sum(S * S, axis=(1, 2)))


def point_sd(modes, eigenvalues):
    """Standard deviation of each corresponded point over the model, ``(n_t,)``.

    ``sqrt(trace Sigma_k) = sqrt(sum_i lambda_i |phi_ik|^2)``: the RMS
    displacement of point ``k`` about its mean position, in the meshes' length
    unit (the colour of the mode pictures).
    """
    modes = np.asarray(modes, dtype=np.float64)
    lam = np.asarray(eigenvalues, dtype=np.float64)
    if len(lam) == 0:
        return np.zeros(modes.shape[1] if modes.ndim == 3 else 0)
    return np.sqrt(np.einsum("i,ik->k", lam, np.sum(modes ** 2, axis=2)))


#: the two views of the mode pictures: (horizontal, vertical, depth) axes of the
#: principal frame; both have the long axis horizontal
VIEWS = (("front", (0, 1, 2)), ("side", (0, 2, 1)))


def draw_projected(ax, W, F, values, norm, cmap, axes):
    """An orthographic picture of the surface ``W`` (principal frame) on a 2D axes,
    coloured by the per-vertex ``values`` through ``cmap(norm(.))`` (the face means)
    (:func:`_draw_faces`)."""
    _draw_faces(ax, W, F, cmap(norm(np.asarray(values)[F].mean(axis=1))), axes)


def _draw_faces(ax, W, F, face_rgba, axes):
    """An orthographic picture of the surface ``W`` (principal frame) on a 2D axes,
    faces ``face_rgba (n_f, 4)`` sorted back to front (painter's algorithm), shaded by
    their normals."""
    h, v, d = axes
    tri = W[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = np.zeros(3)
    light[d], light[v], light[h] = 0.85, 0.45, -0.25
    light /= np.linalg.norm(light)
    shade = 0.4 + 0.6 * np.abs(n @ light)
    rgba = np.array(face_rgba, dtype=np.float64, copy=True)
    rgba[:, :3] *= shade[:, None]
    order = np.argsort(tri[:, :, d].mean(axis=1), kind="stable")  # far first
    _add_flat_triangles(ax, tri[order][:, :, [h, v]], rgba[order])


def _add_flat_triangles(ax, tri2d, rgba):
    """Draw the triangles ``tri2d (n, 3, 2)`` in this order (the last on top), each in one
    colour ``rgba (n, 4)``.

    One ``TriMesh`` (Agg's Gouraud triangles, each with its own three corners of
    one colour) rather than a ``PolyCollection``, which makes a Path per
    triangle: half the drawing time at the same look. The axis limits are the
    caller's (no data limits from every triangle).
    """
    from matplotlib.collections import TriMesh
    from matplotlib.tri import Triangulation

    xy = np.ascontiguousarray(np.asarray(tri2d, dtype=np.float64).reshape(-1, 2))
    if len(xy) == 0:
        return
    mesh = TriMesh(Triangulation(xy[:, 0], xy[:, 1], np.arange(len(xy)).reshape(-1, 3)))
    mesh.set_facecolor(np.repeat(np.asarray(rgba, dtype=np.float64), 3, axis=0))
    ax.add_collection(mesh, autolim=False)


def _bare(ax):
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    for sp in ax.spines.values():
        sp.set_visible(False)


def _common_limits(shapes, axes, aspect):
    """One ``(xlim, ylim)`` holding every shape of ``shapes`` (principal frame) in the
    view ``axes``, with the panel's height/width ``aspect``: one scale for all panels."""
    h, v, _ = axes
    P = np.concatenate([np.asarray(W)[:, [h, v]] for W in shapes])
    lo, hi = P.min(axis=0), P.max(axis=0)
    mid = 0.5 * (lo + hi)
    half = 0.5 * max(float(hi[0] - lo[0]), float(hi[1] - lo[1]) / aspect) * 1.04
    half = max(half, 1e-12)
    return (mid[0] - half, mid[0] + half), (mid[1] - half * aspect, mid[1] + half * aspect)


def _nice_length(x):
    """The largest of 1, 2, 5 x 10^k not above ``x``."""
    if not x > 0:
        return 0.0
    e = 10.0 ** np.floor(np.log10(x))
    return float(max(f for f in (1.0, 2.0, 5.0) if f * e <= x * (1 + 1e-12)) * e)


def _scale_bar(ax, x0, y0, span, units):
    """A labelled bar of a round length (about a fifth of the panel) at its lower left."""
    L = _nice_length(0.2 * span)
    if L <= 0:
        return
    x, y = x0 + 0.02 * span, y0 + 0.02 * span
    ax.plot([x, x + L], [y, y], color="k", lw=2, solid_capstyle="butt")
    ax.text(x + 0.5 * L, y + 0.012 * span, f"{L:g} {unit_label(units)}", ha="center",
            va="bottom", fontsize=7)


def vertex_normals(V, F):
    """Unit area-weighted vertex normals ``(n, 3)`` of a triangle mesh."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N = np.zeros_like(V)
    for k in range(3):
        np.add.at(N, F[:, k], fn)
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)


def normal_displacement(mean, modes, eigenvalues, faces):
    """Signed normal displacement of each mode at one standard deviation, ``(k, n_t)``.

    ``d_ik = sqrt(lambda_i) phi_ik . n_k`` with ``n_k`` the mean's outward vertex
    normal: positive where ``+1 sd`` of mode ``i`` moves the surface outward, in
    the meshes' length unit.
    """
    mean = np.asarray(mean, dtype=np.float64)
    modes = np.asarray(modes, dtype=np.float64).reshape(-1, len(mean), 3)
    lam = np.maximum(np.asarray(eigenvalues, dtype=np.float64), 0.0)
    N = vertex_normals(mean, faces)
    return np.sqrt(lam)[:, None] * np.einsum("ika,ka->ik", modes, N)


def live_modes(eigenvalues, *, min_share=MIN_MODE_SHARE):
    """Indices of the modes holding at least ``min_share`` of the total variance."""
    lam = np.asarray(eigenvalues, dtype=np.float64)
    total = float(lam.sum())
    if not total > 0:
        return []
    return [i for i in range(len(lam)) if lam[i] >= min_share * total]


def mode_range(scores_sd, *, sd=MODE_SD, clip=True):
    """The range ``(low, high)`` in standard deviations of one mode's pictures and slider.

    ``-sd .. +sd``; with ``clip`` (the default) never beyond the training shapes'
    scores on that mode (their minimum and maximum, ``scores_sd (n_s,)`` in
    standard deviations), so that the pictures stay within the data. Without
    scores, or ``clip=False``: ``(-sd, sd)``.
    """
    sd = float(sd)
    z = np.asarray(scores_sd if scores_sd is not None else [], dtype=np.float64)
    if not clip or z.size == 0:
        return -sd, sd
    return max(-sd, float(z.min())), min(sd, float(z.max()))


def share_text(x):
    """A fraction of the variance as a percentage: ``"82%"``, ``"0.4%"``."""
    return f"{100 * x:.0f}%" if x >= 0.01 else f"{100 * x:.1f}%"


def _sd_text(s):
    return "mean" if s == 0 else f"{s:+.2f} sd".replace("-", "−").replace(".00 sd", " sd")


def plot_modes(mean, modes, eigenvalues, faces, path, *, scores=None, n_modes=3,
               sd=MODE_SD, clip=True, dpi=100, title=None, units=None, width=11.0):
    """Mode pictures (as the paper's Fig. 6): one row per mode, one scale for all.

    Row ``i`` shows ``mean + s sqrt(lambda_i) phi_i`` at the low end of the mode's
    range, the mean and the high end (:func:`mode_range`: ``+-sd`` standard
    deviations, never beyond the training shapes' scores when ``clip``), in one
    orthographic view along the mean's thinnest principal axis (long axis
    across). Every panel of the figure has the same axis limits, so a change
    of size shows as one, with one scale bar per row. Colour: the signed normal
    displacement of the panel from the mean (:func:`normal_displacement`; the
    mean shows that of ``+1 sd``), a diverging map with limits symmetric about 0
    and a colour bar per row, red outward, blue inward. Modes holding less than
    :data:`MIN_MODE_SHARE` of the variance are left out.

    Parameters
    ----------
    mean : (n_t, 3)
    modes : (k, n_t, 3)
    eigenvalues : (k,) coefficient variances
    faces : (n_f, 3) the common triangulation
    path : PNG written atomically
    scores : (n_s, k), optional
        The training shapes' scores in standard deviations (the range's limits).
    n_modes : int, default=3
    sd : float, default=2
        Half-range in standard deviations.
    clip : bool, default=True
        Keep the range within the training scores.
    units : str, optional
        Length unit of the colour bars and scale bars (default "mesh units").
    width : float, default=11
        Figure width in inches.

    Returns
    -------
    Path
    """
    plt = pyplot()
    from matplotlib import cm, colors

    mean = np.asarray(mean, dtype=np.float64)
    modes = np.asarray(modes, dtype=np.float64).reshape(-1, len(mean), 3)
    lam = np.asarray(eigenvalues, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    live = live_modes(lam)[: max(0, int(n_modes))]
    c, E, _ = principal_frame(mean)
    R = E.T
    D = normal_displacement(mean, modes[live], lam[live], faces) if live else np.zeros((0, 0))
    total = max(float(lam.sum()), 1e-300)
    axes = VIEWS[0][1]
    rows = []  # (mode, share, [(s, W)], d)
    for r, i in enumerate(live):
        lo, hi = mode_range(None if scores is None else np.asarray(scores)[:, i], sd=sd,
                            clip=clip)
        off = np.sqrt(max(lam[i], 0.0)) * modes[i]
        rows.append((i, lam[i] / total,
                     [(s, (mean + s * off - c) @ R.T) for s in (lo, 0.0, hi)], D[r]))
    Wm = (mean - c) @ R.T
    if not rows:
        rows = [(None, 0.0, [(0.0, Wm)], np.zeros(len(mean)))]
    ext = np.ptp(np.concatenate([W for row in rows for _, W in row[2]]), axis=0)
    panel_w = (width - 1.6) / 3
    aspect = float(np.clip(max(ext[axes[1]], 1e-300) / max(ext[axes[0]], 1e-300) * 1.08,
                           0.25, 1.2))
    row_h = panel_w * aspect + 0.45
    fig_h = row_h * len(rows) + (0.45 if title else 0.1)
    fig = plt.figure(figsize=(width, fig_h))
    gs = fig.add_gridspec(len(rows), 4, width_ratios=[panel_w] * 3 + [0.12], wspace=0.05,
                          hspace=0.35, top=1 - (0.45 if title else 0.1) / fig_h,
                          bottom=0.25 / fig_h, left=0.02, right=0.92)
    xlim, ylim = _common_limits([W for row in rows for _, W in row[2]], axes, aspect)
    cmap = plt.get_cmap("RdBu_r")
    for r, (i, share, panels, d) in enumerate(rows):
        smax = max([abs(s) for s, _ in panels] + [1.0])
        vmax = max(float(np.max(np.abs(d), initial=0.0)) * smax, 1e-12)
        norm = colors.Normalize(vmin=-vmax, vmax=vmax)
        for col, (s, W) in enumerate(panels):
            ax = fig.add_subplot(gs[r, col])
            vals = d * (s if s != 0 else 1.0)
            draw_projected(ax, W, faces, vals, norm, cmap, axes)
            ax.set_xlim(*xlim)
            ax.set_ylim(*ylim)
            _bare(ax)
            if i is None:
                ax.set_title("mean (no mode with variance)", fontsize=9)
                continue
            what = _sd_text(s)
            if s != 0 and abs(abs(s) - sd) > 1e-9:
                what += " (the training range's end)"
            head = f"mode {i + 1} ({share_text(share)} of variance): " if col == 1 else ""
            ax.set_title(head + what, fontsize=9)
            if col == 0:
                _scale_bar(ax, xlim[0], ylim[0], xlim[1] - xlim[0], units)
        cax = fig.add_subplot(gs[r, 3])
        sm = cm.ScalarMappable(norm=norm, cmap=cmap)
        sm.set_array([])
        cb = fig.colorbar(sm, cax=cax)
        cb.set_label(f"normal displacement\n[{unit_label(units)}], + outward", fontsize=7)
        cb.ax.tick_params(labelsize=7)
    if title:
        fig.suptitle(title, y=1 - 0.08 / fig_h, va="top")
    return _save(fig, path, dpi)


#: bands of the correspondence view: along (u1) and around (u0)
N_BANDS_ALONG = 10
N_BANDS_AROUND = 8


def coordinate_colors(U, faces, height):
    """Face colours ``(n_f, 4)`` of a checkerboard of the common coordinates.

    ``N_BANDS_ALONG`` bands along the tube (``u1``), each its own colour
    (tab10), darker and lighter in ``N_BANDS_AROUND`` sectors around (``u0``):
    on corresponded shapes the same colour lands on the same place. Cap faces
    (``u1`` outside ``[0, h]``) are grey.
    """
    plt = pyplot()
    U = np.asarray(U, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    u1 = U[F, 1].mean(axis=1) / float(height)
    ang = U[F, 0]
    u0 = np.mod(np.angle(np.exp(1j * ang).mean(axis=1)), 2 * np.pi) / (2 * np.pi)
    along = np.clip(np.floor(u1 * N_BANDS_ALONG), 0, N_BANDS_ALONG - 1).astype(int)
    around = np.floor(u0 * N_BANDS_AROUND).astype(int) % N_BANDS_AROUND
    rgba = plt.get_cmap("tab10")(along % 10)
    light = (around % 2 == 0)
    rgba[light, :3] = 1 - 0.55 * (1 - rgba[light, :3])
    cap = (u1 < 0) | (u1 > 1)
    rgba[cap] = (0.75, 0.75, 0.75, 1.0)
    return rgba


def plot_correspondence(shapes, template_u, faces, path, *, height=2 * np.pi, ncols=4,
                        dpi=90, title=None, units=None, width=11.0, reference=None):
    """Corresponded shapes in a grid, coloured by the common coordinates.

    Every shape in the same view (along the thinnest principal axis of
    ``reference``, by default the shapes' mean) and at one scale (the same axis
    limits in every panel, one scale bar), coloured by
    :func:`coordinate_colors`: a shape modeller checks that each colour lands
    on the same anatomy on every shape.

    Parameters
    ----------
    shapes : list of (label, (n_t, 3)) in the model frame
    template_u : (n_t, 2) the common coordinates of the template vertices
    faces : (n_f, 3)
    """
    plt = pyplot()
    faces = np.asarray(faces, dtype=np.int64)
    Xs = [np.asarray(X, dtype=np.float64) for _, X in shapes]
    ref = np.mean(Xs, axis=0) if reference is None else np.asarray(reference, dtype=np.float64)
    c, E, _ = principal_frame(ref)
    R = E.T
    Ws = [(X - c) @ R.T for X in Xs]
    axes = VIEWS[0][1]
    ncols = max(1, min(int(ncols), len(Ws)))
    nrows = max(1, -(-len(Ws) // ncols))
    ext = np.ptp(np.concatenate(Ws), axis=0)
    aspect = float(np.clip(max(ext[axes[1]], 1e-300) / max(ext[axes[0]], 1e-300) * 1.08,
                           0.3, 1.2))
    panel_w = width / ncols
    fig_h = nrows * (panel_w * aspect + 0.3) + (0.4 if title else 0.05)
    fig = plt.figure(figsize=(width, fig_h))
    gs = fig.add_gridspec(nrows, ncols, wspace=0.04, hspace=0.25,
                          top=1 - (0.4 if title else 0.05) / fig_h, bottom=0.02,
                          left=0.01, right=0.99)
    xlim, ylim = _common_limits(Ws, axes, aspect)
    rgba = coordinate_colors(template_u, faces, height)
    for k, ((label, _), W) in enumerate(zip(shapes, Ws, strict=True)):
        ax = fig.add_subplot(gs[k // ncols, k % ncols])
        _draw_faces(ax, W, faces, rgba, axes)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        _bare(ax)
        ax.set_title(textwrap.fill(str(label), 36 if ncols <= 4 else 24), fontsize=7)
        if k == 0:
            _scale_bar(ax, xlim[0], ylim[0], xlim[1] - xlim[0], units)
    if title:
        fig.suptitle(title, y=1 - 0.05 / fig_h, va="top", fontsize=10)
    return _save(fig, path, dpi)


def plot_scores(scores_sd, names, path, *, distance, outliers=(), threshold=None,
                share=None, dpi=100, title=None):
    """The shapes' scores on modes 1 and 2 (named, outliers marked) and each shape's
    distance to the mean.

    Parameters
    ----------
    scores_sd : (n_s, k) scores in standard deviations
    names : list of str
    distance : (n_s,) each shape's distance to the mean (Mahalanobis, in sd)
    outliers : indices of the shapes to mark (red)
    threshold : float, optional
        A distance drawn as a dashed line (the outlier threshold).
    share : (k,) fractions of the variance of the modes, optional (axis labels)
    """
    plt = pyplot()
    Z = np.asarray(scores_sd, dtype=np.float64)
    n = len(Z)
    out = set(int(i) for i in outliers)
    colors_ = ["tab:red" if i in out else "tab:blue" for i in range(n)]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2),
                                 gridspec_kw={"width_ratios": [1.1, 1]})
    x = Z[:, 0] if Z.shape[1] > 0 else np.zeros(n)
    y = Z[:, 1] if Z.shape[1] > 1 else np.zeros(n)
    # long names (a folder in front) are numbered in the scatter, named on the bars
    short = max((len(str(v)) for v in names), default=0) <= 16
    tags = [str(v) if short else str(i + 1) for i, v in enumerate(names)]
    a1.scatter(x, y, c=colors_, s=28, zorder=3)
    for i in range(n):
        a1.annotate(tags[i], (x[i], y[i]), textcoords="offset points", xytext=(4, 3),
                    fontsize=7 if short else 8, color=colors_[i])
    a1.margins(0.12)
    a1.axhline(0, color="gray", lw=0.6)
    a1.axvline(0, color="gray", lw=0.6)

    def lab(j):
        s = "" if share is None or j >= len(share) else f" ({share_text(share[j])} of variance)"
        return f"mode {j + 1} score [sd]{s}"

    a1.set_xlabel(lab(0))
    a1.set_ylabel(lab(1))
    a1.grid(alpha=0.3)
    a1.set_title("scores (red: outlier)", fontsize=10)
    order = np.argsort(-np.asarray(distance))
    a2.barh(np.arange(n), np.asarray(distance)[order], color=[colors_[i] for i in order])
    a2.set_yticks(np.arange(n))
    a2.set_yticklabels([str(names[i]) if short else f"{i + 1}: {names[i]}" for i in order],
                       fontsize=7)
    a2.invert_yaxis()
    if threshold is not None and np.isfinite(threshold):
        a2.axvline(threshold, color="tab:red", ls="--", lw=0.8, label="outlier threshold")
        a2.legend(fontsize=7, loc="lower right")
    a2.set_xlabel("distance to the mean [sd, Mahalanobis]")
    a2.set_title("distance to the mean", fontsize=10)
    a2.grid(alpha=0.3, axis="x")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path, dpi)


def plot_parametrization_thumbnail(V, F, u, path, *, height=2 * np.pi, title=None, dpi=100,
                                   size=(3.4, 1.9), n_u0=12, n_u1=None):
    """A small picture of a mesh's parametrization (as Fig. 2, drawn flat and fast).

    The mesh in its principal frame (long axis across), seen along its thinnest
    axis, grey and shaded; the iso-``u0`` lines in blue and iso-``u1`` lines
    in red on the faces turned towards the viewer
    (:func:`igl_tubecorr.parametrization.plot.parametrization_lines`).
    """
    plt = pyplot()
    from matplotlib.collections import LineCollection

    from igl_tubecorr.parametrization.plot import parametrization_lines

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    c, E, _ = principal_frame(V)
    R = E.T
    W = (V - c) @ R.T
    tri = W[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    front = n[:, 2] > 0
    seg0, seg1 = parametrization_lines(W, F, u, height=height, n_u0=n_u0, n_u1=n_u1,
                                       faces=front)
    shade = 0.55 + 0.45 * np.abs(n @ np.array([-0.2, 0.4, 0.9]) / np.linalg.norm([-0.2, 0.4, 0.9]))
    rgba = np.column_stack([shade * 0.93, shade * 0.93, shade * 0.9, np.ones_like(shade)])
    order = np.argsort(tri[:, :, 2].mean(axis=1), kind="stable")
    fig, ax = plt.subplots(figsize=size)
    _add_flat_triangles(ax, tri[order][:, :, :2], rgba[order])
    for seg, col in ((seg0, "tab:blue"), (seg1, "tab:red")):
        if len(seg):
            # the limits are set below: no data limits from every segment (autolim)
            ax.add_collection(LineCollection(seg[:, :, :2], colors=col, linewidths=0.6),
                              autolim=False)
    lo, hi = W.min(axis=0), W.max(axis=0)
    pad = 0.02 * float(hi[0] - lo[0])
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=7)
    fig.subplots_adjust(0, 0, 1, 0.9 if title else 1)
    return _save(fig, path, dpi)


def plot_spectrum(variances, path, *, dpi=100, title=None, units=None):
    """Bar chart of the mode variances (per landmark) and their cumulative share."""
    plt = pyplot()
    lam = np.asarray(variances, dtype=np.float64)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    i = np.arange(1, len(lam) + 1)
    ax.bar(i, lam, color="tab:blue")
    ax.set_xlabel("mode")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_ylabel(f"variance per point [{unit_label(units, 2)}]")
    ax2 = ax.twinx()
    tot = lam.sum()
    ax2.plot(i, np.cumsum(lam) / tot * 100 if tot > 0 else np.zeros_like(lam), "k.-")
    ax2.axhline(99, color="gray", lw=0.8, ls="--")
    ax2.set_ylabel("cumulative %")
    ax2.set_ylim(0, 101)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path, dpi)
