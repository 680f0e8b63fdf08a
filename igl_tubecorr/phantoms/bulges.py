"""Tubes of revolution with a bulge over a known stretch: test populations of shape statistics.

A :class:`BulgeTube` is a straight tube whose radius along the normalized
axial coordinate ``t = u1 / h`` is

    r(t) = radius + bulge * w(t) + wave * sin(2 pi waves t + phase)

with ``w`` the bulge's window: 1 on ``[start + ramp, stop - ramp]``, 0
outside ``[start, stop]``, raised-cosine ramps in between (C1). Equal
``(u0, t)`` are the ideal correspondence, as for every phantom
(:mod:`igl_tubecorr.phantoms.shapes`). A population whose ``bulge`` differs
between two groups differs exactly where ``start < t < stop``; one whose
``bulge`` follows a covariate changes its radius there, outward as the
covariate grows. ``radius`` and ``wave`` vary from shape to shape everywhere
(the noise a test must see through).

>>> shapes = bulge_shapes([2.0, 2.4], seed=0)
>>> [round(s.bulge, 1) for s in shapes]
[1.9, 2.3]
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr._geometry import TWO_PI
from igl_tubecorr.errors import OptionError
from igl_tubecorr.phantoms.shapes import AnalyticTube, _positive

__all__ = ["BulgeTube", "bulge_shapes", "bulge_meshes"]


class BulgeTube(AnalyticTube):
    """A straight tube of revolution along ``+z`` with a radial bulge on ``start < t < stop``.

    ``x(u0, t) = (r(t) cos u0, r(t) sin u0, length t)`` (module docstring for
    ``r``). Meshing chart: ``a = radius u0``, ``b = length t``, density
    ``r sqrt(length^2 + r'^2) / (radius length)``.
    """

    kind = "bulges"
    param_names = ("radius", "bulge", "start", "stop", "ramp", "wave", "waves", "phase",
                   "length")

    def __init__(self, radius=10.0, bulge=2.0, start=0.4, stop=0.6, *, ramp=0.04, wave=0.0,
                 waves=2.0, phase=0.0, length=100.0):
        self.radius = _positive("radius", radius)
        self.length = _positive("length", length)
        self.bulge, self.wave = float(bulge), float(wave)
        self.waves, self.phase = float(waves), float(phase)
        self.start, self.stop, self.ramp = float(start), float(stop), float(ramp)
        if not (0.0 <= self.start < self.stop <= 1.0 and
                0.0 < self.ramp <= 0.5 * (self.stop - self.start)):
            raise OptionError(
                f"a bulge needs 0 <= start < stop <= 1 and 0 < ramp <= (stop - start)/2; got "
                f"start={self.start}, stop={self.stop}, ramp={self.ramp}")
        if self.radius - abs(self.wave) - max(0.0, -self.bulge) <= 0:
            raise OptionError(f"radius {self.radius} is too small for bulge {self.bulge} and "
                              f"wave {self.wave}: the tube would pinch shut")

    def window(self, t):
        """The bulge's window ``w(t)`` in ``[0, 1]`` and its derivative ``dw/dt``."""
        t = np.asarray(t, dtype=np.float64)
        a, b, r = self.start, self.stop, self.ramp
        w, dw = np.zeros_like(t), np.zeros_like(t)
        up = (t > a) & (t < a + r)
        down = (t > b - r) & (t < b)
        w[(t >= a + r) & (t <= b - r)] = 1.0
        s = (t[up] - a) / r
        w[up], dw[up] = 0.5 - 0.5 * np.cos(np.pi * s), 0.5 * np.pi / r * np.sin(np.pi * s)
        s = (b - t[down]) / r
        w[down], dw[down] = 0.5 - 0.5 * np.cos(np.pi * s), -0.5 * np.pi / r * np.sin(np.pi * s)
        return w, dw

    def profile(self, t):
        """Radius ``r(t)`` and ``dr/dt``."""
        w, dw = self.window(t)
        k = TWO_PI * self.waves
        r = self.radius + self.bulge * w + self.wave * np.sin(k * t + self.phase)
        dr = self.bulge * dw + self.wave * k * np.cos(k * t + self.phase)
        return r, dr

    def _surface(self, u0, t):
        r, _ = self.profile(t)
        return np.column_stack([r * np.cos(u0), r * np.sin(u0), self.length * t])

    def _derivatives(self, u0, t):
        r, dr = self.profile(t)
        c, s = np.cos(u0), np.sin(u0)
        D = np.zeros((u0.size, 3, 2))
        D[:, 0, 0], D[:, 1, 0] = -r * s, r * c
        D[:, 0, 1], D[:, 1, 1], D[:, 2, 1] = dr * c, dr * s, self.length
        return D

    @property
    def chart_size(self):
        return (TWO_PI * self.radius, self.length)

    def chart_to_param(self, A):
        return (np.mod(A[:, 0] / self.radius, TWO_PI),
                np.clip(A[:, 1] / self.length, 0.0, 1.0))

    def chart_density(self, A):
        _, t = self.chart_to_param(A)
        r, dr = self.profile(t)
        return r * np.sqrt(self.length ** 2 + dr ** 2) / (self.radius * self.length)


def bulge_shapes(bulges, *, seed=0, radius=10.0, radius_sd=0.2, bulge_sd=0.2, wave_sd=0.2,
                 start=0.4, stop=0.6, ramp=0.04, length=100.0):
    """One :class:`BulgeTube` per entry of ``bulges``, with seeded shape-to-shape noise.

    Shape ``i`` has bulge height ``bulges[i] + bulge_sd z1``, radius ``radius +
    radius_sd z2`` and a wave of amplitude ``wave_sd z3`` and uniform phase
    (``z`` standard normal, drawn from ``(seed, i)`` only).
    """
    out = []
    for i, b in enumerate(np.asarray(bulges, dtype=np.float64).ravel()):
        rng = np.random.default_rng([int(seed), 7, i])
        z = rng.standard_normal(3)
        out.append(BulgeTube(radius + radius_sd * z[1], b + bulge_sd * z[0], start, stop,
                             ramp=ramp, wave=wave_sd * z[2], phase=rng.uniform(0, TWO_PI),
                             length=length))
    return out


def bulge_meshes(shapes, *, n_vertices=1500, seed=0, translation=20.0):
    """Irregular meshes of ``shapes`` in seeded random rigid poses: a list of ``(V, F)``."""
    from igl_tubecorr.phantoms.mesher import remesh
    from igl_tubecorr.phantoms.population import random_rotation

    meshes = []
    for i, shape in enumerate(shapes):
        rng = np.random.default_rng([int(seed), 8, i])
        V, F, _ = remesh(shape, n_vertices, rng=rng)
        R = random_rotation(rng)
        V = (V - V.mean(axis=0)) @ R.T + rng.uniform(-translation, translation, 3)
        meshes.append((np.ascontiguousarray(V), F))
    return meshes
