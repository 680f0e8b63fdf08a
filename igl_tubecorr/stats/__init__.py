"""Shape statistics on a corresponded population: group differences and covariates.

Where do the shapes of two or more groups differ, and does shape change with
a covariate? On the aligned shapes of a result folder (pose removed rigidly
by the correspondence, size kept): a global permutation test on the first PCA
scores, per-point permutation tests of the 3-D displacement corrected for the
number of points (Benjamini-Hochberg or max-statistic), LDA with
leave-one-out accuracy, and per-point regression slopes for covariates.
:func:`write_stats` writes ``stats.json``, VTP files with the per-point
arrays, the pictures and the report's "Statistics" section.

>>> from igl_tubecorr.stats import group_test, covariate_test, write_stats  # doctest: +SKIP
>>> r = group_test("run1", "groups.csv", n_permutations=1000, correction="fdr")  # doctest: +SKIP
>>> write_stats("run1", groups=r)  # doctest: +SKIP
"""

from igl_tubecorr.stats.analysis import (
    MODE_FRACTION,
    StatsOptions,
    covariate_test,
    group_test,
    lda,
    vertex_normals,
)
from igl_tubecorr.stats.data import (
    Population,
    load_covariates_csv,
    load_groups_csv,
    population,
)
from igl_tubecorr.stats.output import write_stats

__all__ = [
    "MODE_FRACTION",
    "Population",
    "StatsOptions",
    "covariate_test",
    "group_test",
    "lda",
    "load_covariates_csv",
    "load_groups_csv",
    "population",
    "vertex_normals",
    "write_stats",
]
