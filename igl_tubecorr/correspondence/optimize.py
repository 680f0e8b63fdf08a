"""The MDL objective of a correspondence and its gradient chain (paper §4.3, §5, §6).

Landmark ``k`` of shape ``i`` is

``x_ik = R(q_i) (x~_i(w_ik) - c_i) + t_i``,  ``w_ik = S_i(rho_i(u_k) + (phi_i, 0))``

(see :mod:`igl_tubecorr.correspondence.transforms`). With ``G = d mu / d X``
from :func:`igl_tubecorr.model.mdl_gradient` (eqs. 16–19) every parameter's
gradient is a sparse contraction, never a dense Jacobian:

- ``d mu / d t_i = sum_k G_ik``;
- ``d mu / d R_i = sum_k G_ik (y_ik - c_i)^T`` (``y = x~(w)``), chained through
  ``d R(q / |q|) / d q`` (:func:`transforms.quat_matrix_jacobian`);
- ``d mu / d w_ik = (d x~ / d w)^T R_i^T G_ik`` (``(3, 2)`` surface derivatives);
  the end swap has Jacobian ``-I``, so ``d mu / d u'_ik = -/+ d mu / d w_ik``
  with ``u' = rho(u) + (phi, 0)``;
- ``d mu / d phi_i = sum_k (d mu / d u'_ik)_0``;
- ``d mu / d theta_i = rho_i.vjp_theta(U, d mu / d u'_i)`` (16 basis weights
  per landmark).

This module also holds the surface fits every stage starts from
(:func:`fit_surfaces`), :func:`population_mdl` (the one measure every stage
is reported by) and :func:`minimize`, the L-BFGS driver of both stages. It
imports no stage: :mod:`~igl_tubecorr.correspondence.rigid` and
:mod:`~igl_tubecorr.correspondence.nonrigid` build on it, and
:mod:`~igl_tubecorr.correspondence.pipeline` calls them.
"""

from __future__ import annotations

import logging
import time
import warnings

import numpy as np

from igl_tubecorr import _threads
from igl_tubecorr._geometry import angle_diff
from igl_tubecorr.correspondence.transforms import (
    TWO_PI,
    ParamShape,
    ShapeState,
    _quat_dM,
    _quat_M,
    quat_matrix_jacobian,
    quat_to_matrix,
    swap_ends,
    wrap_angle,
)
from igl_tubecorr.errors import (
    ConvergenceWarning,
    FoldedReparametrizationError,
    OptionError,
    TubecorrError,
)
from igl_tubecorr.model import mdl_gradient

log = logging.getLogger(__name__)

__all__ = [
    "ParamShape",
    "ShapeState",
    "population_mdl",
    "population_landmarks",
    "shape_landmarks",
    "shape_vjp",
    "surface_with_derivatives",
    "default_surface_grid",
    "fit_surfaces",
    "check_shapes",
    "landmark_params",
    "FoldedReparametrizationError",
    "Objective",
    "PopulationChain",
    "minimize",
]

#: default number of B-spline control intervals around the rigid-stage surface
#: (§5: "32 x h/2pi 32 gives accurate approximations")
DEFAULT_SURFACE_M0 = 32
#: mesh samples per surface fit (§7.3: m_p = 10,000)
DEFAULT_FIT_SAMPLES = 10000


# ----------------------------------------------------------------- shapes


def check_shapes(shapes):
    """The common cylinder height of a population (at least 2 shapes, one height)."""
    if len(shapes) < 2:
        raise TubecorrError(f"a correspondence needs at least 2 shapes; found {len(shapes)}")
    hs = {float(s.height) for s in shapes}
    if len(hs) != 1:
        raise TubecorrError(
            f"all shapes must share one cylinder height; found heights {sorted(hs)}"
        )
    return hs.pop()


def landmark_params(n, height):
    """``n`` landmark parameters spread evenly over the cylinder, ``(n, 2)`` float64.

    (:func:`igl_tubecorr.bspline.uniform_parameters`.)
    """
    from igl_tubecorr.bspline import uniform_parameters

    return np.ascontiguousarray(uniform_parameters(int(n), float(height)), dtype=np.float64)


# ----------------------------------------------------------------- surfaces


def default_surface_grid(height, m0=DEFAULT_SURFACE_M0):
    """``CylinderGrid(m0, round(m0 h / 2 pi) + 1, h)``: near-isotropic knots (§5)."""
    from igl_tubecorr.bspline import CylinderGrid

    m1 = max(2, int(round(m0 * height / TWO_PI)) + 1)
    return CylinderGrid(int(m0), m1, float(height))


def _as_grid(grid, height):
    if grid is None:
        return default_surface_grid(height)
    if isinstance(grid, (tuple, list)):
        from igl_tubecorr.bspline import CylinderGrid

        if len(grid) != 2:
            raise OptionError(f"a surface grid is (m0, m1) or a CylinderGrid; got {grid!r}")
        return CylinderGrid(int(grid[0]), int(grid[1]), float(height))
    return grid


def fit_surfaces(shapes, grid=None, *, n_samples=DEFAULT_FIT_SAMPLES):
    """The B-spline surface ``x~_i`` of every shape (``shape.surface`` when given).

    Shapes that carry no surface are fitted with ``bspline.fit_mesh`` on their
    own (unswapped) mesh parametrization; the end swap is applied at
    evaluation (its Jacobian is ``-I``), so one fit serves both end choices.
    """
    out = []
    for s in shapes:
        if getattr(s, "surface", None) is not None:
            out.append(s.surface)
            continue
        from igl_tubecorr.bspline import fit_mesh

        g = _as_grid(grid, s.height)
        surf, err = fit_mesh(s.V, s.F, s.u, g, n_samples=n_samples)
        log.debug("fitted %s on %s: rms %.3g max %.3g", s.name, g, err["rms"], err["max"])
        out.append(surf)
    return out


# ------------------------------------------------------------- landmark chain


#: points per block of the surface kernel: its temporaries (about 60 floats a
#: point) stay in the CPU cache; 8192 was the fastest of 2^13..2^17 on 240 beams
_KERNEL_BLOCK = 8192


def _cubic_weights(s, spacing):
    """Uniform cubic B-spline weights of a cell's 4 controls and their derivatives.

    ``s (m,)`` local coordinates in ``[0, 1]``; returns ``(value (4, m),
    derivative (4, m))``, the derivatives per parameter unit (divided by
    ``spacing``): ``((1-s)^3, 3s^3-6s^2+4, -3s^3+3s^2+3s+1, s^3) / 6``.
    """
    s2 = s * s
    s3 = s2 * s
    v = np.empty((4, len(s)))
    d = np.empty((4, len(s)))
    v[0] = (1.0 - 3.0 * s + 3.0 * s2 - s3) / 6.0
    v[1] = (4.0 - 6.0 * s2 + 3.0 * s3) / 6.0
    v[2] = (1.0 + 3.0 * s + 3.0 * s2 - 3.0 * s3) / 6.0
    v[3] = s3 / 6.0
    f = 1.0 / (6.0 * spacing)
    d[0] = (-3.0 + 6.0 * s - 3.0 * s2) * f
    d[1] = (-12.0 * s + 9.0 * s2) * f
    d[2] = (3.0 + 6.0 * s - 9.0 * s2) * f
    d[3] = (3.0 * s2) * f
    return v, d


def _tensor_eval(grid, P, W, n_per_shape=None, *, wrapped=False):
    """Value and first derivatives of one or stacked cubic surfaces at ``W``.

    ``P`` is ``(n_stack * n_ctrl, 3)``: the control points of ``n_stack``
    surfaces on one ``grid`` (ARCHITECTURE.md layout: row-major
    ``(m0, m1 + 2)``, periodic around, rows ``-1..m1`` along), and the
    points ``W (n, 2)`` come in shape-major blocks of ``n_per_shape`` (all on
    the one surface when None); ``wrapped`` says ``W[:, 0]`` is already in
    ``[0, 2 pi)``. Returns ``X (n, 3)`` and ``D (n, 3, 2)``.

    The tensor product is contracted in blocks of :data:`_KERNEL_BLOCK`
    points with the point index last (every product is a long vectorized
    loop): the 16 controls of each point's cell are gathered coordinate by
    coordinate with 1-d takes into a ``(4, 3, block)`` buffer, contracted
    along the tube with the value and derivative weights, then around. Same
    arithmetic as the sparse product up to round-off; about 8x faster than
    batched ``(3, 4) x (4, 2)`` matmuls.
    """
    W = np.asarray(W, dtype=np.float64)
    return _tensor_eval_cols(grid, P, W[:, 0], W[:, 1], n_per_shape, wrapped=wrapped)


def _tensor_eval_cols(grid, P, W0, W1, n_per_shape=None, *, wrapped=False):
    """:func:`_tensor_eval` with the parameters as two ``(n,)`` columns."""
    m0, m1, h = grid.m0, grid.m1, grid.height
    d0, d1 = TWO_PI / m0, h / (m1 - 1)
    n = len(W0)
    PT = np.ascontiguousarray(np.asarray(P, dtype=np.float64).T)  # (3, n_P): one row a coordinate
    X = np.empty((n, 3))
    D = np.empty((n, 3, 2))
    stride = m0 * (m1 + 2)
    Gc = np.empty((4, 3, _KERNEL_BLOCK))
    Tv = np.empty((4, 3, _KERNEL_BLOCK))
    Td = np.empty((4, 3, _KERNEL_BLOCK))
    for lo in range(0, n, _KERNEL_BLOCK):
        hi = min(n, lo + _KERNEL_BLOCK)
        m = hi - lo
        w0 = W0[lo:hi]
        t0 = (w0 if wrapped else wrap_angle(w0)) / d0
        c0 = np.clip(np.floor(t0), 0, m0 - 1)
        t1 = W1[lo:hi] / d1
        c1 = np.clip(np.floor(t1), 0, m1 - 2)
        a0v, a0d = _cubic_weights(t0 - c0, d0)
        a1v, a1d = _cubic_weights(t1 - c1, d1)
        base = c1.astype(np.intp)
        if n_per_shape is not None:
            base += (np.arange(lo, hi) // n_per_shape) * stride
        c0 = c0.astype(np.intp)
        tv, td, gc = Tv[:, :, :m], Td[:, :, :m], Gc[:, :, :m]
        for a in range(4):
            r = base + np.mod(c0 + (a - 1), m0) * (m1 + 2)
            for b in range(4):  # gc[b, c] = coordinate c of control (r + b): 1-d takes
                idx = r + b if b else r
                for c in range(3):
                    np.take(PT[c], idx, out=gc[b, c])
            np.einsum("bcm,bm->cm", gc, a1v, out=tv[a])
            np.einsum("bcm,bm->cm", gc, a1d, out=td[a])
        X[lo:hi] = np.einsum("acm,am->mc", tv, a0v)
        D[lo:hi, :, 0] = np.einsum("acm,am->mc", tv, a0d)
        D[lo:hi, :, 1] = np.einsum("acm,am->mc", td, a0v)
    return X, D


def surface_with_derivatives(surface, W):
    """``(x~(W) (n, 3), dx~/du (n, 3, 2))`` in one pass over the basis.

    For a ``bspline.BSplineSurface`` (attributes ``grid``, ``P``) the 16
    control indices and the value and first-derivative weights are computed
    once and contracted with a gather of the control points (the grid layout
    of ARCHITECTURE.md: periodic cells around, control rows ``-1..m1``
    along); any other surface object falls back to its ``evaluate`` and
    ``derivatives``. This is the inner loop of the optimizer.
    """
    grid = getattr(surface, "grid", None)
    P = getattr(surface, "P", None)
    if grid is None or P is None or not hasattr(grid, "m0"):
        return (np.asarray(surface.evaluate(W), dtype=np.float64),
                np.asarray(surface.derivatives(W), dtype=np.float64))
    return _tensor_eval(grid, P, np.asarray(W, dtype=np.float64))


def shape_landmarks(surface, state, U, *, derivatives=False):
    """Model-frame landmarks of one shape at common parameters ``U``.

    Parameters
    ----------
    surface : object with ``evaluate(W) -> (n, 3)`` and ``derivatives(W) -> (n, 3, 2)``
    state : ShapeState
    U : (n, 2) common cylinder parameters
    derivatives : bool
        Also return the cache that :func:`shape_vjp` needs.

    Returns
    -------
    X : (n, 3) model-frame landmarks
    cache : dict (only when ``derivatives``)
    """
    Wr = state.rotated_params(U)
    W = swap_ends(Wr, state.height) if state.swap else Wr
    R = quat_to_matrix(state.q)
    if not derivatives:
        Y = np.asarray(surface.evaluate(W), dtype=np.float64)
        return (Y - state.center) @ R.T + state.t
    Y, D = surface_with_derivatives(surface, W)
    Yc = Y - state.center
    X = Yc @ R.T + state.t
    return X, {"Yc": Yc, "R": R, "D": D, "U": U, "Wr": Wr, "state": state}


def shape_vjp(cache, G, *, want=("q", "t", "phi", "theta")):
    """Chain ``G = d mu / d X_i`` ``(n, 3)`` to the parameters of one shape.

    Returns a dict with the requested keys: ``q (4,)``, ``t (3,)``,
    ``phi`` (float), ``theta (n_theta,)`` (only when the state has a rho),
    and ``u (n, 2)``, the gradient w.r.t. ``u' = rho(u) + (phi, 0)``.
    """
    state = cache["state"]
    R = cache["R"]
    out = {}
    Gy = G @ R  # d mu / d y = R^T G, row form
    Gw = np.einsum("nk,nkj->nj", Gy, cache["D"])
    Gu = -Gw if state.swap else Gw
    out["u"] = Gu
    if "t" in want:
        out["t"] = G.sum(axis=0)
    if "q" in want:
        dR = G.T @ cache["Yc"]
        out["q"] = np.einsum("ab,kab->k", dR, quat_matrix_jacobian(state.q))
    if "phi" in want:
        out["phi"] = float(Gu[:, 0].sum())
    if "theta" in want and state.rho is not None:
        out["theta"] = np.asarray(state.rho.vjp_theta(cache["U"], Gu), dtype=np.float64)
    return out


def population_landmarks(surfaces, states, U):
    """``(n_s, n, 3)`` model-frame landmarks of every shape at common parameters ``U``."""
    _check_population(surfaces, states)
    return np.stack([shape_landmarks(s, st, U) for s, st in zip(surfaces, states, strict=True)])


def _check_population(surfaces, states):
    if len(surfaces) != len(states):
        raise TubecorrError(
            f"got {len(surfaces)} shapes and {len(states)} states; one state per shape is needed"
        )
    if len(states) < 2:
        raise TubecorrError(f"a correspondence needs at least 2 shapes; found {len(states)}")


def population_mdl(shapes, states, U, *, lambda_c, grid=None, on="surface"):
    """Description length (eq. 15) of the correspondence at landmark parameters ``U``.

    The same function serves every comparison (ideal, rigid, nonrigid): it
    samples each shape at ``state.param_map(U)``, maps the points to the model
    frame and returns ``mu`` of their PCA model with per-landmark variances.

    Parameters
    ----------
    shapes : list of ParamShape
    states : list of ShapeState
    U : (n_p, 2) landmark parameters (e.g. ``bspline.uniform_parameters``)
    lambda_c : float, squared input units
    grid : CylinderGrid or (m0, m1), optional
        Surface grid for shapes that carry no fitted surface.
    on : {"surface", "mesh"}, default="surface"
        Sample the B-spline surfaces ``x~_i`` (what the optimizer sees) or the
        meshes themselves (``parametrization.sample_surface``).

    Returns
    -------
    float
    """
    U = np.ascontiguousarray(U, dtype=np.float64)
    if on == "surface":
        X = population_landmarks(fit_surfaces(shapes, grid), states, U)
    elif on == "mesh":
        from igl_tubecorr.parametrization import sample_surface

        _check_population(shapes, states)
        X = np.stack(
            [
                st.to_model(sample_surface(s.V, s.F, s.u, st.param_map(U), height=s.height))
                for s, st in zip(shapes, states, strict=True)
            ]
        )
    else:
        raise OptionError(f"on must be 'surface' or 'mesh'; got {on!r}")
    mu, _ = mdl_gradient(X, lambda_c)
    return float(mu)


# ------------------------------------------------------------- the objective


class PopulationChain:
    """Vectorized landmark chain of a whole population (the optimizer's inner loop).

    All shapes share the landmarks ``U`` and, when every surface is a
    ``bspline.BSplineSurface`` on one grid and every rho a
    ``Reparametrization`` on one grid, the whole population is evaluated
    with one sparse product per quantity: rho's basis ``B(U)`` is common, so
    ``rho_i(U) = U + B(U) D_i`` for all shapes at once and its vjp is one
    ``B^T G``; the surfaces use one block-sparse basis over every shape's
    control points. The math is that of :func:`shape_landmarks` and
    :func:`shape_vjp` (tested equal).

    Use :meth:`applies` to check that a population qualifies.
    """

    def __init__(self, surfaces, U, *, rho_grid=None, fold_samples=None):
        self.U = np.ascontiguousarray(U, dtype=np.float64)
        self.n_s = len(surfaces)
        g = surfaces[0].grid
        self.sgrid = g
        self.P = np.concatenate([np.asarray(s.P, dtype=np.float64) for s in surfaces])
        self.n_ctrl = g.n_ctrl
        self.rho_grid = rho_grid
        if rho_grid is not None:
            from igl_tubecorr.bspline import basis_matrix, expansion_matrix

            self.E = expansion_matrix(rho_grid)
            self.N = rho_grid.n_ctrl
            self.B = basis_matrix(self.U, rho_grid)
            self.fold = None
            if fold_samples:
                # Jacobian rows of rho on a dense grid and at the landmarks
                n = int(fold_samples)
                d0, d1 = TWO_PI / rho_grid.m0, rho_grid.height / (rho_grid.m1 - 1)
                u0 = np.arange(n * rho_grid.m0) * (d0 / n)
                u1 = np.arange(n * (rho_grid.m1 - 1) + 1) * (d1 / n)
                u1[-1] = rho_grid.height
                G0, G1 = np.meshgrid(u0, u1, indexing="ij")
                Ud = np.concatenate([np.column_stack([G0.ravel(), G1.ravel()]), self.U])
                A0 = basis_matrix(Ud, rho_grid, du=(1, 0)).tocsr()
                A1 = basis_matrix(Ud, rho_grid, du=(0, 1)).tocsr()
                # the transposes stored as CSR: the barrier's products run row-wise too
                self.fold = (A0, A1)
                self._foldT = (A0.T.tocsr(), A1.T.tocsr())
            self._BT = self.B.T.tocsr()
            self._ET = self.E.T.tocsr()
        self._jac_cache = None

    @staticmethod
    def applies(surfaces, states):
        from igl_tubecorr.bspline import BSplineSurface, Reparametrization

        if not all(isinstance(s, BSplineSurface) for s in surfaces):
            return False
        if len({s.grid for s in surfaces}) != 1:
            return False
        rhos = [st.rho for st in states]
        if all(r is None for r in rhos):
            return True
        return all(isinstance(r, Reparametrization) for r in rhos) and len(
            {r.grid for r in rhos}) == 1

    def displacements(self, theta):
        """``(D0, D1)`` each ``(N, n_s)``: rho's control displacements of every shape."""
        full = self.E @ theta.T  # (2N, n_s)
        return full[: self.N], full[self.N :]

    def _jacobians(self, theta):
        """``(j00, j01, j10, j11, det)`` of every rho on the guard's samples, each ``(n_k, n_s)``.

        The fold guard and the barrier of one evaluation share them: the last
        ``theta`` is cached (compared by value). Two sparse products with
        both displacement blocks side by side instead of four.
        """
        theta = np.asarray(theta, dtype=np.float64)
        c = self._jac_cache
        if c is not None and c[0].shape == theta.shape and np.array_equal(c[0], theta):
            return c[1]
        D0, D1 = self.displacements(theta)
        A0, A1 = self.fold
        Dc = np.concatenate([D0, D1], axis=1)
        n_s = D0.shape[1]
        J0 = A0 @ Dc
        J1 = A1 @ Dc
        j00 = 1.0 + J0[:, :n_s]
        j10 = J0[:, n_s:]
        j01 = J1[:, :n_s]
        j11 = 1.0 + J1[:, n_s:]
        out = (j00, j01, j10, j11, j00 * j11 - j01 * j10)
        self._jac_cache = (theta.copy(), out)
        return out

    def min_jacobian_det(self, theta):
        """Smallest Jacobian determinant of every rho (dense grid and landmarks), ``(n_s,)``."""
        return np.min(self._jacobians(theta)[4], axis=0)

    def fold_barrier(self, theta, delta):
        """Barrier against folds: per-shape value ``(n_s,)`` and gradient ``(n_s, n_theta)``.

        ``b_i = mean_k psi(det J_ik)`` over the fold guard's samples ``k``
        (dense grid and landmarks), with ``psi(d) = d/delta - 1 - log(d/delta)``
        for ``d < delta`` and 0 above: zero and flat at ``delta``
        (C^1), infinite at a fold. ``det J = j00 j11 - j01 j10`` is bilinear in
        rho's displacements, so the gradient is four sparse products.
        """
        j00, j01, j10, j11, det = self._jacobians(theta)
        n = det.shape[0]
        r = np.minimum(det / delta, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            val = np.where(r < 1.0, r - 1.0 - np.log(np.maximum(r, 1e-300)), 0.0)
            dpsi = np.where(r < 1.0, (1.0 / delta) - 1.0 / np.maximum(det, 1e-300), 0.0) / n
        A0T, A1T = self._foldT
        n_s = det.shape[1]
        # g0 = A0^T (dpsi j11) - A1^T (dpsi j10), g1 = A1^T (dpsi j00) - A0^T (dpsi j01)
        H0 = A0T @ np.concatenate([dpsi * j11, -(dpsi * j01)], axis=1)
        H1 = A1T @ np.concatenate([-(dpsi * j10), dpsi * j00], axis=1)
        g = H0 + H1
        grad = np.asarray((self._ET @ np.concatenate([g[:, :n_s], g[:, n_s:]])).T)
        return val.mean(axis=0), grad

    def forward(self, q, t, c, phi, swap, theta=None):
        """Landmarks ``(n_s, n, 3)`` and the cache of :meth:`backward`.

        ``q (n_s, 4)``, ``t (n_s, 3)``, ``c (n_s, 3)``, ``phi (n_s,)``,
        ``swap (n_s,) bool``, ``theta (n_s, n_theta)`` or None.
        """
        U = self.U
        n, n_s = len(U), self.n_s
        h = self.sgrid.height
        swap = np.asarray(swap, dtype=bool)
        # shape-major (n_s, n) parameters, the layout of the surface kernel
        if theta is not None:
            D0, D1 = self.displacements(theta)
            BD = (self.B @ np.concatenate([D0, D1], axis=1)).T  # one product, (2 n_s, n)
            disp0 = BD[:n_s]
            W1 = np.clip(U[None, :, 1] + BD[n_s:], 0.0, h)
        else:
            disp0 = np.zeros((n_s, n))
            W1 = np.repeat(U[None, :, 1], n_s, axis=0)
        W0 = wrap_angle(U[None, :, 0] + disp0 + phi[:, None])
        if np.any(swap):
            W0[swap] = wrap_angle(-W0[swap])
            W1[swap] = h - W1[swap]
        Y, D = _tensor_eval_cols(self.sgrid, self.P, W0.reshape(-1), W1.reshape(-1), n,
                                 wrapped=True)
        Y = Y.reshape(n_s, n, 3)
        D = D.reshape(n_s, n, 3, 2)
        R = _quat_matrices(q)
        Yc = Y - c[:, None, :]
        X = np.matmul(Yc, R.transpose(0, 2, 1))
        X += t[:, None, :]
        return X, {"Yc": Yc, "D": D, "R": R, "q": q, "swap": swap, "disp0": disp0}

    def backward(self, cache, G, *, want, gauge_grad=0.0):
        """Gradients ``{"q": (n_s,4), "t": (n_s,3), "phi": (n_s,), "theta": (n_s,n_theta)}``."""
        R = cache["R"]
        Gy = np.matmul(G, R)
        Gw = np.einsum("snk,snkj->snj", Gy, cache["D"])
        Gu = np.where(cache["swap"][:, None, None], -Gw, Gw)
        out = {}
        if "t" in want:
            out["t"] = G.sum(axis=1)
        if "q" in want:
            dR = np.matmul(G.transpose(0, 2, 1), cache["Yc"])
            out["q"] = np.einsum("sab,skab->sk", dR, _quat_matrix_jacobians(cache["q"]))
        if "phi" in want:
            out["phi"] = Gu[:, :, 0].sum(axis=1)
        if "theta" in want:
            G0 = Gu[:, :, 0].T + gauge_grad  # (n, n_s)
            G1 = Gu[:, :, 1].T
            BtG = self._BT @ np.concatenate([G0, G1], axis=1)  # (N, 2 n_s)
            n_s = G0.shape[1]
            out["theta"] = np.asarray((self._ET @ np.concatenate([BtG[:, :n_s],
                                                                   BtG[:, n_s:]])).T)
        return out


def _quat_matrices(q):
    """Rotation matrices of quaternions ``q (n_s, 4)`` (batched :func:`quat_to_matrix`)."""
    q = np.asarray(q, dtype=np.float64)
    n2 = np.einsum("sk,sk->s", q, q)
    if not np.all(np.isfinite(n2)) or np.any(n2 <= 0):
        bad = q[~(np.isfinite(n2) & (n2 > 0))][0]
        raise TubecorrError(f"a quaternion must be nonzero and finite; got {bad}")
    return np.moveaxis(_quat_M(q.T), -1, 0) / n2[:, None, None]


def _quat_matrix_jacobians(q):
    """``d R(q / |q|) / d q`` of quaternions ``(n_s, 4)``: ``(n_s, 4, 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    n2 = np.einsum("sk,sk->s", q, q)
    M = np.moveaxis(_quat_M(q.T), -1, 0)  # (n_s, 3, 3)
    dM = np.moveaxis(_quat_dM(q.T), -1, 0)  # (n_s, 4, 3, 3)
    return (dM / n2[:, None, None, None]
            - (2.0 * q / (n2 * n2)[:, None])[:, :, None, None] * M[:, None])


class Objective:
    """Objective (27)/(29) over a packed, scaled vector, with its gradient.

    ``f = mu(X) + alpha_tau / n_s sum_i (1 - |q_i|)^2
    + alpha_rho / n_s sum_i theta_i^T H theta_i + w_g g^2``

    with ``g`` the mean ``u0`` shift of all rhos (a global gauge: rotating
    every shape's parameters together leaves ``mu`` unchanged up to the
    landmark sampling), pinned by a small quadratic penalty.

    Per shape the packed vector holds, in this order, the free blocks among
    ``q (4)``, ``t / scale (3)``, ``phi (1)``, ``theta / theta_scale``.
    Scaling (METHOD_NOTES): translations are in units of ``scale`` (the
    population RMS radius); quaternions and angles in their natural units
    (a radian of motion moves a point by about one radius); rho's
    parameters in units of their knot spacing (``rho.theta_scale()``), so
    one unit is one knot interval at every level. The quaternion block is
    preconditioned: its component along the starting unit quaternion is
    stored multiplied by ``sqrt(2 alpha_tau / n_s)`` so that the stiff
    penalty has unit curvature (the objective is unchanged; without this
    L-BFGS crawls at ``alpha_tau = 1e6``). When ``phi`` is free its mean
    over shapes is held fixed by projecting the mean out of its gradient
    (the parameter-space gauge).

    With ``batch=True`` (default) and B-spline surfaces and rhos on common
    grids, the population is evaluated at once by :class:`PopulationChain`;
    the fold guard then checks the Jacobian determinant of every rho on the
    dense grid of ``fold_samples`` samples per knot interval and at the
    landmarks (as ``rho.is_one_to_one(fold_samples, U=U)``); otherwise each
    shape goes through :func:`shape_landmarks` and ``fold_check(rho)``.
    """

    def __init__(
        self,
        surfaces,
        states,
        U,
        *,
        lambda_c,
        scale,
        free,
        alpha_tau=1e6,
        alpha_rho=0.0,
        H=None,
        gauge_weight=0.0,
        fold_check=None,
        fold_samples=3,
        batch=True,
        fold_barrier=None,
    ):
        _check_population(surfaces, states)
        self.surfaces = surfaces
        self.states = [s.copy() for s in states]
        self.U = np.ascontiguousarray(U, dtype=np.float64)
        self.lambda_c = float(lambda_c)
        self.scale = float(scale)
        self.free = tuple(k for k in ("q", "t", "phi", "theta") if k in set(free))
        self.alpha_tau = float(alpha_tau)
        self.alpha_rho = float(alpha_rho)
        self.H = H
        self.gauge_weight = float(gauge_weight)
        self.fold_check = fold_check
        #: ``(weight, delta)`` of the barrier against folds (batched chain only), or None
        self.fold_barrier = fold_barrier
        self.n_s = len(states)
        self.n_theta = 0
        if "theta" in self.free:
            if any(s.rho is None for s in self.states):
                raise TubecorrError("theta is free but some state has no reparametrization")
            self.n_theta = len(self.states[0].rho.theta)
            r0 = self.states[0].rho
            self.theta_scale = (
                np.asarray(r0.theta_scale(), dtype=np.float64)
                if hasattr(r0, "theta_scale")
                else np.ones(self.n_theta)
            )
        self.sizes = {"q": 4, "t": 3, "phi": 1, "theta": self.n_theta}
        # preconditioner of the quaternions: the penalty's radial curvature
        # 2 alpha_tau / n_s is scaled to 1 along each starting quaternion
        self.q_axis = np.array([s.q / np.linalg.norm(s.q) for s in self.states])
        self.q_kappa = 1.0 / np.sqrt(max(1.0, 2.0 * self.alpha_tau / self.n_s))
        self.block = sum(self.sizes[k] for k in self.free)
        self.n_evals = 0
        self.n_folds = 0
        self.last = None  # (x, f, g, mu) of the last accepted evaluation
        self._centers = np.array([s.center for s in self.states])
        self._swaps = np.array([s.swap for s in self.states], dtype=bool)
        has_rho = [s.rho is not None for s in self.states]
        self._theta0 = (
            np.array([np.asarray(s.rho.theta, dtype=np.float64) for s in self.states])
            if all(has_rho) else None
        )
        self.chain = None
        if batch and (all(has_rho) or not any(has_rho)) and PopulationChain.applies(
            surfaces, self.states
        ):
            self.chain = PopulationChain(
                surfaces, self.U,
                rho_grid=self.states[0].rho.grid if all(has_rho) else None,
                fold_samples=fold_samples if fold_check is not None else None,
            )

    # packing
    def pack(self, states=None):
        states = self.states if states is None else states
        parts = []
        for i, s in enumerate(states):
            for k in self.free:
                if k == "q":
                    a = self.q_axis[i]
                    parts.append(s.q + (1.0 / self.q_kappa - 1.0) * (a @ s.q) * a)
                elif k == "t":
                    parts.append(s.t / self.scale)
                elif k == "phi":
                    parts.append([s.phi])
                else:
                    parts.append(np.asarray(s.rho.theta, dtype=np.float64) / self.theta_scale)
        return np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts])

    def unpack(self, x):
        """States with the free blocks taken from ``x`` (copies; the fixed ones kept)."""
        x = np.asarray(x, dtype=np.float64).reshape(self.n_s, self.block)
        out = []
        for i, s0 in enumerate(self.states):
            s = s0.copy()
            o = 0
            for k in self.free:
                n = self.sizes[k]
                v = x[i, o : o + n]
                if k == "q":
                    a = self.q_axis[i]
                    s.q = v + (self.q_kappa - 1.0) * (a @ v) * a
                elif k == "t":
                    s.t = v * self.scale
                elif k == "phi":
                    s.phi = float(v[0])
                else:
                    s.rho = type(s0.rho)(s0.rho.grid, v * self.theta_scale)
                o += n
            out.append(s)
        return out

    # evaluation
    def mu(self, x):
        states = self.unpack(x)
        X = population_landmarks(self.surfaces, states, self.U)
        return mdl_gradient(X, self.lambda_c)[0]

    def _arrays(self, x):
        """Per-shape parameter arrays ``q, t, phi, theta`` (``theta`` None without rho)."""
        x = np.asarray(x, dtype=np.float64).reshape(self.n_s, self.block)
        arr = {
            "q": np.array([s.q for s in self.states]),
            "t": np.array([s.t for s in self.states]),
            "phi": np.array([s.phi for s in self.states]),
            "theta": self._theta0,
        }
        o = 0
        for k in self.free:
            n = self.sizes[k]
            v = x[:, o : o + n]
            if k == "q":
                a = self.q_axis
                arr["q"] = v + (self.q_kappa - 1.0) * np.sum(a * v, axis=1, keepdims=True) * a
            elif k == "t":
                arr["t"] = v * self.scale
            elif k == "phi":
                arr["phi"] = v[:, 0].copy()
            else:
                arr["theta"] = v * self.theta_scale
            o += n
        return arr

    def _gradients_batched(self, x):
        arr = self._arrays(x)
        ch = self.chain
        if "theta" in self.free and self.fold_check is not None:
            if np.any(ch.min_jacobian_det(arr["theta"]) <= 0):
                return None
        X, cache = ch.forward(arr["q"], arr["t"], self._centers, arr["phi"], self._swaps,
                              arr["theta"])
        mu, G = mdl_gradient(X, self.lambda_c)
        gauge = 0.0
        if "theta" in self.free and self.gauge_weight > 0:
            gauge = float(np.mean(cache["disp0"]))
        gg = 2.0 * self.gauge_weight * gauge / (self.n_s * len(self.U))
        d = ch.backward(cache, G, want=self.free, gauge_grad=gg)
        return mu, gauge, arr, d

    def _gradients_per_shape(self, x):
        states = self.unpack(x)
        if "theta" in self.free and self.fold_check is not None:
            if not all(self.fold_check(s.rho) for s in states):
                return None
        caches = []
        X = np.empty((self.n_s, len(self.U), 3))
        for i, (surf, st) in enumerate(zip(self.surfaces, states, strict=True)):
            X[i], c = shape_landmarks(surf, st, self.U, derivatives=True)
            caches.append(c)
        mu, G = mdl_gradient(X, self.lambda_c)
        gauge = 0.0
        if "theta" in self.free and self.gauge_weight > 0:
            gauge = float(np.mean([
                np.mean(angle_diff(c["Wr"][:, 0] - st.phi, self.U[:, 0]))
                for c, st in zip(caches, states, strict=True)
            ]))
        d = {k: [] for k in self.free}
        for i, (c, st) in enumerate(zip(caches, states, strict=True)):
            di = shape_vjp(c, G[i], want=tuple(k for k in self.free if k != "theta"))
            for k in self.free:
                if k != "theta":
                    d[k].append(di[k])
            if "theta" in self.free:
                Gu = di["u"]
                if gauge != 0.0:
                    # d(w_g g^2)/du'_0 = 2 w_g g / (n_s n_p), chained with the same vjp
                    Gu = Gu.copy()
                    Gu[:, 0] += 2.0 * self.gauge_weight * gauge / (self.n_s * len(self.U))
                d["theta"].append(np.asarray(st.rho.vjp_theta(self.U, Gu), dtype=np.float64))
        d = {k: np.array(v, dtype=np.float64) for k, v in d.items()}
        arr = self._arrays(x)
        return mu, gauge, arr, d

    def __call__(self, x):
        self.n_evals += 1
        res = (self._gradients_batched if self.chain is not None
               else self._gradients_per_shape)(x)
        if res is None:
            self.n_folds += 1
            return self._rejected()
        mu, gauge, arr, d = res
        f = mu + self.gauge_weight * gauge * gauge
        g = np.empty((self.n_s, self.block))
        o = 0
        for k in self.free:
            n = self.sizes[k]
            if k == "q":
                q = arr["q"]
                nq = np.linalg.norm(q, axis=1)
                f += self.alpha_tau / self.n_s * float(np.sum((1.0 - nq) ** 2))
                pen = 2.0 * self.alpha_tau / self.n_s * (1.0 - nq) / nq
                gq = d["q"] - pen[:, None] * q
                a = self.q_axis
                g[:, o : o + n] = gq + (self.q_kappa - 1.0) * np.sum(
                    a * gq, axis=1, keepdims=True) * a
            elif k == "t":
                g[:, o : o + n] = d["t"] * self.scale
            elif k == "phi":
                g[:, o] = d["phi"] - np.mean(d["phi"])  # gauge: mean phi held fixed
            else:
                th = arr["theta"]
                gt = d["theta"]
                if self.fold_barrier is not None and self.chain is not None:
                    w, delta = self.fold_barrier
                    bv, bg = self.chain.fold_barrier(th, delta)
                    f += w / self.n_s * float(np.sum(bv))
                    gt = gt + w / self.n_s * bg
                if self.alpha_rho > 0 and self.H is not None:
                    Ht = np.asarray(self.H @ th.T).T
                    f += self.alpha_rho / self.n_s * float(np.sum(th * Ht))
                    gt = gt + 2.0 * self.alpha_rho / self.n_s * Ht
                g[:, o : o + n] = gt * self.theta_scale
            o += n
        g = g.ravel()
        self.last = (np.array(x, dtype=np.float64), float(f), g.copy(), float(mu))
        return float(f), g

    def motion_scales(self, x, *, n_probes=16, seed=0):
        """Units of the preconditioned variables (see :func:`minimize`), ``(len(x),)``.

        ``diag(J^T J)`` of the landmark map ``x -> X`` is estimated at ``x``
        with ``n_probes`` fixed-seed Rademacher probes ``z`` (the backward pass
        gives ``J^T z`` for every variable at once; deterministic). A
        variable's "motion" is the square root of its entry: how far a unit of
        it moves the shape's landmarks. Each shape's ``q``, ``t`` and ``phi``
        blocks are given one unit each so that their motion equals the mean
        motion of the reparametrization parameters (or, with no rho free, of
        the translations); rho's parameters keep theirs (one knot spacing).
        The quaternion's radial direction moves nothing (``R(q/|q|)``), so a
        ``q`` block's motion is the mean of its three largest entries. Units
        are clipped to ``[1e-4, 1e4]``. Populations outside the batched chain
        get ones (no preconditioning).
        """
        x = np.asarray(x, dtype=np.float64)
        if self.chain is None:
            return np.ones_like(x)
        arr = self._arrays(x)
        X, cache = self.chain.forward(arr["q"], arr["t"], self._centers, arr["phi"],
                                      self._swaps, arr["theta"])
        rng = np.random.default_rng(seed)
        diag = np.zeros((self.n_s, self.block))
        for _ in range(int(n_probes)):
            z = rng.choice([-1.0, 1.0], size=X.shape)
            d = self.chain.backward(cache, z, want=self.free)
            o = 0
            for k in self.free:
                n = self.sizes[k]
                if k == "q":
                    a = self.q_axis
                    v = d["q"] + (self.q_kappa - 1.0) * np.sum(
                        a * d["q"], axis=1, keepdims=True) * a
                elif k == "t":
                    v = d["t"] * self.scale
                elif k == "phi":
                    v = d["phi"][:, None]
                else:
                    v = d["theta"] * self.theta_scale
                diag[:, o : o + n] += v * v / n_probes
                o += n
        blocks, o = {}, 0
        for k in self.free:
            blocks[k] = slice(o, o + self.sizes[k])
            o += self.sizes[k]
        ref_key = "theta" if "theta" in blocks else "t" if "t" in blocks else None
        units = np.ones((self.n_s, self.block))
        if ref_key is None:
            return units.ravel()
        ref = float(np.mean(diag[:, blocks[ref_key]]))
        for k in ("q", "t", "phi"):
            if k not in blocks or k == ref_key:
                continue
            dk = diag[:, blocks[k]]
            m = np.sort(dk, axis=1)[:, 1:].mean(axis=1) if k == "q" else dk.mean(axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                u = np.sqrt(ref / m)
            units[:, blocks[k]] = np.clip(np.nan_to_num(u, nan=1.0, posinf=1e4), 1e-4, 1e4)[
                :, None]
        return units.ravel()

    def _rejected(self):
        """A large value with the last accepted gradient: the line search backtracks."""
        if self.last is None:
            raise FoldedReparametrizationError(
                "the starting reparametrization is not one-to-one; refine or reset rho"
            )
        _, f, g, _ = self.last
        return float(f + 1e3 * (1.0 + abs(f))), g.copy()


_STOP_TEXT = {
    "maxiter": "stopped at its iteration cap ({maxiter}) before converging",
    "time_limit": "stopped by the time limit before converging",
    "line_search": "stopped: the line search found no decrease (objective flat to rounding)",
}


def warn_unconverged(stage, record):
    """Issue a :class:`~igl_tubecorr.errors.ConvergenceWarning` when ``record`` did not converge.

    ``record`` is a stage record with ``stop`` (and ``maxiter``,
    ``max_gradient``, ``gtol`` where known). Returns the message, or None.
    """
    stop = record.get("stop")
    if stop in (None, "gtol", "flat"):
        return None
    text = _STOP_TEXT.get(stop, f"stopped ({stop})").format(maxiter=record.get("maxiter", "?"))
    msg = f"{stage} {text}"
    if record.get("max_gradient") is not None and record.get("gtol") is not None:
        msg += (f"; largest gradient component {record['max_gradient']:.3g} against the "
                f"tolerance {record['gtol']:.3g}")
    if stop == "maxiter":
        msg += "; raise the cap with --maxiter (maxiter=) or accept the result as it is"
    warnings.warn(msg, ConvergenceWarning, stacklevel=2)
    return msg


#: the population size at which a gradient tolerance means what the paper's does (its
#: phantom populations have 30 shapes)
GTOL_REFERENCE_SHAPES = 30


def population_gtol(gtol, n_shapes):
    """The gradient tolerance for ``n_shapes`` shapes: ``gtol * min(1, 30 / n_shapes)``.

    Each shape's share of the MDL's gradient falls like ``1 / n_s`` (a shape moves
    the covariance by ``1 / n_s`` of its own contribution), so a fixed tolerance on
    the largest component is met at the start of every level for large populations
    (measured: 100 or more beams stopped every level after 2 evaluations, at the
    rigid MDL). Above the paper's population size (30) the tolerance is therefore
    tightened by ``30 / n_s``, the same strictness per shape; below it the paper's
    tolerance is kept (loosening it there stopped 5 colons early: MDL 19.31 against
    18.59).
    """
    return float(gtol) * min(1.0, GTOL_REFERENCE_SHAPES / max(1, int(n_shapes)))


#: why a minimization stopped (``info["stop"]``); the first two are convergence
STOP_REASONS = ("gtol", "flat", "maxiter", "time_limit", "line_search")
#: restarts of L-BFGS after a failed line search before ``"line_search"`` stops it
_MAX_RESTARTS = 5


def minimize(objective, x0, *, gtol, maxiter, ftol=1e-10, maxcor=20, progress=False, desc="",
             blas_threads=1, precondition=True, flat_window=20, flat_rtol=1e-5,
             deadline=None):
    """L-BFGS-B on an :class:`Objective` (the paper's L-BFGS, ref. [46]).

    **Preconditioning** (issue 15). With ``precondition=True`` the problem is
    solved in the variables ``y = x / d`` with ``d`` from
    :meth:`Objective.motion_scales`: every pose block gets the unit that moves
    its shape's landmarks as much as the average reparametrization parameter
    does. Without it the MDL's curvature along the poses is 10^2-10^4 times
    that along rho (a rigid motion moves all of a shape's landmarks, one knot
    only its patch), L-BFGS zig-zags across that valley, and on the phantoms
    every nonrigid level ran to its iteration cap; with it levels 1 and 2 of
    8 disks reach the gradient tolerance in 250 and 122 iterations (caps 400
    and 200 were hit before, with a higher final MDL).

    **Stopping**, each recorded in ``info["stop"]``:

    - ``"gtol"``: the paper's test, the largest component of the projected
      gradient in the preconditioned variables is at most ``gtol`` (the
      reparametrization parameters keep their unit, one knot spacing, so the
      tolerance means what it meant before);
    - ``"flat"``: the objective fell by less than ``flat_rtol * max(1, |f|)``
      over the last ``flat_window`` iterations (where the MDL flattens, e.g.
      on a plateau of equal eigenvalues, before the gradient test holds);
    - ``"line_search"``: the line search found no decrease even right after
      a restart of L-BFGS's memory, or failed more than ``_MAX_RESTARTS``
      times (scipy's one-step relative test ``ftol`` counts as such a
      failure: it follows failed line searches far more often than a flat
      objective);
    - ``"maxiter"``: the safety cap; ``"time_limit"``: ``deadline`` (a
      ``time.perf_counter()`` value) passed.

    ``info["converged"]`` is true for ``"gtol"`` and ``"flat"``. ``ftol``
    is scipy's one-step relative test (kept tiny so that ``"flat"`` decides).
    ``blas_threads`` limits the BLAS thread pool during the run (default 1,
    see :func:`igl_tubecorr._threads.blas_threads`; None leaves it alone).

    Returns ``(x, info)`` with ``info = {"f", "mu", "iterations", "evaluations",
    "rejected_folds", "message", "stop", "converged", "max_gradient"}``.
    """
    from scipy.optimize import minimize as sp_minimize

    x0 = np.asarray(x0, dtype=np.float64)
    d = objective.motion_scales(x0) if precondition else np.ones_like(x0)

    def fun(y):
        f, g = objective(d * y)
        return f, d * g

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=maxiter, desc=desc, leave=False)
    history = []
    state = {"stop": None, "nit": 0}

    def cb(intermediate_result):
        state["nit"] += 1
        f = float(intermediate_result.fun)
        history.append(f)
        if bar is not None:
            bar.update(1)
            if objective.last is not None:
                bar.set_postfix(mu=f"{objective.last[3]:.4g}")
        if len(history) > flat_window and (
                history[-flat_window - 1] - f <= flat_rtol * max(1.0, abs(f))):
            state["stop"] = "flat"
            raise StopIteration
        if deadline is not None and time.perf_counter() > deadline:
            state["stop"] = "time_limit"
            raise StopIteration

    y = x0 / d
    message = ""
    restarts = 0
    with _threads.blas_threads(blas_threads):
        try:
            while state["stop"] is None:
                left = int(maxiter) - state["nit"]
                if left <= 0:
                    state["stop"] = "maxiter"
                    break
                nit_before = state["nit"]
                res = sp_minimize(fun, y, jac=True, method="L-BFGS-B", callback=cb,
                                  options={"gtol": gtol, "ftol": ftol, "maxiter": left,
                                           "maxcor": maxcor})
                message = str(res.message)
                if np.isfinite(res.fun):
                    y = np.asarray(res.x, dtype=np.float64)
                elif objective.last is not None:
                    y = objective.last[0] / d
                if state["stop"] is not None:  # "flat" or "time_limit", from the callback
                    break
                if res.status == 0 and "GRADIENT" in message.upper():
                    state["stop"] = "gtol"
                elif res.status == 1:
                    state["stop"] = "maxiter"
                elif state["nit"] == nit_before or restarts >= _MAX_RESTARTS:
                    state["stop"] = "line_search"
                else:
                    # the line search failed, or took a step of no relative decrease
                    # (scipy's one-step ftol test, which follows failed line searches
                    # far more often than true flatness): restart L-BFGS's memory here
                    restarts += 1
        finally:
            if bar is not None:
                bar.close()
        x = d * y
        f, g = objective(x)
    info = {
        "f": float(f),
        "mu": float(objective.last[3]),
        "iterations": int(state["nit"]),
        "evaluations": int(objective.n_evals),
        "rejected_folds": int(objective.n_folds),
        "message": message,
        "stop": state["stop"],
        "converged": state["stop"] in ("gtol", "flat"),
        "max_gradient": float(np.max(np.abs(d * g))) if len(g) else 0.0,
        "restarts": int(restarts),
    }
    return x, info
