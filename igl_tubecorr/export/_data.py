"""What every export format needs from a correspondence result, computed once.

Everything is read through :class:`~igl_tubecorr.correspondence.CorrespondenceResult`'s
API (never by parsing the result folder's files). Two frames:

- the *input pose*: each shape where its input mesh lies (``corresponded(i)``,
  vertex ``k`` the same point on every shape);
- the *model frame*: the shapes rigidly aligned for the model (``aligned()``),
  ``corresponded(i) = R_i aligned[i] + t_i`` with ``poses()[i] = [R_i t_i]``.
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr._geometry import TWO_PI
from igl_tubecorr.errors import OptionError
from igl_tubecorr.evaluation.plots import point_sd


def local_variability(model):
    """The local variability of a shape model: each point's standard deviation, ``(n_p,)``.

    ``sigma(p) = sqrt(sum_j eigenvalue_j |phi_j(p)|^2)``: the RMS distance of
    the training shapes' point ``p`` from its mean position (sample
    covariance, ``1/(n_s - 1)``), in the input's units
    (:func:`igl_tubecorr.evaluation.plots.point_sd`; not the Frobenius norm of
    the point's covariance, :func:`~igl_tubecorr.evaluation.plots.covariance_norm`).
    """
    return point_sd(model.modes_, model.eigenvalues_)


def texture_coords(W, height):
    """Texture coordinates ``(u0 / 2 pi, u1 / h)`` in ``[0, 1]^2`` of common
    parameters ``W`` ``(n, 2)`` (the convention of the MeshLab filters)."""
    W = np.asarray(W, dtype=np.float64)
    return np.column_stack([W[:, 0] / TWO_PI, W[:, 1] / float(height)])


class ExportData:
    """The arrays of a result that the exporters write, computed on first use.

    Parameters
    ----------
    result : CorrespondenceResult
    n_modes : int, default=3
        The first modes whose displacement fields and meshes are exported
        (at most the model's number of modes).
    """

    def __init__(self, result, *, n_modes=3):
        if len(result) < 2:
            raise OptionError(
                f"the result holds {len(result)} shape; a shape model (and its export) needs "
                "at least 2")
        if int(n_modes) < 0:
            raise OptionError(f"the number of exported modes must be >= 0; got {n_modes}")
        self.result = result
        self.names = list(result.names)
        self.faces = np.ascontiguousarray(result.template_faces, dtype=np.int64)
        self.template_u = np.ascontiguousarray(result.template_u, dtype=np.float64)
        self.height = float(result.height)
        self.model = result.model()
        self.n_modes = min(int(n_modes), self.model.n_modes_)
        self._cache = {}

    def __len__(self):
        return len(self.names)

    def _get(self, key, make):
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    @property
    def aligned(self):
        """``(n_s, n_t, 3)`` corresponded shapes in the model frame."""
        return self._get("aligned", self.result.aligned)

    @property
    def poses(self):
        """``(n_s, 4, 4)`` model frame -> input pose."""
        return self._get("poses", self.result.poses)

    def corresponded(self, i):
        """``(n_t, 3)`` corresponded shape ``i`` in its input pose."""
        return self._get(("corresponded", i), lambda: self.result.corresponded(i))

    def input_mesh(self, i):
        """``(V, F)`` of the tube-ready input mesh ``i`` (input pose)."""
        s = self.result.shapes[i]
        return np.asarray(s.V, dtype=np.float64), np.asarray(s.F, dtype=np.int64)

    def coords(self, i):
        """``(n_v, 2)`` correspondence coordinates of input mesh ``i``'s vertices."""
        return self._get(("coords", i), lambda: self.result.coords(i))

    @property
    def variability(self):
        """``(n_t,)`` local variability (see :func:`local_variability`)."""
        return self._get("variability", lambda: local_variability(self.model))

    @property
    def mode_fields(self):
        """``(n_modes, n_t, 3)`` one-standard-deviation displacement of each exported
        mode, ``sqrt(eigenvalue_j) phi_j``, in the model frame."""
        m = self.model
        return self._get("modes", lambda: (
            np.sqrt(m.eigenvalues_[: self.n_modes])[:, None, None] * m.modes_[: self.n_modes]))

    def rotation(self, i):
        return self.poses[i][:3, :3]

    def point_fields(self, i, frame):
        """Per-point arrays of shape ``i`` (``None``: the mean) in ``frame``
        (``"input"`` or ``"model"``): ``displacement`` (from the mean, ``(n_t, 3)``),
        ``displacement_norm``, ``mode<j>_displacement`` (one sd, ``j`` from 1),
        ``local_variability``, ``correspondence_u`` (common parameters ``(n_t, 2)``).
        Vectors of the input pose are the model frame's rotated by the shape's pose."""
        mean = self.model.mean_
        if i is None:
            d = np.zeros_like(mean)
            R = np.eye(3)
        else:
            d = self.aligned[i] - mean
            R = np.eye(3) if frame == "model" else self.rotation(i)
        fields = {"displacement": d @ R.T, "displacement_norm": np.linalg.norm(d, axis=1)}
        for j, f in enumerate(self.mode_fields):
            fields[f"mode{j + 1}_displacement"] = f @ R.T
        fields["local_variability"] = self.variability
        fields["correspondence_u"] = self.template_u
        return fields

    def input_variability(self, i):
        """Local variability at the vertices of input mesh ``i``, ``(n_v,)``:
        interpolated from the template at each vertex's correspondence
        coordinates (linear on the template's parameter-domain triangles)."""
        return self._get(("input_variability", i), lambda: _interpolate_on_template(
            self.template_u, self.faces, self.variability, self.coords(i), self.height))


def _interpolate_on_template(U, F, values, W, height):
    """Piecewise-linear interpolation of per-vertex ``values`` of the template
    (parameters ``U``, faces ``F``) at common parameters ``W`` (seam-aware)."""
    from igl_tubecorr.parametrization import locate

    faces, bary = locate(F, U, np.ascontiguousarray(W, dtype=np.float64), height=height)
    return np.einsum("nk,nk->n", bary, np.asarray(values)[F[faces]])
