import re

import numpy as np
import pytest

from igl_tubecorr.errors import OptionError, TubecorrError
from igl_tubecorr.model import (
    ShapeModel,
    default_lambda_c,
    description_length,
    mdl_gradient,
    pca,
    population_size,
)
from igl_tubecorr.model.mdl import resolve_lambda_c


def _population(ns=8, n_p=50, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.standard_normal((n_p, 3))
    modes = rng.standard_normal((3, n_p, 3))
    coef = rng.standard_normal((ns, 3)) * np.array([3.0, 1.0, 0.3])
    X = base[None] + np.einsum("sm,mpk->spk", coef, modes)
    return X + 0.01 * rng.standard_normal(X.shape)


def test_pca_matches_covariance_eigendecomposition():
    X = _population()
    ns, n_p, _ = X.shape
    mean, modes, lam, _ = pca(X)
    A = X.reshape(ns, -1)
    C = np.cov(A.T)  # (3 n_p)^2, the "traditional" way
    w = np.sort(np.linalg.eigvalsh(C))[::-1][: ns - 1]
    np.testing.assert_allclose(lam, w / n_p, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(mean, X.mean(axis=0))
    M = modes.reshape(ns - 1, -1)
    np.testing.assert_allclose(M @ M.T, np.eye(ns - 1), atol=1e-8)
    # modes are eigenvectors of C
    np.testing.assert_allclose(C @ M[0], w[0] * M[0], rtol=1e-6, atol=1e-8)


def test_description_length_piecewise():
    lc = 2.0
    assert description_length([8.0, 2.0, 1.0, 0.0], lc) == pytest.approx(
        (1 + np.log(4.0)) + 1.0 + 0.5
    )
    with pytest.raises(OptionError, match=re.escape("lambda_c must be a positive number")):
        resolve_lambda_c(0.0, 1.0)


def test_mdl_gradient_finite_differences():
    X = _population(ns=6, n_p=20)
    lc = 0.05
    mu, g = mdl_gradient(X, lc)
    rng = np.random.default_rng(1)
    for _ in range(5):
        D = rng.standard_normal(X.shape)
        h = 1e-4
        fd = (mdl_gradient(X + h * D, lc)[0] - mdl_gradient(X - h * D, lc)[0]) / (2 * h)
        assert np.sum(g * D) == pytest.approx(fd, rel=1e-5, abs=1e-8)


def test_mdl_gradient_taylor_second_order():
    X = _population(ns=5, n_p=15, seed=3)
    lc = 0.02
    mu, g = mdl_gradient(X, lc)
    D = np.random.default_rng(2).standard_normal(X.shape)
    errs = []
    for h in [1e-2, 5e-3, 2.5e-3]:
        errs.append(abs(mdl_gradient(X + h * D, lc)[0] - mu - h * np.sum(g * D)))
    # O(h^2): halving h quarters the remainder
    assert errs[1] / errs[0] < 0.35 and errs[2] / errs[1] < 0.35


def test_mdl_invariant_to_translation_of_all_shapes():
    X = _population()
    mu1, g = mdl_gradient(X, 0.1)
    mu2, _ = mdl_gradient(X + np.array([5.0, -2.0, 1.0]), 0.1)
    assert mu1 == pytest.approx(mu2)
    # gradient sums to zero over shapes (centring)
    np.testing.assert_allclose(g.sum(axis=0), 0.0, atol=1e-10)


def test_shape_model_reconstruct_project_sample():
    X = _population(ns=10)
    m = ShapeModel().fit(X)
    np.testing.assert_allclose(m.reconstruct(m.scores_), X, atol=1e-8)
    np.testing.assert_allclose(m.eigenvalues_, m.variances_ * X.shape[1])
    assert m.n_modes_for(0.99) <= 4
    S = m.sample(500, rng=0)
    assert S.shape == (500,) + X.shape[1:]
    b = m.project(S)
    np.testing.assert_allclose(np.var(b, axis=0, ddof=1)[:2] / m.eigenvalues_[:2], 1.0, atol=0.2)
    assert np.array_equal(m.sample(3, rng=7), m.sample(3, rng=7))


def test_population_size_and_default_lambda_c():
    X = _population()
    s = population_size(X)
    assert population_size(2.0 * X) == pytest.approx(2 * s)
    assert default_lambda_c(2 * s) == pytest.approx(4 * default_lambda_c(s))
    with pytest.raises(TubecorrError, match=re.escape("at least 2 shapes")):
        pca(X[:1])
