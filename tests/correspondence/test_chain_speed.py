"""The batched chain's fast kernels equal their plain definitions (issue 18).

The speed-up of :class:`PopulationChain` (blocked surface kernel, batched
quaternion Jacobians, shared fold Jacobians, the MDL gradient over the modes
above the cut-off) must not change results beyond round-off: each kernel is
checked against an independent formulation (the sparse B-spline basis, the
per-shape quaternion functions, the full ``sum_k w_k q_k q_k^T`` product).
"""

import numpy as np
import pytest

from igl_tubecorr.bspline import (
    KERNEL_BLOCK,
    BSplineSurface,
    CylinderGrid,
    Reparametrization,
    basis_matrix,
    tensor_evaluate,
)
from igl_tubecorr.correspondence.chain import PopulationChain
from igl_tubecorr.correspondence.surfaces import landmark_params
from igl_tubecorr.correspondence.transforms import (
    TWO_PI,
    quat_matrices,
    quat_matrix_jacobian,
    quat_matrix_jacobians,
    quat_to_matrix,
)
from igl_tubecorr.model import mdl_gradient, pca


def _surfaces(n, grid, rng):
    return [BSplineSurface(grid, rng.normal(size=(grid.n_ctrl, 3))) for _ in range(n)]


def test_blocked_surface_kernel_equals_the_sparse_basis_product():
    rng = np.random.default_rng(3)
    g = CylinderGrid(8, 9, 5.0)
    surfs = _surfaces(3, g, rng)
    n = KERNEL_BLOCK + 123  # more than one block, a partial last one
    W = np.column_stack([rng.uniform(-7, 13, 3 * n), rng.uniform(0, 5.0, 3 * n)])
    W[:5, 1] = [0.0, 5.0, 5.0, 0.0, 2.5]  # the ends of the cylinder
    P = np.concatenate([s.P for s in surfs])
    X, D = tensor_evaluate(g, P, W[:, 0], W[:, 1], n)
    for i, s in enumerate(surfs):
        Wi = W[i * n:(i + 1) * n]
        Wi0 = np.column_stack([np.mod(Wi[:, 0], TWO_PI), Wi[:, 1]])
        B = basis_matrix(Wi0, g)
        Bu = basis_matrix(Wi0, g, du=(1, 0))
        Bv = basis_matrix(Wi0, g, du=(0, 1))
        scale = np.abs(s.P).max()
        np.testing.assert_allclose(X[i * n:(i + 1) * n], B @ s.P, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(D[i * n:(i + 1) * n, :, 0], Bu @ s.P, rtol=0,
                                   atol=1e-12 * scale)
        np.testing.assert_allclose(D[i * n:(i + 1) * n, :, 1], Bv @ s.P, rtol=0,
                                   atol=1e-12 * scale)


def test_batched_quaternion_matrices_and_jacobians_equal_the_per_shape_ones():
    rng = np.random.default_rng(4)
    q = rng.normal(size=(7, 4))
    R = quat_matrices(q)
    J = quat_matrix_jacobians(q)
    for i in range(len(q)):
        np.testing.assert_allclose(R[i], quat_to_matrix(q[i]), rtol=0, atol=1e-15)
        np.testing.assert_allclose(J[i], quat_matrix_jacobian(q[i]), rtol=0, atol=1e-14)
    with pytest.raises(Exception, match="nonzero and finite"):
        quat_matrices(np.vstack([q, np.zeros(4)]))


@pytest.mark.parametrize("lc", [1e-6, 1e-2, 10.0])  # most, some, no modes above the cut-off
def test_mdl_gradient_over_the_big_modes_equals_the_full_product(lc):
    rng = np.random.default_rng(5)
    X = rng.normal(size=(12, 40, 3)) * np.linspace(0.05, 1.0, 40)[None, :, None]
    mu, G = mdl_gradient(X, lc)
    ns, n_p, _ = X.shape
    _, _, lam, Q = pca(X)
    w = np.where(lam >= lc, 1.0 / np.maximum(lam, 1e-300), 1.0 / lc)
    A = X.reshape(ns, -1)
    ref = 2.0 * (((Q * w) @ Q.T) @ (A - A.mean(0))) / ((ns - 1) * n_p)
    ref -= ref.mean(0, keepdims=True)
    np.testing.assert_allclose(G.reshape(ns, -1), ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_fold_guard_and_barrier_share_the_jacobians_of_one_theta():
    rng = np.random.default_rng(6)
    g = CylinderGrid(4, 5, TWO_PI)
    surfs = _surfaces(3, CylinderGrid(8, 9, TWO_PI), rng)
    U = landmark_params(60, TWO_PI)
    ch = PopulationChain(surfs, U, rho_grid=g, fold_samples=3)
    rho = Reparametrization(g)
    th = np.array([np.asarray(rho.theta) + 0.05 * rng.normal(size=len(rho.theta))
                   for _ in range(3)])
    d1 = ch.min_jacobian_det(th)
    v1, g1 = ch.fold_barrier(th, 0.9)
    th2 = th.copy()
    th2[1] *= 1.5  # a new theta is not served from the cache
    d2 = ch.min_jacobian_det(th2)
    assert d2[0] == d1[0] and d2[1] != d1[1]
    ch._jac_cache = None
    v3, g3 = ch.fold_barrier(th, 0.9)
    np.testing.assert_array_equal(v1, v3)
    np.testing.assert_array_equal(g1, g3)
    ref = [Reparametrization(g, t).min_jacobian_det(3, U=U) for t in th]
    np.testing.assert_allclose(d1, ref, rtol=1e-12)
