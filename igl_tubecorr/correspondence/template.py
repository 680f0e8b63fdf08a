"""The common triangulation of the cylinder on which every corresponded shape is written."""

from __future__ import annotations

import numpy as np


def cylinder_template(height=2 * np.pi, *, n_around=64, n_along=None):
    """A regular triangulation of the open cylinder ``C_h``.

    Vertex ``(i, j)`` sits at ``u = (2 pi i / n_around, h j / (n_along - 1))``;
    the grid wraps around in ``u0`` (no seam vertices are duplicated), so
    mapping it through a shape's correspondence gives a tube with two boundary
    loops. Faces are counter-clockwise in the unrolled ``(u0, u1)`` plane, i.e.
    outward-facing under the project's orientation convention.

    Parameters
    ----------
    height : float, default=2*pi
    n_around : int, default=64
    n_along : int or None
        Defaults to ``round(n_around * height / (2 pi) / 2) + 1`` (near-square
        cells in parameter space... halved along, as tubes are long).

    Returns
    -------
    U : (n_around * n_along, 2) float64, vertex ``i * n_along + j``
    F : (2 * n_around * (n_along - 1), 3) int64

    Examples
    --------
    >>> U, F = cylinder_template(n_around=8, n_along=3)
    >>> U.shape, F.shape
    ((24, 2), (32, 3))
    """
    if n_along is None:
        n_along = max(3, int(round(n_around * height / (2 * np.pi) / 2)) + 1)
    n_around, n_along = int(n_around), int(n_along)
    if n_around < 3 or n_along < 2:
        raise ValueError(f"need n_around >= 3 and n_along >= 2; got {n_around}, {n_along}")
    i, j = np.meshgrid(np.arange(n_around), np.arange(n_along), indexing="ij")
    U = np.column_stack(
        [2 * np.pi * i.ravel() / n_around, height * j.ravel() / (n_along - 1)]
    ).astype(np.float64)
    ii, jj = np.meshgrid(np.arange(n_around), np.arange(n_along - 1), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    i1 = (ii + 1) % n_around

    def vid(a, b):
        return a * n_along + b

    a, b, c, d = vid(ii, jj), vid(i1, jj), vid(i1, jj + 1), vid(ii, jj + 1)
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.int64)
    return U, F
