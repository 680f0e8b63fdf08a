"""Analytic phantom tubes: maps from the cylinder to R^3 with a known ideal correspondence.

Each shape is a map ``x(u0, t)`` from the angle ``u0`` (periodic, ``2 pi``) and
the normalized axial coordinate ``t = u1 / h`` in ``[0, 1]`` to R^3, built so
that *equal parameters are the ideal (intuitive) correspondence* between the
members of a population (paper §7.1): the same ``(u0, t)`` is the same
anatomical point (the disk's rim, a beam's corner, the inner side of a bend)
on every shape.

All three kinds share one *analytic frame*: the tube starts in the plane
``z = 0`` and runs along ``+z``, and ``u0`` turns counter-clockwise about the
axis, so ``x_u0 x x_u1`` points outward (the project's orientation convention,
ARCHITECTURE.md). Units are millimetres.

Each shape also gives a *meshing chart* ``(a, b)``, periodic in ``a`` with
period ``chart_size[0]`` and ``b`` in ``[0, chart_size[1]]``, in which the
surface metric is (nearly) isotropic, so that a Delaunay triangulation in the
chart is well shaped in 3D. ``chart_density`` is the exact 3D area element
per unit chart area. The chart is used only to place mesh vertices; the ideal
correspondence is ``(u0, t)``.
"""

from __future__ import annotations

import math

import numpy as np

from igl_tubecorr._geometry import TWO_PI
from igl_tubecorr.errors import OptionError


def _positive(name, value):
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise OptionError(f"phantom option {name} must be a positive number; got {value}")
    return value


class AnalyticTube:
    """Base class: an analytic tube ``x(u0, t)`` in the analytic frame.

    Subclasses implement ``_surface(u0, t)``, ``_derivatives(u0, t)``,
    ``chart_size``, ``chart_to_param(A)`` and ``chart_density(A)``.
    """

    kind = "tube"

    #: names of the shape parameters (the constructor's keyword arguments)
    param_names: tuple = ()

    @property
    def params(self) -> dict:
        """The shape parameters as plain floats (JSON-able; ``type(self)(**params)`` rebuilds)."""
        return {k: float(getattr(self, k)) for k in self.param_names}

    # -- public evaluation on U = (u0, u1), u1 in [0, h] ---------------------------------

    def evaluate(self, U, *, height=TWO_PI):
        """Points ``x(U)`` of the surface in the analytic frame.

        Parameters
        ----------
        U : (m, 2) array_like
            Cylinder parameters: ``u0`` any real (taken modulo ``2 pi``), ``u1``
            in ``[0, height]``.
        height : float, default=2*pi
            The cylinder height ``h``; ``t = u1 / h``.

        Returns
        -------
        X : (m, 3) float64
        """
        u0, t = _split_u(U, height)
        return self._surface(u0, t)

    def derivatives(self, U, *, height=TWO_PI):
        """Partial derivatives ``(x_u0, x_u1)`` at ``U``: ``(m, 3, 2)`` float64.

        Column 0 is ``d x / d u0``, column 1 is ``d x / d u1 = (1/h) d x / d t``.
        At the few parameter values where a piecewise-defined profile joins
        two pieces the one-sided derivative of the piece that starts there is
        returned.
        """
        u0, t = _split_u(U, height)
        D = self._derivatives(u0, t)
        D[:, :, 1] /= float(height)
        return D

    def normals(self, U, *, height=TWO_PI):
        """Unit outward normals ``x_u0 x x_u1 / |.|`` at ``U``: ``(m, 3)``."""
        D = self.derivatives(U, height=height)
        n = np.cross(D[:, :, 0], D[:, :, 1])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def __repr__(self):
        p = ", ".join(f"{k}={v:.4g}" for k, v in self.params.items())
        return f"{type(self).__name__}({p})"


def _split_u(U, height):
    height = _positive("height", height)
    U = np.asarray(U, dtype=np.float64)
    if U.ndim != 2 or U.shape[1] != 2:
        raise OptionError(
            f"cylinder parameters U must be an (m, 2) array of (u0, u1); got shape {U.shape}"
        )
    if not np.all(np.isfinite(U)):
        raise OptionError("cylinder parameters U contain NaN or infinite values")
    t = U[:, 1] / height
    eps = 1e-9
    if t.size and (t.min() < -eps or t.max() > 1 + eps):
        raise OptionError(
            f"axial parameters u1 must lie in [0, h] = [0, {height:.6g}]; found values in "
            f"[{U[:, 1].min():.6g}, {U[:, 1].max():.6g}] (pass the matching height=...)"
        )
    return np.mod(U[:, 0], TWO_PI), np.clip(t, 0.0, 1.0)


# ---------------------------------------------------------------------------------------
# disks: a tube of revolution carrying a thin flange
# ---------------------------------------------------------------------------------------


class _Profile:
    """A planar C1 curve ``(z, r)`` made of lines and circular arcs, by arclength.

    ``pieces`` is a list of pieces, each a list of primitives; a primitive is
    ``("line", P, d, length)`` or ``("arc", C, rho, alpha0, sign, length)``.
    """

    def __init__(self, pieces):
        self.prims = [p for piece in pieces for p in piece]
        lengths = np.array([p[-1] for p in self.prims])
        self.prim_start = np.concatenate([[0.0], np.cumsum(lengths)])
        piece_len = np.array([sum(p[-1] for p in piece) for piece in pieces])
        self.piece_start = np.concatenate([[0.0], np.cumsum(piece_len)])
        self.length = float(self.prim_start[-1])

    def eval(self, sigma):
        """Points ``(n, 2)`` (z, r) and unit tangents ``(n, 2)`` at arclengths ``sigma``."""
        sigma = np.clip(np.asarray(sigma, dtype=np.float64), 0.0, self.length)
        k = np.searchsorted(self.prim_start, sigma, side="right") - 1
        k = np.clip(k, 0, len(self.prims) - 1)
        P = np.empty((sigma.size, 2))
        T = np.empty((sigma.size, 2))
        for j, prim in enumerate(self.prims):
            m = k == j
            if not np.any(m):
                continue
            s = sigma[m] - self.prim_start[j]
            if prim[0] == "line":
                _, P0, d, _ = prim
                P[m] = P0 + s[:, None] * d
                T[m] = d
            else:
                _, C, rho, a0, sign, _ = prim
                a = a0 + sign * s / rho
                P[m] = C + rho * np.column_stack([np.cos(a), np.sin(a)])
                T[m] = sign * np.column_stack([-np.sin(a), np.cos(a)])
        return P, T


def _filleted_polyline(points, radii):
    """Pieces of a polyline with 90-degree corners rounded by quarter circles.

    ``points`` ``(k+1, 2)`` are the polyline's vertices (in the (z, r) plane),
    ``radii`` the ``k-1`` fillet radii of its interior corners. Returns the
    ``2k - 1`` pieces in order: segment 0, fillet 1, segment 1, ..., each a
    one-primitive list.
    """
    points = np.asarray(points, dtype=np.float64)
    dirs = np.diff(points, axis=0)
    seg_len = np.linalg.norm(dirs, axis=1)
    dirs = dirs / seg_len[:, None]
    n_seg = len(dirs)
    pieces = []
    for i in range(n_seg):
        r_before = radii[i - 1] if i > 0 else 0.0
        r_after = radii[i] if i < n_seg - 1 else 0.0
        length = seg_len[i] - r_before - r_after
        if length <= 0:
            raise OptionError(
                f"phantom profile segment {i} is too short ({seg_len[i]:.4g} mm) for its "
                f"fillets ({r_before:.4g} + {r_after:.4g} mm); use smaller fillets"
            )
        pieces.append([("line", points[i] + r_before * dirs[i], dirs[i], length)])
        if i < n_seg - 1:
            rho = radii[i]
            d_in, d_out = dirs[i], dirs[i + 1]
            sign = 1.0 if d_in[0] * d_out[1] - d_in[1] * d_out[0] > 0 else -1.0
            C = points[i + 1] - rho * d_in + rho * d_out
            a_start = math.atan2(-d_out[1], -d_out[0])
            pieces.append([("arc", C, rho, a_start, sign, 0.5 * np.pi * rho)])
    return pieces


class DiskTube(AnalyticTube):
    """A tube of revolution carrying a thin disk (a flange), paper §7.1 "disks".

    The surface is ``x(u0, t) = (r(t) cos u0, r(t) sin u0, z(t))``, with the
    profile ``(z(t), r(t))`` a C1 curve of lines and quarter-circle fillets:
    tube before the disk (``r = radius``), fillet, the disk's lower face
    (``z = position - thickness/2``), fillet, its rim (``r = disk_radius``),
    fillet, its upper face, fillet, and the tube after it, up to ``z =
    length``. These nine pieces (``PIECES``) occupy FIXED ranges of the
    profile parameter ``t`` (``piece_ranges``), and ``t`` is proportional to
    arclength within a piece; the ranges are the pieces' arclength fractions
    on the shape with the disk in the middle (``position = length/2``). So
    the disk, including its rounded edges, occupies the same ``t`` range on
    every shape (the ideal correspondence) and moves rigidly with
    ``position``, while the two tube pieces stretch or shrink: the surface at
    fixed ``(u0, t)`` is affine in ``position``, and the ideal landmarks of a
    population vary in exactly one PCA mode.

    Parameters
    ----------
    position : float
        Axial position of the disk's mid-plane, in ``(thickness/2 + fillet,
        length - thickness/2 - fillet)``.
    length, radius, disk_radius, thickness, fillet : float
        Tube length, tube radius, outer radius of the disk, disk thickness and
        the radius of the four fillets rounding the flange's edges (all mm).

    Meshing chart: ``a = u0`` and the conformal axial coordinate ``b = w =
    int dsigma / r`` (``sigma`` the profile's arclength), in which the metric
    is ``r^2 (da^2 + db^2)``: exactly conformal, density ``r^2``.
    """

    kind = "disks"
    #: the profile's pieces, in order along the tube
    PIECES = (
        "tube_before",
        "fillet_lower_inner",
        "lower_face",
        "fillet_lower_outer",
        "rim",
        "fillet_upper_outer",
        "upper_face",
        "fillet_upper_inner",
        "tube_after",
    )
    param_names = ("position", "length", "radius", "disk_radius", "thickness", "fillet")

    def __init__(
        self,
        position=50.0,
        *,
        length=100.0,
        radius=10.0,
        disk_radius=20.0,
        thickness=4.0,
        fillet=1.0,
    ):
        self.length = _positive("length", length)
        self.radius = _positive("radius", radius)
        self.disk_radius = _positive("disk_radius", disk_radius)
        self.thickness = _positive("thickness", thickness)
        self.fillet = _positive("fillet", fillet)
        self.position = float(position)
        if self.disk_radius <= self.radius + 2 * self.fillet:
            raise OptionError(
                f"disk_radius ({self.disk_radius:.4g}) must exceed radius + 2*fillet "
                f"({self.radius + 2 * self.fillet:.4g})"
            )
        if self.thickness <= 2 * self.fillet:
            raise OptionError(
                f"disk thickness ({self.thickness:.4g}) must exceed 2*fillet "
                f"({2 * self.fillet:.4g}); use a smaller fillet"
            )
        lo = self.thickness / 2 + self.fillet
        if not (lo < self.position < self.length - lo):
            raise OptionError(
                f"disk position {self.position:.4g} must lie in ({lo:.4g}, "
                f"{self.length - lo:.4g}) so the disk fits on the tube"
            )
        self._profile = self._make_profile(self.position)
        ref = self._make_profile(self.length / 2)
        self._t_start = ref.piece_start / ref.length  # fixed t-ranges of the 9 pieces
        self._build_chart()

    def _make_profile(self, position):
        L, R, Rd, T, f = self.length, self.radius, self.disk_radius, self.thickness, self.fillet
        zl, zu = position - T / 2, position + T / 2
        pts = [(0.0, R), (zl, R), (zl, Rd), (zu, Rd), (zu, R), (L, R)]
        return _Profile(_filleted_polyline(pts, [f, f, f, f]))

    @property
    def piece_ranges(self):
        """``{piece name: (t_start, t_end)}``, the fixed ``t = u1/h`` range of each piece."""
        ts = self._t_start
        return {name: (float(ts[k]), float(ts[k + 1])) for k, name in enumerate(self.PIECES)}

    def _sigma(self, t):
        """Profile arclength ``sigma(t)`` (piecewise linear) and ``d sigma / d t``."""
        ts, ps = self._t_start, self._profile.piece_start
        k = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 2)
        slope = (ps[k + 1] - ps[k]) / (ts[k + 1] - ts[k])
        return ps[k] + (t - ts[k]) * slope, slope

    def _surface(self, u0, t):
        sigma, _ = self._sigma(t)
        P, _ = self._profile.eval(sigma)
        z, r = P[:, 0], P[:, 1]
        return np.column_stack([r * np.cos(u0), r * np.sin(u0), z])

    def _derivatives(self, u0, t):
        sigma, slope = self._sigma(t)
        P, Tg = self._profile.eval(sigma)
        r = P[:, 1]
        c, s = np.cos(u0), np.sin(u0)
        dz, dr = Tg[:, 0] * slope, Tg[:, 1] * slope
        D = np.empty((u0.size, 3, 2))
        D[:, :, 0] = np.column_stack([-r * s, r * c, np.zeros_like(r)])
        D[:, :, 1] = np.column_stack([dr * c, dr * s, dz])
        return D

    def _build_chart(self):
        prof = self._profile
        # dense arclength samples including every primitive boundary
        parts = []
        for j in range(len(prof.prims)):
            a, b = prof.prim_start[j], prof.prim_start[j + 1]
            parts.append(np.linspace(a, b, max(8, int(np.ceil((b - a) / 0.05))), endpoint=False))
        sig = np.concatenate(parts + [[prof.length]])
        r = prof.eval(sig)[0][:, 1]
        inv = 1.0 / r
        w = np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * np.diff(sig))])
        self._chart_w, self._chart_sigma, self._chart_r = w, sig, r

    @property
    def chart_size(self):
        return (TWO_PI, float(self._chart_w[-1]))

    def chart_to_param(self, A):
        sigma = np.interp(A[:, 1], self._chart_w, self._chart_sigma)
        ts, ps = self._t_start, self._profile.piece_start
        t = np.interp(sigma, ps, ts)
        return np.mod(A[:, 0], TWO_PI), np.clip(t, 0.0, 1.0)

    def chart_density(self, A):
        return np.interp(A[:, 1], self._chart_w, self._chart_r) ** 2


# ---------------------------------------------------------------------------------------
# beams: straight tubes of rounded-rectangular cross-section
# ---------------------------------------------------------------------------------------


class RectangularBeam(AnalyticTube):
    """A straight tube of rounded-rectangular cross-section, paper §7.1 "beams".

    Cross-section in the ``xy`` plane: a rectangle of ``width`` (along ``x``)
    by ``depth`` (along ``y``) with corners rounded by ``corner_radius``;
    ``z = length * t``. The angle is mapped to the perimeter face by face: the
    perimeter is cut at the midpoints of the four corner arcs into four
    quarters, quarter ``k`` (``k = 0..3``: the ``+x``, ``+y``, ``-x``, ``-y``
    face with its two half corners) occupies the FIXED angle range
    ``u0 in [k pi/2 - pi/4, k pi/2 + pi/4]``, and within a quarter the angle is
    proportional to arclength. So ``u0 = 0`` is the middle of the ``+x`` face,
    the corners' midpoints are at ``u0 = pi/4 + k pi/2`` on every shape (corner
    corresponds to corner, face middle to face middle), and ``u0`` runs
    counter-clockwise about ``+z``.

    Meshing chart: ``a`` the perimeter arclength from ``u0 = -pi/4``, ``b = z``:
    an isometry (the surface is developable), density 1.
    """

    kind = "beams"
    param_names = ("width", "depth", "length", "corner_radius")

    def __init__(self, width=15.0, depth=15.0, *, length=100.0, corner_radius=1.5):
        self.width = _positive("width", width)
        self.depth = _positive("depth", depth)
        self.length = _positive("length", length)
        self.corner_radius = _positive("corner_radius", corner_radius)
        if 2 * self.corner_radius >= min(self.width, self.depth):
            raise OptionError(
                f"corner_radius ({self.corner_radius:.4g}) must be less than half the beam's "
                f"smaller side ({min(self.width, self.depth):.4g})"
            )
        rc = self.corner_radius
        # half distance to the face (along the normal), half extent along the face
        self._hn = np.array([self.width, self.depth, self.width, self.depth]) / 2
        self._he = np.array([self.depth, self.width, self.depth, self.width]) / 2
        self._quarter_len = 2 * (self._he - rc) + 0.5 * np.pi * rc
        self._quarter_start = np.concatenate([[0.0], np.cumsum(self._quarter_len)])

    def _quarter(self, u0):
        shift = np.mod(u0 + np.pi / 4, TWO_PI)
        k = np.clip(np.floor(shift / (np.pi / 2)).astype(np.int64), 0, 3)
        frac = shift / (np.pi / 2) - k
        return k, frac

    def _section(self, k, sigma):
        """Point and unit ccw tangent of quarter ``k`` at arclength ``sigma`` from its start."""
        rc = self.corner_radius
        ang = k * (np.pi / 2)
        n = np.column_stack([np.cos(ang), np.sin(ang)])
        tv = np.column_stack([-np.sin(ang), np.cos(ang)])
        hn, he = self._hn[k], self._he[k]
        arc = 0.25 * np.pi * rc
        straight = 2 * (he - rc)
        P = np.empty((k.size, 2))
        T = np.empty((k.size, 2))
        # first half corner: psi from -pi/4 to 0
        m = sigma < arc
        psi = -np.pi / 4 + sigma[m] / rc
        C = (hn[m] - rc)[:, None] * n[m] - (he[m] - rc)[:, None] * tv[m]
        P[m] = C + rc * (np.cos(psi)[:, None] * n[m] + np.sin(psi)[:, None] * tv[m])
        T[m] = -np.sin(psi)[:, None] * n[m] + np.cos(psi)[:, None] * tv[m]
        # straight face
        m2 = (~m) & (sigma < arc + straight)
        tau = sigma[m2] - arc - (he[m2] - rc)
        P[m2] = hn[m2][:, None] * n[m2] + tau[:, None] * tv[m2]
        T[m2] = tv[m2]
        # second half corner: psi from 0 to pi/4
        m3 = ~(m | m2)
        psi = (sigma[m3] - arc - straight[m3]) / rc
        C = (hn[m3] - rc)[:, None] * n[m3] + (he[m3] - rc)[:, None] * tv[m3]
        P[m3] = C + rc * (np.cos(psi)[:, None] * n[m3] + np.sin(psi)[:, None] * tv[m3])
        T[m3] = -np.sin(psi)[:, None] * n[m3] + np.cos(psi)[:, None] * tv[m3]
        return P, T

    def _surface(self, u0, t):
        k, frac = self._quarter(u0)
        P, _ = self._section(k, frac * self._quarter_len[k])
        return np.column_stack([P, self.length * t])

    def _derivatives(self, u0, t):
        k, frac = self._quarter(u0)
        ql = self._quarter_len[k]
        _, T = self._section(k, frac * ql)
        speed = ql / (np.pi / 2)
        D = np.zeros((u0.size, 3, 2))
        D[:, 0, 0] = T[:, 0] * speed
        D[:, 1, 0] = T[:, 1] * speed
        D[:, 2, 1] = self.length
        return D

    @property
    def chart_size(self):
        return (float(self._quarter_start[-1]), self.length)

    def chart_to_param(self, A):
        a = np.mod(A[:, 0], self._quarter_start[-1])
        shift = np.interp(a, self._quarter_start, np.arange(5) * (np.pi / 2))
        return np.mod(shift - np.pi / 4, TWO_PI), np.clip(A[:, 1] / self.length, 0.0, 1.0)

    def chart_density(self, A):
        return np.ones(len(A))


# ---------------------------------------------------------------------------------------
# cylinders: bent tubes of elliptic cross-section
# ---------------------------------------------------------------------------------------


class BentEllipticTube(AnalyticTube):
    """A tube of elliptic cross-section around a circular-arc centreline, paper §7.1 "cylinders".

    The centreline ``c(s)``, ``s = length * t`` its arclength, starts at the
    origin along ``+z`` and bends towards ``+x`` with curvature ``kappa =
    bend / length`` (``bend`` the total turning angle in radians; 0 is
    straight): ``c(s) = ((1 - cos(kappa s)) / kappa, 0, sin(kappa s) / kappa)``.
    The cross-section lies in the centreline's normal plane, spanned by
    ``e1(s) = (cos(kappa s), 0, -sin(kappa s))`` (in the bending plane, towards
    the centre of curvature) and ``e2 = (0, 1, 0)``:
    ``x(u0, t) = c(s) + (width/2) cos(u0) e1(s) + (height/2) sin(u0) e2``.
    So ``u0`` is the ellipse's parametric angle measured from the bending
    plane (``u0 = 0`` the inner side of the bend), counter-clockwise about the
    tangent (``(e1, e2, c')`` is right-handed).

    Meshing chart: ``a`` the ellipse's arclength from ``u0 = 0``, ``b = s``;
    the metric is ``da^2 + (1 - kappa (width/2) cos u0)^2 db^2`` (orthogonal,
    nearly isotropic for moderate bends), density ``1 - kappa (width/2) cos u0``.
    """

    kind = "cylinders"
    param_names = ("width", "height", "bend", "length")

    def __init__(self, width=20.0, height=20.0, bend=0.0, *, length=100.0):
        self.width = _positive("width", width)
        self.height = _positive("height", height)
        self.length = _positive("length", length)
        self.bend = float(bend)
        if not np.isfinite(self.bend) or self.bend < 0:
            raise OptionError(f"bend must be a non-negative angle in radians; got {self.bend}")
        self.kappa = self.bend / self.length
        if self.kappa * self.width / 2 >= 0.9:
            raise OptionError(
                f"bend {self.bend:.4g} rad over length {self.length:.4g} is too tight for width "
                f"{self.width:.4g}: the inner side would fold (need bend*width/(2*length) < 0.9)"
            )
        phi = np.linspace(0.0, TWO_PI, 4097)
        a, b = self.width / 2, self.height / 2
        speed = np.hypot(a * np.sin(phi), b * np.cos(phi))
        E = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(phi))])
        self._chart_phi, self._chart_E = phi, E

    def _frame(self, s):
        k = self.kappa
        ks = k * s
        if k > 0:
            c = np.column_stack([(1 - np.cos(ks)) / k, np.zeros_like(s), np.sin(ks) / k])
        else:
            c = np.column_stack([np.zeros_like(s), np.zeros_like(s), s])
        e1 = np.column_stack([np.cos(ks), np.zeros_like(s), -np.sin(ks)])
        tg = np.column_stack([np.sin(ks), np.zeros_like(s), np.cos(ks)])
        return c, e1, tg

    def _surface(self, u0, t):
        s = self.length * t
        c, e1, _ = self._frame(s)
        a, b = self.width / 2, self.height / 2
        X = c + (a * np.cos(u0))[:, None] * e1
        X[:, 1] += b * np.sin(u0)
        return X

    def _derivatives(self, u0, t):
        s = self.length * t
        _, e1, tg = self._frame(s)
        a, b = self.width / 2, self.height / 2
        D = np.empty((u0.size, 3, 2))
        D[:, :, 0] = (-a * np.sin(u0))[:, None] * e1
        D[:, 1, 0] += b * np.cos(u0)
        D[:, :, 1] = (self.length * (1 - self.kappa * a * np.cos(u0)))[:, None] * tg
        return D

    @property
    def chart_size(self):
        return (float(self._chart_E[-1]), self.length)

    def chart_to_param(self, A):
        a = np.mod(A[:, 0], self._chart_E[-1])
        u0 = np.interp(a, self._chart_E, self._chart_phi)
        return np.mod(u0, TWO_PI), np.clip(A[:, 1] / self.length, 0.0, 1.0)

    def chart_density(self, A):
        u0, _ = self.chart_to_param(A)
        return 1.0 - self.kappa * (self.width / 2) * np.cos(u0)


SHAPES = {cls.kind: cls for cls in (DiskTube, RectangularBeam, BentEllipticTube)}
