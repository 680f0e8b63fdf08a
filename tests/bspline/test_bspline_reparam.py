"""Tests of the reparametrization rho (eqs. 30–32) and its Dirichlet regularizer (eqs. 34–36)."""

import re

import numpy as np
import pytest

from igl_tubecorr.bspline import (
    CylinderGrid,
    Reparametrization,
    dirichlet_matrix,
    expansion_matrix,
)
from igl_tubecorr.bspline.basis import BSplineInputError

TWO_PI = 2 * np.pi


def _angle_diff(a, b):
    return np.mod(a - b + np.pi, TWO_PI) - np.pi


def _random_rho(grid, scale=0.05, seed=0):
    rng = np.random.default_rng(seed)
    rho = Reparametrization.identity(grid)
    return Reparametrization(grid, scale * rng.normal(size=rho.n_theta) * rho.theta_scale())


def _random_U(rng, n, h):
    U = np.column_stack([rng.uniform(0, TWO_PI, n), rng.uniform(0, h, n)])
    U[:10, 1] = 0.0
    U[10:20, 1] = h
    U[20:30, 0] = 0.0
    return U


def test_parameter_count_and_layout():
    g = CylinderGrid(6, 5, 3.0)
    rho = Reparametrization(g)
    assert rho.n_theta == 6 * 7 + 6 * 3
    assert rho.theta.shape == (rho.n_theta,) and not rho.theta.flags.writeable
    assert rho.delta.shape == (6, 7, 2)
    E = expansion_matrix(g)
    assert E.shape == (2 * g.n_ctrl, rho.n_theta)
    s = rho.theta_scale()
    assert s[0] == pytest.approx(TWO_PI / 6) and s[-1] == pytest.approx(3.0 / 4)
    with pytest.raises(BSplineInputError, match=re.escape("theta must have 60 entries")):
        Reparametrization(g, np.zeros(59))


@pytest.mark.parametrize("m0, m1", [(3, 2), (3, 3), (6, 5), (8, 9)])
def test_constraints_hold_and_ends_are_preserved(m0, m1):
    h = 4.0
    g = CylinderGrid(m0, m1, h)
    rho = _random_rho(g, 0.1, seed=m0 + m1)
    d = rho.delta[..., 1]  # columns are rows j = -1..m1
    np.testing.assert_array_equal(d[:, 1], 0.0)  # j = 0
    np.testing.assert_array_equal(d[:, m1], 0.0)  # j = m1 - 1
    np.testing.assert_array_equal(d[:, 0], -d[:, 2])  # j = -1 mirrors j = 1
    np.testing.assert_array_equal(d[:, m1 + 1], -d[:, m1 - 1])  # j = m1 mirrors m1 - 2
    u0 = np.linspace(0, TWO_PI, 50, endpoint=False)
    for end in (0.0, h):
        Up = rho.evaluate(np.column_stack([u0, np.full(50, end)]))
        np.testing.assert_allclose(Up[:, 1], end, atol=1e-14)
    # the angular component is free at the ends: the boundary circles may rotate
    if m1 > 2:
        Up = rho.evaluate(np.column_stack([u0, np.zeros(50)]))
        assert np.abs(_angle_diff(Up[:, 0], u0)).max() > 1e-4


def test_identity_and_wrapping():
    g = CylinderGrid(6, 5, 3.0)
    rho = Reparametrization.identity(g)
    rng = np.random.default_rng(1)
    U = _random_U(rng, 200, 3.0)
    np.testing.assert_allclose(rho.evaluate(U), U, atol=1e-14)
    np.testing.assert_allclose(rho.evaluate(U + [TWO_PI, 0]), U, atol=1e-12)
    J = rho.jacobian_u(U)
    np.testing.assert_allclose(J, np.broadcast_to(np.eye(2), J.shape), atol=1e-14)
    assert rho.min_jacobian_det() == pytest.approx(1.0, abs=1e-14)
    # a constant shift of delta^(0) is a rotation, wrapped into [0, 2pi)
    th = np.zeros(rho.n_theta)
    th[: g.n_ctrl] = 1.0
    Up = Reparametrization(g, th).evaluate(U)
    assert np.all((Up[:, 0] >= 0) & (Up[:, 0] < TWO_PI))
    np.testing.assert_allclose(_angle_diff(Up[:, 0], U[:, 0]), 1.0, atol=1e-13)


def test_matches_eq30_with_unrolled_knots():
    # eq. (30) literally: i = -1..m0+1 with unrolled knots kappa_i = i Delta0 (the identities
    # of eq. 31 for delta), then u0 modulo 2pi
    from igl_tubecorr.bspline import bspline_kernel

    g = CylinderGrid(5, 4, 2.5)
    rho = _random_rho(g, 0.1, seed=2)
    U = _random_U(np.random.default_rng(3), 100, 2.5)
    d0, d1 = g.spacing
    D = rho.delta
    out = np.zeros_like(U)
    for i in range(-1, g.m0 + 2):
        for j in range(-1, g.m1 + 1):
            kappa = np.array([i * d0, j * d1])
            w = bspline_kernel(U[:, 0] / d0 - i) * bspline_kernel(U[:, 1] / d1 - j)
            out += w[:, None] * (kappa + D[i % g.m0, j + 1])
    Up = rho.evaluate(U)
    np.testing.assert_allclose(_angle_diff(Up[:, 0], out[:, 0]), 0.0, atol=1e-13)
    np.testing.assert_allclose(Up[:, 1], np.clip(out[:, 1], 0, 2.5), atol=1e-13)
    np.testing.assert_allclose(out - U, rho.displacement(U), atol=1e-13)


def test_theta_matrix_gives_the_displacement():
    g = CylinderGrid(6, 5, 3.0)
    rho = _random_rho(g, 0.05, seed=4)
    U = _random_U(np.random.default_rng(5), 80, 3.0)
    A = rho.theta_matrix(U)
    assert A.shape == (160, rho.n_theta) and A.format == "csr"
    np.testing.assert_allclose((A @ rho.theta).reshape(-1, 2), rho.displacement(U), atol=1e-14)


def test_jacobian_u_by_finite_differences_and_taylor():
    g = CylinderGrid(6, 5, 3.0)
    rho = _random_rho(g, 0.05, seed=6)
    rng = np.random.default_rng(7)
    U = np.column_stack([rng.uniform(0, TWO_PI, 60), rng.uniform(0.05, 2.95, 60)])
    J = rho.jacobian_u(U)
    assert J.shape == (60, 2, 2)
    e = 1e-6
    for c in range(2):
        step = np.zeros(2)
        step[c] = e
        a, b = rho.evaluate(U + step), rho.evaluate(U - step)
        fd = np.column_stack([_angle_diff(a[:, 0], b[:, 0]), a[:, 1] - b[:, 1]]) / (2 * e)
        np.testing.assert_allclose(J[:, :, c], fd, atol=1e-7)
    v = rng.normal(size=(60, 2))
    errs = []
    for t in (1e-2, 5e-3):
        a, b = rho.evaluate(U + t * v), rho.evaluate(U)
        r = np.column_stack([_angle_diff(a[:, 0], b[:, 0]), a[:, 1] - b[:, 1]])
        errs.append(np.abs(r - t * np.einsum("nab,nb->na", J, v)).max())
    assert 3.0 < errs[0] / errs[1] < 5.0
    np.testing.assert_allclose(
        rho.jacobian_det(U), J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    )


def test_vjp_theta_by_finite_differences():
    g = CylinderGrid(6, 5, 3.0)
    rho = _random_rho(g, 0.05, seed=8)
    rng = np.random.default_rng(9)
    U = _random_U(rng, 120, 3.0)
    G = rng.normal(size=(120, 2))
    grad = rho.vjp_theta(U, G)
    assert grad.shape == (rho.n_theta,)
    # L(theta) = sum G . rho(U), finite differences along random directions and along axes
    base = rho.evaluate(U)

    def L_minus_base(theta):
        Up = Reparametrization(g, theta).evaluate(U)
        d = np.column_stack([_angle_diff(Up[:, 0], base[:, 0]), Up[:, 1] - base[:, 1]])
        return float(np.sum(G * d))

    e = 1e-6
    for k in list(range(0, rho.n_theta, 7)) + [rho.n_theta - 1]:
        dt = np.zeros(rho.n_theta)
        dt[k] = e
        fd = (L_minus_base(rho.theta + dt) - L_minus_base(rho.theta - dt)) / (2 * e)
        assert fd == pytest.approx(grad[k], abs=1e-7)
    np.testing.assert_allclose(grad, rho.theta_matrix(U).T @ G.ravel(), atol=1e-12)
    with pytest.raises(BSplineInputError, match="G must have the shape of U"):
        rho.vjp_theta(U, G[:-1])


@pytest.mark.parametrize("m0, m1", [(3, 3), (6, 5), (5, 8)])
def test_refine_is_exact(m0, m1):
    h = 2.0 + m1 / 3
    g = CylinderGrid(m0, m1, h)
    rho = _random_rho(g, 0.08, seed=m0 * m1)
    fine = rho.refine()
    assert fine.grid == g.refined()
    U = _random_U(np.random.default_rng(10), 400, h)
    a, b = rho.evaluate(U), fine.evaluate(U)
    np.testing.assert_allclose(_angle_diff(a[:, 0], b[:, 0]), 0.0, atol=1e-12)
    np.testing.assert_allclose(a[:, 1], b[:, 1], atol=1e-12)
    np.testing.assert_allclose(fine.jacobian_u(U), rho.jacobian_u(U), atol=1e-11)
    # the refined displacements satisfy the constraints exactly (from_delta checks them)
    Reparametrization.from_delta(fine.grid, fine.delta)
    assert rho.dirichlet_energy()[0] == pytest.approx(fine.dirichlet_energy()[0], rel=1e-10)


def test_from_delta_round_trip_and_rejection():
    g = CylinderGrid(6, 5)
    rho = _random_rho(g, 0.05, seed=11)
    again = Reparametrization.from_delta(g, rho.delta)
    np.testing.assert_array_equal(again.theta, rho.theta)
    bad = rho.delta
    bad[2, 1, 1] = 0.01  # row j = 0 must not move axially
    with pytest.raises(BSplineInputError, match=re.escape("violates the boundary constraints")):
        Reparametrization.from_delta(g, bad)


def _dirichlet_by_quadrature(rho, n=12):
    """Dense tensor Gauss quadrature of eq. (34) on every knot cell."""
    g = rho.grid
    d0, d1 = g.spacing
    x, w = np.polynomial.legendre.leggauss(n)
    a = (np.arange(g.m0)[:, None] * d0 + d0 * (x + 1) / 2).ravel()
    wa = np.tile(w * d0 / 2, g.m0)
    b = (np.arange(g.m1 - 1)[:, None] * d1 + d1 * (x + 1) / 2).ravel()
    wb = np.tile(w * d1 / 2, g.m1 - 1)
    A, Bq = np.meshgrid(a, b, indexing="ij")
    W = np.outer(wa, wb).ravel()
    U = np.column_stack([A.ravel(), Bq.ravel()])
    J = rho.jacobian_u(U) - np.eye(2)  # derivatives of the displacement field
    return float(np.sum(W * np.sum(J**2, axis=(1, 2))))


@pytest.mark.parametrize("m0, m1, h", [(3, 2, TWO_PI), (3, 3, 2.0), (6, 5, 3.0), (8, 12, 9.0)])
def test_dirichlet_matrix_matches_quadrature(m0, m1, h):
    g = CylinderGrid(m0, m1, h)
    rho = _random_rho(g, 0.1, seed=m0 + 3 * m1)
    H = dirichlet_matrix(g)
    assert H.shape == (rho.n_theta, rho.n_theta) and H.format == "csr"
    assert abs(H - H.T).max() < 1e-14
    eta = float(rho.theta @ (H @ rho.theta))
    assert eta == pytest.approx(_dirichlet_by_quadrature(rho), rel=1e-10)
    assert rho.dirichlet_energy()[0] == pytest.approx(eta, rel=1e-12)


def test_dirichlet_null_space_is_a_rotation_and_gradient_is_2H_theta():
    g = CylinderGrid(6, 5, 3.0)
    H = dirichlet_matrix(g)
    rot = np.zeros(H.shape[0])
    rot[: g.n_ctrl] = 0.3
    assert abs(rot @ (H @ rot)) < 1e-12
    ev = np.linalg.eigvalsh(H.toarray())
    assert ev[0] > -1e-12 and ev[1] > 1e-6  # PSD, one-dimensional null space
    rho = _random_rho(g, 0.05, seed=12)
    eta, grad = rho.dirichlet_energy()
    rng = np.random.default_rng(13)
    e = 1e-6
    for _ in range(5):
        v = rng.normal(size=rho.n_theta)
        fp = rho.with_theta(rho.theta + e * v).dirichlet_energy()[0]
        fm = rho.with_theta(rho.theta - e * v).dirichlet_energy()[0]
        assert (fp - fm) / (2 * e) == pytest.approx(grad @ v, rel=1e-7, abs=1e-10)


def test_one_to_one_guard_detects_a_fold():
    g = CylinderGrid(8, 6, 4.0)
    small = _random_rho(g, 0.05, seed=14)
    assert small.is_one_to_one() and 0.5 < small.min_jacobian_det() < 1.5
    # push one interior knot around the cylinder past its neighbours: a fold
    th = np.zeros(small.n_theta)
    th[g.index(3, 2)] = 2.5 * g.spacing[0]
    folded = Reparametrization(g, th)
    assert folded.min_jacobian_det() < 0
    assert not folded.is_one_to_one()
    # the same along the axis (free axial parameters come after the N angular ones)
    th = np.zeros(small.n_theta)
    th[g.n_ctrl + 3 * (g.m1 - 2) + 1] = 2.5 * g.spacing[1]  # knot (3, j=2)
    assert not Reparametrization(g, th).is_one_to_one(n=2)
    # eps makes the guard stricter; extra points are checked too
    assert not small.is_one_to_one(eps=small.min_jacobian_det())
    U = np.array([[1.0, 2.0]])
    assert small.min_jacobian_det(U=U) <= small.jacobian_det(U)[0] + 1e-15


def test_empty_point_sets_are_handled():
    rho = _random_rho(CylinderGrid(6, 5), 0.05, seed=15)
    E = np.zeros((0, 2))
    assert rho.evaluate(E).shape == (0, 2) and rho.jacobian_u(E).shape == (0, 2, 2)
    np.testing.assert_array_equal(rho.vjp_theta(E, E), 0.0)
    assert rho.min_jacobian_det(U=E) == rho.min_jacobian_det()


def test_certified_guard_catches_folds_between_samples():
    g = CylinderGrid(12, 9)
    r0 = Reparametrization(g)
    rng = np.random.default_rng(16)
    shallow = []
    for _ in range(400):
        rho = r0.with_theta(0.45 * rng.normal(size=r0.n_theta) * r0.theta_scale())
        if rho.min_jacobian_det(2) > 0 and rho.min_jacobian_det(24) < 0:
            shallow.append(rho)
        if len(shallow) == 3:
            break
    assert len(shallow) == 3  # sampling at 2 per interval misses these folds ...
    for rho in shallow:
        assert rho.is_one_to_one(2, certify=False)
        assert not rho.is_one_to_one(2)  # ... the Bernstein certificate does not


def test_certified_guard_accepts_valid_maps():
    g = CylinderGrid(12, 9)
    r0 = Reparametrization(g)
    assert r0.is_one_to_one()
    rng = np.random.default_rng(17)
    n_valid = 0
    for _ in range(60):
        rho = r0.with_theta(0.3 * rng.normal(size=r0.n_theta) * r0.theta_scale())
        if rho.min_jacobian_det(24) > 0.02:
            n_valid += 1
            assert rho.is_one_to_one()
    assert n_valid > 20


def test_plot_reparametrization_writes_a_png(tmp_path):
    import matplotlib.image

    from igl_tubecorr.bspline import plot_reparametrization

    g = CylinderGrid(3, 4)  # the grid of the paper's Fig. 4
    th = np.zeros(Reparametrization(g).n_theta)
    th[g.index(1, 1)] = 2.5 * g.spacing[0]  # a fold, marked in the picture
    out = tmp_path / "sub" / "rho.png"
    plot_reparametrization(Reparametrization(g, th), out, title="fold")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(out)
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert list(out.parent.iterdir()) == [out]  # no temporary file left behind
