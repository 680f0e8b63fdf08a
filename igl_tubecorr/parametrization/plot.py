"""The picture of a parametrization, like the paper's Fig. 2.

The mesh is drawn lightly shaded, with iso-``u0`` lines in blue and iso-``u1``
lines in red. Lines are extracted per triangle from the unrolled corner
values (seam-aware: a level ``c`` of ``u0`` is also looked for at
``c +- 2pi`` in faces that cross the seam). The view looks at the tube from
its third principal axis, so the tube lies along the picture's width, and
faces turned away from the viewer are culled (faces are outward, see
:mod:`igl_tubecorr.parametrization`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from igl_tubecorr._geometry import TWO_PI, principal_frame
from igl_tubecorr._io import atomic_path
from igl_tubecorr.mesh import signed_volume
from igl_tubecorr.parametrization._common import as_mesh, as_u, face_u


def iso_segments(X, S, level):
    """Segments of the level set ``S = level`` of a per-corner linear field.

    Parameters
    ----------
    X : (n_f, 3, 3) float
        Corner positions of each face.
    S : (n_f, 3) float
        Corner values of each face (e.g. unrolled ``u0``).
    level : float

    Returns
    -------
    (k, 2, 3) float64
        One segment per face the level crosses (faces touching the level only
        at a corner are skipped: the level is nudged by 1e-12 of the range).
    """
    span = max(float(np.ptp(S)), 1.0)
    c = level + 1e-12 * span
    above = S > c
    n_above = above.sum(axis=1)
    cross = (n_above == 1) | (n_above == 2)
    if not cross.any():
        return np.zeros((0, 2, 3))
    Xc, Sc, Ac = X[cross], S[cross], above[cross]
    # the lone corner: the one above when one is above, else the one below
    lone = np.where(Ac.sum(axis=1) == 1, np.argmax(Ac, axis=1), np.argmin(Ac, axis=1))
    r = np.arange(len(lone))
    i0, i1, i2 = lone, (lone + 1) % 3, (lone + 2) % 3
    pts = []
    for j in (i1, i2):
        t = (c - Sc[r, i0]) / (Sc[r, j] - Sc[r, i0])
        pts.append(Xc[r, i0] + t[:, None] * (Xc[r, j] - Xc[r, i0]))
    return np.stack(pts, axis=1)


def parametrization_lines(V, F, u, *, height=TWO_PI, n_u0=16, n_u1=None, faces=None):
    """Iso-``u0`` and iso-``u1`` segments on the surface.

    Parameters
    ----------
    V : (n_v, 3) float
    F : (n_f, 3) int
    u : (n_v, 2) float
    height : float, default=2pi
    n_u0 : int, default=16
        Lines of constant angle, at ``u0 = 2pi k / n_u0``.
    n_u1 : int or None
        Lines of constant ``u1`` strictly inside ``(0, h)``; default
        ``round(n_u0 * h / 2pi)``, i.e. square cells on the unit cylinder.
    faces : (n_f,) bool or None
        Only extract lines on these faces (default: all).

    Returns
    -------
    seg_u0, seg_u1 : (k, 2, 3) float64
    """
    V, F = as_mesh(V, F)
    u = as_u(u, len(V))
    if n_u1 is None:
        n_u1 = max(1, int(round(n_u0 * height / TWO_PI)))
    X = V[F]
    Fu = face_u(F, u)
    if faces is not None:
        X, Fu = X[faces], Fu[faces]
    S0, S1 = Fu[:, :, 0], Fu[:, :, 1]
    seg0 = []
    for c in TWO_PI * np.arange(n_u0) / n_u0:
        for shift in (-TWO_PI, 0.0, TWO_PI):
            seg0.append(iso_segments(X, S0, c + shift))
    seg1 = [iso_segments(X, S1, c) for c in height * np.arange(1, n_u1 + 1) / (n_u1 + 1)]
    return np.concatenate(seg0), np.concatenate(seg1)


def _inward(V, F):
    """Whether the faces point inward (negative signed volume with the loops capped)."""
    try:
        return bool(signed_volume(V, F) < 0)
    except (ImportError, ValueError):
        return False


def plot_parametrization(V, F, u, path, *, height=TWO_PI, n_u0=16, n_u1=None, title=None,
                         dpi=150, size=(8.0, 4.5), elev=70.0, azim=-90.0):
    """Write a PNG of the mesh with its iso-parameter lines (paper Fig. 2).

    Parameters
    ----------
    V : (n_v, 3) float
    F : (n_f, 3) int
    u : (n_v, 2) float
    path : str or Path
        Output PNG, written atomically.
    height : float, default=2pi
    n_u0, n_u1 : int
        Numbers of lines (see :func:`parametrization_lines`).
    title : str or None
    dpi : int, default=150
    size : (float, float), default=(8, 4.5)
        Figure size in inches.
    elev, azim : float
        Camera angles (degrees) in the tube's principal frame (x along the
        tube, z its thinnest direction).

    Returns
    -------
    pathlib.Path
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # only when plotting
    from matplotlib.figure import Figure  # 2 s to import (-X importtime): only when plotting
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection  # only when plotting

    V, F = as_mesh(V, F)
    u = as_u(u, len(V))
    c, E, _ = principal_frame(V)
    R = E.T
    W = (V - c) @ R.T
    e, a = np.radians(elev), np.radians(azim)
    view = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    X = W[F]
    n = np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    facing = n @ view
    if _inward(V, F):  # drawn from a mesh not oriented by load_mesh: cull the other side
        facing = -facing
    front = facing > 0  # back-face culling
    seg0, seg1 = parametrization_lines(W, F, u, height=height, n_u0=n_u0, n_u1=n_u1,
                                       faces=front)
    light = view + np.array([0.3, 0.3, 0.6])
    light /= np.linalg.norm(light)
    shade = 0.55 + 0.45 * np.clip(np.abs(n[front] @ light), 0, 1)
    colors = np.column_stack([shade * 0.92, shade * 0.92, shade * 0.88, np.ones_like(shade)])
    lift = 2e-3 * float(np.linalg.norm(np.ptp(W, axis=0))) * view  # lines just above the surface

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    # matplotlib has no z-buffer: draw the (culled) surface first, then the lines on top
    ax = fig.add_subplot(111, projection="3d", computed_zorder=False)
    ax.add_collection3d(Poly3DCollection(X[front], facecolors=colors, edgecolors="none",
                                         zorder=1))
    for seg, col in ((seg0, "tab:blue"), (seg1, "tab:red")):
        if len(seg):
            ax.add_collection3d(Line3DCollection(seg + lift, colors=col, linewidths=0.8,
                                                 zorder=2))
    lo, hi = W.min(axis=0), W.max(axis=0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(np.maximum(hi - lo, 1e-9 * np.ptp(W)))
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    if title:
        ax.set_title(title)
    fig.subplots_adjust(0, 0, 1, 1)
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return path
