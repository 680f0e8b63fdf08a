"""Cylindrical B-spline surfaces and their least-squares fit (paper §3.2, eqs. 4–6, Fig. 3)."""

from __future__ import annotations

import logging
import warnings

import igl
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from igl_tubecorr._geometry import TWO_PI, as_mesh
from igl_tubecorr._tol import tol
from igl_tubecorr.bspline.basis import (
    CylinderGrid,
    as_parameters,
    basis_matrix,
    basis_weights_multi,
    membrane_matrix,
    refinement_matrix,
)
from igl_tubecorr.bspline.landmarks import uniform_parameters
from igl_tubecorr.errors import BSplineInputError, OptionError
from igl_tubecorr.parametrization import sample_surface

logger = logging.getLogger(__name__)

__all__ = ["BSplineSurface", "boundary_parameters", "fit_surface", "fit_mesh"]

#: relative weight of the automatic membrane term used when B^T B is singular
AUTO_SMOOTHING = 1e-8


def _check_grid(grid):
    if not isinstance(grid, CylinderGrid):
        raise OptionError(f"grid must be a CylinderGrid; got {type(grid).__name__}")
    return grid


class BSplineSurface:
    """A cubic tensor-product B-spline surface on the cylinder ``C_h`` (eq. 4).

    ``x(u) = sum_ij beta((u - k_ij) / Delta) p_ij``, periodic in ``u0`` (eq. 5).

    Parameters
    ----------
    grid : CylinderGrid
    P : (m0 * (m1 + 2), 3) array_like
        Control points, row ``i * (m1 + 2) + (j + 1)``.

    Examples
    --------
    >>> import numpy as np
    >>> g = CylinderGrid(8, 4)
    >>> s = BSplineSurface(g, np.ones((g.n_ctrl, 3)))
    >>> s.evaluate(np.array([[1.0, 2.0]])).round(12).tolist()
    [[1.0, 1.0, 1.0]]
    """

    def __init__(self, grid, P):
        self.grid = _check_grid(grid)
        P = np.array(P, dtype=np.float64, order="C")
        if P.ndim != 2 or P.shape[0] != grid.n_ctrl:
            raise BSplineInputError(
                f"control points must be an ({grid.n_ctrl}, k) array for a "
                f"{grid.m0}x{grid.m1} grid; found shape {P.shape}"
            )
        if not np.all(np.isfinite(P)):
            raise BSplineInputError("control points contain NaN or infinite values")
        P.setflags(write=False)
        self.P = P

    def __repr__(self):
        g = self.grid
        return f"BSplineSurface(grid=({g.m0}, {g.m1}, h={g.height:.6g}), dim={self.P.shape[1]})"

    def _contract(self, U, orders):
        I, W = basis_weights_multi(U, self.grid, orders)
        R = W @ np.take(self.P, I, axis=0)  # (n, n_orders, 16) @ (n, 16, k)
        return [np.ascontiguousarray(R[:, o]) for o in range(len(orders))]

    def evaluate(self, U):
        """Surface points at parameters ``U``.

        Parameters
        ----------
        U : (n, 2) array_like

        Returns
        -------
        (n, 3) ndarray
        """
        (X,) = self._contract(U, [(0, 0)])
        return X

    def derivatives(self, U):
        """Partial derivatives ``dx/du0`` and ``dx/du1`` at ``U``.

        Returns
        -------
        (n, 3, 2) ndarray
            ``[..., 0]`` is ``dx/du0``, ``[..., 1]`` is ``dx/du1``.
        """
        D0, D1 = self._contract(U, [(1, 0), (0, 1)])
        return np.ascontiguousarray(np.stack([D0, D1], axis=-1))

    def evaluate_with_derivatives(self, U):
        """``(evaluate(U), derivatives(U))`` locating the parameters once."""
        X, D0, D1 = self._contract(U, [(0, 0), (1, 0), (0, 1)])
        return X, np.ascontiguousarray(np.stack([D0, D1], axis=-1))

    def second_derivatives(self, U):
        """Second partial derivatives, ``(n, 3, 2, 2)``: ``[..., a, b] = d2x / du_a du_b``."""
        D00, D01, D11 = self._contract(U, [(2, 0), (1, 1), (0, 2)])
        return np.ascontiguousarray(
            np.stack([np.stack([D00, D01], -1), np.stack([D01, D11], -1)], -2)
        )

    def normals(self, U):
        """Unit normals ``x_u0 x x_u1`` (outward for an outward-oriented tube), ``(n, 3)``."""
        D = self.derivatives(U)
        N = np.cross(D[..., 0], D[..., 1])
        nrm = np.linalg.norm(N, axis=1, keepdims=True)
        return N / np.where(nrm > 0, nrm, 1.0)

    def refine(self):
        """The same surface on the refined grid ``(2 m0, 2 m1 - 1)``.

        Two-scale subdivision (:func:`refinement_matrix`): the result equals
        this surface everywhere on ``C_h`` up to round-off.
        """
        return BSplineSurface(self.grid.refined(), refinement_matrix(self.grid) @ self.P)


def _solve_spd(A, b):
    """Solve the sparse (normally SPD) system; ``None`` if singular or inaccurate."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", spla.MatrixRankWarning)
            # symmetric positive definite: symmetric ordering, no pivoting (2x faster)
            lu = spla.splu(
                sp.csc_matrix(A),
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )
            x = lu.solve(b)
    except (RuntimeError, spla.MatrixRankWarning):
        return None
    if not np.all(np.isfinite(x)):
        return None
    res = np.linalg.norm(A @ x - b) / max(np.linalg.norm(b), 1e-300)
    if res > 1e-8:
        return None
    return x


def fit_surface(U, X, grid, *, smoothing=0.0):
    """Least-squares B-spline approximation of sampled surface points (eq. 6).

    Minimises ``(1/n) sum_k |x(u_k) - X_k|^2 + smoothing * (1/|C_h|)
    int_{C_h} |dx/du0|^2 + |dx/du1|^2 du`` (``|C_h| = 2pi h``) through the
    sparse normal equations ``(B^T B / n + smoothing K / |C_h|) P = B^T X / n``.

    With ``smoothing = 0`` this is exactly eq. (6). If ``B^T B`` is singular
    (control points not supported by any sample, or fewer samples than
    control points), a tiny membrane term is added automatically: its weight
    is ``AUTO_SMOOTHING = 1e-8`` times ``trace(B^T B / n) / trace(K / |C_h|)``,
    which fixes the unsupported control points by their neighbours while
    changing the supported ones only at the ``1e-8`` relative level; a
    message is logged at INFO level.

    Parameters
    ----------
    U : (n, 2) array_like
        Parameters of the samples.
    X : (n, k) array_like
        Sample points (``k = 3`` for a surface).
    grid : CylinderGrid
    smoothing : float, default=0.0
        Dimensionless weight of the membrane term (>= 0).

    Returns
    -------
    BSplineSurface

    Examples
    --------
    >>> import numpy as np
    >>> g = CylinderGrid(8, 4)
    >>> U = uniform_parameters(500, 2 * np.pi)
    >>> X = np.column_stack([np.cos(U[:, 0]), np.sin(U[:, 0]), U[:, 1]])
    >>> s = fit_surface(U, X, g)
    >>> bool(np.abs(s.evaluate(U)[:, 2] - U[:, 1]).max() < 1e-10)  # linear in u1: exact
    True
    """
    grid = _check_grid(grid)
    U = as_parameters(U)
    X = np.ascontiguousarray(X, dtype=np.float64)
    if X.ndim == 1:
        X = X[:, None]
    if X.ndim != 2 or X.shape[0] != U.shape[0]:
        raise BSplineInputError(
            f"X must be an (n, k) array with one row per parameter; found shape {X.shape} "
            f"for {U.shape[0]} parameters"
        )
    if not np.all(np.isfinite(X)):
        raise BSplineInputError("X contains NaN or infinite values")
    if not (np.isfinite(smoothing) and smoothing >= 0):
        raise OptionError(f"smoothing must be a finite number >= 0; got {smoothing!r}")
    n = U.shape[0]
    if n == 0:
        raise BSplineInputError("cannot fit a surface to 0 samples")
    # centre the data so the solve is translation invariant in its round-off
    centre = X.mean(axis=0)
    Xc = X - centre
    B = basis_matrix(U, grid)
    A = sp.csr_matrix(B.T @ B) / n
    b = np.asarray(B.T @ Xc) / n
    area = TWO_PI * grid.height
    K = membrane_matrix(grid) / area

    P = None
    if smoothing > 0:
        P = _solve_spd(A + smoothing * K, b)
    else:
        diag = A.diagonal()
        suspicious = n < grid.n_ctrl or diag.min() <= 1e-12 * diag.max()
        if not suspicious:
            P = _solve_spd(A, b)
            if P is not None and np.abs(P).max() > 1e6 * max(np.abs(Xc).max(), 1e-300):
                P = None  # a nearly singular system: huge, oscillating control points
        if P is None:
            lam = AUTO_SMOOTHING * A.diagonal().sum() / K.diagonal().sum()
            logger.info(
                "B^T B is singular for a %dx%d grid with %d samples; adding a membrane "
                "term of relative weight %.1e",
                grid.m0,
                grid.m1,
                n,
                AUTO_SMOOTHING,
            )
            P = _solve_spd(A + lam * K, b)
    if P is None:
        raise BSplineInputError(
            f"the least-squares fit on a {grid.m0}x{grid.m1} grid with {n} samples is singular "
            "even with regularisation; pass more samples or a positive smoothing"
        )
    return BSplineSurface(grid, np.asarray(P).reshape(grid.n_ctrl, -1) + centre)


def boundary_parameters(n, height, grid=None):
    """``n`` evenly spaced parameters on each boundary circle, ``(2 n, 2)``.

    ``u1 = 0`` at ``u0 = 2pi k / n`` and ``u1 = h`` at the half-way angles.
    """
    k = np.arange(n)
    a = TWO_PI * k / n
    b = TWO_PI * (k + 0.5) / n
    return np.ascontiguousarray(
        np.vstack([np.column_stack([a, np.zeros(n)]), np.column_stack([b, np.full(n, height)])])
    )


def fit_mesh(
    V,
    F,
    u,
    grid,
    *,
    n_samples=10000,
    height=None,
    n_eval=None,
    smoothing=0.0,
    boundary_samples=True,
):
    """Fit a B-spline surface to a parametrized tube mesh and measure the error (§3.2).

    ``n_samples`` uniformly distributed parameters (:func:`uniform_parameters`)
    are mapped to the piecewise-linear parametrized mesh with
    :func:`igl_tubecorr.parametrization.sample_surface` (seam-aware), the
    surface is fitted with :func:`fit_surface`, and the error is measured
    from the B-spline surface, evaluated at ``n_eval`` other uniformly
    distributed parameters, to the mesh by libigl closest-point queries.

    Parameters
    ----------
    V : (n_v, 3) array_like
    F : (n_f, 3) array_like
    u : (n_v, 2) array_like
        Per-vertex cylinder parameters.
    grid : CylinderGrid
    n_samples : int, default=10000
        Interior samples ``m_p`` (paper §7.3 uses 10,000).
    height : float or None
        Height of the parametrization; ``None`` uses ``grid.height`` (they must agree).
    n_eval : int or None
        Number of evaluation points of the error; default ``2 * n_samples``;
        0: the error is not measured (``error`` holds only the counts).
    smoothing : float, default=0.0
        Passed to :func:`fit_surface`.
    boundary_samples : bool, default=True
        Also sample both boundary circles (``u1 = 0`` and ``h``), with
        ``max(4 m0, 2pi / s)`` points each (``s`` the interior sample spacing).
        The outer control rows are supported only by the thin strip of
        samples next to each end; on fine grids (e.g. 64 x 64 with 10,000
        samples) they are then poorly determined and the surface flares out
        at the ends (we measured a 20 mm max error on an 18k-vertex colon,
        1.1 mm with the boundary samples; coarser grids are unaffected).

    Returns
    -------
    surface : BSplineSurface
    error : dict
        ``"rms"`` and ``"max"``: distance from the B-spline surface to the mesh
        (input units); ``"rms_param"``/``"max_param"``: ``|x~(u) - x(u)|`` at
        the samples (parametric error); ``"n_samples"`` (interior + boundary),
        ``"n_eval"``.
    """
    grid = _check_grid(grid)
    V, F = as_mesh(V, F, what="fit_mesh")
    u = as_parameters(u, "u")
    if u.shape[0] != V.shape[0]:
        raise BSplineInputError(
            f"u must have one row per vertex: found {u.shape[0]} rows for {V.shape[0]} vertices"
        )
    h = grid.height if height is None else float(height)
    if abs(h - grid.height) > tol.height_match * max(1.0, h):
        raise OptionError(
            f"the parametrization height {h} differs from the grid height {grid.height}; "
            "build the CylinderGrid with the parametrization's height"
        )
    lo, hi = float(u[:, 1].min()), float(u[:, 1].max())
    if lo < -tol.u1_slack * h or hi > h * (1 + tol.u1_slack):
        raise OptionError(
            f"the per-vertex u1 spans [{lo:.6g}, {hi:.6g}] but the grid height is {h:.6g}; "
            "build the CylinderGrid with the parametrization's height"
        )
    if int(n_samples) < 1:
        raise OptionError(f"n_samples must be a positive integer; got {n_samples!r}")
    n_samples = int(n_samples)
    n_eval = 2 * n_samples if n_eval is None else int(n_eval)
    Uq = uniform_parameters(n_samples, h)
    if boundary_samples:
        n_b = max(4 * grid.m0, int(np.ceil(TWO_PI / np.sqrt(TWO_PI * h / n_samples))))
        Uq = np.vstack([Uq, boundary_parameters(n_b, h)])
    Xq = sample_surface(V, F, u, Uq, height=h)
    surface = fit_surface(Uq, Xq, grid, smoothing=smoothing)
    if n_eval == 0:
        return surface, {"n_samples": int(Uq.shape[0]), "n_eval": 0}
    perr = np.linalg.norm(surface.evaluate(Uq) - Xq, axis=1)
    Ue = uniform_parameters(n_eval, h)
    Xe = surface.evaluate(Ue)
    sqrD, _, _ = igl.point_mesh_squared_distance(Xe, V, F)
    d = np.sqrt(np.maximum(sqrD, 0.0))
    error = {
        "rms": float(np.sqrt(np.mean(d**2))),
        "max": float(d.max()),
        "rms_param": float(np.sqrt(np.mean(perr**2))),
        "max_param": float(perr.max()),
        "n_samples": int(Uq.shape[0]),
        "n_eval": n_eval,
    }
    logger.debug("fit %dx%d: %s", grid.m0, grid.m1, error)
    return surface, error
