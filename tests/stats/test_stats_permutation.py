"""The permutation kernels against the textbook formulas."""

import numpy as np
import pytest
import scipy.stats

from igl_tubecorr._engine import make_engine
from igl_tubecorr.errors import OptionError
from igl_tubecorr.stats.permutation import (
    corrected,
    field_test,
    permutations,
    pillai_test,
    regression_t2,
)


def _hotelling(A, B):
    na, nb = len(A), len(B)
    d = B.mean(0) - A.mean(0)
    S = ((na - 1) * np.cov(A.T) + (nb - 1) * np.cov(B.T)) / (na + nb - 2)
    return na * nb / (na + nb) * d @ np.linalg.solve(S, d), d


@pytest.fixture
def data():
    rng = np.random.default_rng(3)
    Y = rng.standard_normal((17, 6, 3))
    g = np.r_[np.zeros(9), np.ones(8)]
    Y[g == 1, 0] += 2.0
    return Y, g


def test_t2_is_hotelling_and_slope_the_mean_difference(data):
    Y, g = data
    r = field_test(Y, g, permutations(len(g), 99, 0), shrinkage=0.0)
    for j in range(Y.shape[1]):
        t2, d = _hotelling(Y[g == 0, j], Y[g == 1, j])
        assert r["t2"][j] == pytest.approx(t2, rel=1e-9)
        np.testing.assert_allclose(r["slope"][j], d, rtol=1e-9, atol=1e-12)


def test_general_dimension_matches_closed_form_3x3(data):
    Y, g = data
    Yc = Y - Y.mean(0)
    c = g - g.mean()
    Syy = np.einsum("nmi,nmj->mij", Yc, Yc)
    # the 3x3 adjugate against numpy's solve, with the shrinkage
    T3, _ = regression_t2(Yc.reshape(len(g), -1), Syy, c[None], c @ c, shrinkage=0.2,
                          floor=0.0)
    B = np.einsum("n,nmi->mi", c, Yc) / (c @ c)
    S = (Syy - (c @ c) * B[:, :, None] * B[:, None, :]) / (len(g) - 2)
    tr = np.trace(S, axis1=1, axis2=2)
    S = 0.8 * S + (0.2 * tr / 3)[:, None, None] * np.eye(3)
    ref = (c @ c) * np.einsum("mi,mi->m", B, np.linalg.solve(S, B[..., None])[..., 0])
    np.testing.assert_allclose(T3[0], ref, rtol=1e-10)


def test_p_values_follow_the_b_plus_one_rule(data):
    Y, g = data
    perms = permutations(len(g), 199, 5)
    r = field_test(Y, g, perms, shrinkage=0.1)
    # recount by brute force, one permutation at a time, outside the blocks
    Yc = Y - Y.mean(0)
    c = g - g.mean()
    Syy = np.einsum("nmi,nmj->mij", Yc, Yc)
    floor = 1e-12 * np.trace(Syy, axis1=1, axis2=2).mean() / (3 * (len(g) - 1))
    T = np.array([regression_t2(Yc.reshape(len(g), -1), Syy, c[p][None], c @ c,
                                shrinkage=0.1, floor=floor)[0][0] for p in perms])
    for j in (0, 3):
        b = np.sum(T[:, j] >= r["t2"][j] * (1 - 1e-9))
        assert r["p"][j] == pytest.approx((b + 1) / 200)
    assert r["p"].min() >= 1 / 200
    assert r["p"][0] == pytest.approx(1 / 200)  # the shifted point beats every permutation


def test_corrections(data):
    Y, g = data
    r = field_test(Y, g, permutations(len(g), 199, 1))
    np.testing.assert_allclose(corrected(r["t2"], r["p"], r["max_null"], "fdr"),
                               scipy.stats.false_discovery_control(r["p"]))
    pmax = corrected(r["t2"], r["p"], r["max_null"], "max")
    assert np.all(pmax >= r["p"] - 1e-12)  # family-wise p-values are never smaller
    manual = [(np.sum(r["max_null"] >= t * (1 - 1e-9)) + 1) / 200 for t in r["t2"]]
    np.testing.assert_allclose(pmax, manual)
    with pytest.raises(OptionError, match="unknown correction"):
        corrected(r["t2"], r["p"], r["max_null"], "bonferroni")


def test_pillai_is_monotone_in_t2_for_two_groups(data):
    Y, g = data
    Z = Y[:, :, 0]
    perms = permutations(len(g), 299, 2)
    V, p = pillai_test(Z, g, perms)
    r = field_test(Z[:, None, :], g, perms, shrinkage=0.0)
    t2 = r["t2"][0]
    assert V == pytest.approx(t2 / (len(g) - 2 + t2), rel=1e-9)
    assert p == pytest.approx(r["p"][0])


def test_seeded_and_independent_of_the_engine(data):
    Y, g = data
    perms = permutations(len(g), 300, 7)
    np.testing.assert_array_equal(perms, permutations(len(g), 300, 7))
    assert not np.array_equal(perms, permutations(len(g), 300, 8))
    serial = field_test(Y, g, perms)
    with make_engine(2) as engine:
        pooled = field_test(Y, g, perms, engine=engine)
    np.testing.assert_array_equal(serial["p"], pooled["p"])
    np.testing.assert_array_equal(serial["max_null"], pooled["max_null"])
