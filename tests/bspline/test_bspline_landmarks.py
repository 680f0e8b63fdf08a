"""Tests of the deterministic uniform parameter sets and landmark counts (§3.2, §6)."""

import re

import numpy as np
import pytest
from scipy.spatial import cKDTree

from igl_tubecorr.bspline import landmark_count, uniform_parameters
from igl_tubecorr.errors import OptionError

TWO_PI = 2 * np.pi


def test_landmark_count_schedule():
    assert [landmark_count(L) for L in (1, 2, 3, 4)] == [250, 1000, 4000, 16000]
    assert landmark_count(2, base=100) == 400
    with pytest.raises(OptionError, match=re.escape("level must be an integer >= 1; got 0")):
        landmark_count(0)


@pytest.mark.parametrize("n, h", [(1, TWO_PI), (2, 1.0), (250, TWO_PI), (1000, 6 * np.pi)])
def test_uniform_parameters_range_and_determinism(n, h):
    U = uniform_parameters(n, h)
    assert U.shape == (n, 2) and U.dtype == np.float64 and U.flags.c_contiguous
    assert np.all((U[:, 0] >= 0) & (U[:, 0] < TWO_PI))
    margin = h / (2 * n)
    assert np.all((U[:, 1] >= margin - 1e-12) & (U[:, 1] <= h - margin + 1e-12))
    assert len(np.unique(U[:, 1])) == n  # distinct points (distinct axial rows)
    np.testing.assert_array_equal(uniform_parameters(n, h), U)


@pytest.mark.parametrize("n", [250, 1000, 4000])
@pytest.mark.parametrize("h", [1.0, TWO_PI, 6 * np.pi])
def test_uniform_parameters_are_evenly_spread(n, h):
    U = uniform_parameters(n, h)
    # smallest distance on the cylinder (periodic in u0) vs the hexagonal packing optimum
    P = np.vstack([U, U + [TWO_PI, 0], U - [TWO_PI, 0]])
    d, _ = cKDTree(P).query(U, k=2)
    hex_spacing = np.sqrt(2 * TWO_PI * h / n / np.sqrt(3))
    assert d[:, 1].min() > 0.85 * hex_spacing
    # and no large hole: every point of a fine probe grid is near a sample
    a, b = np.meshgrid(np.linspace(0, TWO_PI, 101), np.linspace(0, h, 101), indexing="ij")
    gap, _ = cKDTree(P).query(np.column_stack([a.ravel(), b.ravel()]))
    assert gap.max() < 1.0 * hex_spacing
    # counts in a 4 x 4 partition match the area fractions
    cnt, _, _ = np.histogram2d(U[:, 0], U[:, 1], bins=4, range=[[0, TWO_PI], [0, h]])
    assert np.abs(cnt - n / 16).max() <= 0.05 * n / 16 + 2


def test_uniform_parameters_rejects_bad_input():
    with pytest.raises(OptionError, match=re.escape("n must be a positive integer; got 0")):
        uniform_parameters(0)
    with pytest.raises(OptionError, match="height must be a positive finite number"):
        uniform_parameters(10, -1.0)
