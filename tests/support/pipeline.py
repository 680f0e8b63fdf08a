"""Small test populations for the pipeline tests (no tests here)."""

from __future__ import annotations

import numpy as np

from igl_tubecorr.correspondence.template import cylinder_template

TWO_PI = 2 * np.pi


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def bumpy_tube(*, n_around=32, n_along=17, length=6.0, bump_at=0.3, bump=0.4):
    """An asymmetric tube (elliptic, with a bulge at ``bump_at`` of its length and a
    lobe on one side) on a regular grid; returns ``(V, F)``, outward faces."""
    U, F = cylinder_template(TWO_PI, n_around=n_around, n_along=n_along)
    s = U[:, 1] / TWO_PI
    r = 1.0 + bump * np.exp(-(((s - bump_at) / 0.12) ** 2))
    c, sn = np.cos(U[:, 0]), np.sin(U[:, 0])
    V = np.column_stack([1.5 * r * c, r * sn + 0.3 * c**2, length * s])
    return V, F


def posed_copies(V0, F0, n, *, seed=0):
    """``n`` copies of a tube in random rigid poses, vertex order permuted (so the
    parametrization's seam and ends are chosen afresh for each copy).

    Returns ``(meshes, poses)``: ``meshes`` a list of ``(V, F)``; ``poses``
    ``(n, 4, 4)`` analytic frame -> posed.
    """
    rng = np.random.default_rng(seed)
    meshes, poses = [], []
    for _ in range(n):
        perm = rng.permutation(len(V0))
        inv = np.argsort(perm)
        R = random_rotation(rng)
        t = rng.normal(size=3) * 3.0
        V = V0[perm] @ R.T + t
        F = inv[F0]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        meshes.append((V, F))
        poses.append(T)
    return meshes, np.stack(poses)


def varied_population(n, *, seed=0):
    """``n`` tubes whose bulge moves along them (a 1-mode population, like the
    disks phantom), in random poses; returns a list of ``(V, F)``."""
    rng = np.random.default_rng(seed)
    meshes = []
    for i in range(n):
        V0, F0 = bumpy_tube(bump_at=0.25 + 0.5 * i / max(n - 1, 1))
        m, _ = posed_copies(V0, F0, 1, seed=int(rng.integers(1 << 30)))
        meshes += m
    return meshes


#: fast optimizer options for tests (few landmarks and samples)
FAST = dict(n_landmarks=400, n_samples=2000, n_init=300, n_p0=100, maxiter=15, rigid_maxiter=15)
