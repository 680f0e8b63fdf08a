"""The roundness of sections and the roundness-weighted regularizer of the nonrigid stage."""

import numpy as np
import pytest

from igl_tubecorr.bspline import CylinderGrid, Reparametrization, dirichlet_matrix
from igl_tubecorr.correspondence.options import NonrigidOptions
from igl_tubecorr.correspondence.roundness import (
    ROUND_SCALE,
    population_roundness,
    roundness_regularizer,
    section_roundness,
    weighted_dirichlet_matrix,
)
from igl_tubecorr.correspondence.transforms import ShapeState
from igl_tubecorr.errors import OptionError

TWO_PI = 2 * np.pi


class _Tube:
    """A straight tube along z with cross-section ``section(u0, u1) -> (x, y)`` (``evaluate``)."""

    def __init__(self, section, height=TWO_PI, warp=lambda a: a):
        self.section, self.height, self.warp = section, height, warp

    def evaluate(self, U):
        U = np.atleast_2d(U)
        a = self.warp(U[:, 0])  # a non-uniform angle: the samples bunch along the ring
        x, y = self.section(a, U[:, 1])
        return np.column_stack([x, y, 10.0 * U[:, 1]])


def _polar(radius):
    return lambda a, u1: (radius(a, u1) * np.cos(a), radius(a, u1) * np.sin(a))


def _state(h=TWO_PI, phi=0.0):
    return ShapeState(swap=False, center=np.zeros(3), q=np.array([1.0, 0, 0, 0]),
                      t=np.zeros(3), phi=phi, height=h)


def _ellipse(ratio):
    return lambda s, u1: (ratio * np.cos(s), np.sin(s))


def _ellipse_variance(ratio, n=200000):
    """var(r) / mean(r)^2 over the ellipse's arclength, sampled densely (not by the code)."""
    s = np.linspace(0, TWO_PI, n, endpoint=False)
    x, y = ratio * np.cos(s), np.sin(s)
    ds = np.hypot(ratio * np.sin(s), np.cos(s))
    r = np.hypot(x, y)
    m = np.sum(ds * r) / ds.sum()
    return np.sum(ds * (r - m) ** 2) / ds.sum() / m**2


def test_a_circle_is_round_and_an_ellipse_less_by_its_radius_variance():
    u1 = np.array([0.5, 2.0, 5.0])
    circle = section_roundness(_Tube(_polar(lambda a, u1: 3.0 + 0 * a)), _state(), u1)
    np.testing.assert_allclose(circle, 1.0, atol=1e-12)
    for ratio in (1.1, 1.3, 2.0):
        R = section_roundness(_Tube(_ellipse(ratio)), _state(), u1, n_angles=256)
        expected = np.exp(-_ellipse_variance(ratio) / ROUND_SCALE)
        np.testing.assert_allclose(R, expected, rtol=2e-3, atol=1e-6)


def test_roundness_does_not_depend_on_how_the_samples_bunch_or_on_the_pose():
    u1 = np.array([1.0, 3.0])
    even = section_roundness(_Tube(_ellipse(1.3)), _state(), u1, n_angles=512)
    bunched = section_roundness(
        _Tube(_ellipse(1.3), warp=lambda a: a + 0.4 * np.sin(a)), _state(), u1,
        n_angles=512)
    np.testing.assert_allclose(bunched, even, rtol=5e-3)
    # the parameter rotation and end choice of the state pick other rings, not other values
    turned = section_roundness(_Tube(_ellipse(1.3)), _state(phi=0.7), u1, n_angles=512)
    np.testing.assert_allclose(turned, even, rtol=1e-6)


def test_population_roundness_sees_a_feature_along_the_tube():
    def bumped(a, u1):
        return 3.0 * (1 + 0.3 * np.exp(-((a - 1.0) ** 2) / 0.1 - (u1 - 3.0) ** 2 / 0.1))

    surfs = [_Tube(_polar(bumped)), _Tube(_polar(lambda a, u1: 2.0 + 0 * a))]
    surfs.append(_Tube(_polar(bumped)))
    u1, R, S = population_roundness(surfs, [_state()] * 3, TWO_PI, n_rings=21)
    near = np.argmin(np.abs(u1 - 3.0))
    # the median over the shapes: two of three carry the bump
    assert R[near] < 0.7 and R[near] == np.min(R)
    # the thin tube differs only in size from the bumped ones away from the bump
    assert S[0] == pytest.approx(1.0, abs=1e-3) and S[near] < S[0]


def test_sameness_falls_where_the_shapes_carry_a_feature_at_different_heights():
    def flange(at):
        return _polar(lambda a, u1: 1.0 + 1.0 * (np.abs(u1 - at) < 0.5))

    surfs = [_Tube(flange(at)) for at in (2.0, 3.0, 4.0)]
    u1, R, S = population_roundness(surfs, [_state()] * 3, TWO_PI, n_rings=31)
    assert np.all(R > 0.999)  # every section is a circle
    assert np.all(S[np.abs(u1 - 3.0) < 1.4] < 0.05)
    assert np.all(S[np.abs(u1 - 3.0) > 2.0] > 0.8)
    assert R[0] == pytest.approx(1.0, abs=1e-9)


def _energy_by_quadrature(rho, w, m, n=12):
    """sum_k int w_k(u1) |grad d_k|^2 + m_k(u1) d_k^2 du by dense Gauss quadrature."""
    g = rho.grid
    d0, d1 = g.spacing
    x, wq = np.polynomial.legendre.leggauss(n)
    a = (np.arange(g.m0)[:, None] * d0 + d0 * (x + 1) / 2).ravel()
    wa = np.tile(wq * d0 / 2, g.m0)
    b = (np.arange(g.m1 - 1)[:, None] * d1 + d1 * (x + 1) / 2).ravel()
    wb = np.tile(wq * d1 / 2, g.m1 - 1)
    A, B = np.meshgrid(a, b, indexing="ij")
    W = np.outer(wa, wb).ravel()
    U = np.column_stack([A.ravel(), B.ravel()])
    J = rho.jacobian_u(U) - np.eye(2)  # J[:, k, :] = grad of component k
    D = rho.displacement(U)
    total = 0.0
    for k in range(2):
        total += np.sum(W * (w[k](U[:, 1]) * np.sum(J[:, k, :] ** 2, axis=1)
                             + m[k](U[:, 1]) * D[:, k] ** 2))
    return float(total)


@pytest.mark.parametrize("m0, m1, h", [(4, 5, TWO_PI), (8, 9, 4.0)])
def test_weighted_energy_matches_quadrature_and_its_gradient_finite_differences(m0, m1, h):
    grid = CylinderGrid(m0, m1, h)
    rng = np.random.default_rng(3)
    rho0 = Reparametrization.identity(grid)
    theta = 0.05 * rng.normal(size=rho0.n_theta) * rho0.theta_scale()
    rho = Reparametrization(grid, theta)
    # weights linear in u1 (the interpolant is exact for them), different per component
    u1 = np.linspace(0, h, 7)
    wf = [lambda t: 1.0 + 3.0 * t / h, lambda t: 2.0 - t / h]
    mf = [lambda t: 0.5 * t / h, lambda t: 0.0 * t + 0.25]
    W = np.stack([f(u1) for f in wf])
    M = np.stack([f(u1) for f in mf])
    H = weighted_dirichlet_matrix(grid, u1, W, M)
    eta = float(theta @ (H @ theta))
    # 8 Gauss points per interval integrate (linear weight) x (degree-6 products) exactly
    assert eta == pytest.approx(_energy_by_quadrature(rho, wf, mf), rel=1e-9)
    grad = 2 * (H @ theta)
    eps = 1e-6
    for j in rng.choice(len(theta), 12, replace=False):
        e = np.zeros_like(theta)
        e[j] = eps
        fd = ((theta + e) @ (H @ (theta + e)) - (theta - e) @ (H @ (theta - e))) / (2 * eps)
        assert grad[j] == pytest.approx(fd, rel=1e-6, abs=1e-9)


def test_unit_weights_are_the_papers_energy_and_a_mass_pins_the_turn():
    grid = CylinderGrid(6, 5, 3.0)
    u1 = np.linspace(0, 3.0, 4)
    H1 = weighted_dirichlet_matrix(grid, u1, np.ones((2, 4)))
    assert abs(H1 - dirichlet_matrix(grid)).max() < 1e-12
    turn = Reparametrization.from_delta(
        grid, np.concatenate([np.full((grid.m0, grid.m1 + 2, 1), 0.1),
                              np.zeros((grid.m0, grid.m1 + 2, 1))], axis=2)).theta
    assert turn @ (H1 @ turn) == pytest.approx(0.0, abs=1e-12)
    Hm = weighted_dirichlet_matrix(grid, u1, np.ones((2, 4)), np.ones((2, 4)))
    # a constant turn of 0.1 rad costs 0.1^2 times the area of C_h
    assert turn @ (Hm @ turn) == pytest.approx(0.01 * TWO_PI * 3.0, rel=1e-9)


def test_zero_gains_give_the_papers_matrix_and_bad_gains_are_refused():
    grid = CylinderGrid(4, 5)
    H, info = roundness_regularizer(grid, [], [], (0.0, 0.0))
    assert abs(H - dirichlet_matrix(grid)).max() == 0 and info["roundness_median"] is None
    with pytest.raises(OptionError, match="round_gains"):
        NonrigidOptions(round_gains=(1.0,))
    with pytest.raises(OptionError, match="round_gains"):
        NonrigidOptions(round_gains=(-1.0, 0.0))
    with pytest.raises(OptionError, match="positive"):
        weighted_dirichlet_matrix(grid, np.linspace(0, 1, 3), np.zeros((2, 3)))



def test_the_regularizer_stiffens_round_populations_only():
    grid = CylinderGrid(6, 7, TWO_PI)
    rng = np.random.default_rng(9)
    rho0 = Reparametrization.identity(grid)
    theta = 0.05 * rng.normal(size=rho0.n_theta) * rho0.theta_scale()
    round_ = [_Tube(_polar(lambda a, u1, r=r: r + 0 * a)) for r in (1.0, 1.2, 1.4)]
    flat = [_Tube(_ellipse(q)) for q in (1.5, 1.6, 1.7)]
    paper = dirichlet_matrix(grid)
    H_round, info = roundness_regularizer(grid, round_, [_state()] * 3, (20.0, 9.0))
    H_flat, _ = roundness_regularizer(grid, flat, [_state()] * 3, (20.0, 9.0))
    e = [float(theta @ (H @ theta)) for H in (paper, H_round, H_flat)]
    assert info["roundness_median"] == pytest.approx(1.0) and info["sameness_min"] > 0.99
    assert e[1] > 5 * e[0] and e[2] == pytest.approx(e[0], rel=1e-6)
