"""Round, bent vessels whose angle is fixed only by a few sparse features (issue 27).

A vessel is swept along a helix segment, an arch with curvature *and*
torsion like the aortic arch: ``c(theta) = (R cos theta, R sin theta, p
theta)``, ``theta in [0, sweep]``, ``p = rise / sweep``, arclength ``s = w
theta`` with ``w = sqrt(R^2 + p^2)``, total length ``L = w sweep``,
curvature ``kappa = R / w^2`` and torsion ``tau = p / w^2``. Its cross-section
is a circle of radius ``r(t)`` (``t = s / L``; a root bulge, the sinus, then
a linear taper) drawn in a *rotation-minimizing frame* ``(U, V)`` of the
centreline, with three bumps of the radius (two branch-like side bumps and
one ostium-like dimple) at FIXED frame angles and normalized arclengths
(:attr:`RoundVessel.FEATURES`), each of its own size:

``x(u0, t) = c(s) + rho(u0, t) (cos u0 U(s) + sin u0 V(s))``,
``rho = r(t) (1 + sum_k a_k exp(-(r(t)^2 d_k^2 + L^2 (t - t_k)^2) / (2 sigma_k^2)))``

with ``d_k`` the wrapped angle from feature ``k``. The ideal correspondence
is ``(u0, t)``: the frame angle measured from ``U(0)`` (the principal normal
at the root, pointing at the arch's centre of curvature, the same anatomical
direction on every shape) and the arclength normalized to the common height.

A round section leaves the angle free except at the features, and the
rotation-minimizing frame is not the Frenet frame: on a helix it turns
against the Frenet frame by ``-tau s`` (``U = cos(phi) N + sin(phi) B``,
``phi = -tau s``), so "the inner side of the arch" drifts in the frame's
angle by a shape-dependent amount. :func:`rotation_minimizing_frame` is the
double-reflection method (Wang et al. 2008) on a sampled curve; the surface
uses the helix's closed form, which the tests check against it.

Meshing chart: ``a = u0`` and the conformal axial coordinate ``b = int ds /
r(s)``, in which the metric of the round tube is ``r^2 (da^2 + db^2)`` up to
the bend and the bumps; ``chart_density`` is the exact area element.

>>> from igl_tubecorr.phantoms import make_population
>>> pop = make_population("vessels", 2, n_vertices=600)
>>> pop.names
['vessels_000', 'vessels_001']
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr._geometry import TWO_PI
from igl_tubecorr.errors import OptionError
from igl_tubecorr.phantoms.shapes import AnalyticTube, _positive

#: step of the central differences of ``rho`` (radians and normalized arclength)
_H = 1e-6


def rotation_minimizing_frame(C, T, U0):
    """A rotation-minimizing frame along a sampled curve, by double reflection.

    Wang, Juttler, Zheng and Liu, "Computation of rotation minimizing frames",
    ACM TOG 27(1), 2008, Algorithm 1: the frame vector is reflected in the
    bisector plane of each chord, then in the plane that brings the
    reflected tangent onto the next tangent (fourth-order accurate).

    Parameters
    ----------
    C : (n, 3) array_like
        Points of the curve.
    T : (n, 3) array_like
        Unit tangents at ``C``.
    U0 : (3,) array_like
        The first frame vector, orthogonal to ``T[0]`` (normalized here).

    Returns
    -------
    U, V : (n, 3) float64
        Unit frame vectors, ``V = T x U`` (``(U, V, T)`` right-handed).

    Examples
    --------
    >>> s = np.linspace(0, 1, 5)
    >>> C = np.column_stack([0 * s, 0 * s, s]); T = np.tile([0.0, 0, 1], (5, 1))
    >>> U, V = rotation_minimizing_frame(C, T, [1.0, 0, 0])
    >>> bool(np.allclose(U, [1, 0, 0]) and np.allclose(V, [0, 1, 0]))
    True
    """
    C = np.asarray(C, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    U = np.empty_like(C)
    r = np.asarray(U0, dtype=np.float64)
    r = r - (r @ T[0]) * T[0]
    U[0] = r / np.linalg.norm(r)
    for i in range(len(C) - 1):
        v1 = C[i + 1] - C[i]
        c1 = v1 @ v1
        rL = U[i] - (2.0 / c1) * (v1 @ U[i]) * v1
        tL = T[i] - (2.0 / c1) * (v1 @ T[i]) * v1
        v2 = T[i + 1] - tL
        c2 = v2 @ v2
        U[i + 1] = rL - (2.0 / c2) * (v2 @ rL) * v2 if c2 > 0 else rL
    V = np.cross(T, U)
    return U, V


class RoundVessel(AnalyticTube):
    """A round vessel on a helical arch with three features (see the module docstring).

    Parameters
    ----------
    arch_radius : float
        Helix radius ``R`` (mm).
    sweep : float
        Turning angle of the arch about the helix axis (radians).
    rise : float
        Height gained over the sweep along the helix axis (mm), the torsion.
    radius : float
        Lumen radius at the root (mm).
    taper : float
        Relative radius lost from the root to the end (``r`` falls linearly
        to ``(1 - taper) radius``).
    sinus : float
        Relative root bulge, ``exp(-(t / 0.1)^2)`` wide.
    bump0, bump1, dimple : float
        Relative heights ``a_k`` of the three features (the dimple's is negative).
    width0, width1, width2 : float
        Their widths ``sigma_k`` (mm).
    """

    kind = "vessels"
    #: (frame angle u0, normalized arclength t) of the features: two side bumps, one dimple
    FEATURES = ((np.pi, 0.40), (np.pi + 0.7, 0.58), (0.5 * np.pi, 0.75))
    param_names = ("arch_radius", "sweep", "rise", "radius", "taper", "sinus",
                   "bump0", "bump1", "dimple", "width0", "width1", "width2")

    def __init__(self, arch_radius=30.0, sweep=np.pi, rise=15.0, radius=11.0, *, taper=0.2,
                 sinus=0.1, bump0=0.35, bump1=0.3, dimple=-0.2, width0=4.0, width1=3.5,
                 width2=3.0):
        self.arch_radius = _positive("arch_radius", arch_radius)
        self.sweep = _positive("sweep", sweep)
        self.rise = float(rise)
        self.radius = _positive("radius", radius)
        self.taper, self.sinus = float(taper), float(sinus)
        if not (0.0 <= self.taper < 0.8 and 0.0 <= self.sinus < 1.0):
            raise OptionError(f"vessel taper must be in [0, 0.8) and sinus in [0, 1); got "
                              f"{self.taper}, {self.sinus}")
        self.bump0, self.bump1, self.dimple = float(bump0), float(bump1), float(dimple)
        if min(self.bump0, self.bump1, self.dimple) <= -0.5:
            raise OptionError("vessel features must not dent the lumen by half its radius or "
                              f"more; got heights {self.bump0}, {self.bump1}, {self.dimple}")
        self.width0 = _positive("width0", width0)
        self.width1 = _positive("width1", width1)
        self.width2 = _positive("width2", width2)
        R, p = self.arch_radius, self.rise / self.sweep
        self._w = float(np.hypot(R, p))
        self.length = self._w * self.sweep
        self.kappa, self.tau = R / self._w**2, p / self._w**2
        t = np.linspace(0.0, 1.0, 4097)
        rmax = self.radius * (1 + self.sinus) * (1 + max(self.bump0, self.bump1, 0.0))
        if self.kappa * rmax >= 0.9:
            raise OptionError(
                f"arch radius {R:.4g} is too tight for a vessel of radius up to {rmax:.4g}: the "
                f"inner side would fold (the radius with sinus and bumps must stay below "
                f"{0.9 / self.kappa:.4g}, 0.9 over the curvature)")
        inv = 1.0 / self._r(t)
        b = np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * np.diff(t))])
        self._chart_t, self._chart_b = t, b * self.length

    # -- centreline and frame ----------------------------------------------------------

    def centreline(self, t):
        """Centreline points, unit tangents and the frame ``(U, V)`` at ``t``: four ``(m, 3)``."""
        t = np.asarray(t, dtype=np.float64)
        R, p, w = self.arch_radius, self.rise / self.sweep, self._w
        th = self.sweep * t
        c, s = np.cos(th), np.sin(th)
        C = np.column_stack([R * c, R * s, p * th])
        T = np.column_stack([-R * s, R * c, np.full_like(th, p)]) / w
        N = np.column_stack([-c, -s, np.zeros_like(th)])
        B = np.cross(T, N)
        phi = -self.tau * self.length * t
        U = np.cos(phi)[:, None] * N + np.sin(phi)[:, None] * B
        V = np.cross(T, U)
        return C, T, U, V

    def _r(self, t):
        return self.radius * (1 - self.taper * t) * (1 + self.sinus * np.exp(-((t / 0.1) ** 2)))

    def _rho(self, u0, t):
        r = self._r(t)
        bump = np.ones_like(r)
        heights = (self.bump0, self.bump1, self.dimple)
        widths = (self.width0, self.width1, self.width2)
        for (a_k, t_k), h, sig in zip(self.FEATURES, heights, widths, strict=True):
            d = np.angle(np.exp(1j * (u0 - a_k)))
            bump += h * np.exp(-((r * d) ** 2 + (self.length * (t - t_k)) ** 2) / (2 * sig * sig))
        return r * bump

    def _surface(self, u0, t):
        C, _, U, V = self.centreline(t)
        rho = self._rho(u0, t)
        return C + (rho * np.cos(u0))[:, None] * U + (rho * np.sin(u0))[:, None] * V

    def _derivatives(self, u0, t):
        # x_u0 = rho_u0 e + rho e', x_s = (1 - rho kappa cos(u0 + phi)) T + rho_s e for the
        # rotation-minimizing frame (U' = -kappa (N.U) T); rho's partials by central differences
        _, T, U, V = self.centreline(t)
        rho = self._rho(u0, t)
        rho_u = (self._rho(u0 + _H, t) - self._rho(u0 - _H, t)) / (2 * _H)
        tp, tm = np.minimum(t + _H, 1.0), np.maximum(t - _H, 0.0)
        rho_t = (self._rho(u0, tp) - self._rho(u0, tm)) / (tp - tm)
        c, s = np.cos(u0), np.sin(u0)
        e = c[:, None] * U + s[:, None] * V
        de = -s[:, None] * U + c[:, None] * V
        phi = -self.tau * self.length * t
        D = np.empty((u0.size, 3, 2))
        D[:, :, 0] = rho_u[:, None] * e + rho[:, None] * de
        along = self.length * (1 - rho * self.kappa * np.cos(u0 + phi))
        D[:, :, 1] = along[:, None] * T + rho_t[:, None] * e
        return D

    # -- meshing chart -----------------------------------------------------------------

    @property
    def chart_size(self):
        return (TWO_PI, float(self._chart_b[-1]))

    def chart_to_param(self, A):
        t = np.interp(A[:, 1], self._chart_b, self._chart_t)
        return np.mod(A[:, 0], TWO_PI), np.clip(t, 0.0, 1.0)

    def chart_density(self, A):
        u0, t = self.chart_to_param(A)
        D = self._derivatives(u0, t)
        area = np.linalg.norm(np.cross(D[:, :, 0], D[:, :, 1]), axis=1)
        return area * self._r(t) / self.length

    def feature_points(self):
        """The three features' tips ``(3, 3)`` in the analytic frame (at their ``(u0, t)``)."""
        F = np.asarray(self.FEATURES, dtype=np.float64)
        return self._surface(F[:, 0], F[:, 1])


def draw_vessel_params(opts, rng):
    """The shape parameters of one vessel from the population options (``DEFAULTS['vessels']``)."""
    lo, hi = opts["sweep_range_deg"]
    return {
        "arch_radius": float(rng.uniform(*opts["arch_radius_range"])),
        "sweep": float(np.radians(rng.uniform(lo, hi))),
        "rise": float(rng.uniform(*opts["rise_range"])),
        "radius": float(rng.uniform(*opts["radius_range"])),
        "taper": float(rng.uniform(*opts["taper_range"])),
        "sinus": float(rng.uniform(*opts["sinus_range"])),
        "bump0": float(rng.uniform(*opts["bump_range"])),
        "bump1": float(rng.uniform(*opts["bump_range"])),
        "dimple": float(rng.uniform(*opts["dimple_range"])),
        "width0": float(rng.uniform(*opts["feature_width_range"])),
        "width1": float(rng.uniform(*opts["feature_width_range"])),
        "width2": float(rng.uniform(*opts["feature_width_range"])),
    }


#: default population options of the vessels (mm, degrees, relative heights)
VESSEL_DEFAULTS = {
    "arch_radius_range": (26.0, 34.0),
    "sweep_range_deg": (160.0, 200.0),
    "rise_range": (5.0, 30.0),
    "radius_range": (10.0, 13.0),
    "taper_range": (0.15, 0.3),
    "sinus_range": (0.05, 0.15),
    "bump_range": (0.25, 0.45),
    "dimple_range": (-0.3, -0.15),
    "feature_width_range": (3.0, 4.5),
}
