"""Small geometric helpers shared by several stages."""

from __future__ import annotations

import numpy as np


def barycentric(P, A, B, C):
    """Barycentric coordinates of points ``P`` in triangles ``(A, B, C)``, ``(n, 3)``.

    Meant for closest points (which lie on their triangle): the coordinates are
    clipped to the triangle and renormalized; a degenerate triangle gives the
    weights of its first corner.

    Examples
    --------
    >>> import numpy as np
    >>> A, B, C = np.eye(3)[None, 0], np.eye(3)[None, 1], np.eye(3)[None, 2]
    >>> barycentric((A + B + C) / 3, A, B, C).round(6).tolist()
    [[0.333333, 0.333333, 0.333333]]
    """
    v0, v1, v2 = B - A, C - A, P - A
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-300
    den = np.where(ok, den, 1.0)
    v = np.where(ok, (d11 * d20 - d01 * d21) / den, 0.0)
    w = np.where(ok, (d00 * d21 - d01 * d20) / den, 0.0)
    bary = np.clip(np.column_stack([1.0 - v - w, v, w]), 0.0, 1.0)
    return bary / bary.sum(axis=1, keepdims=True)
