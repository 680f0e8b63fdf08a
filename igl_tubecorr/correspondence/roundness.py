"""How round the population's cross-sections are, and a regularizer that stiffens rho there.

The description length sees a correspondence only through the landmark
positions. On a round cross-section, sliding the landmarks around the
section (or, on a straight stretch of constant radius, along it) moves each
landmark *on* the surface: the shape is unchanged, and the MDL is free to
use the slide to make the point cloud more compact. On round vessels with a
known correspondence it does: the nonrigid stage lowers the MDL below that
of the true correspondence while moving the points away from their true
partners (``benchmarks/results/vessels.md``). The paper's regularizer
(eq. 34) weighs every part of the cylinder alike; it leaves open that the
geometry fixes the correspondence in some places (corners, features, an
elliptic section) and not in others.

Here the Dirichlet energy is weighted along the tube by how round the
population's sections are:

``eta_w = int w(u1) (c0 |grad d^(0)|^2 + c1 |grad d^(1)|^2) du``,
``w(u1) = 1 + R(u1)``, ``c_k = gain_k`` on the round part,

precisely ``eta_w = sum_k int (1 + gain_k R(u1)) |grad d^(k)|^2 du`` with
``R(u1) in [0, 1]`` the roundness of the sections at ``u1``
(:func:`section_roundness`): 1 for a circle, falling to ``exp(-1)`` when the
normalized radius variance ``var(r) / mean(r)^2`` reaches ``ROUND_SCALE``
(an ellipse of axis ratio about 1.16 or a square section with sharp corners
give about ``5e-3`` and ``1.1e-2``). A section with a feature on it (a bump,
an ostium) is less round, so the regularizer relaxes where there is
something to match and stiffens where the MDL has nothing geometric to
hold on to. With ``gain_k = 0`` it is the paper's energy (eq. 34).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from igl_tubecorr._geometry import TWO_PI
from igl_tubecorr.bspline import dirichlet_matrix, expansion_matrix
from igl_tubecorr.bspline.basis import axis_basis, gram_matrices_1d
from igl_tubecorr.errors import OptionError

__all__ = [
    "ROUND_SCALE",
    "section_roundness",
    "population_roundness",
    "weighted_dirichlet_matrix",
    "roundness_regularizer",
]

#: weight of the displacement's own cost on round sections, per unit of gain (1 / rad^2)
MASS = 1.0

#: normalized radius variance at which a section's roundness has fallen to exp(-1)
ROUND_SCALE = 4e-3


def _ring_variance(X):
    """Normalized radius variance ``var(r) / mean(r)^2`` of closed rings ``X (k, n, 3)``.

    Each ring's plane is its least-variance principal plane through its
    centroid; ``r`` is the in-plane distance to the centroid; the moments are
    weighted by the ring's arclength around each sample (so that how the
    samples bunch along the ring does not matter).
    """
    seg = np.linalg.norm(np.roll(X, -1, axis=1) - X, axis=2)
    w = 0.5 * (seg + np.roll(seg, 1, axis=1))
    w = w / w.sum(axis=1, keepdims=True)
    c = np.einsum("kn,knd->kd", w, X)
    Y = X - c[:, None, :]
    C = np.einsum("kn,kni,knj->kij", w, Y, Y)
    _, vec = np.linalg.eigh(C)
    normal = vec[:, :, 0]
    Y = Y - np.einsum("knd,kd->kn", Y, normal)[:, :, None] * normal[:, None, :]
    r = np.linalg.norm(Y, axis=2)
    m = np.sum(w * r, axis=1)
    var = np.sum(w * (r - m[:, None]) ** 2, axis=1)
    return var / np.maximum(m * m, np.finfo(float).tiny)


def section_roundness(surface, state, u1, *, n_angles=64):
    """Roundness ``R in (0, 1]`` of one shape's sections at common heights ``u1``.

    The section at ``u1`` is the ring ``x(u0, u1)``, ``u0`` around, of the
    shape's surface in the common parameters of ``state`` (its end choice and
    parameter rotation; a rho is ignored). ``R = exp(-v / ROUND_SCALE)``
    with ``v`` the ring's normalized radius variance (see the module
    docstring).

    Parameters
    ----------
    surface : surface with ``evaluate``
    state : ShapeState
    u1 : (k,) heights in ``[0, h]``
    n_angles : int, default=64

    Returns
    -------
    (k,) float64
    """
    u1 = np.asarray(u1, dtype=np.float64).ravel()
    a = np.arange(n_angles) * TWO_PI / n_angles
    U = np.column_stack([np.tile(a, u1.size), np.repeat(u1, n_angles)])
    s = state.copy()
    s.rho = None
    X = np.asarray(surface.evaluate(s.param_map(U)), dtype=np.float64)
    v = _ring_variance(X.reshape(u1.size, n_angles, 3))
    return np.exp(-v / ROUND_SCALE)


def population_roundness(surfaces, states, height, *, n_rings=33):
    """Median roundness over the shapes at ``n_rings`` equally spaced heights.

    The end rings (``u1 = 0, h``) are the cut ends, whose shape says little
    about the tube, so the heights are the midpoints of ``n_rings`` equal
    bands of ``[0, h]``.

    Returns
    -------
    u1 : (n_rings,) heights
    R : (n_rings,) median roundness over the shapes
    """
    h = float(height)
    u1 = (np.arange(n_rings) + 0.5) * h / n_rings
    R = np.array([section_roundness(s, st, u1) for s, st in zip(surfaces, states, strict=True)])
    return u1, np.median(R, axis=0)


def _weighted_gram_u1(grid, u1, weight, n_gauss=8):
    """``int w beta_j beta_l du1`` and ``int w beta_j' beta_l' du1`` over ``[0, h]``.

    ``w`` is the piecewise-linear interpolant of ``weight`` at ``u1`` (held
    constant beyond the end samples); Gauss-Legendre with ``n_gauss`` points
    per knot interval.
    """
    t, wq = np.polynomial.legendre.leggauss(n_gauss)
    d1 = grid.spacing[1]
    left = np.arange(grid.m1 - 1)[:, None] * d1
    u = (left + 0.5 * d1 * (t[None, :] + 1.0)).ravel()
    q = np.tile(0.5 * d1 * wq, grid.m1 - 1) * np.interp(u, u1, weight)
    B = axis_basis(u, grid, 1).toarray()
    D = axis_basis(u, grid, 1, order=1).toarray()
    M = (B * q[:, None]).T @ B
    K = (D * q[:, None]).T @ D
    return 0.5 * (M + M.T), 0.5 * (K + K.T)


def weighted_dirichlet_matrix(grid, u1, weights, mass=None):
    """``H_w`` of ``eta_w(theta) = theta^T H_w theta`` for per-component weights along ``u1``.

    ``eta_w = sum_k int_{C_h} w_k(u1) |grad d^(k)(u)|^2 du``, ``k = 0`` the
    angular and ``k = 1`` the axial component of rho's displacement (eq. 33),
    ``w_k`` the piecewise-linear interpolant of ``weights[k]`` at ``u1``.
    With every weight 1 this is :func:`igl_tubecorr.bspline.dirichlet_matrix`.
    The gradient is ``2 H_w theta``; the constant rotation stays in the null
    space.

    Parameters
    ----------
    grid : CylinderGrid
    u1 : (k,) increasing heights
    weights : (2, k) positive weights of the two components at ``u1``
    mass : (2, k) non-negative weights or None
        Adds ``sum_k int m_k(u1) |d^(k)(u)|^2 du``: a cost of the displacement
        itself, which the Dirichlet energy does not see for a constant turn
        or slide.

    Returns
    -------
    scipy.sparse.csr_matrix ``(n_theta, n_theta)``, symmetric positive semi-definite
    """
    u1 = np.asarray(u1, dtype=np.float64).ravel()
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (2, u1.size) or not np.all(np.isfinite(weights)) or np.any(
            weights <= 0):
        raise OptionError(f"weights must be a positive (2, {u1.size}) array; got shape "
                          f"{weights.shape}")
    M0, K0 = gram_matrices_1d(grid, 0)
    blocks = []
    for k, w in enumerate(weights):
        M1, K1 = _weighted_gram_u1(grid, u1, w)
        Q = (sp.kron(sp.csr_matrix(K0), sp.csr_matrix(M1))
             + sp.kron(sp.csr_matrix(M0), sp.csr_matrix(K1)))
        if mass is not None and np.any(mass[k] > 0):
            Mm, _ = _weighted_gram_u1(grid, u1, mass[k])
            Q = Q + sp.kron(sp.csr_matrix(M0), sp.csr_matrix(Mm))
        blocks.append(Q)
    E = expansion_matrix(grid)
    H = sp.csr_matrix(E.T @ sp.block_diag(blocks, format="csr") @ E)
    H = sp.csr_matrix(0.5 * (H + H.T))
    H.eliminate_zeros()
    return H


def roundness_regularizer(grid, surfaces, states, gains):
    """The regularizer matrix of the nonrigid stage and the roundness it used.

    ``gains = (g0, g1)``: the weight of rho's angular and axial components is
    ``1 + g_k R(u1)`` (:func:`population_roundness` on the states' common
    parameters). ``(0, 0)`` returns the paper's
    :func:`~igl_tubecorr.bspline.dirichlet_matrix` itself.

    Returns
    -------
    H : scipy.sparse.csr_matrix
    info : dict
        ``roundness_median``, ``roundness_min``, ``roundness_max`` over the
        heights (None with zero gains), ``gains``.
    """
    g = tuple(float(x) for x in gains)
    if g == (0.0, 0.0):
        return dirichlet_matrix(grid), {"gains": list(g), "roundness_median": None,
                                        "roundness_min": None, "roundness_max": None}
    u1, R = population_roundness(surfaces, states, grid.height)
    W = np.stack([1.0 + g[0] * R, 1.0 + g[1] * R])
    mass = MASS * np.stack([g[0] * R, g[1] * R]) if MASS > 0 else None
    return weighted_dirichlet_matrix(grid, u1, W, mass), {
        "gains": list(g), "roundness_median": float(np.median(R)),
        "roundness_min": float(R.min()), "roundness_max": float(R.max())}
