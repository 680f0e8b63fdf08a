"""Group differences and covariate effects on a corresponded population.

:func:`group_test` (two or more groups) and :func:`covariate_test` (one
numeric covariate per column) test the aligned shapes of a result (pose
removed as the correspondence removed it, :mod:`igl_tubecorr.stats.data`):

- **Global:** the first ``k`` PCA scores of the population (PCA without the
  labels), ``k`` the fewest modes holding 95 % of the variance
  (:func:`igl_tubecorr.model.modes_for_fraction`, the report's ``m95``),
  capped at ``n - g - 1`` so the within-group covariance stays invertible.
  Two groups: Hotelling's two-sample ``T^2``; more groups: Pillai's trace
  (the permutation p-value of Pillai's trace equals that of ``T^2`` for two
  groups, where one is a monotone function of the other). A covariate: the
  one-predictor multivariate regression of the scores, its Hotelling-Lawley
  ``T^2`` (``R^2 = T^2 / (T^2 + n - 2)`` of the covariate on the scores).
- **Per point:** the difference of the group means (second group minus
  first; for more groups, every pair on its own shapes), its norm, its
  component along the outward vertex normal of the mean mesh, and the
  two-sample ``T^2`` of the 3-D displacement with a shrunk covariance
  (:mod:`igl_tubecorr.stats.permutation`); for a covariate the slope per
  unit (its normal component: the signed normal displacement per unit) and
  the regression ``T^2``. Permutation p-values, corrected over the points by
  Benjamini-Hochberg (``"fdr"``) or the max-statistic (``"max"``,
  family-wise); a point is significant when its corrected p-value is below
  ``alpha``.
- **LDA** on the ``k`` scores (pooled covariance, priors the group shares):
  the first discriminant direction as a shape change (the mean moved +-2
  standard deviations of the discriminant score along it, towards the second
  group at +), the discriminant scores of the shapes, and leave-one-out
  classification accuracy (the PCA is not refitted without the left-out
  shape, which is unsupervised).

Every p-value is a permutation p-value ``(b + 1) / (P + 1)`` with seeded
permutations; the results repeat for a seed and do not depend on ``jobs``.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass

import igl
import numpy as np
import scipy.linalg

from igl_tubecorr._engine import make_engine
from igl_tubecorr.errors import OptionError, StatisticsWarning
from igl_tubecorr.model import ShapeModel, modes_for_fraction
from igl_tubecorr.stats.data import (
    MIN_PER_GROUP,
    load_covariates_csv,
    load_groups_csv,
    match_names,
    population,
)
from igl_tubecorr.stats.permutation import (
    CORRECTIONS,
    corrected,
    field_test,
    permutations,
    pillai_test,
)

__all__ = ["StatsOptions", "group_test", "covariate_test", "vertex_normals", "lda",
           "MODE_FRACTION"]

#: share of the variance the tested modes hold (the report's m95,
#: igl_tubecorr.evaluation.guards.nonrigid_vs_rigid)
MODE_FRACTION = 0.95
#: groups whose sizes differ by more than this ratio get a warning
UNBALANCED = 1.5


@dataclass(frozen=True)
class StatsOptions:
    """The options of a statistics run, validated once.

    n_modes : int or None
        PCA modes of the global test and the LDA (None: :data:`MODE_FRACTION`).
    n_permutations : int, default=1000
        The smallest p-value is ``1 / (n_permutations + 1)``.
    correction : {"fdr", "max"}
    alpha : float, default=0.05
    shrinkage : float in [0, 1], default=0.1
        Per-point covariance shrinkage (:mod:`igl_tubecorr.stats.permutation`).
    rng : int, default=0
        Seed of the permutations.
    quantiles : (float, float), default=(0.1, 0.9)
        The covariate values whose predicted shapes are shown.
    """

    n_modes: int | None = None
    n_permutations: int = 1000
    correction: str = "fdr"
    alpha: float = 0.05
    shrinkage: float = 0.1
    rng: int = 0
    quantiles: tuple = (0.1, 0.9)

    def __post_init__(self):
        if self.n_modes is not None and int(self.n_modes) < 1:
            raise OptionError(f"the number of modes must be at least 1; got {self.n_modes}")
        if int(self.n_permutations) < 19:
            raise OptionError(f"at least 19 permutations are needed for p < 0.05; got "
                              f"{self.n_permutations}")
        if self.correction not in CORRECTIONS:
            raise OptionError(f"unknown correction {self.correction!r}; expected one of "
                              f"{', '.join(CORRECTIONS)}")
        if not 0.0 < float(self.alpha) < 1.0:
            raise OptionError(f"alpha must be in (0, 1); got {self.alpha}")
        if not 0.0 <= float(self.shrinkage) <= 1.0:
            raise OptionError(f"shrinkage must be in [0, 1]; got {self.shrinkage}")
        if int(self.rng) < 0:
            raise OptionError(f"the seed must be a non-negative integer; got {self.rng}")
        lo, hi = (float(q) for q in self.quantiles)
        if not 0.0 <= lo < hi <= 1.0:
            raise OptionError(f"quantiles must be 0 <= low < high <= 1; got {self.quantiles}")

    def summary(self):
        return {"n_permutations": int(self.n_permutations), "seed": int(self.rng),
                "correction": self.correction, "correction_name": CORRECTION_NAMES[
                    self.correction], "alpha": float(self.alpha),
                "shrinkage": float(self.shrinkage)}


CORRECTION_NAMES = {"fdr": "Benjamini-Hochberg false discovery rate",
                    "max": "max-statistic (family-wise error rate)"}


def vertex_normals(V, F):
    """Unit outward vertex normals ``(n, 3)`` of a mesh (libigl, area-weighted faces)."""
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    N = igl.per_vertex_normals(V, F, igl.PerVertexNormalsWeightingType.
                               PER_VERTEX_NORMALS_WEIGHTING_TYPE_AREA)
    return np.nan_to_num(np.asarray(N, dtype=np.float64))


def _options(options, kw):
    if options is None:
        return StatsOptions(**kw)
    if kw:
        raise OptionError(f"give options= or keywords, not both ({', '.join(kw)})")
    return options


def _engine(engine, jobs):
    if engine is not None:
        return engine, False
    return make_engine(jobs), True


def _modes(model, n, n_groups, opts, notes):
    """The number of modes ``k`` tested and what decided it."""
    lam = model.variances_
    cap = max(1, min(len(lam), n - n_groups - 1))
    if opts.n_modes is None:
        k = max(1, modes_for_fraction(lam, MODE_FRACTION))
        rule = f"fewest modes holding {MODE_FRACTION:.0%} of the variance"
    else:
        k = int(opts.n_modes)
        rule = "given (--modes)"
    if k > cap:
        notes.append(f"{k} modes asked ({rule}) but {n} shapes in {n_groups} group(s) allow "
                     f"at most {cap}; testing {cap}")
        k, rule = cap, rule + f", capped at n - g - 1 = {cap}"
    share = float(np.sum(lam[:k]) / max(np.sum(lam), 1e-300))
    return k, rule, share


def _warn(notes):
    for msg in notes:
        warnings.warn(msg, StatisticsWarning, stacklevel=3)


def _point_fields(res, normals, opts):
    slope = res["slope"]
    p_corr = corrected(res["t2"], res["p"], res["max_null"], opts.correction)
    return {"difference": slope, "difference_norm": np.linalg.norm(slope, axis=1),
            "normal_difference": np.einsum("ij,ij->i", slope, normals), "t2": res["t2"],
            "p_raw": res["p"], "p_corrected": p_corr,
            "significant": (p_corr < opts.alpha).astype(np.float64)}


def _field_summary(f, units):
    sig = f["significant"] > 0
    return {"n_points": int(len(sig)), "n_significant": int(sig.sum()),
            "fraction_significant": float(sig.mean()) if len(sig) else 0.0,
            "max_difference_norm": float(f["difference_norm"].max(initial=0.0)),
            "max_normal_difference": float(f["normal_difference"].max(initial=0.0)),
            "min_normal_difference": float(f["normal_difference"].min(initial=0.0)),
            "min_p_raw": float(f["p_raw"].min(initial=1.0)),
            "min_p_corrected": float(f["p_corrected"].min(initial=1.0)), "units": units}


# -------------------------------------------------------------------------- LDA
def _lda_fit(Z, labels, groups):
    means = np.stack([Z[labels == g].mean(axis=0) for g in groups])
    R = Z - means[[groups.index(x) for x in labels]]
    S = R.T @ R / max(len(Z) - len(groups), 1)
    S += np.eye(len(S)) * (1e-9 * max(np.trace(S), 1e-300) / len(S))
    prior = np.array([np.mean(labels == g) for g in groups])
    return means, S, prior


def _lda_predict(x, means, S, prior, groups):
    Si = np.linalg.solve(S, means.T)  # (k, g)
    score = x @ Si - 0.5 * np.einsum("gk,kg->g", means, Si) + np.log(prior)
    return groups[int(np.argmax(score))]


def lda(Z, labels):
    """Linear discriminant analysis of scores ``Z (n, k)`` by ``labels`` (n,).

    Returns a dict: ``directions (k, r)`` (``r = min(g - 1, k)``, the first
    the most discriminating, unit length, oriented so the last group's mean
    is on the positive side), ``scores (n, r)``, ``predicted_loo`` (n,)
    leave-one-out predictions and ``accuracy_loo``.
    """
    Z = np.asarray(Z, dtype=np.float64)
    labels = np.asarray(labels).astype(str)
    groups = list(dict.fromkeys(labels.tolist()))
    means, S, prior = _lda_fit(Z, labels, groups)
    mu = Z.mean(axis=0)
    D = means - mu
    Sb = (D * np.array([np.sum(labels == g) for g in groups])[:, None]).T @ D
    w, V = scipy.linalg.eigh(Sb, S)
    r = max(1, min(len(groups) - 1, Z.shape[1]))
    V = V[:, np.argsort(w)[::-1][:r]]
    V /= np.linalg.norm(V, axis=0, keepdims=True)
    for j in range(r):
        if (means[-1] - means[0]) @ V[:, j] < 0:
            V[:, j] *= -1
    pred = []
    for i in range(len(Z)):
        keep = np.arange(len(Z)) != i
        if any(np.sum(labels[keep] == g) < 1 for g in groups):
            pred.append("")
            continue
        m_i, S_i, p_i = _lda_fit(Z[keep], labels[keep], groups)
        pred.append(_lda_predict(Z[i], m_i, S_i, p_i, groups))
    pred = np.array(pred)
    return {"directions": V, "scores": (Z - mu) @ V, "predicted_loo": pred,
            "accuracy_loo": float(np.mean(pred == labels)), "groups": groups}


# ------------------------------------------------------------------ group test
def _group_labels(pop, groups):
    if isinstance(groups, (str, bytes)) or hasattr(groups, "__fspath__"):
        groups = load_groups_csv(groups)
    if isinstance(groups, dict):
        mapping = {str(k): str(v) for k, v in groups.items()}
    else:
        labels = [str(g) for g in groups]
        if len(labels) != len(pop.names):
            raise OptionError(f"got {len(labels)} group labels for {len(pop.names)} shapes")
        mapping = dict(zip(pop.names, labels, strict=True))
    keep = match_names(pop.names, mapping, what="group file")
    labels = np.array([mapping[pop.names[i]] for i in keep])
    order = list(dict.fromkeys(mapping[n] for n in mapping if n in set(pop.names)))
    return keep, labels, order


def _check_groups(labels, order):
    counts = {g: int(np.sum(labels == g)) for g in order}
    if len(counts) < 2:
        raise OptionError(f"the run's shapes fall into {len(counts)} group(s) "
                          f"({', '.join(counts) or 'none'}); a group test needs at least two")
    small = {g: c for g, c in counts.items() if c < MIN_PER_GROUP}
    if small:
        raise OptionError(
            "too few shapes per group: " + ", ".join(f"{g} has {c}" for g, c in small.items())
            + f" of the run's shapes; every group needs at least {MIN_PER_GROUP} (add shapes "
              f"to the run, or merge groups)")
    return counts


def group_test(source, groups, *, options=None, engine=None, jobs=1, **kw):
    """Test whether the shapes of two or more groups differ, globally and where.

    Parameters
    ----------
    source : result folder, CorrespondenceResult, Population or (n_s, n_t, 3) array
        (:func:`igl_tubecorr.stats.data.population`; an array needs ``faces=``
        and ``names=`` through :func:`~igl_tubecorr.stats.data.population`).
    groups : path to ``name,group`` CSV, ``{name: group}``, or one label per shape
    options : StatsOptions, optional
        Or its fields as keywords (``n_modes``, ``n_permutations``,
        ``correction``, ``alpha``, ``shrinkage``, ``rng``).
    engine : igl_tubecorr._engine.Engine, optional
        Where the blocks of permutations run; else ``jobs`` processes.

    Returns
    -------
    dict
        ``summary`` (JSON: everything tested and found), ``mean (n_t, 3)``,
        ``faces``, ``pairs`` (one per pair of groups: ``a``, ``b``, ``fields``
        per-point arrays), ``lda`` (``minus``/``plus`` shapes, ``scores``,
        ``labels``, ``groups``).

    Examples
    --------
    >>> from igl_tubecorr.correspondence.template import cylinder_template
    >>> from igl_tubecorr.phantoms.bulges import bulge_shapes
    >>> U, F = cylinder_template(n_around=16)
    >>> X = np.stack([s.evaluate(U) for s in bulge_shapes([1.0] * 6 + [3.0] * 6)])
    >>> r = group_test(population(X, faces=F), [0] * 6 + [1] * 6, n_permutations=199)
    >>> r["summary"]["global"]["p"] < 0.05
    True
    """
    opts = _options(options, kw)
    pop = population(source)
    keep, labels, order = _group_labels(pop, groups)
    counts = _check_groups(labels, order)
    pop = pop.subset(keep)
    X, n = pop.aligned, len(keep)
    notes = []
    lo, hi = min(counts.values()), max(counts.values())
    if hi > UNBALANCED * lo:
        sizes = ", ".join(f"{g}: {c}" for g, c in counts.items())
        notes.append(f"the groups are unbalanced ({sizes}); a permutation test stays "
                     f"valid, but the smaller group limits its power")
    model = ShapeModel(faces=pop.faces).fit(X)
    k, rule, share = _modes(model, n, len(order), opts, notes)
    if lo < k:
        notes.append(f"the smallest group has {lo} shapes for {k} modes: the global test "
                     f"and the LDA estimate a {k}-dimensional covariance from few shapes "
                     f"(fewer modes: --modes)")
    _warn(notes)
    Z = model.scores_[:, :k]
    normals = vertex_normals(model.mean_, pop.faces)
    eng, own = _engine(engine, jobs)
    try:
        perms = permutations(n, opts.n_permutations, opts.rng)
        if len(order) == 2:
            c = (labels == order[1]).astype(np.float64)
            g = field_test(Z[:, None, :], c, perms, shrinkage=0.0, engine=eng)
            glob = {"test": "Hotelling T^2 (two-sample) on the PCA scores, permutation",
                    "statistic": "T2", "value": float(g["t2"][0]), "p": float(g["p"][0])}
        else:
            V, p = pillai_test(Z, labels, perms, engine=eng)
            glob = {"test": "Pillai's trace on the PCA scores, permutation",
                    "statistic": "Pillai trace", "value": V, "p": p}
        glob.update({"n_modes": k, "modes_rule": rule, "variance_fraction": share,
                     "n_permutations": int(opts.n_permutations),
                     "significant": bool(glob["p"] < opts.alpha)})
        pairs = []
        for j, (a, b) in enumerate(itertools.combinations(order, 2)):
            idx = np.flatnonzero((labels == a) | (labels == b))
            pp = perms if len(idx) == n else permutations(len(idx), opts.n_permutations,
                                                            [opts.rng, j])
            res = field_test(X[idx], (labels[idx] == b).astype(np.float64), pp,
                             shrinkage=opts.shrinkage, engine=eng)
            fields = _point_fields(res, normals, opts)
            pairs.append({"a": a, "b": b, "fields": fields, "summary": {
                "a": a, "b": b, "n_a": counts[a], "n_b": counts[b],
                "difference": f"mean of {b} minus mean of {a}",
                **_field_summary(fields, pop.units)}})
    finally:
        if own:
            eng.close()
    L = lda(Z, labels)
    u = np.einsum("j,jpk->pk", L["directions"][:, 0], model.modes_[:k])
    sd = float(np.std(L["scores"][:, 0], ddof=1))
    shapes = [{"name": nm, "group": str(lab), "lda_score": float(s),
               "predicted_loo": str(pr)} for nm, lab, s, pr in
              zip(pop.names, labels, L["scores"][:, 0], L["predicted_loo"], strict=True)]
    chance = max(counts.values()) / n
    summary = {
        "kind": "groups",
        "tested": (f"whether the shapes of the groups {', '.join(order)} differ: globally on "
                   f"the first {k} PCA modes, per point on the 3-D displacement"),
        "n_shapes": n, "groups": counts, "group_order": order,
        "pose": pop.pose, "size_kept": pop.size_kept, "units": pop.units,
        **opts.summary(), "global": glob,
        "per_point": {"test": "two-sample Hotelling T^2 of the 3-D point displacement "
                              "(covariance shrunk towards its mean eigenvalue), permutation",
                      "pairs": [p["summary"] for p in pairs]},
        "lda": {"n_modes": k, "accuracy_loo": L["accuracy_loo"], "chance": chance,
                "n_correct_loo": int(np.sum(L["predicted_loo"] == labels)),
                "shape_change": "mean -+ 2 sd of the first discriminant score along its "
                                "direction (+: towards the last group)",
                "sd_score": sd, "group_mean_scores": {
                    g: float(L["scores"][labels == g, 0].mean()) for g in order}},
        "shapes": shapes, "warnings": notes,
    }
    return {"summary": summary, "mean": model.mean_, "faces": pop.faces, "normals": normals,
            "pairs": pairs, "lda": {"minus": model.mean_ - 2 * sd * u,
                                    "plus": model.mean_ + 2 * sd * u, "scores": L["scores"],
                                    "labels": labels, "groups": order}}


# -------------------------------------------------------------- covariate test
def _covariate_columns(covariates):
    if isinstance(covariates, (str, bytes)) or hasattr(covariates, "__fspath__"):
        return load_covariates_csv(covariates)
    if isinstance(covariates, dict) and covariates and all(
            isinstance(v, dict) for v in covariates.values()):
        return {str(c): {str(k): float(x) for k, x in v.items()} for c, v in covariates.items()}
    if isinstance(covariates, dict):
        return {"covariate": {str(k): float(x) for k, x in covariates.items()}}
    raise OptionError("covariates must be a CSV path, {name: value} or "
                      "{covariate: {name: value}}")


def covariate_test(source, covariates, *, options=None, engine=None, jobs=1, **kw):
    """Test whether shape changes with each covariate, globally and where.

    Parameters
    ----------
    source : as :func:`group_test`
    covariates : path to ``name,<covariate>,...`` CSV, ``{name: value}`` or
        ``{covariate: {name: value}}``
    options, engine, jobs, **kw : as :func:`group_test` (also ``quantiles``)

    Returns
    -------
    list of dict
        One per covariate: ``summary`` (JSON), ``mean``, ``faces``, ``fields``
        (per-point arrays: ``slope`` per unit, ``normal_slope``, ``t2``,
        ``p_raw``, ``p_corrected``, ``significant``), ``low``/``high`` (the
        predicted shapes at the covariate's quantiles).
    """
    opts = _options(options, kw)
    base = population(source)
    cols = _covariate_columns(covariates)
    out = []
    eng, own = _engine(engine, jobs)
    try:
        seen = None
        for j, (name, mapping) in enumerate(cols.items()):
            if seen is None or set(mapping) != seen:  # the columns of one file: warn once
                keep = match_names(base.names, mapping, what="covariate file")
                seen = set(mapping)
            if len(keep) < 2 * MIN_PER_GROUP:
                raise OptionError(f"covariate {name!r} is given for {len(keep)} of the run's "
                                  f"shapes; a covariate test needs at least "
                                  f"{2 * MIN_PER_GROUP}")
            pop = base.subset(keep)
            c = np.array([mapping[nm] for nm in pop.names])
            if np.ptp(c) == 0:
                raise OptionError(f"covariate {name!r} is constant on the run's shapes; "
                                  f"nothing to test")
            n = len(c)
            notes = []
            model = ShapeModel(faces=pop.faces).fit(pop.aligned)
            k, rule, share = _modes(model, n, 2, opts, notes)
            _warn(notes)
            normals = vertex_normals(model.mean_, pop.faces)
            perms = permutations(n, opts.n_permutations, [opts.rng, 1000 + j])
            g = field_test(model.scores_[:, None, :k], c, perms, shrinkage=0.0, engine=eng)
            t2 = float(g["t2"][0])
            res = field_test(pop.aligned, c, perms, shrinkage=opts.shrinkage, engine=eng)
            f = _point_fields(res, normals, opts)
            fields = {"slope": f.pop("difference"), "slope_norm": f.pop("difference_norm"),
                      "normal_slope": f.pop("normal_difference"), **f}
            q = np.quantile(c, opts.quantiles)
            cm = float(c.mean())
            sig = fields["significant"] > 0
            summary = {
                "kind": "covariate", "covariate": name,
                "tested": (f"whether shape changes linearly with {name}: globally on the "
                           f"first {k} PCA modes, per point on the 3-D displacement"),
                "n_shapes": n, "pose": pop.pose, "size_kept": pop.size_kept,
                "units": pop.units, **opts.summary(),
                "covariate_mean": cm, "covariate_range": [float(c.min()), float(c.max())],
                "quantiles": {f"q{round(100 * p):02d}": float(v)
                              for p, v in zip(opts.quantiles, q, strict=True)},
                "global": {"test": "linear model of the PCA scores on the covariate "
                                   "(Hotelling-Lawley T^2), permutation",
                           "value": t2, "r2": t2 / (t2 + n - 2), "p": float(g["p"][0]),
                           "n_modes": k, "modes_rule": rule, "variance_fraction": share,
                           "slope_scores": g["slope"][0].tolist(),
                           "significant": bool(g["p"][0] < opts.alpha)},
                "per_point": {"test": "regression T^2 of the 3-D point displacement on the "
                                      "covariate (covariance shrunk), permutation",
                              "n_points": int(len(sig)), "n_significant": int(sig.sum()),
                              "fraction_significant": float(sig.mean()),
                              "max_normal_slope": float(fields["normal_slope"].max()),
                              "min_normal_slope": float(fields["normal_slope"].min()),
                              "min_p_corrected": float(fields["p_corrected"].min()),
                              "slope_units": f"{pop.units} per unit of {name}"},
                "warnings": notes,
            }
            out.append({"summary": summary, "mean": model.mean_, "faces": pop.faces,
                        "normals": normals, "fields": fields, "values": c,
                        "low": model.mean_ + (q[0] - cm) * fields["slope"],
                        "high": model.mean_ + (q[1] - cm) * fields["slope"]})
    finally:
        if own:
            eng.close()
    return out
