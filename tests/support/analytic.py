"""Analytic stand-ins for the chain: a periodic wavy tube and a smooth duck-typed rho."""

from __future__ import annotations

import numpy as np

from igl_tubecorr.correspondence.transforms import (
    ShapeState,
)

H = 2 * np.pi


class WavyTube:
    """Analytic periodic tube ``x(u) = (r cos u0, r sin u0, a u1)``, ``r = r(u0, u1)``."""

    def __init__(self, a=0.3, b=0.1, c=0.0):
        self.a, self.b, self.c = a, b, c

    def _r(self, U):
        u0, u1 = U[:, 0], U[:, 1]
        r = 1 + self.a * np.sin(u1) + self.b * np.cos(2 * u0 + u1) + self.c * np.sin(u0)
        r0 = -2 * self.b * np.sin(2 * u0 + u1) + self.c * np.cos(u0)
        r1 = self.a * np.cos(u1) - self.b * np.sin(2 * u0 + u1)
        return r, r0, r1

    def evaluate(self, U):
        U = np.asarray(U, dtype=float)
        r, _, _ = self._r(U)
        return np.stack([r * np.cos(U[:, 0]), r * np.sin(U[:, 0]), 0.8 * U[:, 1]], axis=1)

    def derivatives(self, U):
        U = np.asarray(U, dtype=float)
        r, r0, r1 = self._r(U)
        c, s = np.cos(U[:, 0]), np.sin(U[:, 0])
        D = np.zeros((len(U), 3, 2))
        D[:, 0, 0] = r0 * c - r * s
        D[:, 1, 0] = r0 * s + r * c
        D[:, 0, 1] = r1 * c
        D[:, 1, 1] = r1 * s
        D[:, 2, 1] = 0.8
        return D


class _Grid:
    m0, m1, height = 1, 2, H


class SmoothRho:
    """Duck-typed Reparametrization: ``rho(u) = u + sum_k theta_k f_k(u)``, u0 wrapped.

    Six fields for u0, four for u1 (vanishing at both ends), linear in theta.
    """

    n0, n1 = 6, 4

    def __init__(self, grid, theta=None):
        self.grid = grid
        self.theta = np.zeros(self.n0 + self.n1) if theta is None else np.asarray(theta, float)

    @staticmethod
    def _fields(U):
        u0, u1 = U[:, 0], U[:, 1]
        s = np.sin(u1 / 2)  # zero at u1 = 0 and u1 = 2 pi
        f0 = np.stack([np.ones_like(u0), np.cos(u0), np.sin(u0), np.cos(u1 / 2),
                       np.cos(u0) * np.sin(u1), np.sin(2 * u0)], axis=1)
        f1 = np.stack([s, s * np.cos(u0), s * np.sin(u0), s * np.cos(u1)], axis=1)
        return f0, f1

    def evaluate(self, U):
        U = np.asarray(U, float)
        f0, f1 = self._fields(U)
        out = U.copy()
        out[:, 0] = np.mod(U[:, 0] + f0 @ self.theta[: self.n0], H)
        out[:, 1] = U[:, 1] + f1 @ self.theta[self.n0 :]
        return out

    def vjp_theta(self, U, G):
        f0, f1 = self._fields(np.asarray(U, float))
        return np.concatenate([f0.T @ G[:, 0], f1.T @ G[:, 1]])

    def is_one_to_one(self, n=None):
        return True


def _random_state(rng, *, swap=False, rho=False):
    q = rng.normal(size=4)
    q *= rng.uniform(0.8, 1.2) / np.linalg.norm(q)
    st = ShapeState(
        swap=swap, center=rng.normal(size=3) * 0.1, q=q, t=rng.normal(size=3),
        phi=rng.uniform(0, H), height=H,
    )
    if rho:
        st.rho = SmoothRho(_Grid(), rng.normal(size=10) * 0.03)
    return st
