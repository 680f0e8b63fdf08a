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

Here the regularizer can be weighted along the tube by how round the
population's sections are (option ``round_gains``; what the paper leaves
open):

``eta_w = int_{C_h} (1 + g0 R) |grad d^(0)|^2 + MASS g0 R (d^(0))^2
+ (1 + g1 R S) |grad d^(1)|^2 du``

- ``d = (d^(0), d^(1))``: rho's angular and axial displacement (eq. 33);
  ``g = (g0, g1)``: ``round_gains``. The default ``(0, 0)`` is the paper's
  energy (eq. 34); ``(20, 9)`` is the setting measured on round vessels
  (``benchmarks/results/vessels.md``: there it brings the distance to the
  true partners from 2.31 / 6.05 mm, median / p95, to 1.70 / 3.99, below
  template NRICP's 1.83 / 4.12; but it also raises the description length
  of every round population, the disks' from 4.8 to 7.0 and the bone
  phantoms' from 3.60 to 3.92, since it takes from the MDL the freedom it
  was using);
- ``R(u1) in (0, 1]``: the median over the shapes of the roundness of their
  sections at ``u1`` (:func:`section_roundness`), ``exp(-v / ROUND_SCALE)``
  with ``v = var(r) / mean(r)^2`` the section's normalized radius variance:
  1 for a circle, ``exp(-1)`` at an ellipse of axis ratio 1.045 (radius
  deviations of 1.6 % RMS); an axis ratio of 1.2 (``v = 4.1e-3``), a square
  (``1.2e-2``) or a section through a bump or an ostium count as not round,
  so the regularizer relaxes where there is something to match and
  stiffens where the MDL has nothing geometric to hold on to;
- the mass term, a cost of the angular displacement itself, holds a
  constant turn of a shape, which the Dirichlet energy does not see at all
  (the axial displacement is pinned at both ends, eq. 32: no such mode);
- ``S(u1) in (0, 1]``: the sameness of the shapes' radius profiles
  (:func:`population_roundness`), low where shapes carry a feature at
  different heights, which the axial part of rho must be free to bring
  together.

The gradient is ``2 H_w theta`` as for eq. (36).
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
MASS = 10.0

#: variance of the relative section radius across the shapes at which the sameness is exp(-1)
PROFILE_SCALE = 1e-2

#: normalized radius variance at which a section's roundness has fallen to exp(-1)
ROUND_SCALE = 2.5e-4


def _ring_moments(X):
    """Normalized radius variance ``var(r) / mean(r)^2`` and mean radius of rings ``X (k, n, 3)``.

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
    return var / np.maximum(m * m, np.finfo(float).tiny), m


def _sections(surface, state, u1, n_angles):
    """Ring moments (:func:`_ring_moments`) of a shape's sections at common heights ``u1``."""
    u1 = np.asarray(u1, dtype=np.float64).ravel()
    a = np.arange(n_angles) * TWO_PI / n_angles
    U = np.column_stack([np.tile(a, u1.size), np.repeat(u1, n_angles)])
    s = state.copy()
    s.rho = None
    X = np.asarray(surface.evaluate(s.param_map(U)), dtype=np.float64)
    return _ring_moments(X.reshape(u1.size, n_angles, 3))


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
    v, _ = _sections(surface, state, u1, n_angles)
    return np.exp(-v / ROUND_SCALE)


def population_roundness(surfaces, states, height, *, n_rings=33, n_angles=64):
    """Roundness and sameness of the population's sections at ``n_rings`` heights.

    The end rings (``u1 = 0, h``) are the cut ends, whose shape says little
    about the tube, so the heights are the midpoints of ``n_rings`` equal
    bands of ``[0, h]``.

    Returns
    -------
    u1 : (n_rings,) heights
    R : (n_rings,) median roundness over the shapes (:func:`section_roundness`)
    S : (n_rings,) sameness of the radius profile across the shapes,
        ``exp(-V / PROFILE_SCALE)`` with ``V`` the variance over the shapes of
        each shape's mean section radius at ``u1`` divided by its mean over
        ``u1`` (so a population that only differs in size is the same): 1
        where every shape has the same relative width, near 0 where some
        shapes carry a feature (a disk, a bulge) that others carry elsewhere.
    """
    h = float(height)
    u1 = (np.arange(n_rings) + 0.5) * h / n_rings
    mom = [_sections(s, st, u1, n_angles) for s, st in zip(surfaces, states, strict=True)]
    R = np.median([np.exp(-v / ROUND_SCALE) for v, _ in mom], axis=0)
    prof = np.array([m / np.mean(m) for _, m in mom])
    S = np.exp(-prof.var(axis=0) / PROFILE_SCALE)
    return u1, R, S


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

    ``gains = (g0, g1)``: the weights of rho's angular and axial components are
    ``1 + g0 R(u1)`` and ``1 + g1 R(u1) S(u1)``, with the mass ``MASS g0 R(u1)``
    on the angular one (:func:`population_roundness` on the states' common
    parameters; the module docstring). ``(0, 0)`` returns the paper's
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
                                        "roundness_min": None, "roundness_max": None,
                                        "sameness_median": None, "sameness_min": None}
    u1, R, S = population_roundness(surfaces, states, grid.height)
    W = np.stack([1.0 + g[0] * R, 1.0 + g[1] * R * S])
    mass = MASS * np.stack([g[0] * R, 0.0 * R]) if MASS > 0 and g[0] > 0 else None
    return weighted_dirichlet_matrix(grid, u1, W, mass), {
        "gains": list(g), "roundness_median": float(np.median(R)),
        "roundness_min": float(R.min()), "roundness_max": float(R.max()),
        "sameness_median": float(np.median(S)), "sameness_min": float(S.min())}

