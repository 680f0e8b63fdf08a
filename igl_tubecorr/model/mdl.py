"""Thodberg's simplified description length (eq. 15) and its gradient (eqs. 16–19)."""

from __future__ import annotations

import numpy as np

from igl_tubecorr._geometry import vertex_areas
from igl_tubecorr.errors import OptionError
from igl_tubecorr.model.pca import _as_population, _gram_eigen

#: default ``lambda_c`` relative to the population size: ``lambda_c =
#: (DEFAULT_LAMBDA_C_REL * size)**2`` where ``size`` is :func:`mesh_population_size`
#: (what ``correspond`` uses) or :func:`population_size` (the same scale from landmarks).
#: For a vessel or colon of RMS radius 10–25 mm this is a noise standard
#: deviation of 0.1–0.25 mm, i.e. well below a CT voxel; the rule is the same
#: in any unit, so it is scale-aware.
DEFAULT_LAMBDA_C_REL = 0.01


def population_size(X):
    """RMS distance of the landmarks to their shape's centroid, over the population.

    ``(n_s, n_p, 3) -> float``; invariant under rigid motions of each shape
    and nearly independent of the correspondence (it depends on where the
    landmarks are on each surface, not on how they pair up).
    """
    X = _as_population(X)
    c = X - X.mean(axis=1, keepdims=True)
    return float(np.sqrt(np.mean(np.sum(c * c, axis=2))))


def mesh_population_size(meshes):
    """Population size of meshes: RMS distance of the surface to its centroid, area-weighted.

    ``meshes`` are ``(V, F)`` pairs or objects with ``V`` and ``F``
    attributes. Each vertex gets a third of its faces' areas; the radius of
    shape ``i`` is ``sqrt(sum_v a_v |v - c_i|^2 / sum_v a_v)`` about the
    area-weighted centroid ``c_i``; the population's is the RMS over shapes.
    It is the scale of ``lambda_c`` (:func:`resolve_lambda_c`) and of the
    optimizer's translations; unlike :func:`population_size` it needs no
    correspondence and does not depend on how densely a region is meshed.
    """
    r2 = []
    for m in meshes:
        V, F = (m.V, m.F) if hasattr(m, "V") else m
        V = np.asarray(V, dtype=np.float64)
        a = vertex_areas(V, np.asarray(F, dtype=np.int64))
        c = (a[:, None] * V).sum(0) / a.sum()
        r2.append(float((a * np.sum((V - c) ** 2, axis=1)).sum() / a.sum()))
    return float(np.sqrt(np.mean(r2)))


def default_lambda_c(size):
    """Default ``lambda_c = (DEFAULT_LAMBDA_C_REL * size)**2``, in squared input units."""
    size = float(size)
    if not np.isfinite(size) or size <= 0:
        raise OptionError(f"population size must be positive and finite; got {size}")
    return (DEFAULT_LAMBDA_C_REL * size) ** 2


def check_lambda_c(lambda_c, *, name="lambda_c"):
    """``lambda_c`` as a float; :class:`OptionError` naming ``name`` unless positive and finite.

    The one check of the cut-off variance: the options of a run
    (:class:`~igl_tubecorr.correspondence.options.CorrespondOptions`) and
    :func:`resolve_lambda_c` call it; the functions that take a resolved
    ``lambda_c`` (:func:`description_length`, :func:`mdl_gradient`) do not.
    """
    try:
        lambda_c = float(lambda_c)
    except (TypeError, ValueError):
        lambda_c = float("nan")
    if not np.isfinite(lambda_c) or lambda_c <= 0:
        raise OptionError(
            f"{name} must be a positive number (a noise variance in squared mesh units); "
            f"got {lambda_c}"
        )
    return lambda_c


def resolve_lambda_c(lambda_c, size):
    """The ``lambda_c`` of a run: the user's (checked) or :func:`default_lambda_c` of ``size``.

    The one place a run's cut-off variance is decided (``correspond``, and
    the stage functions when called on their own).
    """
    if lambda_c is None:
        return default_lambda_c(size)
    return check_lambda_c(lambda_c)


def description_length(variances, lambda_c):
    """Thodberg's simplified MDL, eq. (15).

    ``mu = sum_{l >= lc} (1 + log(l / lc)) + sum_{l < lc} l / lc``.

    Parameters
    ----------
    variances : (n,) array_like
        Mode variances per landmark (see :func:`igl_tubecorr.model.pca`).
    lambda_c : float
        Cut-off variance (expected noise variance), same units; positive, as
        :func:`resolve_lambda_c` gives it (not checked here).

    Examples
    --------
    >>> description_length([1.0, 0.5], 1.0)
    1.5
    """
    lam = np.asarray(variances, dtype=np.float64)
    lc = float(lambda_c)
    big = lam >= lc
    return float(np.sum(1.0 + np.log(lam[big] / lc)) + np.sum(lam[~big]) / lc)


def mdl_gradient(X, lambda_c):
    """Description length of the PCA model of ``X`` and its gradient w.r.t. ``X``.

    Uses ``d lambda_k / d X_c = 2 q_k q_k^T X_c / ((n_s - 1) n_p)`` (the
    Gram-matrix form of eqs. 16–18: ``sigma_k p_k q_k^T`` is ``X_c^T q_k q_k^T``
    up to scale) and ``d mu / d lambda_k = 1/lambda_k`` above ``lambda_c`` and
    ``1/lambda_c`` below (eq. 17). The centring of eq. (19) is automatic: the
    eigenvectors ``q_k`` with ``lambda_k > 0`` are orthogonal to the vector of
    ones.

    Parameters
    ----------
    X : (n_s, n_p, 3) array_like
    lambda_c : float

    Returns
    -------
    mu : float
    grad : (n_s, n_p, 3) ndarray
    """
    X = _as_population(X)
    lc = float(lambda_c)
    ns, n_p, _ = X.shape
    A = X.reshape(ns, -1)
    Xc = A - A.mean(axis=0)
    lam, Q = _gram_eigen(Xc)
    lam = lam / n_p
    mu = description_length(lam, lc)
    big = lam >= lc
    # M Xc with M = sum_k w_k q_k q_k^T, w_k = 1/lambda_k above lambda_c and
    # 1/lambda_c below. The q_k and the unit vector of ones span R^{n_s}
    # and 1^T Xc = 0, so M Xc = Xc / lambda_c + Q_b diag(w_b - 1/lambda_c)
    # Q_b^T Xc over the modes above the cut-off only: n_b n_s 3 n_p instead of
    # n_s^2 3 n_p (the same up to round-off; the full product when most
    # modes are above it)
    n_b = int(np.count_nonzero(big))
    if n_b < ns // 2:
        Qb = Q[:, big]
        wb = 1.0 / np.maximum(lam[big], 1e-300) - 1.0 / lc
        MXc = Xc / lc + (Qb * wb) @ (Qb.T @ Xc)
    else:
        w = np.where(big, 1.0 / np.maximum(lam, 1e-300), 1.0 / lc)
        MXc = ((Q * w) @ Q.T) @ Xc  # sum_k w_k q_k q_k^T
    grad = MXc
    grad *= 2.0 / ((ns - 1) * n_p)
    # project out the mean direction (exact eq. 19), robust to rank deficiency
    grad -= grad.mean(axis=0, keepdims=True)
    return mu, grad.reshape(ns, n_p, 3)
