"""The cubic B-spline kernel and the tensor-product basis on the cylinder ``C_h``.

Paper §3.2, eqs. (3)–(5). The knot grid has ``m0`` knots around the cylinder,
``k_i^(0) = i * 2pi/m0`` (``i = 0..m0-1``, periodic: the control-point
identities of eq. 5 are built in by indexing ``i`` modulo ``m0``) and ``m1``
knots along it *including both ends*, ``k_j^(1) = j * h/(m1-1)``
(``j = 0..m1-1``), plus one extra control row beyond each end (``j = -1`` and
``j = m1``), so a grid has ``m0 * (m1 + 2)`` control points, flattened as
``i * (m1 + 2) + (j + 1)``.

At a parameter point the basis is evaluated through the local cubic pieces
of the uniform B-spline: with ``t = u / spacing``, cell ``b = floor(t)`` and
``s = t - b``, the four non-zero weights are those of the control indices
``b-1 .. b+2``. Along ``u1`` the cell index is clamped to ``[0, m1-2]`` so the
end points ``u1 = 0`` and ``u1 = h`` use the end patches; a ``u1`` slightly
outside ``[0, h]`` is evaluated by the polynomial extension of the end patch
(smooth, and consistent with the derivatives), which only matters for
round-off.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from igl_tubecorr._geometry import TWO_PI, wrap_angle
from igl_tubecorr.errors import BSplineInputError, OptionError

__all__ = [
    "KERNEL_BLOCK",
    "BSplineInputError",
    "CylinderGrid",
    "basis_matrix",
    "basis_weights",
    "basis_weights_multi",
    "bspline_kernel",
    "cell_weights",
    "gram_matrices_1d",
    "membrane_matrix",
    "refinement_matrix",
    "tensor_evaluate",
    "wrap_angle",
]


def as_parameters(U, name="U"):
    """Coerce ``U`` to a C-contiguous float64 ``(n, 2)`` array; raise on bad input."""
    U = np.ascontiguousarray(U, dtype=np.float64)
    if U.ndim == 1 and U.shape[0] == 2:
        U = U[None, :]
    if U.ndim != 2 or U.shape[1] != 2:
        raise BSplineInputError(
            f"{name} must be an (n, 2) array of cylinder parameters (u0, u1); "
            f"found shape {U.shape}"
        )
    if not np.all(np.isfinite(U)):
        raise BSplineInputError(f"{name} contains NaN or infinite values; pass finite (u0, u1)")
    return U


def bspline_kernel(t, derivative=0):
    """The centred cubic B-spline kernel ``beta`` of eq. (3) and its derivatives.

    ``beta(t) = (3|t|^3 - 6 t^2 + 4) / 6`` for ``|t| <= 1``,
    ``(2 - |t|)^3 / 6`` for ``1 <= |t| <= 2`` and ``0`` beyond.

    Parameters
    ----------
    t : array_like
    derivative : {0, 1, 2}, default=0

    Returns
    -------
    ndarray, float64, same shape as ``t``.

    Examples
    --------
    >>> float(bspline_kernel(0.0)), float(bspline_kernel(1.0))
    (0.6666666666666666, 0.16666666666666666)
    """
    t = np.asarray(t, dtype=np.float64)
    a = np.abs(t)
    inner = a < 1.0
    outer = (a >= 1.0) & (a < 2.0)
    r = 2.0 - a
    if derivative == 0:
        value = np.where(outer, r**3 / 6.0, 0.0)
        return np.where(inner, (3.0 * a**3 - 6.0 * a**2 + 4.0) / 6.0, value)
    if derivative == 1:
        value = np.where(outer, -np.sign(t) * r**2 / 2.0, 0.0)
        return np.where(inner, 1.5 * a * t - 2.0 * t, value)
    if derivative == 2:
        return np.where(inner, 3.0 * a - 2.0, np.where(outer, r, 0.0))
    raise OptionError(f"derivative must be 0, 1 or 2; got {derivative!r}")


def _local_weights(s, order):
    """The four cubic B-spline weights on a cell at local coordinate ``s``, ``(n, 4)``.

    Weight ``k`` belongs to control index ``cell - 1 + k``: ``beta(s + 1 - k)``
    written as a polynomial of ``s`` (so it extends smoothly beyond ``[0, 1]``).
    """
    w = np.empty((s.shape[0], 4))
    if order == 0:
        r = 1.0 - s
        s2 = s * s
        s3 = s2 * s
        w[:, 0] = r * r * r / 6.0
        w[:, 1] = 0.5 * s3 - s2 + 2.0 / 3.0
        w[:, 2] = -0.5 * s3 + 0.5 * s2 + 0.5 * s + 1.0 / 6.0
        w[:, 3] = s3 / 6.0
    elif order == 1:
        r = 1.0 - s
        s2 = s * s
        w[:, 0] = -0.5 * r * r
        w[:, 1] = 1.5 * s2 - 2.0 * s
        w[:, 2] = -1.5 * s2 + s + 0.5
        w[:, 3] = 0.5 * s2
    elif order == 2:
        w[:, 0] = 1.0 - s
        w[:, 1] = 3.0 * s - 2.0
        w[:, 2] = 1.0 - 3.0 * s
        w[:, 3] = s
    elif order == 3:
        w[:] = [-1.0, 3.0, -3.0, 1.0]
    else:
        raise OptionError(f"derivative order must be 0..3; got {order!r}")
    return w


#: points per block of :func:`tensor_evaluate`: its temporaries (about 60 floats
#: a point) stay in the CPU cache; 8192 was the fastest of 2^13..2^17 on 240 beams
KERNEL_BLOCK = 8192


def cell_weights(s, spacing):
    """Values and first derivatives of a cell's 4 weights, point index last.

    The polynomials of :func:`_local_weights` (orders 0 and 1) in the layout
    of :func:`tensor_evaluate`: ``s (m,)`` local coordinates in ``[0, 1]``;
    returns ``(value (4, m), derivative (4, m))``, the derivatives per
    parameter unit (divided by ``spacing``):
    ``((1-s)^3, 3s^3-6s^2+4, -3s^3+3s^2+3s+1, s^3) / 6``. Written in the
    power basis, it agrees with :func:`_local_weights` to round-off (tested);
    the optimizer's iterates depend on this rounding, so each form stays.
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


def tensor_evaluate(grid, P, W0, W1, n_per_shape=None, *, wrapped=False):
    """Value and first derivatives of one or stacked cubic surfaces at ``(W0, W1)``.

    ``P`` is ``(n_stack * n_ctrl, 3)``: the control points of ``n_stack``
    surfaces on one ``grid`` (row-major ``(m0, m1 + 2)``, periodic around,
    rows ``-1..m1`` along), and the parameters ``W0, W1 (n,)`` come in
    shape-major blocks of ``n_per_shape`` points (all on the one surface when
    None); ``wrapped`` says ``W0`` is already in ``[0, 2 pi)``. Returns
    ``X (n, 3)`` and ``D (n, 3, 2)`` (columns d/du0, d/du1).

    The tensor product is contracted in blocks of :data:`KERNEL_BLOCK`
    points with the point index last (every product is a long vectorized
    loop): the 16 controls of each point's cell are gathered coordinate by
    coordinate with 1-d takes into a ``(4, 3, block)`` buffer, contracted
    along the tube with the value and derivative weights, then around. Same
    arithmetic as the sparse product :func:`basis_matrix` up to round-off;
    about 8x faster than batched ``(3, 4) x (4, 2)`` matmuls. This is the
    inner loop of the correspondence optimizer.
    """
    m0, m1, h = grid.m0, grid.m1, grid.height
    d0, d1 = TWO_PI / m0, h / (m1 - 1)
    n = len(W0)
    PT = np.ascontiguousarray(np.asarray(P, dtype=np.float64).T)  # (3, n_P): one row a coordinate
    X = np.empty((n, 3))
    D = np.empty((n, 3, 2))
    stride = m0 * (m1 + 2)
    Gc = np.empty((4, 3, KERNEL_BLOCK))
    Tv = np.empty((4, 3, KERNEL_BLOCK))
    Td = np.empty((4, 3, KERNEL_BLOCK))
    for lo in range(0, n, KERNEL_BLOCK):
        hi = min(n, lo + KERNEL_BLOCK)
        m = hi - lo
        w0 = W0[lo:hi]
        t0 = (w0 if wrapped else wrap_angle(w0)) / d0
        c0 = np.clip(np.floor(t0), 0, m0 - 1)
        t1 = W1[lo:hi] / d1
        c1 = np.clip(np.floor(t1), 0, m1 - 2)
        a0v, a0d = cell_weights(t0 - c0, d0)
        a1v, a1d = cell_weights(t1 - c1, d1)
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


@dataclass(frozen=True)
class CylinderGrid:
    """Uniform knot grid of a cylindrical B-spline on ``C_h`` (paper §3.2, §6.1).

    Parameters
    ----------
    m0 : int
        Knots around the cylinder (``>= 3``), spacing ``2pi / m0``, periodic
        (eq. 5).
    m1 : int
        Knots along the cylinder including both ends (``>= 2``), spacing
        ``h / (m1 - 1)``.
    height : float, default=2pi
        Height ``h`` of the cylinder.

    Notes
    -----
    Control rows ``j = -1 .. m1`` (one beyond each end) give
    ``m0 * (m1 + 2)`` control points, flattened as ``i * (m1 + 2) + (j + 1)``.
    The refinement ``(m0, m1) -> (2 m0, 2 m1 - 1)`` halves both spacings, so
    the coarse spline space is contained in the fine one (exact refinement).

    Examples
    --------
    >>> g = CylinderGrid(6, 5)
    >>> g.n_ctrl, g.refined()
    (42, CylinderGrid(m0=12, m1=9, height=6.283185307179586))
    """

    m0: int
    m1: int
    height: float = TWO_PI

    def __post_init__(self):
        m0, m1, h = self.m0, self.m1, self.height
        if isinstance(m0, bool) or int(m0) != m0 or int(m0) < 3:
            raise OptionError(f"m0 (knots around) must be an integer >= 3; got {m0!r}")
        if isinstance(m1, bool) or int(m1) != m1 or int(m1) < 2:
            raise OptionError(
                f"m1 (knots along, both ends included) must be an integer >= 2; got {m1!r}"
            )
        if not (np.isfinite(h) and float(h) > 0):
            raise OptionError(f"height must be a positive finite number; got {h!r}")
        object.__setattr__(self, "m0", int(m0))
        object.__setattr__(self, "m1", int(m1))
        object.__setattr__(self, "height", float(h))

    @classmethod
    def for_level(cls, level, height=TWO_PI, *, base=3):
        """The grid of resolution level ``L`` (paper §6, refinement schedule of ARCHITECTURE).

        Level 1 has ``m0 = base`` and ``m1 = max(2, floor(h / 2pi * base))`` (the
        paper's ``m_u1``); every further level is the exact refinement of the
        previous one, ``(m0, m1) -> (2 m0, 2 m1 - 1)``.

        Examples
        --------
        >>> CylinderGrid.for_level(3).m0, CylinderGrid.for_level(3).m1
        (12, 9)
        """
        if int(level) != level or level < 1:
            raise OptionError(f"level must be an integer >= 1; got {level!r}")
        g = cls(base, max(2, int(np.floor(height / TWO_PI * base + 1e-9))), height)
        for _ in range(int(level) - 1):
            g = g.refined()
        return g

    @property
    def shape(self):
        """``(m0, m1 + 2)``: control points around x control rows along."""
        return (self.m0, self.m1 + 2)

    @property
    def n_ctrl(self):
        """Number of control points ``m0 * (m1 + 2)``."""
        return self.m0 * (self.m1 + 2)

    @property
    def spacing(self):
        """Knot spacing ``Delta = (2pi / m0, h / (m1 - 1))``."""
        return (TWO_PI / self.m0, self.height / (self.m1 - 1))

    @property
    def knots(self):
        """Knot positions of every control point, ``(m0 * (m1 + 2), 2)``.

        Row ``i * (m1 + 2) + (j + 1)`` is ``(i * Delta0, j * Delta1)`` for
        ``i = 0..m0-1``, ``j = -1..m1`` (the outer rows lie outside ``[0, h]``).
        """
        d0, d1 = self.spacing
        i, j = np.meshgrid(np.arange(self.m0), np.arange(-1, self.m1 + 1), indexing="ij")
        return np.column_stack([i.ravel() * d0, j.ravel() * d1]).astype(np.float64)

    def index(self, i, j):
        """Flat control index of ``(i, j)``, ``i`` taken modulo ``m0``, ``j`` in ``-1..m1``."""
        return np.mod(i, self.m0) * (self.m1 + 2) + (np.asarray(j) + 1)

    def refined(self):
        """The grid of the next level, ``(2 m0, 2 m1 - 1)``, same height."""
        return CylinderGrid(2 * self.m0, 2 * self.m1 - 1, self.height)


def _axis_cells(u, n_knots, spacing, periodic):
    """Cell-local control indices ``(n, 4)`` and local coordinates ``s`` ``(n,)`` on one axis.

    ``periodic``: ``n_knots`` knots on a circle, control indices ``0..n-1``.
    Otherwise ``n_knots`` knots on ``[0, (n_knots-1) spacing]`` and control
    rows ``-1..n_knots`` returned as ``0..n_knots+1``.
    """
    t = u / spacing
    if periodic:
        cell = np.clip(np.floor(t), 0, n_knots - 1)
        idx = np.mod(cell.astype(np.int64)[:, None] + np.arange(-1, 3), n_knots)
    else:
        cell = np.clip(np.floor(t), 0, n_knots - 2)
        idx = cell.astype(np.int64)[:, None] + np.arange(0, 4)
    return idx, t - cell


def _axis_weights(u, n_knots, spacing, periodic, order):
    """Cell-local indices ``(n, 4)`` and weights ``(n, 4)`` along one axis."""
    idx, s = _axis_cells(u, n_knots, spacing, periodic)
    w = _local_weights(s, order)
    if order:
        w = w * spacing ** (-order)
    return idx, w


def basis_weights_multi(U, grid, orders):
    """Control indices ``(n, 16)`` and the weights of several derivative orders.

    The cells are located once for all ``orders`` (a sequence of
    ``(du0, du1)``), which is what surface evaluation with derivatives needs.

    Returns
    -------
    I : (n, 16) int64
    W : (n, len(orders), 16) float64
        ``W[:, o]`` are the weights of ``orders[o]``.
    """
    U = as_parameters(U)
    d0, d1 = grid.spacing
    i0, s0 = _axis_cells(wrap_angle(U[:, 0]), grid.m0, d0, True)
    i1, s1 = _axis_cells(U[:, 1], grid.m1, d1, False)
    n = U.shape[0]
    I = (i0[:, :, None] * (grid.m1 + 2) + i1[:, None, :]).reshape(n, 16)
    w0, w1 = {}, {}
    W = np.empty((n, len(orders), 4, 4))
    for o, (a, b) in enumerate(orders):
        a, b = int(a), int(b)
        if a not in w0:
            w0[a] = _local_weights(s0, a) * d0 ** (-a)
        if b not in w1:
            w1[b] = _local_weights(s1, b) * d1 ** (-b)
        np.multiply(w0[a][:, :, None], w1[b][:, None, :], out=W[:, o])
    return I, W.reshape(n, len(orders), 16)


def basis_weights(U, grid, *, du=(0, 0)):
    """Control indices and weights of the 16 basis functions non-zero at each point.

    The low-level form of :func:`basis_matrix` for fast sparse contractions:
    ``sum_k W[:, k, None] * P[I[:, k]]`` is the surface (or its derivative).

    Parameters
    ----------
    U : (n, 2) array_like
        Parameters; ``u0`` is taken modulo ``2pi``.
    grid : CylinderGrid
    du : (int, int), default=(0, 0)
        Derivative orders with respect to ``u0`` and ``u1`` (each 0..3).

    Returns
    -------
    I : (n, 16) int64
        Flat control indices (repeated if ``m0 < 4``: add their weights).
    W : (n, 16) float64
    """
    I, W = basis_weights_multi(U, grid, [du])
    return I, W[:, 0]


def basis_matrix(U, grid, *, du=(0, 0)):
    """Sparse tensor-product B-spline basis matrix at parameter points (eqs. 4–5).

    ``B[k, l]`` is the weight of control point ``l`` in the surface at
    ``U[k]``, so the surface is ``B @ P`` (eq. 6's ``B``). Periodic in ``u0``
    (``u0`` taken modulo ``2pi``); derivatives are with respect to ``u``
    itself (the ``1 / spacing`` factors of the chain rule included).

    Parameters
    ----------
    U : (n, 2) array_like
    grid : CylinderGrid
    du : (int, int), default=(0, 0)
        Derivative orders ``(d/du0, d/du1)``, each in ``0..3``.

    Returns
    -------
    scipy.sparse.csr_matrix, (n, m0 * (m1 + 2))
        16 non-zeros per row with sorted column indices (fewer when
        ``m0 = 3``, where basis functions wrap onto each other and are summed).

    Examples
    --------
    >>> import numpy as np
    >>> B = basis_matrix(np.array([[0.3, 1.0]]), CylinderGrid(8, 5))
    >>> B.nnz, round(float(B.sum()), 12)
    (16, 1.0)
    """
    I, W = basis_weights(U, grid, du=du)
    n = I.shape[0]
    order = np.argsort(I, axis=1, kind="stable")
    I = np.take_along_axis(I, order, axis=1)
    W = np.take_along_axis(W, order, axis=1)
    B = sp.csr_matrix(
        (W.ravel(), I.ravel(), np.arange(0, 16 * n + 1, 16, dtype=np.int64)),
        shape=(n, grid.n_ctrl),
    )
    if grid.m0 < 4:
        B.sum_duplicates()
    return B


def axis_basis(u, grid, axis, *, order=0):
    """One-dimensional basis matrix along ``axis`` (0: periodic ``u0``, 1: ``u1``).

    Returns a csr matrix ``(n, m0)`` for axis 0 or ``(n, m1 + 2)`` for axis 1;
    the tensor basis is ``kron`` of the two (used for fast grid evaluation).
    """
    u = np.ascontiguousarray(u, dtype=np.float64).ravel()
    d0, d1 = grid.spacing
    if axis == 0:
        idx, w = _axis_weights(wrap_angle(u), grid.m0, d0, True, order)
        ncol = grid.m0
    else:
        idx, w = _axis_weights(u, grid.m1, d1, False, order)
        ncol = grid.m1 + 2
    rows = np.repeat(np.arange(u.size), 4)
    M = sp.csr_matrix((w.ravel(), (rows, idx.ravel())), shape=(u.size, ncol))
    M.sum_duplicates()
    return M


_GAUSS_T, _GAUSS_W = np.polynomial.legendre.leggauss(4)


@functools.lru_cache(maxsize=64)
def gram_matrices_1d(grid, axis):
    """Exact 1-D integrals of products of B-splines and of their derivatives (eq. 35).

    Along ``axis = 0`` over the periodic ``[0, 2pi)``; along ``axis = 1`` over
    ``[0, h]`` including the outer control rows. The integrands are piecewise
    polynomials of degree <= 6 on each knot interval, so 4-point Gauss-Legendre
    quadrature per interval is exact.

    Returns
    -------
    M : ndarray ``(n, n)``
        ``int beta_i beta_k du``.
    K : ndarray ``(n, n)``
        ``int beta_i' beta_k' du`` (derivatives with respect to ``u``).
    """
    d0, d1 = grid.spacing
    n_int, dlt = (grid.m0, d0) if axis == 0 else (grid.m1 - 1, d1)
    left = np.arange(n_int)[:, None] * dlt
    u = (left + 0.5 * dlt * (_GAUSS_T[None, :] + 1.0)).ravel()
    w = np.tile(0.5 * dlt * _GAUSS_W, n_int)
    B = axis_basis(u, grid, axis).toarray()
    D = axis_basis(u, grid, axis, order=1).toarray()
    M = (B * w[:, None]).T @ B
    K = (D * w[:, None]).T @ D
    M = 0.5 * (M + M.T)
    K = 0.5 * (K + K.T)
    M.setflags(write=False)
    K.setflags(write=False)
    return M, K


def membrane_matrix(grid):
    """Membrane (Dirichlet) energy of a spline over ``C_h`` on all control points.

    ``P^T K P = int_{C_h} |dx/du0|^2 + |dx/du1|^2 du`` for every coordinate
    column of ``P``, from the exact 1-D integrals of eq. (35).

    Returns
    -------
    scipy.sparse.csr_matrix, ``(n_ctrl, n_ctrl)``
    """
    M0, K0 = gram_matrices_1d(grid, 0)
    M1, K1 = gram_matrices_1d(grid, 1)
    K = sp.kron(sp.csr_matrix(K0), sp.csr_matrix(M1)) + sp.kron(
        sp.csr_matrix(M0), sp.csr_matrix(K1)
    )
    K = sp.csr_matrix(K)
    K.eliminate_zeros()
    return K


def _refinement_1d(n, periodic):
    """Two-scale subdivision matrix of the uniform cubic B-spline along one axis.

    ``beta(t) = sum_k c_k beta(2 t - k)`` with ``c = (1, 4, 6, 4, 1) / 8``
    (``k = -2..2``): fine coefficient ``q_J = sum_j c_{J - 2j} p_j``.
    Periodic: ``n`` coarse -> ``2n`` fine coefficients. Along ``u1``: ``n``
    knots (rows ``-1..n``) -> ``2n - 1`` knots (rows ``-1..2n-1``); the fine
    functions a coarse end row would also need lie outside ``[0, h]`` (their
    support ends at 0 or starts at h), so dropping them is exact on ``[0, h]``.
    """
    c = np.array([1.0, 4.0, 6.0, 4.0, 1.0]) / 8.0
    rows, cols, vals = [], [], []
    if periodic:
        for j in range(n):
            for k in range(-2, 3):
                rows.append((2 * j + k) % (2 * n))
                cols.append(j)
                vals.append(c[k + 2])
        shape = (2 * n, n)
    else:
        n_fine = 2 * n - 1
        for j in range(-1, n + 1):
            for k in range(-2, 3):
                J = 2 * j + k
                if -1 <= J <= n_fine:
                    rows.append(J + 1)
                    cols.append(j + 1)
                    vals.append(c[k + 2])
        shape = (n_fine + 2, n + 2)
    S = sp.csr_matrix((vals, (rows, cols)), shape=shape)
    S.sum_duplicates()
    return S


@functools.lru_cache(maxsize=32)
def refinement_matrix(grid):
    """Sparse subdivision matrix ``S`` from ``grid`` to ``grid.refined()``.

    For coarse control values ``P`` (``(m0 * (m1 + 2), k)``), ``S @ P`` are
    the control values on the refined grid of a spline equal to the coarse
    one everywhere on ``C_h`` (B-spline two-scale relation; paper §6,
    upsampling of [42]).

    Returns
    -------
    scipy.sparse.csr_matrix, ``(2 m0 * (2 m1 + 1), m0 * (m1 + 2))``
    """
    S = sp.kron(_refinement_1d(grid.m0, True), _refinement_1d(grid.m1, False), format="csr")
    return S
