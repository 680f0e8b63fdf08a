"""Posed, parameter-rotated and end-swapped bent tubes with their true correspondence."""

from __future__ import annotations

import numpy as np

from igl_tubecorr.correspondence.transforms import ParamShape, quat_to_matrix, swap_ends

H = 2 * np.pi


def tube_mesh(fun, n0=40, n1=33, warp=None):
    """Grid mesh of the parametric tube ``fun(v)``; its parametrization is ``warp(v)`` (or v)."""
    v0 = np.arange(n0) * H / n0
    v1 = np.linspace(0, H, n1)
    G0, G1 = np.meshgrid(v0, v1, indexing="ij")
    Vp = np.column_stack([G0.ravel(), G1.ravel()])
    V = fun(Vp)
    F = []
    for i in range(n0):
        for j in range(n1 - 1):
            a, b = i * n1 + j, ((i + 1) % n0) * n1 + j
            F += [[a, b, b + 1], [a, b + 1, a + 1]]
    u = Vp.copy() if warp is None else warp(Vp)
    return V, np.array(F, dtype=np.int64), u


def bent_tube(v, bend=1.0, bump=0.3, bump_at=4.0):
    """A bent tube with an off-axis bump: no rotational or end-to-end symmetry."""
    u0, u1 = v[:, 0], v[:, 1]
    r = 1 + 0.3 * np.sin(u1 / 2) + bump * np.exp(-((u1 - bump_at) ** 2)) * np.cos(u0 - 1) ** 2
    return np.column_stack([r * np.cos(u0) + 0.1 * bend * u1**2, r * np.sin(u0), 1.5 * u1])


def tube_population(n, *, seed=0, vary=0.0, swaps=None, warp_amp=0.0):
    """Randomly posed, parameter-rotated and (optionally) end-swapped copies of ``bent_tube``.

    ``vary`` scales a one-parameter shape variation (bend and bump);
    ``warp_amp`` distorts each mesh parametrization along the axis by
    ``v1 + a sin(v1)`` with a random ``|a| <= warp_amp`` (the ideal
    correspondence is ``v``). Returns ``(shapes, truth)`` with per-shape
    ``(swapped, phi, R, t)``.
    """
    rng = np.random.default_rng(seed)
    shapes, truth = [], []
    for i in range(n):
        z = rng.normal()
        a = rng.uniform(-warp_amp, warp_amp)

        def warp(v, a=a):
            return np.column_stack([v[:, 0], v[:, 1] + a * np.sin(v[:, 1])])

        V, F, u = tube_mesh(
            lambda v, z=z: bent_tube(v, 1 + vary * z, 0.3 + 0.5 * vary * z), warp=warp
        )
        q = rng.normal(size=4)
        R = quat_to_matrix(q)
        t = rng.normal(size=3) * 5
        V = V @ R.T + t
        phi = rng.uniform(0, H)
        u[:, 0] = np.mod(u[:, 0] + phi, H)
        sw = bool(rng.integers(2)) if swaps is None else bool(swaps[i])
        if sw:
            u = swap_ends(u, H)
        shapes.append(ParamShape(V, F, u, H, name=f"tube{i}"))
        truth.append((sw, phi, R, t))
    return shapes, truth
