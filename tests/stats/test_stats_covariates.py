"""Covariate tests: a covariate that drives the radius linearly over a known stretch
(issue 25, population c)."""

import numpy as np
import pytest

from igl_tubecorr.errors import OptionError
from igl_tubecorr.stats import covariate_test, population


@pytest.fixture(scope="module")
def age():
    return np.random.default_rng(5).uniform(20, 80, 30)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_slope_map_where_and_which_way(bulges, dice_of, age, sign):
    # the bulge grows (or shrinks) by 0.03 mm per year of age
    X = bulges.shapes(2.0 + sign * 0.03 * (age - 50), seed=3)
    names = [f"s{i:02d}" for i in range(30)]
    pop = population(X, faces=bulges.F, names=names)
    (r,) = covariate_test(pop, {"age": dict(zip(names, age, strict=True))},
                          n_permutations=299)
    f, s = r["fields"], r["summary"]
    sig = f["significant"] > 0
    assert dice_of(sig, bulges.truth) >= 0.7
    assert np.sum(sig & ~bulges.truth) <= 0.01 * np.sum(~bulges.truth)
    # the slope per year inside the stretch is the generator's, with its sign
    inside = f["normal_slope"][bulges.truth & sig]
    assert np.sign(np.median(inside)) == sign
    assert np.max(np.abs(inside)) == pytest.approx(0.03, rel=0.35)
    assert np.abs(f["normal_slope"][~bulges.truth]).max() < 0.01
    assert s["global"]["p"] < 0.01 and s["covariate"] == "age"
    # the shape at the high quantile has the larger (sign > 0) bulge
    r_hi = np.linalg.norm(r["high"][:, :2], axis=1)[bulges.truth].mean()
    r_lo = np.linalg.norm(r["low"][:, :2], axis=1)[bulges.truth].mean()
    assert np.sign(r_hi - r_lo) == sign
    assert s["quantiles"]["q10"] == pytest.approx(np.quantile(age, 0.1))


def test_random_covariates_rarely_reject(bulges):
    X = bulges.shapes([2.0] * 30, seed=6)
    pop = population(X, faces=bulges.F)
    rejected = empty = 0
    for k in range(20):
        noise = np.random.default_rng(200 + k).standard_normal(30)
        (r,) = covariate_test(pop, dict(zip(pop.names, noise, strict=True)),
                              n_permutations=199, rng=k)
        rejected += r["summary"]["global"]["p"] < 0.05
        empty += r["summary"]["per_point"]["n_significant"] == 0
    assert rejected <= 3
    assert empty >= 18


def test_refuses_a_constant_covariate(bulges):
    X = bulges.shapes([2.0] * 8, seed=3)
    with pytest.raises(OptionError, match="constant"):
        covariate_test(population(X, faces=bulges.F),
                       {f"shape_{i:03d}": 1.0 for i in range(8)}, n_permutations=99)
