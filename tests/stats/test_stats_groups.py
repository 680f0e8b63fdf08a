"""Group tests on bulge populations in ideal correspondence (issue 25, populations a and b)."""

import re
import warnings

import numpy as np
import pytest

from igl_tubecorr.errors import OptionError, StatisticsWarning
from igl_tubecorr.model import ShapeModel, modes_for_fraction
from igl_tubecorr.stats import MODE_FRACTION, group_test, lda, population

LABELS = ["control"] * 15 + ["patient"] * 15


@pytest.fixture(scope="module")
def two_groups(bulges):
    # a bulge 20 % larger in the second group, 15 shapes each
    X = bulges.shapes([3.0] * 15 + [3.6] * 15, seed=1)
    return X, {c: group_test(population(X, faces=bulges.F), LABELS, n_permutations=499,
                             correction=c) for c in ("fdr", "max")}


@pytest.mark.parametrize("correction", ["fdr", "max"])
def test_significant_region_is_the_bulge(two_groups, bulges, dice_of, correction):
    _, res = two_groups
    r = res[correction]
    f = r["pairs"][0]["fields"]
    sig = f["significant"] > 0
    assert dice_of(sig, bulges.truth) >= 0.7
    assert np.sum(sig & ~bulges.truth) <= 0.01 * np.sum(~bulges.truth)
    # the patients' bulge is larger: outward along the mean's normal
    assert np.median(f["normal_difference"][sig]) > 0.3
    assert r["summary"]["global"]["p"] < 0.01
    assert r["summary"]["correction"] == correction
    assert r["summary"]["per_point"]["pairs"][0]["difference"] == "mean of patient minus " \
                                                                   "mean of control"


def test_global_modes_and_lda(two_groups, bulges):
    X, res = two_groups
    s = res["fdr"]["summary"]
    lam = ShapeModel().fit(X).variances_
    assert s["global"]["n_modes"] == modes_for_fraction(lam, MODE_FRACTION)
    assert s["n_shapes"] == 30 and s["groups"] == {"control": 15, "patient": 15}
    assert s["lda"]["accuracy_loo"] >= 0.85
    assert s["size_kept"] is True
    # the LDA shape change: the + side has the larger bulge
    L = res["fdr"]["lda"]
    r_plus = np.linalg.norm(L["plus"][:, :2], axis=1)[bulges.truth].mean()
    r_minus = np.linalg.norm(L["minus"][:, :2], axis=1)[bulges.truth].mean()
    assert r_plus > r_minus + 0.2
    z = L["scores"][:, 0]
    assert z[15:].mean() > z[:15].mean()


def test_null_splits_rarely_reject(bulges):
    X = bulges.shapes([3.0] * 30, seed=2)
    pop = population(X, faces=bulges.F)
    rejected = empty = 0
    for k in range(20):
        labels = np.random.default_rng(100 + k).permutation(LABELS)
        s = group_test(pop, labels, n_permutations=199, rng=k)["summary"]
        rejected += s["global"]["p"] < 0.05
        empty += s["per_point"]["pairs"][0]["n_significant"] == 0
    assert rejected <= 3
    assert empty >= 18


def test_three_groups_pillai_and_pairs(bulges):
    X = bulges.shapes([3.0] * 8 + [3.0] * 8 + [4.0] * 8, seed=4)
    labels = ["a"] * 8 + ["b"] * 8 + ["c"] * 8
    r = group_test(population(X, faces=bulges.F), labels, n_permutations=299)
    s = r["summary"]
    assert s["global"]["statistic"] == "Pillai trace" and s["global"]["p"] < 0.01
    pairs = {(p["a"], p["b"]): p for p in s["per_point"]["pairs"]}
    assert set(pairs) == {("a", "b"), ("a", "c"), ("b", "c")}
    assert pairs[("a", "c")]["n_significant"] > 0
    assert pairs[("a", "b")]["n_significant"] <= 0.01 * pairs[("a", "b")]["n_points"]


def test_lda_on_separable_scores():
    rng = np.random.default_rng(0)
    Z = rng.standard_normal((20, 3))
    labels = np.array(["x"] * 10 + ["y"] * 10)
    Z[10:, 1] += 6.0
    L = lda(Z, labels)
    assert L["accuracy_loo"] == 1.0
    assert abs(L["directions"][1, 0]) > 0.9 and L["directions"][1, 0] > 0


def test_refusals_and_warnings(bulges):
    X = bulges.shapes([3.0] * 12, seed=3)
    pop = population(X, faces=bulges.F)
    with pytest.raises(OptionError, match=re.escape("too few shapes per group: b has 2")):
        group_test(pop, ["a"] * 10 + ["b"] * 2, n_permutations=99)
    with pytest.raises(OptionError, match="at least two"):
        group_test(pop, ["a"] * 12, n_permutations=99)
    with pytest.warns(StatisticsWarning, match="unbalanced"):
        group_test(pop, ["a"] * 8 + ["b"] * 4, n_permutations=99)
    with pytest.warns(StatisticsWarning, match="at most 9; testing 9"):
        r = group_test(pop, ["a"] * 6 + ["b"] * 6, n_permutations=99, n_modes=11)
    assert r["summary"]["global"]["n_modes"] == 9
    names = pop.names
    mapping = {n: ("a" if i < 6 else "b") for i, n in enumerate(names[:-1])}
    mapping["stranger"] = "a"
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        r = group_test(pop, mapping, n_permutations=99)
    msgs = [str(w.message) for w in rec]
    assert any(f"shape '{names[-1]}' of the run is not in the group file" in m for m in msgs)
    assert any("'stranger', which is not a shape of the run" in m for m in msgs)
    assert r["summary"]["n_shapes"] == 11
    with pytest.raises(OptionError, match="at least 19 permutations"):
        group_test(pop, ["a"] * 6 + ["b"] * 6, n_permutations=10)
