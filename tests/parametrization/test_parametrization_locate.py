"""Seam-aware point location and surface sampling (igl_tubecorr.parametrization.locate)."""

import numpy as np
import pytest

from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.errors import ParametrizationError
from igl_tubecorr.parametrization import (
    CylinderParametrization,
    Locator,
    face_u,
    flipped_faces,
    locate,
    sample_surface,
)

TWO_PI = 2 * np.pi


def _jittered_grid(n_around=40, n_along=15, seed=0, rotate=0.3):
    """A cylinder triangulation with jittered parameters that cross the seam."""
    U, F = cylinder_template(TWO_PI, n_around=n_around, n_along=n_along)
    rng = np.random.default_rng(seed)
    du = np.array([TWO_PI / n_around, TWO_PI / (n_along - 1)])
    inner = (U[:, 1] > 1e-9) & (U[:, 1] < TWO_PI - 1e-9)
    U = U.copy()
    U[:, 0] += rng.uniform(-0.25, 0.25, len(U)) * du[0] + rotate
    U[inner, 1] += rng.uniform(-0.25, 0.25, inner.sum()) * du[1]
    U[:, 0] = np.mod(U[:, 0], TWO_PI)
    V = np.column_stack([np.cos(U[:, 0]), np.sin(U[:, 0]), U[:, 1]])
    return V, F, U


def _unrolled_point(F, u, face, bary):
    p = (face_u(F, u)[face] * bary[:, :, None]).sum(axis=1)
    p[:, 0] = np.mod(p[:, 0], TWO_PI)
    return p


def test_jittered_grid_has_no_flips():
    V, F, U = _jittered_grid()
    assert not flipped_faces(F, U).any()
    # some faces do cross the seam, so the seam paths are exercised
    Fu = face_u(F, U)
    assert (Fu[:, :, 0].max(axis=1) > TWO_PI).any()


def test_locate_reproduces_query_parameters():
    V, F, U = _jittered_grid()
    rng = np.random.default_rng(1)
    Q = np.column_stack([rng.uniform(0, TWO_PI, 5000), rng.uniform(0, TWO_PI, 5000)])
    Q[:50, 0] = rng.uniform(0, 1e-9, 50)  # just right of the seam
    Q[50:100, 0] = TWO_PI - rng.uniform(1e-12, 1e-9, 50)  # just left of it
    face, bary = locate(F, U, Q, height=TWO_PI)
    assert face.dtype == np.int64 and face.shape == (5000,)
    assert bary.shape == (5000, 3) and np.all(bary >= 0)
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-14)
    p = _unrolled_point(F, U, face, bary)
    d = p - Q
    d[:, 0] -= TWO_PI * np.round(d[:, 0] / TWO_PI)
    assert np.abs(d).max() < 1e-12


def test_locate_wraps_u0():
    V, F, U = _jittered_grid()
    Q = np.array([[1.0, 2.0], [3.5, 4.0]])
    f0, b0 = locate(F, U, Q)
    f1, b1 = locate(F, U, Q + [[TWO_PI, 0.0], [-2 * TWO_PI, 0.0]])
    np.testing.assert_array_equal(f0, f1)
    np.testing.assert_allclose(b0, b1, atol=1e-12)


def test_sample_at_vertex_parameters_returns_vertices():
    V, F, U = _jittered_grid(seed=3)
    X = sample_surface(V, F, U, U, height=TWO_PI)
    assert X.shape == V.shape and X.dtype == np.float64
    assert np.abs(X - V).max() < 1e-12


def test_linear_data_reproduced():
    """Data linear in u1 (and in u0 away from the seam) is interpolated exactly."""
    V, F, U = _jittered_grid(seed=4, rotate=0.0)
    rng = np.random.default_rng(5)
    Q = np.column_stack([rng.uniform(0.5, TWO_PI - 0.5, 2000), rng.uniform(0, TWO_PI, 2000)])
    data = np.column_stack([2.0 * U[:, 1] - 1.0, 0.5 * U[:, 0] + 3 * U[:, 1]])
    # u0 of the data must be the unwrapped value: faces near Q do not cross the seam
    p = CylinderParametrization(
        u=U, height=TWO_PI, method="test", F=F, start_loop=np.zeros(0, np.int64),
        end_loop=np.zeros(0, np.int64), V=V,
    )
    out = p.sample(Q, X=data)
    np.testing.assert_allclose(out[:, 0], 2.0 * Q[:, 1] - 1.0, atol=1e-12)
    np.testing.assert_allclose(out[:, 1], 0.5 * Q[:, 0] + 3 * Q[:, 1], atol=1e-12)


def test_points_outside_are_snapped_to_the_boundary():
    V, F, U = _jittered_grid(seed=6)
    Q = np.array([[1.0, -0.5], [2.0, TWO_PI + 0.1], [4.0, 0.0], [5.0, TWO_PI]])
    face, bary, dist = Locator(F, U).locate(Q, return_distance=True)
    p = _unrolled_point(F, U, face, bary)
    # snapped points lie on the boundary lines u1 = 0 and u1 = h (straight here)
    np.testing.assert_allclose(p[:, 1], [0.0, TWO_PI, 0.0, TWO_PI], atol=1e-12)
    np.testing.assert_allclose(p[:, 0], Q[:, 0], atol=1e-12)
    np.testing.assert_allclose(dist, [0.5, 0.1, 0.0, 0.0], atol=1e-12)
    assert np.all(bary >= 0)


def test_bad_queries_raise():
    V, F, U = _jittered_grid()
    with pytest.raises(ParametrizationError, match="query parameters must be"):
        locate(F, U, np.zeros((3, 3)))
    with pytest.raises(ParametrizationError, match="NaN"):
        locate(F, U, np.array([[np.nan, 1.0]]))


def test_cached_locator_follows_the_contents():
    """Repeated calls reuse the tree; changed parameters (even in place) get a new one."""
    from igl_tubecorr.parametrization.locate import cached_locator

    V, F, U = _jittered_grid(seed=7)
    assert cached_locator(F, U) is cached_locator(F.copy(), U.copy())
    Q = np.array([[1.0, 3.0]])
    f0, b0 = locate(F, U, Q)
    U[:, 1] *= 0.5  # in place: the same array object, other contents
    f1, b1 = locate(F, U, Q)
    p = _unrolled_point(F, U, f1, b1)
    np.testing.assert_allclose(p[0, 1], np.clip(3.0, 0, np.pi), atol=1e-12)
    assert cached_locator(F, U) is not cached_locator(F, U * 2)
