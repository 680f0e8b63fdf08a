"""Pictures of the evaluation (matplotlib, Agg backend, written atomically).

- :func:`plot_measures`: the four measures against the number of modes, with
  standard-error bars, several correspondences in one figure (Figs. 7–8).
- :func:`plot_modes`: the mean and ``mean +- 3 sqrt(lambda_i) phi_i`` for the
  first modes in two views along the long axis, coloured by the local
  variability (Fig. 6).
- :func:`plot_spectrum`: the eigenvalue spectrum and cumulative variance.
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr._geometry import principal_frame
from igl_tubecorr._io import atomic_path
from igl_tubecorr.evaluation.measures import MEASURES

#: colours of Fig. 7: ideal green, rigid red, nonrigid black
COLORS = {"ideal": "tab:green", "rigid": "tab:red", "nonrigid": "black"}

#: what each measure is, and which way is better (all four: lower)
LABELS = {
    "compactness": "compactness C(m)",
    "reconstruction": "reconstruction R(m)",
    "generalization": "generalization G(m)",
    "specificity": "specificity S(m)",
}

#: the power of the length unit each measure carries (C is a variance)
UNIT_POWER = {"compactness": 2, "reconstruction": 1, "generalization": 1, "specificity": 1}


def unit_label(units, power=1):
    """``"mm"``, ``"mm²"``, ``"mesh units"`` or ``"(mesh units)²"``."""
    units = str(units or "mesh units")
    if power == 1:
        return units
    return f"{units}²" if " " not in units else f"({units})²"


def measure_label(measure, units=None):
    """Axis label of a measure with its unit and direction, e.g.
    ``"generalization G(m) [mm], lower is better"``."""
    return (f"{LABELS[measure]} [{unit_label(units, UNIT_POWER[measure])}]\n"
            f"lower is better")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path, dpi):
    plt = _pyplot()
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
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    for ax, measure in zip(axes.ravel(), MEASURES, strict=False):
        for name, res in results.items():
            if measure not in res:
                continue
            m = np.asarray(res["m"])
            v = np.asarray(res[measure]["value"])
            se = np.asarray(res[measure]["se"])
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


def local_variability(modes, eigenvalues, *, mode=None):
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


def _draw_projected(ax, W, F, values, norm, cmap, axes):
    """An orthographic picture of the surface ``W`` (principal frame) on a 2D axes,
    faces sorted back to front (painter's algorithm), shaded by their normals."""
    from matplotlib.collections import PolyCollection

    h, v, d = axes
    tri = W[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = np.zeros(3)
    light[d], light[v], light[h] = 0.85, 0.45, -0.25
    light /= np.linalg.norm(light)
    shade = 0.4 + 0.6 * np.abs(n @ light)
    rgba = cmap(norm(values[F].mean(axis=1)))
    rgba[:, :3] *= shade[:, None]
    order = np.argsort(tri[:, :, d].mean(axis=1), kind="stable")  # far first
    poly = tri[order][:, :, [h, v]]
    ax.add_collection(PolyCollection(poly, facecolors=rgba[order], edgecolors=rgba[order],
                                     linewidths=0.25))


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


def plot_modes(mean, modes, eigenvalues, faces, path, *, n_modes=3, sd=3.0, dpi=100,
               title=None, units=None, width=11.0):
    """Mode pictures (as the paper's Fig. 6), filling the frame.

    For each of the first ``n_modes`` modes ``i``: ``mean - sd sqrt(lambda_i)
    phi_i``, the mean and ``mean + sd sqrt(lambda_i) phi_i`` (rows), each in
    two orthographic views (columns: "front", looking along the mean's
    thinnest principal axis, and "side", along the middle one), with the mean's
    long axis horizontal so that a long bone fills the width. Colour: the local
    variability of the whole model, the standard deviation of each point
    (:func:`point_sd`), with a labelled colour bar in the meshes' unit. Each
    shape fills its panels (its two views at one scale), with a scale bar:
    with few shapes, ``+-3 sd`` can be much larger than the mean.

    Parameters
    ----------
    mean : (n_t, 3)
    modes : (k, n_t, 3)
    eigenvalues : (k,) coefficient variances
    faces : (n_f, 3) the common triangulation
    path : PNG written atomically
    units : str, optional
        Length unit of the colour bar (default "mesh units").
    width : float, default=11
        Figure width in inches.
    """
    plt = _pyplot()
    from matplotlib import cm, colors

    mean = np.asarray(mean, dtype=np.float64)
    modes = np.asarray(modes, dtype=np.float64).reshape(-1, len(mean), 3)
    lam = np.asarray(eigenvalues, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    k = min(int(n_modes), len(lam))
    c, E, _ = principal_frame(mean)
    R = E.T
    rows = []  # (label, shape in the principal frame)
    total = max(float(lam.sum()), 1e-300)
    for i in range(k):
        off = sd * np.sqrt(max(lam[i], 0.0)) * modes[i]
        share = f"{100 * lam[i] / total:.0f}% of variance"
        rows += [(f"mode {i + 1}\n−{sd:g} sd", (mean - off - c) @ R.T),
                 (f"mode {i + 1} ({share})\nmean", (mean - c) @ R.T),
                 (f"mode {i + 1}\n+{sd:g} sd", (mean + off - c) @ R.T)]
    if not rows:
        rows = [("mean", (mean - c) @ R.T)]
    # the row height from the mean's proportions (long axis across the panel's width)
    Wm = (mean - c) @ R.T
    ext_m = np.ptp(Wm, axis=0)
    panel_w = (width - 1.0) / 2
    row_h = float(np.clip(panel_w * 1.15 * max(ext_m[1], ext_m[2]) / max(ext_m[0], 1e-300),
                          1.0, 4.0))
    fig_h = row_h * len(rows) + 0.5 + (0.35 if title else 0)
    fig = plt.figure(figsize=(width, fig_h))
    gs = fig.add_gridspec(len(rows), 3, width_ratios=[panel_w, panel_w, 0.18], wspace=0.04,
                          hspace=0.12, top=1 - (0.3 + (0.35 if title else 0)) / fig_h,
                          bottom=0.1 / fig_h, left=0.06, right=0.93)
    cmap = plt.get_cmap("viridis")
    vals = point_sd(modes, lam)
    norm = colors.Normalize(vmin=0.0, vmax=max(float(vals.max(initial=0.0)), 1e-300))
    aspect = row_h / panel_w
    for r, (label, W) in enumerate(rows):
        # each shape fills its panels (both views at one scale), with a scale bar
        lo, hi = W.min(axis=0), W.max(axis=0)
        mid = 0.5 * (lo + hi)
        half = 0.5 * max(float(hi[0] - lo[0]), float(np.max(hi[1:] - lo[1:])) / aspect) * 1.04
        half = max(half, 1e-12)
        for col, (view, axes) in enumerate(VIEWS):
            ax = fig.add_subplot(gs[r, col])
            _draw_projected(ax, W, faces, vals, norm, cmap, axes)
            h, v, _ = axes
            ax.set_xlim(mid[h] - half, mid[h] + half)
            ax.set_ylim(mid[v] - half * aspect, mid[v] + half * aspect)
            ax.set_aspect("equal", adjustable="box")
            ax.set_xticks([])
            ax.set_yticks([])
            for sp in ax.spines.values():
                sp.set_visible(False)
            if col == 0:
                ax.set_ylabel(label, fontsize=9)
                _scale_bar(ax, mid[h] - half, mid[v] - half * aspect, 2 * half, units)
            if r == 0:
                ax.set_title(f"{view} view", fontsize=10)
    cax = fig.add_subplot(gs[:, 2])
    sm = cm.ScalarMappable(norm=norm, cmap=cmap)
    sm.set_array([])
    fig.colorbar(sm, cax=cax, label=f"local variability: standard deviation of the point "
                                    f"[{unit_label(units)}]")
    if title:
        fig.suptitle(title, y=1 - 0.1 / fig_h, va="top")
    return _save(fig, path, dpi)


def plot_parametrization_thumbnail(V, F, u, path, *, height=2 * np.pi, title=None, dpi=100,
                                   size=(3.4, 1.9), n_u0=12, n_u1=None):
    """A small picture of a mesh's parametrization (as Fig. 2, drawn flat and fast).

    The mesh in its principal frame (long axis across), seen along its thinnest
    axis, grey and shaded; the iso-``u0`` lines in blue and iso-``u1`` lines
    in red on the faces turned towards the viewer
    (:func:`igl_tubecorr.parametrization.plot.parametrization_lines`).
    """
    plt = _pyplot()
    from matplotlib.collections import LineCollection, PolyCollection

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
    ax.add_collection(PolyCollection(tri[order][:, :, :2], facecolors=rgba[order],
                                     edgecolors="none"))
    for seg, col in ((seg0, "tab:blue"), (seg1, "tab:red")):
        if len(seg):
            ax.add_collection(LineCollection(seg[:, :, :2], colors=col, linewidths=0.6))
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
    plt = _pyplot()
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
