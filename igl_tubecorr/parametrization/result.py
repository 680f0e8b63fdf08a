"""The result of a cylindrical parametrization: :class:`CylinderParametrization`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from igl_tubecorr._geometry import TWO_PI
from igl_tubecorr.parametrization._common import face_u, flipped_faces
from igl_tubecorr.parametrization.locate import Locator, interpolate


@dataclass(eq=False)
class CylinderParametrization:
    """Per-vertex cylinder coordinates of a tube (paper §3.1).

    Attributes
    ----------
    u : (n_v, 2) float64
        ``u0`` (angle) wrapped to ``[0, 2pi)``, ``u1`` (axial) in ``[0, height]``.
    height : float
        Height ``h`` of the cylinder ``C_h``.
    method : str
        ``"harmonic"`` or ``"progressive"``.
    F : (n_f, 3) int64
        The faces the parametrization is piecewise linear on.
    V : (n_v, 3) float64 or None
        The vertex positions (needed by :meth:`sample`).
    start_loop, end_loop : (k,) int64
        Boundary loops mapped to ``u1 = 0`` and ``u1 = height``, ordered in
        the faces' orientation.
    info : dict
        Method-specific diagnostics (solver, fallback used, flips, timings).
    """

    u: np.ndarray
    height: float
    method: str
    F: np.ndarray
    start_loop: np.ndarray
    end_loop: np.ndarray
    V: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    _locator: Locator | None = field(default=None, init=False, repr=False, compare=False)

    def face_u(self):
        """Per-face unrolled corners ``(n_f, 3, 2)`` (the three ``u0`` within ``pi``)."""
        return face_u(self.F, self.u)

    def flipped(self):
        """Boolean ``(n_f,)``: faces with non-positive unrolled signed area (seam-aware)."""
        return flipped_faces(self.F, self.u)

    def locator(self):
        """The cached :class:`~igl_tubecorr.parametrization.locate.Locator`."""
        if self._locator is None:
            self._locator = Locator(self.F, self.u)
        return self._locator

    def locate(self, Uq):
        """``(face (n_q,), bary (n_q, 3))`` of parameter points ``Uq (n_q, 2)``."""
        return self.locator().locate(Uq)

    def sample(self, Uq, X=None):
        """Surface points at ``Uq (n_q, 2)``, or per-vertex data ``X`` interpolated there."""
        if X is None:
            X = self.V
        if X is None:
            raise ValueError("this parametrization stores no vertices; pass X=V")
        face, bary = self.locate(Uq)
        return interpolate(X, self.F, face, bary)

    def swapped(self):
        """The orientation-preserving alternative with the ends exchanged.

        ``(u0, u1) -> (-u0 mod 2pi, h - u1)`` (ARCHITECTURE.md): keeps every
        face's orientation, so it is a legal parametrization of the same tube.
        The loops keep their (face) order; ``info["swapped"]`` is set.
        """
        u = np.empty_like(self.u)
        u[:, 0] = np.mod(-self.u[:, 0], TWO_PI)
        u[u[:, 0] >= TWO_PI, 0] = 0.0
        u[:, 1] = self.height - self.u[:, 1]
        return CylinderParametrization(
            u=u, height=self.height, method=self.method, F=self.F,
            start_loop=self.end_loop.copy(), end_loop=self.start_loop.copy(),
            V=self.V, info=dict(self.info, swapped=True),
        )
