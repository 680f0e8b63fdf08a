"""Permutation tests of shape data, vectorized over points and permutations.

Every test here is a regression of the data on one centred design vector
``c (n,)``: the group indicator of a two-group test (``c = 1_A - n_A / n``,
whose slope is the difference of the group means ``m_A - m_B``) or a
covariate. At each item ``j`` (a corresponded point with ``d = 3``, or the
whole population with the ``d = k`` PCA scores) with centred data
``y_ij (d,)``

    b_j = sum_i c_i y_ij / cc,   cc = sum_i c_i^2
    S_j = (Syy_j - cc b_j b_j^T) / (n - 2),   Syy_j = sum_i y_ij y_ij^T
    T2_j = cc b_j^T S_j^-1 b_j

For two groups ``S_j`` is the pooled within-group covariance and ``T2_j``
Hotelling's two-sample ``T^2 = n_A n_B / n d^T S^-1 d``; for a covariate it is
the Hotelling-Lawley statistic of the one-predictor multivariate regression.
``Syy`` and ``cc`` do not change when ``c`` is permuted, so a permutation costs
one product ``C Y`` and a ``d x d`` quadratic form per item.

Per point (``d = 3``) the covariance is estimated from few shapes and is
often nearly singular (a population that varies only radially there), so it
is shrunk towards its mean eigenvalue, ``(1 - gamma) S + gamma tr(S)/3 I``,
before it is inverted (``shrinkage=gamma``, default 0.1); a permutation test
stays exact for any statistic, the shrinkage only steadies its power. The
global test on the scores uses ``gamma = 0`` (``k <= n - 3`` modes keep ``S``
invertible). A floor of ``1e-12`` times the mean variance keeps points that
do not vary at all finite (their ``T2`` is 0).

Permutations are drawn once, seeded, in the calling process
(:func:`permutations`); they are cut into blocks of a fixed size and the
blocks run as tasks of an :class:`igl_tubecorr._engine.Engine` (``--jobs``),
each with one BLAS thread, so the result does not depend on the engine. A
p-value is ``(b + 1) / (P + 1)``, ``b`` the permutations whose statistic
reaches the observed one (within a relative ``1e-9``, for the permutations
that give back the observed partition).
"""

from __future__ import annotations

import numpy as np
import scipy.stats

from igl_tubecorr._engine import make_engine
from igl_tubecorr._threads import blas_threads
from igl_tubecorr.errors import OptionError

__all__ = ["permutations", "regression_t2", "field_test", "pillai_test", "corrected",
           "CORRECTIONS"]

#: the per-point corrections: ``fdr`` Benjamini-Hochberg, ``max`` the max-statistic (FWER)
CORRECTIONS = ("fdr", "max")

#: a statistic counts as reaching the observed one within this relative margin
TIE = 1e-9
#: bytes of the largest temporary of one block of permutations (about)
BLOCK_BYTES = 32e6


def permutations(n, n_permutations, rng=0):
    """``(P, n)`` int64: each row a seeded random permutation of ``range(n)``."""
    n_permutations = int(n_permutations)
    if n_permutations < 1:
        raise OptionError(f"the number of permutations must be at least 1; got "
                          f"{n_permutations}")
    rng = np.random.default_rng(rng)
    return rng.permuted(np.tile(np.arange(n, dtype=np.int64), (n_permutations, 1)), axis=1)


def _quadratic(B, S):
    """``B^T S^-1 B`` for ``B (..., d)`` and symmetric positive ``S (..., d, d)``."""
    d = B.shape[-1]
    if d != 3:
        return np.einsum("...i,...i->...", B, np.linalg.solve(S, B[..., None])[..., 0])
    a, b, c = S[..., 0, 0], S[..., 0, 1], S[..., 0, 2]
    e, f, g = S[..., 1, 1], S[..., 1, 2], S[..., 2, 2]
    A11, A12, A13 = e * g - f * f, c * f - b * g, b * f - c * e
    A22, A23, A33 = a * g - c * c, b * c - a * f, a * e - b * b
    det = a * A11 + b * A12 + c * A13
    x, y, z = B[..., 0], B[..., 1], B[..., 2]
    q = (x * x * A11 + y * y * A22 + z * z * A33
         + 2.0 * (x * y * A12 + x * z * A13 + y * z * A23))
    return q / det


def regression_t2(Yf, Syy, C, cc, *, shrinkage, floor):
    """``T2 (P, m)`` and slopes ``b (P, m, d)`` of centred data on the designs ``C (P, n)``.

    ``Yf (n, m * d)`` the centred data flattened, ``Syy (m, d, d)`` its scatter
    matrices (module docstring for the formulas).
    """
    n = Yf.shape[0]
    m, d = Syy.shape[0], Syy.shape[1]
    B = (C @ Yf).reshape(len(C), m, d) / cc
    S = (Syy[None] - cc * B[..., :, None] * B[..., None, :]) / (n - 2)
    if shrinkage:
        tr = np.trace(S, axis1=-2, axis2=-1)
        S *= 1.0 - shrinkage
        S += (shrinkage * tr / d + floor)[..., None, None] * np.eye(d)
    else:
        S += floor * np.eye(d)
    return cc * _quadratic(B, S), B


class _Field:
    """The read-only state of a field test, built once per worker."""

    def __init__(self, Y, c, shrinkage, observed):
        Y = np.ascontiguousarray(Y, dtype=np.float64)
        n, m, d = Y.shape
        self.Yf = Y.reshape(n, m * d)
        self.Syy = np.einsum("nmi,nmj->mij", Y, Y)
        self.c = np.asarray(c, dtype=np.float64)
        self.cc = float(self.c @ self.c)
        self.shrinkage = float(shrinkage)
        mean_var = float(np.trace(self.Syy, axis1=1, axis2=2).mean()) / (d * max(n - 1, 1))
        self.floor = 1e-12 * max(mean_var, 1e-300)
        self.observed = observed
        self.block = max(1, min(512, int(BLOCK_BYTES // (8 * m * d * d * 3))))

    def t2(self, C):
        return regression_t2(self.Yf, self.Syy, C, self.cc, shrinkage=self.shrinkage,
                             floor=self.floor)


def _field_state(Y, c, shrinkage, observed):
    return _Field(Y, c, shrinkage, observed)


def _field_block(state, perms):
    """Per item, how many permutations reach the observed ``T2``; per permutation, the
    largest ``T2`` over the items (the max-statistic's null distribution)."""
    with blas_threads(1):
        T, _ = state.t2(state.c[perms])
    reach = T >= state.observed[None] * (1.0 - TIE)
    return reach.sum(axis=0), T.max(axis=1)


def _blocks(perms, size):
    return [perms[i:i + size] for i in range(0, len(perms), size)]


def _run(engine, fn, state_fn, initargs, perms, size):
    tasks = [(b,) for b in _blocks(perms, size)]
    own = engine is None
    engine = make_engine(1) if own else engine
    try:
        local = state_fn(*initargs) if engine.kind == "serial" else None
        return engine.map_with_state(fn, tasks, state_fn, initargs, local_state=local)
    finally:
        if own:
            engine.close()


def field_test(Y, c, perms, *, shrinkage=0.1, engine=None):
    """Per-item ``T2`` of the regression of ``Y (n, m, d)`` on ``c (n,)``, permuted.

    Parameters
    ----------
    Y : (n, m, d) float
        ``m`` items (points, or one item of ``d`` scores) of ``n`` shapes;
        centred here.
    c : (n,) float
        The design (a group indicator or a covariate); centred here.
    perms : (P, n) int
        :func:`permutations`; row ``p`` relabels the shapes as ``c[perms[p]]``.
    shrinkage : float, default=0.1
        ``gamma`` of the covariance shrinkage (module docstring); 0 for none.
    engine : igl_tubecorr._engine.Engine, optional
        Where the blocks of permutations run (default: here).

    Returns
    -------
    dict
        ``t2 (m,)``, ``slope (m, d)`` (for two groups ``m_A - m_B``), ``p (m,)``
        the raw permutation p-values, ``max_null (P,)`` the largest ``T2`` of
        each permutation, ``n_permutations``.
    """
    Y = np.asarray(Y, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    Y = Y - Y.mean(axis=0)
    c = c - c.mean()
    if not np.any(c):
        raise OptionError("the design is constant: nothing to test")
    perms = np.asarray(perms, dtype=np.int64)
    state = _Field(Y, c, shrinkage, None)
    with blas_threads(1):
        T, B = state.t2(c[None])
    observed = T[0]
    out = _run(engine, _field_block, _field_state, (Y, c, shrinkage, observed), perms,
               state.block)
    reach = np.sum([r for r, _ in out], axis=0)
    max_null = np.concatenate([mx for _, mx in out])
    P = len(perms)
    return {"t2": observed, "slope": B[0], "p": (reach + 1.0) / (P + 1.0),
            "max_null": max_null, "n_permutations": P}


def corrected(t2, p, max_null, correction):
    """Per-item p-values corrected for the ``m`` items: ``"fdr"`` (Benjamini-Hochberg,
    :func:`scipy.stats.false_discovery_control`) or ``"max"`` (the max-statistic,
    ``(#{max_null >= t2_j} + 1) / (P + 1)``, family-wise)."""
    if correction == "fdr":
        return scipy.stats.false_discovery_control(np.asarray(p, dtype=np.float64), method="bh")
    if correction == "max":
        null = np.sort(np.asarray(max_null, dtype=np.float64))
        below = np.searchsorted(null, np.asarray(t2) * (1.0 - TIE), side="left")
        return (len(null) - below + 1.0) / (len(null) + 1.0)
    raise OptionError(f"unknown correction {correction!r}; expected one of "
                      f"{', '.join(CORRECTIONS)}")


def _pillai_state(Y, labels, groups):
    Y = np.asarray(Y, dtype=np.float64)
    Y = Y - Y.mean(axis=0)
    T = Y.T @ Y
    Tinv = np.linalg.pinv(T)
    counts = np.array([np.sum(labels == g) for g in groups], dtype=np.float64)
    return Y, Tinv, np.asarray(labels), list(groups), counts


def _pillai(state, perms):
    Y, Tinv, labels, groups, counts = state
    L = labels[perms]
    V = np.zeros(len(perms))
    with blas_threads(1):
        for g, ng in zip(groups, counts, strict=True):
            s = (L == g).astype(np.float64) @ Y  # (P, k) group sums
            V += np.einsum("pi,ij,pj->p", s, Tinv, s) / ng
    return V


def pillai_test(Y, labels, perms, *, engine=None):
    """Pillai's trace ``V = tr(H T^-1)`` of ``Y (n, k)`` by group, permuted (``>= 2`` groups).

    ``H`` the between-group and ``T`` the total scatter matrix (``T`` does not
    change under permutation); for two groups ``V = T2 / (n - 2 + T2)``, a
    monotone function of Hotelling's ``T^2``. Returns ``(V, p)``.
    """
    labels = np.asarray(labels)
    groups = sorted(set(labels.tolist()))
    initargs = (Y, labels, groups)
    V0 = _pillai(_pillai_state(*initargs), np.arange(len(labels))[None])[0]
    perms = np.asarray(perms, dtype=np.int64)
    out = _run(engine, _pillai, _pillai_state, initargs, perms, 4096)
    V = np.concatenate(out)
    b = int(np.sum(V >= V0 * (1.0 - TIE)))
    return float(V0), (b + 1.0) / (len(perms) + 1.0)
