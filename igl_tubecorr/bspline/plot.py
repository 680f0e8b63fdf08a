"""Pictures of a reparametrization in the unrolled parameter domain (paper Fig. 4)."""

from __future__ import annotations

import numpy as np

from igl_tubecorr._geometry import TWO_PI
from igl_tubecorr._io import atomic_path

__all__ = ["plot_reparametrization"]


def _wrapped_polyline(ax, P, **kw):
    """Draw a polyline of ``(u0, u1)`` points, split where ``u0`` jumps across the seam."""
    jumps = np.nonzero(np.abs(np.diff(P[:, 0])) > np.pi)[0] + 1
    for seg in np.split(P, jumps):
        if len(seg) > 1:
            ax.plot(seg[:, 0], seg[:, 1], **kw)


def plot_reparametrization(rho, path, *, n_lines=None, title=None):
    """Write a PNG of ``rho`` like the paper's Fig. 4 (atomic write).

    Left: the knots ``kappa_ij`` (Fig. 4a, grey) and the control points
    ``kappa_ij + delta_ij`` joined as a grid (Fig. 4b). Right: the images
    ``rho(iso-u0)`` (blue) and ``rho(iso-u1)`` (red) of a regular grid of
    parameter lines, with the cells where the Jacobian determinant is not
    positive (folds) marked in black.

    Parameters
    ----------
    rho : Reparametrization
    path : str or Path
        Output ``.png``.
    n_lines : int or None
        Parameter lines per direction on the right; default ``2 * m0``.
    title : str or None
    """
    from matplotlib.figure import Figure  # no pyplot: no global backend state

    g = rho.grid
    h = g.height
    d0, d1 = g.spacing
    D = rho.delta
    fig = Figure(figsize=(11, 5))
    ax0, ax1 = fig.subplots(1, 2)

    i = np.arange(g.m0 + 1)  # draw the seam column twice (i = m0 is i = 0, eq. 31)
    j = np.arange(-1, g.m1 + 1)
    I, J = np.meshgrid(i, j, indexing="ij")
    K0, K1 = I * d0, J * d1
    C0 = K0 + D[I % g.m0, J + 1, 0]
    C1 = K1 + D[I % g.m0, J + 1, 1]
    ax0.plot(K0.ravel(), K1.ravel(), "o", color="0.7", ms=4, label="knots")
    for a in range(C0.shape[0]):
        ax0.plot(C0[a], C1[a], "-", color="tab:blue", lw=0.8)
    for b in range(C0.shape[1]):
        ax0.plot(C0[:, b], C1[:, b], "-", color="tab:red", lw=0.8)
    ax0.plot(C0.ravel(), C1.ravel(), "k.", ms=5, label="control points")
    ax0.axhline(0, color="0.4", lw=0.5)
    ax0.axhline(h, color="0.4", lw=0.5)
    ax0.set_title(f"knots and control points ({g.m0} x {g.m1})")
    ax0.legend(loc="upper right", fontsize=8)

    n = 2 * g.m0 if n_lines is None else int(n_lines)
    t = np.linspace(0, 1, 200)
    for a in np.arange(n) / n:
        _wrapped_polyline(
            ax1, rho.evaluate(np.column_stack([np.full_like(t, TWO_PI * a), h * t])),
            color="tab:blue", lw=0.7,
        )
    for b in np.linspace(0, 1, n + 1):
        line = rho.evaluate(np.column_stack([TWO_PI * t, np.full_like(t, h * b)]))
        _wrapped_polyline(ax1, line, color="tab:red", lw=0.7)
    gu0, gu1 = np.meshgrid(
        np.linspace(0, TWO_PI, 8 * g.m0, endpoint=False), np.linspace(0, h, 8 * g.m1)
    )
    Ug = np.column_stack([gu0.ravel(), gu1.ravel()])
    bad = rho.jacobian_det(Ug) <= 0
    if np.any(bad):
        Wb = rho.evaluate(Ug[bad])
        ax1.plot(Wb[:, 0], Wb[:, 1], "k.", ms=3, label="det <= 0 (fold)")
        ax1.legend(loc="upper right", fontsize=8)
    ax1.set_title("rho of the parameter lines")
    ax0.set_xlim(min(C0.min(), 0.0) - 0.3 * d0, max(C0.max(), TWO_PI) + 0.3 * d0)
    ax0.set_ylim(min(C1.min(), -d1) - 0.3 * d1, max(C1.max(), h + d1) + 0.3 * d1)
    ax1.set_xlim(-0.05 * TWO_PI, 1.05 * TWO_PI)
    ax1.set_ylim(-0.05 * h, 1.05 * h)
    for ax in (ax0, ax1):
        ax.set_xlabel("u0")
        ax.set_ylabel("u1")
        ax.set_aspect("equal")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
