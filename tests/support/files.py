"""Files of the tests: a folder's snapshot (every file's bytes) and a small tube written to disk."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def snapshot(root):
    """``{relative path: bytes}`` of every file under ``root``."""
    root = Path(root)
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _tube(path, n_around=16, n_along=5):
    from igl_tubecorr.mesh import write_mesh

    t = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    z = np.linspace(0, 3, n_along)
    V = np.array([[np.cos(a), np.sin(a), h] for h in z for a in t])
    F = []
    for j in range(n_along - 1):
        for i in range(n_around):
            a, b = j * n_around + i, j * n_around + (i + 1) % n_around
            c, d = a + n_around, b + n_around
            F += [[a, b, d], [a, d, c]]
    write_mesh(path, V, np.array(F))
    return path
