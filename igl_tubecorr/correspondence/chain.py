"""The landmark chain of a correspondence and its vector-Jacobian products (§4.3, §5, §6).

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

:func:`shape_landmarks` and :func:`shape_vjp` do it for one shape of any
surface type; :class:`PopulationChain` for a whole population of B-spline
surfaces at once, with the surface kernel :func:`igl_tubecorr.bspline.tensor_evaluate`.
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr._geometry import TWO_PI, wrap_angle
from igl_tubecorr.bspline import (
    BSplineSurface,
    Reparametrization,
    basis_matrix,
    expansion_matrix,
    tensor_evaluate,
)
from igl_tubecorr.correspondence.transforms import (
    quat_matrices,
    quat_matrix_jacobian,
    quat_matrix_jacobians,
    quat_to_matrix,
    swap_ends,
)
from igl_tubecorr.errors import TubecorrError

__all__ = [
    "PopulationChain",
    "check_population",
    "population_landmarks",
    "shape_landmarks",
    "shape_vjp",
    "surface_with_derivatives",
]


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
    W = np.asarray(W, dtype=np.float64)
    return tensor_evaluate(grid, P, W[:, 0], W[:, 1])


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
    check_population(surfaces, states)
    return np.stack([shape_landmarks(s, st, U) for s, st in zip(surfaces, states, strict=True)])


def check_population(surfaces, states):
    """Raise unless there is one state per shape and at least 2 shapes."""
    if len(surfaces) != len(states):
        raise TubecorrError(
            f"got {len(surfaces)} shapes and {len(states)} states; one state per shape is needed"
        )
    if len(states) < 2:
        raise TubecorrError(f"a correspondence needs at least 2 shapes; found {len(states)}")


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
        Y, D = tensor_evaluate(self.sgrid, self.P, W0.reshape(-1), W1.reshape(-1), n,
                               wrapped=True)
        Y = Y.reshape(n_s, n, 3)
        D = D.reshape(n_s, n, 3, 2)
        R = quat_matrices(q)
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
            out["q"] = np.einsum("sab,skab->sk", dR, quat_matrix_jacobians(cache["q"]))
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
