"""The analytic phantom maps: derivatives, orientation, the ideal correspondence, charts."""

import re

import numpy as np
import pytest

from igl_tubecorr.errors import OptionError
from igl_tubecorr.phantoms import BentEllipticTube, DiskTube, RectangularBeam

TWO_PI = 2 * np.pi

SHAPES = {
    "disk": DiskTube(31.0),
    "disk_high": DiskTube(77.0, thickness=3.0, fillet=0.5),
    "beam": RectangularBeam(11.0, 19.0),
    "cylinder_bent": BentEllipticTube(24.0, 15.0, np.radians(80)),
    "cylinder_straight": BentEllipticTube(15.0, 24.0, 0.0),
}


def _smooth_params(shape, m, rng, height=TWO_PI):
    """Random U away from the parameter values where the map's pieces join."""
    U = np.column_stack([rng.uniform(0, TWO_PI, 4 * m), rng.uniform(0.02, 0.98, 4 * m)])
    ok = np.ones(len(U), bool)
    if isinstance(shape, DiskTube):
        for ts in shape._t_start:
            ok &= np.abs(U[:, 1] - ts) > 1e-3
    if isinstance(shape, RectangularBeam):
        corners = np.pi / 4 + np.arange(5) * np.pi / 2
        ok &= np.min(np.abs(U[:, :1] - corners[None]), axis=1) > 0.05
    U = U[ok][:m]
    U[:, 1] *= height
    return U


@pytest.mark.parametrize("name", sorted(SHAPES))
@pytest.mark.parametrize("height", [TWO_PI, 3.0])
def test_derivatives_match_finite_differences(name, height):
    shape = SHAPES[name]
    U = _smooth_params(shape, 200, np.random.default_rng(1), height)
    D = shape.derivatives(U, height=height)
    assert D.shape == (len(U), 3, 2) and D.dtype == np.float64
    h = 1e-6
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (shape.evaluate(U + e, height=height) - shape.evaluate(U - e, height=height)) / (2 * h)
        np.testing.assert_allclose(D[:, :, j], fd, atol=1e-5 * np.abs(fd).max())


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_taylor_remainder_is_second_order(name):
    shape = SHAPES[name]
    rng = np.random.default_rng(2)
    U = _smooth_params(shape, 100, rng)
    d = rng.standard_normal((len(U), 2))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X, D = shape.evaluate(U), shape.derivatives(U)
    errs = []
    for eps in [4e-3, 2e-3, 1e-3]:
        lin = X + eps * np.einsum("mij,mj->mi", D, d)
        errs.append(np.linalg.norm(shape.evaluate(U + eps * d) - lin, axis=1).max())
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all(ratios > 3.0), (errs, ratios)  # O(eps^2): ratio 4 per halving


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_normals_point_outward(name):
    """x_u0 x x_u1 points away from the axis (the project's orientation convention)."""
    shape = SHAPES[name]
    rng = np.random.default_rng(3)
    U = np.column_stack([rng.uniform(0, TWO_PI, 2000), rng.uniform(0, TWO_PI, 2000)])
    X, N = shape.evaluate(U), shape.normals(U)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0)
    if isinstance(shape, BentEllipticTube):
        s = shape.length * U[:, 1] / TWO_PI
        centre, _, _ = shape._frame(s)
        assert np.all(np.sum(N * (X - centre), axis=1) > 0)
    elif isinstance(shape, RectangularBeam):
        assert np.all(np.sum(N[:, :2] * X[:, :2], axis=1) > 0)
        np.testing.assert_allclose(N[:, 2], 0.0, atol=1e-12)
    else:
        # tube and rim: radial; lower face: -z; upper face: +z
        t = U[:, 1] / TWO_PI
        radial = np.sum(N[:, :2] * X[:, :2], axis=1) / np.linalg.norm(X[:, :2], axis=1)
        expected = {
            "tube_before": ("r", 1),
            "lower_face": ("z", -1),
            "rim": ("r", 1),
            "upper_face": ("z", 1),
            "tube_after": ("r", 1),
        }
        for piece, (axis, sign) in expected.items():
            t0, t1 = shape.piece_ranges[piece]
            m = np.abs(t - (t0 + t1) / 2) < 0.25 * (t1 - t0)
            assert m.sum() > 3
            value = radial[m] if axis == "r" else sign * N[m, 2]
            np.testing.assert_allclose(value, 1.0, atol=1e-9)
        # a fillet turns the normal from one piece's to the next one's
        t0, t1 = shape.piece_ranges["fillet_lower_inner"]
        n0 = shape.normals([[0.0, t0 * TWO_PI]])[0]
        n1 = shape.normals([[0.0, (t1 - 1e-12) * TWO_PI]])[0]
        np.testing.assert_allclose(n0, [1, 0, 0], atol=1e-9)
        np.testing.assert_allclose(n1, [0, 0, -1], atol=1e-9)


def test_disk_occupies_the_same_parameter_range_on_every_shape():
    a, b = DiskTube(25.0), DiskTube(70.0)
    assert a.piece_ranges == b.piece_ranges
    assert list(a.piece_ranges) == list(DiskTube.PIECES)
    rng = a.piece_ranges
    u0 = np.linspace(0, TWO_PI, 7, endpoint=False)

    def at(shape, t):
        return shape.evaluate(np.column_stack([u0, np.full_like(u0, t * TWO_PI)]))

    for shape in (a, b):
        # middle of the rim: on the disk's outer radius, at the disk's mid-plane
        X = at(shape, np.mean(rng["rim"]))
        np.testing.assert_allclose(np.linalg.norm(X[:, :2], axis=1), shape.disk_radius)
        np.testing.assert_allclose(X[:, 2], shape.position, atol=1e-9)
        # the whole lower face: z = position - thickness/2, r from radius+fillet
        t0, t1 = rng["lower_face"]
        np.testing.assert_allclose(at(shape, t0)[:, 2], shape.position - shape.thickness / 2)
        r = np.linalg.norm(at(shape, t0)[:, :2], axis=1)
        np.testing.assert_allclose(r, shape.radius + shape.fillet)
        r = np.linalg.norm(at(shape, t1)[:, :2], axis=1)
        np.testing.assert_allclose(r, shape.disk_radius - shape.fillet)
        # tube ends
        np.testing.assert_allclose(at(shape, 0.0)[:, 2], 0.0, atol=1e-12)
        np.testing.assert_allclose(at(shape, 1.0)[:, 2], shape.length)
    # the disk moves rigidly; the tube before it stretches with the disk position
    t = np.linspace(*rng["fillet_lower_inner"], 5)[1:-1]
    for tt in t:
        np.testing.assert_allclose(at(b, tt) - at(a, tt), [[0, 0, 45.0]] * len(u0), atol=1e-9)
    tt = np.mean(rng["tube_before"])
    assert at(b, tt)[0, 2] > 2 * at(a, tt)[0, 2]


def test_disk_profile_is_c1():
    shape = DiskTube(40.0)
    prof = shape._profile
    for s in prof.prim_start[1:-1]:
        P0, T0 = prof.eval(np.array([s - 1e-9]))
        P1, T1 = prof.eval(np.array([s + 1e-9]))
        np.testing.assert_allclose(P0, P1, atol=1e-7)
        np.testing.assert_allclose(T0, T1, atol=1e-6)
    # total length: polyline minus what the four quarter fillets cut
    L, R, Rd, f = 100.0, 10.0, 20.0, 1.0
    assert prof.length == pytest.approx(L + 2 * (Rd - R) - 4 * (2 - np.pi / 2) * f)


def test_beam_corners_and_faces_are_at_fixed_angles():
    for w, d in [(10.0, 20.0), (18.0, 12.0)]:
        shape = RectangularBeam(w, d)
        rc = shape.corner_radius
        U = np.array([[0.0, 1.0], [np.pi / 2, 1.0], [np.pi, 1.0], [1.5 * np.pi, 1.0]])
        np.testing.assert_allclose(
            shape.evaluate(U)[:, :2],
            [[w / 2, 0], [0, d / 2], [-w / 2, 0], [0, -d / 2]],
            atol=1e-12,
        )
        corner = np.array([[np.pi / 4, 0.0]])
        k = rc * (1 - 1 / np.sqrt(2))
        np.testing.assert_allclose(shape.evaluate(corner)[0, :2], [w / 2 - k, d / 2 - k])
        # within a quarter u0 is proportional to arclength
        u = np.linspace(-np.pi / 4, np.pi / 4, 20001)
        X = shape.evaluate(np.column_stack([np.mod(u, TWO_PI), np.zeros_like(u)]))
        step = np.linalg.norm(np.diff(X, axis=0), axis=1)
        np.testing.assert_allclose(step, step.mean(), rtol=1e-6)
        assert step.sum() == pytest.approx(d - 2 * rc + np.pi * rc / 2, rel=1e-6)


def test_cylinder_section_is_an_ellipse_in_the_normal_plane():
    shape = BentEllipticTube(24.0, 16.0, np.radians(90))
    t = 0.7
    u0 = np.linspace(0, TWO_PI, 50, endpoint=False)
    U = np.column_stack([u0, np.full_like(u0, t * TWO_PI)])
    X = shape.evaluate(U)
    c, e1, tg = shape._frame(np.array([shape.length * t]))
    Y = X - c
    np.testing.assert_allclose(Y @ tg[0], 0.0, atol=1e-12)  # in the normal plane
    p, q = Y @ e1[0], Y[:, 1]
    np.testing.assert_allclose(p, 12.0 * np.cos(u0), atol=1e-12)
    np.testing.assert_allclose(q, 8.0 * np.sin(u0), atol=1e-12)
    # the end tangent has turned by the bend angle
    _, _, tg1 = shape._frame(np.array([shape.length]))
    assert np.degrees(np.arccos(tg1[0] @ [0, 0, 1.0])) == pytest.approx(90.0)


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_chart_density_is_the_area_element(name):
    """chart_density(a, b) = |x_a x x_b| of the chart map surface(chart_to_param(a, b))."""
    shape = SHAPES[name]
    rng = np.random.default_rng(4)
    pa, pb = shape.chart_size
    A = np.column_stack([rng.uniform(0, pa, 300), rng.uniform(0.05 * pb, 0.95 * pb, 300)])

    def x(A):
        return shape._surface(*shape.chart_to_param(A))

    h = 1e-5 * max(pa, pb)
    xa = (x(A + [h, 0]) - x(A - [h, 0])) / (2 * h)
    xb = (x(A + [0, h]) - x(A - [0, h])) / (2 * h)
    J = np.linalg.norm(np.cross(xa, xb), axis=1)
    dens = shape.chart_density(A)
    # away from the (measure-zero) joints of pieces, where the FD straddles a kink
    good = np.abs(J / dens - 1) < 0.05
    assert good.mean() > 0.97
    np.testing.assert_allclose(dens[good], J[good], rtol=5e-3)
    # ... and the chart is (nearly) isotropic: |x_a| ~ |x_b|
    ratio = np.linalg.norm(xa, axis=1)[good] / np.linalg.norm(xb, axis=1)[good]
    assert 0.7 < ratio.min() and ratio.max() < 1.45


def test_u_outside_the_cylinder_is_rejected():
    shape = RectangularBeam()
    msg = (
        "axial parameters u1 must lie in [0, h] = [0, 6.28319]; found values in [0, 7] "
        "(pass the matching height=...)"
    )
    with pytest.raises(OptionError, match=re.escape(msg)):
        shape.evaluate([[0.0, 0.0], [1.0, 7.0]])
    with pytest.raises(OptionError, match=re.escape("must be an (m, 2) array")):
        shape.evaluate(np.zeros((3, 3)))
    # u0 is periodic
    np.testing.assert_allclose(
        shape.evaluate([[1.0, 2.0]]), shape.evaluate([[1.0 + TWO_PI, 2.0]]), atol=1e-12
    )


def test_invalid_shape_parameters_raise_clear_errors():
    with pytest.raises(OptionError, match=re.escape("disk position 1 must lie in (3, 97)")):
        DiskTube(1.0)
    with pytest.raises(OptionError, match=re.escape("corner_radius (6) must be less than half")):
        RectangularBeam(10.0, 12.0, corner_radius=6.0)
    with pytest.raises(OptionError, match="the inner side would fold"):
        BentEllipticTube(40.0, 10.0, 2 * np.pi, length=50.0)
