"""Pictures of the evaluation (matplotlib, Agg backend, written atomically).

- :func:`plot_measures`: the four measures against the number of modes, with
  standard-error bars, several correspondences in one figure (Figs. 7–8).
- :func:`plot_modes`: the mean and ``mean +- 3 sqrt(lambda_i) phi_i`` for the
  first modes, coloured by the local variability (Fig. 6).
- :func:`plot_spectrum`: the eigenvalue spectrum and cumulative variance.
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr._io import atomic_path
from igl_tubecorr.evaluation.measures import MEASURES

#: colours of Fig. 7: ideal green, rigid red, nonrigid black
COLORS = {"ideal": "tab:green", "rigid": "tab:red", "nonrigid": "black"}

LABELS = {
    "compactness": "compactness C(m) [unit²]",
    "reconstruction": "reconstruction R(m) [unit]",
    "generalization": "generalization G(m) [unit]",
    "specificity": "specificity S(m) [unit]",
}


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


def plot_measures(results, path, *, title=None, dpi=110, only_99=False):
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
        ax.set_ylabel(LABELS[measure])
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


def _draw_surface(ax, V, F, values, norm, cmap):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    tri = V[F]
    fv = values[F].mean(axis=1)
    # simple head-light shading keeps the shape readable under the colour map
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = np.array([0.4, -0.6, 0.7])
    light /= np.linalg.norm(light)
    shade = 0.55 + 0.45 * np.abs(n @ light)
    rgba = cmap(norm(fv))
    rgba[:, :3] *= shade[:, None]
    coll = Poly3DCollection(tri, facecolors=rgba, edgecolors=rgba, linewidths=0.15)
    ax.add_collection3d(coll)


def _set_limits(ax, lo, hi):
    c = 0.5 * (lo + hi)
    r = 0.5 * np.max(hi - lo)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    try:
        ax.set_box_aspect((1, 1, 1))
    except AttributeError:  # pragma: no cover - old matplotlib
        pass
    ax.set_axis_off()


def plot_modes(mean, modes, eigenvalues, faces, path, *, n_modes=3, sd=3.0, dpi=90,
               title=None, view=None, color="total"):
    """Mode pictures as in Fig. 6.

    One row per mode ``i``: ``mean - sd sqrt(lambda_i) phi_i``, the mean and
    ``mean + sd sqrt(lambda_i) phi_i``, coloured by the local variability:
    with ``color="total"`` (default, as Fig. 6) the Frobenius norm of the
    per-landmark covariance of the whole model (one colour scale for the
    figure); with ``color="mode"`` that of mode ``i`` alone (``lambda_i
    |phi_ik|^2``, one scale per row), which shows where each mode acts. The
    principal axis of the mean is put upright.

    Parameters
    ----------
    mean : (n_t, 3)
    modes : (k, n_t, 3)
    eigenvalues : (k,) coefficient variances
    faces : (n_f, 3) the common triangulation
    path : PNG written atomically
    """
    plt = _pyplot()
    from matplotlib import cm, colors

    mean = np.asarray(mean, dtype=np.float64)
    modes = np.asarray(modes, dtype=np.float64)
    lam = np.asarray(eigenvalues, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    k = min(int(n_modes), len(lam))
    # rotate so the mean's principal axis is vertical (z), for a readable view
    c = mean.mean(axis=0)
    _, _, Wt = np.linalg.svd(mean - c, full_matrices=False)
    Rv = Wt[[1, 2, 0]]
    if np.linalg.det(Rv) < 0:
        Rv[0] *= -1
    shapes = []
    for i in range(k):
        off = sd * np.sqrt(max(lam[i], 0.0)) * modes[i]
        shapes.append([(mean - off - c) @ Rv.T, (mean - c) @ Rv.T, (mean + off - c) @ Rv.T])
    rows = max(k, 1)
    fig = plt.figure(figsize=(9, 3.2 * rows))
    cmap = plt.get_cmap("viridis")
    if k == 0:
        ax = fig.add_subplot(1, 1, 1, projection="3d")
        Vm = (mean - c) @ Rv.T
        _draw_surface(ax, Vm, faces, np.zeros(len(mean)), colors.Normalize(0, 1), cmap)
        _set_limits(ax, Vm.min(axis=0), Vm.max(axis=0))
    allp = np.concatenate([s for row in shapes for s in row]) if shapes else mean
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    if color not in ("total", "mode"):
        raise ValueError(f"color must be 'total' or 'mode'; got {color!r}")
    total = local_variability(modes, lam)
    for i in range(k):
        vals = local_variability(modes, lam, mode=i) if color == "mode" else total
        norm = colors.Normalize(vmin=0.0, vmax=max(vals.max(), 1e-300))
        labels = (f"-{sd:g} sd", "mean", f"+{sd:g} sd")
        for j, (V, lab) in enumerate(zip(shapes[i], labels, strict=True)):
            ax = fig.add_subplot(rows, 3, 3 * i + j + 1, projection="3d")
            _draw_surface(ax, V, faces, vals, norm, cmap)
            _set_limits(ax, lo, hi)
            if view is not None:
                ax.view_init(*view)
            ax.set_title(f"mode {i + 1}: {lab}" if j != 1 else
                         f"mode {i + 1} (λ={lam[i]:.3g})", fontsize=9)
        sm = cm.ScalarMappable(norm=norm, cmap=cmap)
        sm.set_array([])
        fig.colorbar(sm, ax=fig.axes[-3:], shrink=0.6, pad=0.02,
                     label="|Σ_k|_F" + (f" (mode {i + 1})" if color == "mode" else ""))
    if title:
        fig.suptitle(title)
    return _save(fig, path, dpi)


def plot_spectrum(variances, path, *, dpi=100, title=None):
    """Bar chart of the mode variances (per landmark) and their cumulative share."""
    plt = _pyplot()
    lam = np.asarray(variances, dtype=np.float64)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    i = np.arange(1, len(lam) + 1)
    ax.bar(i, lam, color="tab:blue")
    ax.set_xlabel("mode")
    ax.set_ylabel("variance per landmark [unit²]")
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
