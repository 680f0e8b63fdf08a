"""The transforms of one shape's correspondence: pose (§5.1), parameter rotation (eq. 24), ends.

A shape ``i`` is corresponded to the common cylinder parameters ``u`` by

``x_i(u) = R(q_i) (x~_i(S_i(rho_i(u) + (phi_i, 0))) - c_i) + t_i``     (eqs. 2, 25, 28)

where ``x~_i`` is the shape's surface on its own mesh parametrization,
``S_i`` is the identity or the orientation-preserving end swap
``(u0, u1) -> (-u0 mod 2 pi, h - u1)``, ``rho_i`` the nonrigid
reparametrization (§6.1, identity during the rigid stage), ``phi_i`` the
parameter-space rotation (eq. 24), ``R(q)`` the rotation of the quaternion
``q / |q|`` about the shape's centre ``c_i`` and ``t_i`` the translation into
the common model frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from igl_tubecorr._geometry import TWO_PI, angle_diff, wrap_angle
from igl_tubecorr._tol import tol as _tol
from igl_tubecorr.bspline import CylinderGrid, Reparametrization
from igl_tubecorr.errors import TubecorrError

__all__ = ["TWO_PI", "wrap_angle", "swap_ends", "quat_to_matrix", "quat_matrix_jacobian",
           "quat_matrices", "quat_matrix_jacobians", "matrix_to_quat", "ParamShape",
           "ShapeState", "PROPER_SIGNS", "invert_param_map"]

log = logging.getLogger(__name__)

# the four proper sign changes of the principal axes (§5.1): det = +1
PROPER_SIGNS = np.array(
    [[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=np.float64
)


def swap_ends(U, height):
    """The end swap ``S(u) = (-u0 mod 2 pi, h - u1)`` (orientation preserving).

    ``(n, 2) -> (n, 2)``; its Jacobian is ``-I`` and ``S(S(u)) = u``.
    """
    U = np.asarray(U, dtype=np.float64)
    out = np.empty_like(U)
    out[:, 0] = wrap_angle(-U[:, 0])
    out[:, 1] = height - U[:, 1]
    return out


# ---------------------------------------------------------------- quaternions


def _quat_M(q):
    """Homogeneous quadratic ``M(q)`` with ``R(q / |q|) = M(q) / |q|^2``."""
    w, x, y, z = q
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def _quat_dM(q):
    """``dM / dq``, shape ``(4, 3, 3)``."""
    w, x, y, z = q
    dw = np.array([[w, -z, y], [z, w, -x], [-y, x, w]])
    dx = np.array([[x, y, z], [y, -x, -w], [z, w, -x]])
    dy = np.array([[-y, x, w], [x, y, z], [-w, z, -y]])
    dz = np.array([[-z, -w, x], [w, -z, y], [x, y, z]])
    return 2.0 * np.stack([dw, dx, dy, dz])


def quat_to_matrix(q):
    """Rotation matrix of the quaternion ``q / |q|``, ``q = (w, x, y, z)``.

    ``q`` need not be of unit length (the optimizer moves it off the sphere,
    eq. 27); the rotation is that of the normalized quaternion.

    Examples
    --------
    >>> import numpy as np
    >>> np.allclose(quat_to_matrix([2.0, 0, 0, 0]), np.eye(3))
    True
    """
    q = np.asarray(q, dtype=np.float64)
    n2 = float(q @ q)
    if not np.isfinite(n2) or n2 <= 0:
        raise TubecorrError(f"a quaternion must be nonzero and finite; got {q}")
    return _quat_M(q) / n2


def quat_matrix_jacobian(q):
    """``d R(q / |q|) / d q``, shape ``(4, 3, 3)`` (entry ``[a]`` is ``dR / dq_a``)."""
    q = np.asarray(q, dtype=np.float64)
    n2 = float(q @ q)
    M = _quat_M(q)
    dM = _quat_dM(q)
    return dM / n2 - (2.0 * q / (n2 * n2))[:, None, None] * M[None]


def quat_matrices(q):
    """Rotation matrices of quaternions ``q (n_s, 4)`` (:func:`quat_to_matrix` batched)."""
    q = np.asarray(q, dtype=np.float64)
    n2 = np.einsum("sk,sk->s", q, q)
    if not np.all(np.isfinite(n2)) or np.any(n2 <= 0):
        bad = q[~(np.isfinite(n2) & (n2 > 0))][0]
        raise TubecorrError(f"a quaternion must be nonzero and finite; got {bad}")
    return np.moveaxis(_quat_M(q.T), -1, 0) / n2[:, None, None]


def quat_matrix_jacobians(q):
    """``d R(q / |q|) / d q`` of quaternions ``(n_s, 4)``: ``(n_s, 4, 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    n2 = np.einsum("sk,sk->s", q, q)
    M = np.moveaxis(_quat_M(q.T), -1, 0)  # (n_s, 3, 3)
    dM = np.moveaxis(_quat_dM(q.T), -1, 0)  # (n_s, 4, 3, 3)
    return (dM / n2[:, None, None, None]
            - (2.0 * q / (n2 * n2)[:, None])[:, :, None, None] * M[:, None])


def matrix_to_quat(R):
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix (Shepperd)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    cand = np.array([tr, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(cand))
    if k == 0:
        s = 2.0 * np.sqrt(max(1.0 + tr, 1e-300))
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 1e-300))
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(max(1.0 - R[0, 0] + R[1, 1] - R[2, 2], 1e-300))
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(max(1.0 - R[0, 0] - R[1, 1] + R[2, 2], 1e-300))
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


# ------------------------------------------------------------------ the states


@dataclass
class ParamShape:
    """One parametrized tube, as the pipeline hands it to the optimizer.

    Attributes
    ----------
    V : (n_v, 3) float64, input frame
    F : (n_f, 3) int64
    u : (n_v, 2) float64, mesh parametrization, ``u0`` in ``[0, 2 pi)``,
        ``u1`` in ``[0, height]``
    height : float
    name : str
    surface : BSplineSurface or None
        The smooth approximation ``x~_i`` of the mesh on ``u`` (§3.2). When
        None the optimizer fits one (``bspline.fit_mesh``) at its ``grid``.
    caps : (CapMap, CapMap) or None
        For a punctured closed input, its two removed caps with their disk
        maps, ordered by own end (:mod:`igl_tubecorr.correspondence.caps`).
    """

    V: np.ndarray
    F: np.ndarray
    u: np.ndarray
    height: float
    name: str = ""
    surface: object | None = field(default=None, repr=False)
    caps: tuple | None = field(default=None, repr=False)


@dataclass
class ShapeState:
    """The correspondence of one shape (see the module docstring for the map).

    Attributes
    ----------
    swap : bool
        Ends swapped: the mesh parametrization is used as
        ``S(u) = (-u0 mod 2 pi, h - u1)``.
    center : (3,) rotation centre ``c`` (vertex mean, input frame).
    q : (4,) quaternion ``(w, x, y, z)``, not necessarily unit during
        optimization; the rotation is that of ``q / |q|``.
    t : (3,) model-frame point ``= R(q / |q|) (p - c) + t``.
    phi : float, parameter-space rotation (eq. 24).
    rho : Reparametrization or None (identity; before the nonrigid stage).
    height : float, the cylinder height ``h`` (for the end swap).
    """

    swap: bool
    center: np.ndarray
    q: np.ndarray
    t: np.ndarray
    phi: float
    rho: object | None = None
    height: float = TWO_PI

    def __post_init__(self):
        self.swap = bool(self.swap)
        self.center = np.asarray(self.center, dtype=np.float64).reshape(3).copy()
        self.q = np.asarray(self.q, dtype=np.float64).reshape(4).copy()
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3).copy()
        self.phi = float(self.phi)
        self.height = float(self.height)

    def copy(self):
        rho = self.rho
        if rho is not None:
            rho = type(rho)(rho.grid, np.array(rho.theta, dtype=np.float64))
        return ShapeState(self.swap, self.center, self.q, self.t, self.phi, rho, self.height)

    @property
    def R(self):
        """``(3, 3)`` rotation input frame -> model frame."""
        return quat_to_matrix(self.q)

    def rotated_params(self, U):
        """``rho(U) + (phi, 0)``, wrapped: the parameters before the end swap."""
        U = np.asarray(U, dtype=np.float64)
        W = U.copy() if self.rho is None else np.array(self.rho.evaluate(U), dtype=np.float64)
        W[:, 0] = wrap_angle(W[:, 0] + self.phi)
        return W

    def param_map(self, U):
        """Common parameters ``U (n, 2)`` -> parameters on the shape's original mesh
        parametrization: ``S(rho(U) + (phi, 0))`` (``S`` only when ``swap``), wrapped."""
        W = self.rotated_params(U)
        return swap_ends(W, self.height) if self.swap else W

    def to_model(self, P):
        """Input-frame points ``(n, 3)`` -> model frame."""
        P = np.asarray(P, dtype=np.float64)
        return (P - self.center) @ self.R.T + self.t

    def to_input(self, P):
        """Model-frame points ``(n, 3)`` -> input frame."""
        P = np.asarray(P, dtype=np.float64)
        return (P - self.t) @ self.R + self.center

    def pose_matrix(self):
        """``(4, 4)`` homogeneous matrix model frame -> input frame."""
        R = self.R
        T = np.eye(4)
        T[:3, :3] = R.T
        T[:3, 3] = self.center - R.T @ self.t
        return T

    def normalized(self):
        """A copy with a unit quaternion (the rotation is unchanged)."""
        s = self.copy()
        s.q = s.q / np.linalg.norm(s.q)
        return s

    def to_dict(self):
        """JSON-able dict (for checkpoints); inverse of :meth:`from_dict`."""
        d = {
            "swap": self.swap,
            "center": self.center.tolist(),
            "q": self.q.tolist(),
            "t": self.t.tolist(),
            "phi": self.phi,
            "height": self.height,
            "rho": None,
        }
        if self.rho is not None:
            g = self.rho.grid
            d["rho"] = {
                "grid": [int(g.m0), int(g.m1), float(g.height)],
                "theta": np.asarray(self.rho.theta, dtype=np.float64).tolist(),
            }
        return d

    @classmethod
    def from_dict(cls, d):
        """Rebuild a state written by :meth:`to_dict`."""
        rho = None
        if d.get("rho") is not None:
            m0, m1, h = d["rho"]["grid"]
            rho = Reparametrization(
                CylinderGrid(int(m0), int(m1), float(h)),
                np.asarray(d["rho"]["theta"], dtype=np.float64),
            )
        return cls(
            swap=bool(d["swap"]),
            center=d["center"],
            q=d["q"],
            t=d["t"],
            phi=float(d["phi"]),
            rho=rho,
            height=float(d.get("height", TWO_PI)),
        )


# ------------------------------------------------------ inverting the map


def _param_residual(P, U):
    """``P - U`` with the angle column taken across the seam, ``(n, 2)``."""
    r = np.asarray(P, dtype=np.float64) - np.asarray(U, dtype=np.float64)
    r[:, 0] = angle_diff(r[:, 0])
    return r


def _param_jacobian(state, W):
    """Jacobian ``d param_map / d w`` at common parameters ``W``, ``(n, 2, 2)``.

    ``param_map = S o (rho + (phi, 0))``: the rotation has Jacobian ``I``, the
    end swap ``S`` has ``-I``, so ``J = +/- rho.jacobian_u(W)`` (``I`` without
    ``rho``).
    """
    n = len(W)
    rho = getattr(state, "rho", None)
    if rho is None:
        J = np.broadcast_to(np.eye(2), (n, 2, 2)).copy()
    else:
        J = np.array(rho.jacobian_u(W), dtype=np.float64).reshape(n, 2, 2)
    return -J if state.swap else J


def _rigid_inverse(state, U, height):
    """Exact inverse of the rigid part ``S o (+ (phi, 0))`` of the parameter map
    (``S`` is an involution)."""
    W = np.array(U, dtype=np.float64)
    if state.swap:
        W = np.column_stack([wrap_angle(-W[:, 0]), height - W[:, 1]])
    W[:, 0] = wrap_angle(W[:, 0] - state.phi)
    return W


def invert_param_map(state, U, height, *, tol=None, max_iter=50):
    """Common parameters ``W`` with ``state.param_map(W) = U``, ``(n, 2)``.

    The parameter map of a shape is a rigid motion of the cylinder (the end
    swap and the rotation ``phi``) composed with the reparametrization
    ``rho``. Newton's method on the ``2 x 2`` Jacobian, with the angle
    residual taken across the seam, starting from the inverse of the rigid
    part (end swap and rotation, inverted exactly). Steps are damped to at
    most 0.5 in parameter units, the axial coordinate is kept in ``[0, h]``
    (``rho`` maps each end onto itself, eq. 32) and the angle wrapped to
    ``[0, 2 pi)``.

    Parameters
    ----------
    state : ShapeState
    U : (n, 2) array_like
        Parameters on the shape's own mesh parametrization.
    height : float
    tol : float, optional
        Newton stops at a residual ``|param_map(W) - U| <= tol`` (parameter
        units); default ``igl_tubecorr._tol.tol.param_inverse``.

    Returns
    -------
    W : (n, 2) float64
    residual : (n,) float64
        ``|param_map(W) - U|`` (seam-aware) per point; points above
        ``tol.param_inverse_warn`` are logged.
    """
    U = np.ascontiguousarray(U, dtype=np.float64)
    tol = _tol.param_inverse if tol is None else float(tol)
    if U.ndim != 2 or U.shape[1] != 2:
        raise TubecorrError(f"parameters must be an (n, 2) array; found shape {U.shape}")
    if len(U) == 0:
        return np.zeros((0, 2)), np.zeros(0)

    def newton(st, W, iters):
        for _ in range(iters):
            r = _param_residual(st.param_map(W), U)
            res = np.linalg.norm(r, axis=1)
            todo = res > tol
            if not np.any(todo):
                break
            J = _param_jacobian(st, W[todo])
            det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
            det = np.where(np.abs(det) < 1e-300, 1e-300, det)
            rt = r[todo]
            # solve J d = r with the explicit 2x2 inverse
            d0 = (J[:, 1, 1] * rt[:, 0] - J[:, 0, 1] * rt[:, 1]) / det
            d1 = (-J[:, 1, 0] * rt[:, 0] + J[:, 0, 0] * rt[:, 1]) / det
            d = np.column_stack([d0, d1])
            norm = np.linalg.norm(d, axis=1)
            d *= np.minimum(1.0, 0.5 / np.maximum(norm, 1e-300))[:, None]
            Wt = W[todo] - d
            Wt[:, 0] = wrap_angle(Wt[:, 0])
            Wt[:, 1] = np.clip(Wt[:, 1], 0.0, height)
            W[todo] = Wt
        r = _param_residual(st.param_map(W), U)
        return W, np.linalg.norm(r, axis=1)

    W = _rigid_inverse(state, U, height)
    W, res = newton(state, W, max_iter)
    bad = res > max(tol, _tol.param_inverse_warn)
    if np.any(bad):
        log.warning(
            "inverting the parameter map: %d of %d points did not converge "
            "(largest residual %.3g)", int(bad.sum()), len(U), float(res.max()))
    return W, res
