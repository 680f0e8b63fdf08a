"""Tests of cylindrical B-spline surfaces and their least-squares fit (eqs. 4–6)."""

import logging
import re

import numpy as np
import pytest

from igl_tubecorr.bspline import (
    BSplineSurface,
    CylinderGrid,
    fit_mesh,
    fit_surface,
    uniform_parameters,
)
from igl_tubecorr.bspline.basis import BSplineInputError
from igl_tubecorr.errors import OptionError

TWO_PI = 2 * np.pi


def bent_elliptic_tube(U, h=TWO_PI):
    """An analytic tube: elliptic cross-section of varying size along a circular arc."""
    u0, u1 = U[:, 0], U[:, 1]
    s = u1 / h
    R, arc = 3.0, 1.2
    phi = arc * s
    c = np.column_stack([R * (1 - np.cos(phi)), np.zeros_like(phi), R * np.sin(phi)])
    N = np.column_stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)])
    Bv = np.tile([0.0, 1.0, 0.0], (len(s), 1))
    r = 1.0 + 0.25 * np.sin(TWO_PI * s)
    return c + (r * np.cos(u0))[:, None] * N * 1.0 + (r * 0.6 * np.sin(u0))[:, None] * Bv


def tube_mesh(n_around, n_along, h=TWO_PI):
    """Triangulated ``bent_elliptic_tube`` with its exact per-vertex parameters."""
    i, j = np.meshgrid(np.arange(n_around), np.arange(n_along), indexing="ij")
    u = np.column_stack([TWO_PI * i.ravel() / n_around, h * j.ravel() / (n_along - 1)])
    ii, jj = np.meshgrid(np.arange(n_around), np.arange(n_along - 1), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    i1 = (ii + 1) % n_around
    a, b, c, d = ii * n_along + jj, i1 * n_along + jj, i1 * n_along + jj + 1, ii * n_along + jj + 1
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.int64)
    return bent_elliptic_tube(u, h), F, u


def _random_surface(rng, g):
    return BSplineSurface(g, rng.normal(size=(g.n_ctrl, 3)))


def test_evaluate_shapes_dtypes_and_periodicity():
    rng = np.random.default_rng(0)
    s = _random_surface(rng, CylinderGrid(6, 5, 3.0))
    U = np.column_stack([rng.uniform(0, TWO_PI, 40), rng.uniform(0, 3.0, 40)])
    X, D = s.evaluate(U), s.derivatives(U)
    assert X.shape == (40, 3) and D.shape == (40, 3, 2)
    assert X.dtype == np.float64 and X.flags.c_contiguous and np.all(np.isfinite(D))
    np.testing.assert_allclose(s.evaluate(U + [TWO_PI, 0]), X, atol=1e-12)
    np.testing.assert_allclose(s.derivatives(U - [TWO_PI, 0]), D, atol=1e-12)


def test_derivatives_by_finite_differences_and_taylor():
    rng = np.random.default_rng(1)
    s = _random_surface(rng, CylinderGrid(7, 6, 4.0))
    U = np.column_stack([rng.uniform(0, TWO_PI, 60), rng.uniform(0.1, 3.9, 60)])
    D = s.derivatives(U)
    e = 1e-6
    for c in range(2):
        step = np.zeros(2)
        step[c] = e
        fd = (s.evaluate(U + step) - s.evaluate(U - step)) / (2 * e)
        np.testing.assert_allclose(D[..., c], fd, atol=1e-7)
    # Taylor: |x(u + t v) - x(u) - t Dx v| = O(t^2)
    v = rng.normal(size=(60, 2))
    errs = []
    for t in (1e-2, 5e-3):
        r = s.evaluate(U + t * v) - s.evaluate(U) - t * np.einsum("nkc,nc->nk", D, v)
        errs.append(np.abs(r).max())
    assert 3.0 < errs[0] / errs[1] < 5.0


def test_second_derivatives_and_combined_evaluation_by_finite_differences():
    rng = np.random.default_rng(11)
    s = _random_surface(rng, CylinderGrid(6, 5, 4.0))
    U = np.column_stack([rng.uniform(0, TWO_PI, 50), rng.uniform(0.1, 3.9, 50)])
    H = s.second_derivatives(U)
    assert H.shape == (50, 3, 2, 2)
    np.testing.assert_allclose(H[..., 0, 1], H[..., 1, 0])
    e = 1e-5
    for c in range(2):
        step = np.zeros(2)
        step[c] = e
        fd = (s.derivatives(U + step) - s.derivatives(U - step)) / (2 * e)
        np.testing.assert_allclose(H[..., c], fd, atol=1e-6)
    X, D = s.evaluate_with_derivatives(U)
    np.testing.assert_allclose(X, s.evaluate(U), atol=1e-13)
    np.testing.assert_allclose(D, s.derivatives(U), atol=1e-12)
    # the gathered evaluation equals the sparse basis matrix product
    from igl_tubecorr.bspline import basis_matrix

    np.testing.assert_allclose(X, basis_matrix(U, s.grid) @ s.P, atol=1e-13)


def test_fit_reproduces_a_b_spline_surface_exactly():
    rng = np.random.default_rng(2)
    g = CylinderGrid(8, 6, 5.0)
    s = _random_surface(rng, g)
    U = uniform_parameters(2000, 5.0)
    fitted = fit_surface(U, s.evaluate(U), g)
    np.testing.assert_allclose(fitted.P, s.P, atol=1e-9)
    V = np.column_stack([rng.uniform(0, TWO_PI, 100), rng.uniform(0, 5.0, 100)])
    np.testing.assert_allclose(fitted.evaluate(V), s.evaluate(V), atol=1e-10)


def test_fit_is_equivariant_under_rigid_motion():
    rng = np.random.default_rng(3)
    g = CylinderGrid(8, 5)
    U = uniform_parameters(1500, TWO_PI)
    X = bent_elliptic_tube(U)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    t = np.array([10.0, -4.0, 2.5])
    a = fit_surface(U, X, g)
    b = fit_surface(U, X @ Q.T + t, g)
    np.testing.assert_allclose(b.P, a.P @ Q.T + t, atol=1e-9)


def test_fit_error_falls_as_the_grid_is_refined_on_an_analytic_tube():
    U = uniform_parameters(6000, TWO_PI)
    X = bent_elliptic_tube(U)
    Ue = uniform_parameters(3001, TWO_PI)
    Xe = bent_elliptic_tube(Ue)
    g = CylinderGrid(6, 4)
    errs = []
    for _ in range(3):
        s = fit_surface(U, X, g)
        errs.append(np.sqrt(np.mean(np.sum((s.evaluate(Ue) - Xe) ** 2, axis=1))))
        g = g.refined()
    # cubic splines: error O(Delta^4); demand at least a factor 6 per halving
    assert errs[0] / errs[1] > 6 and errs[1] / errs[2] > 6, errs
    assert errs[2] < 1e-3


def test_refine_is_exact_everywhere():
    rng = np.random.default_rng(4)
    s = _random_surface(rng, CylinderGrid(5, 4, 2.0))
    r = s.refine()
    assert (r.grid.m0, r.grid.m1) == (10, 7)
    U = np.column_stack([rng.uniform(-TWO_PI, 2 * TWO_PI, 500), rng.uniform(0, 2.0, 500)])
    U[:20, 1] = 0.0
    U[20:40, 1] = 2.0
    np.testing.assert_allclose(r.evaluate(U), s.evaluate(U), atol=1e-12)
    np.testing.assert_allclose(r.derivatives(U), s.derivatives(U), atol=1e-11)


def test_underdetermined_fit_adds_a_tiny_membrane_term(caplog):
    g = CylinderGrid(8, 6)
    U = uniform_parameters(30, TWO_PI)  # fewer samples than the 64 control points
    X = bent_elliptic_tube(U)
    with caplog.at_level(logging.INFO, logger="igl_tubecorr.bspline.surface"):
        s = fit_surface(U, X, g)
    assert "singular" in caplog.text
    assert np.all(np.isfinite(s.P))
    assert np.abs(s.evaluate(U) - X).max() < 1e-4  # the samples are still interpolated


def test_fit_with_unsupported_control_points_stays_bounded():
    g = CylinderGrid(8, 9)
    U = uniform_parameters(4000, TWO_PI)
    U = U[U[:, 1] < 0.5 * TWO_PI]  # no samples on the upper half
    X = bent_elliptic_tube(U)
    s = fit_surface(U, X, g)
    assert np.abs(s.evaluate(U) - X).max() < 1e-2
    assert np.abs(s.P).max() < 10 * np.abs(X).max()


def test_smoothing_trades_accuracy_for_smoothness():
    g = CylinderGrid(16, 9)
    U = uniform_parameters(3000, TWO_PI)
    X = bent_elliptic_tube(U) + np.random.default_rng(5).normal(scale=0.05, size=(3000, 3))
    from igl_tubecorr.bspline import membrane_matrix

    K = membrane_matrix(g)
    energies, residuals = [], []
    for lam in (0.0, 1e-3, 1e-1):
        s = fit_surface(U, X, g, smoothing=lam)
        energies.append(np.trace(s.P.T @ (K @ s.P)))
        residuals.append(np.mean(np.sum((s.evaluate(U) - X) ** 2, axis=1)))
    assert energies[0] > energies[1] > energies[2]
    assert residuals[0] < residuals[1] < residuals[2]


def test_fit_surface_rejects_bad_input():
    g = CylinderGrid(6, 4)
    U = uniform_parameters(100, TWO_PI)
    with pytest.raises(BSplineInputError, match=re.escape("found shape (99, 3) for 100")):
        fit_surface(U, np.zeros((99, 3)), g)
    with pytest.raises(OptionError, match=re.escape("smoothing must be a finite number >= 0")):
        fit_surface(U, np.zeros((100, 3)), g, smoothing=-1.0)
    with pytest.raises(OptionError, match="grid must be a CylinderGrid"):
        fit_surface(U, np.zeros((100, 3)), (6, 4))
    with pytest.raises(BSplineInputError, match=re.escape("(56, k) array for a 8x5 grid")):
        BSplineSurface(CylinderGrid(8, 5), np.zeros((10, 3)))


def test_fit_mesh_error_falls_with_grid_refinement():
    V, F, u = tube_mesh(96, 49)
    rms, mx = [], []
    for g in (CylinderGrid(4, 3), CylinderGrid(8, 5), CylinderGrid(16, 9)):
        s, err = fit_mesh(V, F, u, g, n_samples=3000)
        assert isinstance(s, BSplineSurface) and s.grid == g
        assert set(err) >= {"rms", "max", "rms_param", "max_param"}
        assert 0 <= err["rms"] <= err["max"]
        rms.append(err["rms"])
        mx.append(err["max"])
    assert rms[0] > 3 * rms[1] > 9 * rms[2], rms
    assert mx[0] > mx[2]
    # the finest fit is within a fraction of the mesh's own chord error
    assert rms[2] < 0.01


def test_fit_mesh_unmeasured_is_the_same_fit():
    """``n_eval=0`` skips the error, not the fit: the same control points."""
    V, F, u = tube_mesh(48, 25)
    g = CylinderGrid(8, 5)
    s, err = fit_mesh(V, F, u, g, n_samples=2000)
    s0, err0 = fit_mesh(V, F, u, g, n_samples=2000, n_eval=0)
    assert np.array_equal(s.P, s0.P)
    assert "rms" in err and "rms" not in err0
    assert err0["n_eval"] == 0 and err0["n_samples"] == err["n_samples"]


def test_fit_mesh_checks_the_height_and_the_mesh():
    V, F, u = tube_mesh(16, 9)
    with pytest.raises(OptionError, match="differs from the grid height"):
        fit_mesh(V, F, u, CylinderGrid(6, 4), height=3.0)
    with pytest.raises(BSplineInputError, match="one row per vertex"):
        fit_mesh(V, F, u[:-1], CylinderGrid(6, 4))


def test_fit_mesh_rejects_a_parametrization_taller_than_the_grid():
    V, F, u = tube_mesh(16, 9, h=4 * np.pi)
    with pytest.raises(OptionError, match=re.escape("but the grid height is 6.28319")):
        fit_mesh(V, F, u, CylinderGrid(6, 4))


def test_fit_mesh_on_a_harmonic_parametrization_is_seam_aware_and_rigid_invariant():
    from igl_tubecorr.mesh._testing import bent, tube
    from igl_tubecorr.parametrization import parametrize

    V, F = tube(48, 30, radius=1.0, curve=bent(4.0, 1.0))
    p = parametrize(V, F)
    g = CylinderGrid(16, 9, p.height)
    s, err = fit_mesh(V, F, p.u, g, n_samples=3000)
    # a smooth surface close to the mesh: no seam artefact (that would be ~ the radius)
    assert err["max"] < 0.05 and err["rms"] < 0.01, err
    Q, _ = np.linalg.qr(np.random.default_rng(9).normal(size=(3, 3)))
    if np.linalg.det(Q) < 0:
        Q[:, 0] *= -1
    s2, err2 = fit_mesh(V @ Q.T + 5.0, F, p.u, g, n_samples=3000)
    assert err2["rms"] == pytest.approx(err["rms"], rel=1e-6)
    np.testing.assert_allclose(s2.P, s.P @ Q.T + 5.0, atol=1e-8)


@pytest.mark.slow
def test_fit_mesh_on_a_real_colon_converges(shared_data):
    from igl_tubecorr.mesh import load_mesh
    from igl_tubecorr.parametrization import parametrize

    V, F = load_mesh(shared_data / "gca-colon" / "EdinGCA_3D_00020" / "large-intestine-DSJ-SF-.vtk")
    p = parametrize(V, F)
    rms = []
    for m0, m1 in [(8, 8), (16, 16), (32, 32)]:
        _, err = fit_mesh(V, F, p.u, CylinderGrid(m0, m1, p.height), n_samples=10000)
        rms.append(err["rms"])
    assert rms[0] > rms[1] > rms[2], rms


def test_boundary_samples_keep_fine_grids_from_flaring_at_the_ends():
    # 1,500 samples for 32 x 33 control rows: the outer rows are barely supported
    V, F, u = tube_mesh(128, 65)
    g = CylinderGrid(32, 33)
    _, plain = fit_mesh(V, F, u, g, n_samples=1500, boundary_samples=False)
    _, anchored = fit_mesh(V, F, u, g, n_samples=1500)
    assert anchored["n_samples"] > plain["n_samples"] == 1500
    assert anchored["max"] < 0.01 < plain["max"], (plain, anchored)


def test_normals_point_outward_on_the_unit_cylinder():
    # x = (cos u0, sin u0, u1): x_u0 x x_u1 = (cos u0, sin u0, 0), the outward normal
    g = CylinderGrid(16, 5)
    U = uniform_parameters(3000, TWO_PI)
    s = fit_surface(U, np.column_stack([np.cos(U[:, 0]), np.sin(U[:, 0]), U[:, 1]]), g)
    V = uniform_parameters(200, TWO_PI)
    N = s.normals(V)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-12)
    radial = np.column_stack([np.cos(V[:, 0]), np.sin(V[:, 0]), np.zeros(200)])
    assert np.einsum("ij,ij->i", N, radial).min() > 0.999


def test_fit_error_falls_with_grid_refinement_on_a_phantom():
    # issue 4 section 7: a beam phantom (rounded-rectangular section, 100 mm long)
    from igl_tubecorr.parametrization import parametrize
    from igl_tubecorr.phantoms import make_population

    V, F = make_population("beams", n=1, n_vertices=3000).meshes[0]
    p = parametrize(V, F)
    rms = []
    for m0 in (4, 8, 16, 32):
        _, err = fit_mesh(V, F, p.u, CylinderGrid(m0, m0 // 2 + 1, p.height), n_samples=4000)
        rms.append(err["rms"])
    assert all(rms[k] > 1.5 * rms[k + 1] for k in range(3)), rms
    assert rms[-1] < 0.05  # mm, for a 10-20 mm wide beam
