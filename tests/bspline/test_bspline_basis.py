"""Tests of the cubic B-spline kernel, the cylindrical basis and its refinement (eqs. 3–5)."""

import re

import numpy as np
import pytest

from igl_tubecorr.bspline import (
    CylinderGrid,
    basis_matrix,
    bspline_kernel,
    gram_matrices_1d,
    refinement_matrix,
    wrap_angle,
)
from igl_tubecorr.bspline.basis import BSplineInputError
from igl_tubecorr.errors import OptionError, TubecorrError

TWO_PI = 2 * np.pi


def _random_U(rng, n, h, *, with_ends=True):
    U = np.column_stack([rng.uniform(0, TWO_PI, n), rng.uniform(0, h, n)])
    if with_ends:
        U[:5, 1] = 0.0
        U[5:10, 1] = h
        U[10:15, 0] = 0.0
    return U


# ------------------------------------------------------------------ kernel


def test_kernel_known_values_and_unit_integral():
    t = np.array([0.0, 0.5, 1.0, -1.0, 1.5, 2.0, 3.0])
    expected = [2 / 3, 23 / 48, 1 / 6, 1 / 6, 1 / 48, 0.0, 0.0]
    np.testing.assert_allclose(bspline_kernel(t), expected, atol=1e-15)
    x, w = np.polynomial.legendre.leggauss(8)
    total = sum(np.sum(w / 2 * bspline_kernel(a + (x + 1) / 2)) for a in range(-2, 2))
    assert abs(total - 1.0) < 1e-14


@pytest.mark.parametrize("order", [1, 2])
def test_kernel_derivatives_by_finite_differences(order):
    t = np.linspace(-2.3, 2.3, 97)
    t = t[np.min(np.abs(t[:, None] - np.array([-2, -1, 0, 1, 2])), axis=1) > 1e-3]
    e = 1e-6
    fd = (bspline_kernel(t + e, order - 1) - bspline_kernel(t - e, order - 1)) / (2 * e)
    np.testing.assert_allclose(bspline_kernel(t, order), fd, atol=1e-8)


def test_kernel_rejects_bad_derivative_order():
    with pytest.raises(OptionError, match=re.escape("derivative must be 0, 1 or 2; got 3")):
        bspline_kernel(0.0, 3)


# ------------------------------------------------------------------ grid


def test_grid_counts_spacing_and_refinement():
    g = CylinderGrid(6, 5, 3.0)
    assert g.n_ctrl == 6 * 7 and g.shape == (6, 7)
    assert g.spacing == pytest.approx((TWO_PI / 6, 3.0 / 4))
    r = g.refined()
    assert (r.m0, r.m1, r.height) == (12, 9, 3.0)
    assert r.spacing == pytest.approx((g.spacing[0] / 2, g.spacing[1] / 2))
    K = g.knots
    assert K.shape == (g.n_ctrl, 2)
    np.testing.assert_allclose(K[g.index(2, -1)], [2 * TWO_PI / 6, -0.75])
    np.testing.assert_allclose(K[g.index(8, 5)], [2 * TWO_PI / 6, 3.75])  # i wraps


def test_grid_for_level_follows_the_refinement_schedule():
    assert (CylinderGrid.for_level(1).m0, CylinderGrid.for_level(1).m1) == (3, 3)
    g3 = CylinderGrid.for_level(3, 4 * np.pi)
    assert (g3.m0, g3.m1) == (12, 21)  # level 1: (3, 6) -> (6, 11) -> (12, 21)


@pytest.mark.parametrize(
    "args, msg",
    [
        ((2, 5), "m0 (knots around) must be an integer >= 3; got 2"),
        ((6, 1), "m1 (knots along, both ends included) must be an integer >= 2; got 1"),
        ((6, 5, -1.0), "height must be a positive finite number; got -1.0"),
    ],
)
def test_grid_validation(args, msg):
    with pytest.raises(OptionError, match=re.escape(msg)):
        CylinderGrid(*args)


# ------------------------------------------------------------------ basis


def _basis_from_kernel(U, g, du=(0, 0)):
    """Dense basis from eq. (4) directly: the kernel at every knot, periodic images summed."""
    d0, d1 = g.spacing
    K = g.knots
    out = np.zeros((U.shape[0], g.n_ctrl))
    for shift in (-TWO_PI, 0.0, TWO_PI):
        a = (U[:, None, 0] - K[None, :, 0] - shift) / d0
        b = (U[:, None, 1] - K[None, :, 1]) / d1
        out += (
            bspline_kernel(a, du[0]) / d0 ** du[0] * bspline_kernel(b, du[1]) / d1 ** du[1]
        )
    return out


@pytest.mark.parametrize("du", [(0, 0), (1, 0), (0, 1), (1, 1)])
def test_basis_matrix_equals_eq4_from_the_kernel(du):
    rng = np.random.default_rng(0)
    g = CylinderGrid(7, 5, 4.0)
    U = _random_U(rng, 200, 4.0)
    B = basis_matrix(U, g, du=du)
    np.testing.assert_allclose(B.toarray(), _basis_from_kernel(U, g, du), atol=1e-13)


def test_basis_matrix_structure_and_partition_of_unity():
    rng = np.random.default_rng(1)
    g = CylinderGrid(8, 6, 5.0)
    U = _random_U(rng, 500, 5.0)
    B = basis_matrix(U, g)
    assert B.format == "csr" and B.shape == (500, g.n_ctrl) and B.dtype == np.float64
    assert np.all(np.diff(B.indptr) == 16) and B.has_sorted_indices
    assert np.all(B.data >= 0)
    np.testing.assert_allclose(np.asarray(B.sum(axis=1)).ravel(), 1.0, atol=1e-14)
    for du in [(1, 0), (0, 1), (2, 0), (0, 2)]:
        s = np.asarray(basis_matrix(U, g, du=du).sum(axis=1)).ravel()
        np.testing.assert_allclose(s, 0.0, atol=1e-11)


def test_basis_reproduces_linear_functions():
    # sum_ij beta(.) kappa_ij = u: the identity of the reparametrization (eq. 30)
    rng = np.random.default_rng(2)
    g = CylinderGrid(6, 4, 3.0)
    U = _random_U(rng, 300, 3.0)
    B = basis_matrix(U, g)
    np.testing.assert_allclose(B @ g.knots[:, 1], U[:, 1], atol=1e-13)


def test_basis_is_periodic_in_u0_values_and_derivatives():
    rng = np.random.default_rng(3)
    g = CylinderGrid(5, 4)
    U = _random_U(rng, 100, TWO_PI)
    for du in [(0, 0), (1, 0), (0, 1)]:
        B = basis_matrix(U, g, du=du).toarray()
        for k in (-2, 1, 3):
            Bk = basis_matrix(U + [k * TWO_PI, 0], g, du=du).toarray()
            np.testing.assert_allclose(Bk, B, atol=1e-12)


def test_basis_is_continuous_across_the_seam():
    g = CylinderGrid(6, 4)
    P = np.random.default_rng(4).normal(size=(g.n_ctrl, 3))
    u1 = np.linspace(0, TWO_PI, 7)
    for du in [(0, 0), (1, 0), (0, 1)]:
        prev = None
        for eps in (1e-3, 1e-5):
            lo = basis_matrix(np.column_stack([np.full(7, TWO_PI - eps), u1]), g, du=du) @ P
            hi = basis_matrix(np.column_stack([np.full(7, eps), u1]), g, du=du) @ P
            jump = np.abs(lo - hi).max()
            if prev is not None:
                assert jump < prev / 50  # the jump vanishes linearly with the gap
            prev = jump
        assert prev < 1e-3


@pytest.mark.parametrize("du", [(1, 0), (0, 1), (2, 0), (0, 2), (1, 1)])
def test_basis_derivatives_by_finite_differences(du):
    rng = np.random.default_rng(5)
    g = CylinderGrid(6, 5, 4.0)
    U = _random_U(rng, 150, 4.0, with_ends=False)
    U[:10, 0] = 1e-3  # near the seam
    U[10:20, 1] = 1e-3  # near the ends (one-sided patches)
    U[20:30, 1] = 4.0 - 1e-3
    P = rng.normal(size=(g.n_ctrl, 3))
    axis = 0 if du[0] else 1
    lower = (du[0] - (axis == 0), du[1] - (axis == 1))
    e = 1e-6
    step = np.zeros(2)
    step[axis] = e
    fd = (basis_matrix(U + step, g, du=lower) @ P - basis_matrix(U - step, g, du=lower) @ P) / (
        2 * e
    )
    scale = np.abs(fd).max()
    np.testing.assert_allclose(basis_matrix(U, g, du=du) @ P, fd, atol=1e-6 * scale)


def test_small_grid_m0_3_sums_wrapped_functions():
    g = CylinderGrid(3, 2)
    U = _random_U(np.random.default_rng(6), 50, TWO_PI)
    B = basis_matrix(U, g)
    assert np.all(np.diff(B.indptr) == 12)  # 3 distinct functions around x 4 rows
    np.testing.assert_allclose(np.asarray(B.sum(axis=1)).ravel(), 1.0, atol=1e-14)
    np.testing.assert_allclose(B.toarray(), _basis_from_kernel(U, g), atol=1e-13)


def test_basis_rejects_bad_parameters():
    g = CylinderGrid(6, 4)
    with pytest.raises(BSplineInputError, match=re.escape("found shape (5, 3)")):
        basis_matrix(np.zeros((5, 3)), g)
    with pytest.raises(TubecorrError, match="NaN"):
        basis_matrix(np.array([[np.nan, 0.0]]), g)


def test_wrap_angle_never_returns_two_pi():
    w = wrap_angle(np.array([-1e-17, TWO_PI, -TWO_PI, 7.0, -0.5]))
    assert np.all((w >= 0) & (w < TWO_PI))
    assert w[0] == 0.0 or w[0] > TWO_PI - 1e-15
    assert w[1] == 0.0 and w[2] == 0.0
    np.testing.assert_allclose(w[[3, 4]], [7.0 - TWO_PI, TWO_PI - 0.5])


# ------------------------------------------------------------------ 1-D integrals and refinement


def test_gram_matrices_match_the_known_b_spline_integrals():
    g = CylinderGrid(9, 12, 5.0)
    d0, d1 = g.spacing
    M0, K0 = gram_matrices_1d(g, 0)
    # int beta(t) beta(t - d) dt and int beta'(t) beta'(t - d) dt, d = 0..3
    m = np.array([2416, 1191, 120, 1]) / 5040
    k = np.array([2 / 3, -1 / 8, -1 / 5, -1 / 120])
    np.testing.assert_allclose(M0[4, 4:8], m * d0, atol=1e-14)
    np.testing.assert_allclose(K0[4, 4:8], k / d0, atol=1e-13)
    np.testing.assert_allclose(M0[0, [8, 7, 6]], m[1:] * d0, atol=1e-14)  # periodic wrap
    M1, K1 = gram_matrices_1d(g, 1)
    assert M1.shape == (14, 14)
    np.testing.assert_allclose(M1[6, 6:10], m * d1, atol=1e-14)  # interior row
    # integrals over [0, h]: the sum of all entries is int 1 du = h, derivative parts 0
    assert M1.sum() == pytest.approx(5.0, abs=1e-12)
    assert M0.sum() == pytest.approx(TWO_PI, abs=1e-12)
    assert abs(K1.sum()) < 1e-12 and abs(K0.sum()) < 1e-12


@pytest.mark.parametrize("m0, m1", [(3, 2), (6, 5), (7, 3)])
def test_refinement_is_exact(m0, m1):
    rng = np.random.default_rng(7)
    g = CylinderGrid(m0, m1, 3.7)
    P = rng.normal(size=(g.n_ctrl, 3))
    S = refinement_matrix(g)
    r = g.refined()
    assert S.shape == (r.n_ctrl, g.n_ctrl)
    U = _random_U(rng, 400, 3.7)
    for du in [(0, 0), (1, 0), (0, 1)]:
        coarse = basis_matrix(U, g, du=du) @ P
        fine = basis_matrix(U, r, du=du) @ (S @ P)
        np.testing.assert_allclose(fine, coarse, atol=1e-12 * max(1, np.abs(coarse).max()))


def test_cell_weights_are_the_local_weights_of_orders_0_and_1():
    from igl_tubecorr.bspline.basis import _local_weights, cell_weights

    s = np.linspace(0.0, 1.0, 101)
    v, d = cell_weights(s, 0.25)
    np.testing.assert_allclose(v, _local_weights(s, 0).T, rtol=0, atol=1e-15)
    np.testing.assert_allclose(d, _local_weights(s, 1).T / 0.25, rtol=0, atol=1e-14)
