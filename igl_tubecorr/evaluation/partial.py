"""Fitting a shape model to a partial (cropped) surface and completing it, with its uncertainty.

A crop is an open surface with any number of boundary loops: a piece of a tube
or of a closed shape. :func:`fit_partial` finds the rigid pose (optionally a
similarity) and the model coefficients together, alternating three steps:

1. **correspondence**, from the observed surface to the model only: each of
   ``n_points`` area-uniform sample points ``p_j`` of the crop is matched to
   its closest point ``y_j`` on the current model surface (libigl AABB),
   kept as a face and barycentric coordinates on the common triangulation.
   A match lying on the model's boundary (the crop reaches past the model's
   end) or whose normals disagree by more than ``normal_angle`` is rejected;
   the others get robust (Tukey biweight or Huber) weights ``w_j`` on their
   residuals. No model point is pulled towards anything: the missing part of
   the shape is left to the model's prior.
2. **the Gaussian posterior** of the PCA model given those points. With
   ``x(beta) = mean + sum_i beta_i sqrt(lambda_i) phi_i`` and
   ``beta ~ N(0, I)``, the observed points ``y_j(beta) = m_j + A_j beta``
   (barycentric interpolation of the model's vertex basis) are observed along
   their normals ``n_j`` with noise variance ``sigma^2``:
   ``n_j . (p'_j - y_j(beta)) ~ N(0, sigma^2 / w_j)`` (``p'_j`` the point in
   the model frame). The posterior is Gaussian (probabilistic PCA; Albrecht
   et al. 2013, "Posterior shape models"; Scalismo's posterior model):

       Lambda = I + a/sigma^2 sum_j w_j A_j^T n_j n_j^T A_j,
       beta_hat = Lambda^-1 a/sigma^2 sum_j w_j A_j^T n_j n_j^T (p'_j - m_j),
       Cov(beta) = Lambda^-1.

   Only the normal component is an observation: a closest-point match says
   nothing about sliding along the surface (a straight shaft tells nothing
   about its length). ``a = n_equiv / n_points`` counts one observation per
   model vertex in the crop's area (at the mean shape's vertex density),
   however densely the crop is sampled, and the same for every placement.
   ``sigma^2`` is an option; by default it is the weighted mean squared
   normal residual ``sum w_j r_j^2 / sum w_j``, re-estimated every iteration,
   but at least the model's own leave-one-out residual
   (:func:`model_noise_variance`) and ``(min_sigma * length)^2``.
3. **pose**: a weighted Kabsch fit (:func:`igl_tubecorr._geometry.kabsch`;
   with ``scale``, the least-squares scale of Umeyama) of the matched model
   points onto the observed points.

Starts: the crop's long (principal) axis is put on the mean shape's, in both
directions (the model's two end choices), at ``n_positions`` positions along
it (the crop may be any stretch of the shape) and ``n_rotations`` rotations
about it. Every start gets a short fit; the ``n_starts`` best, and the best of
each end choice, are refined and the one of lowest posterior energy

    E = a/sigma_ref^2 sum_j min(r_j^2, (3 sigma_ref)^2) + |beta|^2

is kept (rejected matches count the cap; ``sigma_ref`` is one common scale,
the given ``sigma`` or the best refined fit's estimate), so a distal crop is
not matched to the proximal end.

**Uncertainty.** The per-vertex covariance of the completion combines the
coefficients and a linearized rigid motion (rotation about the observed
centroid, translation; and scale with ``scale``) in one Gaussian posterior
(the pose with a broad prior: ``pose_prior_rotation`` radians,
``pose_prior_translation`` times the model's length), so a pose the crop does
not fix shows up as uncertainty, plus the noise:

    Sigma_k = B_k Cov(beta, theta) B_k^T + s^2 R E_k R^T + sigma^2 I,

with ``B_k`` the vertex's rows of the modes and of the rigid motion and
``E_k`` the leave-one-out completion residual at vertex ``k``
(:func:`completion_residual_covariance`, model frame): each training shape
completed by the model of the others from the same observed vertices, the
second moment of its error. That is what the posterior of the modes cannot
know: the part of a new shape off the model's span, and, with a model of few
shapes, the variations its modes tie to the observed part by chance (with 5
bones, a bone's length to the size of its foot). The vertices within
``rim_margin`` of the model's length of the crop's rim are not counted as
observed there: where the rim lies on the model is only known up to the
fit's slide along the surface. The coefficients' prior is
that of a NEW shape, ``N(0, (1 + 1/n_s) I)`` for a model of ``n_s`` shapes
(the sample mean's own variance added). The calibration this gives on
phantoms (true surface within 2 sd on the missing vertices) is in
``benchmarks/results/partial.md``. Also added: the
spread of the other refined placements, weighted ``exp(-(E - E_best) / 2)``
(the second moment of that mixture about the kept completion): a crop that
fits several placements about equally (the angle about a round shaft) gets
the uncertainty of all of them.
:attr:`PartialFit.sd` is ``sqrt(trace(Sigma_k) / 3)`` (the sd of one
coordinate, averaged over directions), :attr:`PartialFit.sd_normal` is
``sqrt(n_k^T Sigma_k n_k)`` (along the completed surface's normal: the sd of
the distance to the true surface). Both are in the input's units.

**Identifiability.** A crop that does not fix the pose or the coefficients
gets a warning (:attr:`PartialFit.warnings`): when the posterior of the
coefficients keeps more than ``max_variance_ratio`` of the prior's shape
variance, when the posterior sd of the pose is large (translation above 5 %
of the model's length, rotation above 5 degrees), or when a start placing
the model differently fits about as well (energy within ``ambiguity_energy``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import igl
import numpy as np
from scipy.spatial import cKDTree
from scipy.special import ndtri, stdtrit

from igl_tubecorr._geometry import (
    as_mesh,
    barycentric,
    face_areas,
    kabsch,
    principal_frame,
    vertex_areas,
)
from igl_tubecorr._threads import single_threaded_blas
from igl_tubecorr._tol import tol
from igl_tubecorr.errors import InvalidGeometryError, OptionError, TubecorrError
from igl_tubecorr.evaluation._geometry import MeshTarget, apply, to_matrix
from igl_tubecorr.evaluation.fitting import _face_normals, _model_arrays, _rotation, closest_on

log = logging.getLogger(__name__)

ROBUST = ("tukey", "huber", "none")

#: Tukey's and Huber's tuning constants (95 % efficiency under Gaussian noise)
_TUKEY_C, _HUBER_C = 4.685, 1.345

#: the scales a similarity fit may take
SCALE_RANGE = (0.5, 2.0)

#: the translation sd and rotation sd (degrees) of the pose beyond which it counts as
#: undetermined, relative to the model's length
POSE_SD_LENGTH, POSE_SD_DEG = 0.05, 5.0


@dataclass(frozen=True)
class PartialOptions:
    """Options of :func:`fit_partial`, validated once.

    Parameters
    ----------
    sigma2 : float, optional
        Observation noise variance (input units squared); default estimated
        from the residual.
    scale : bool, default=False
        Fit a similarity (pose with a scale in ``SCALE_RANGE``, recorded) instead
        of a rigid pose.
    n_starts : int, default=3
        Short-fitted starts refined fully (the best by energy).
    n_positions : int, default=5
        Positions of the crop along the model's long axis tried.
    n_rotations : int, default=4
        Rotations about the long axis tried.
    robust : {"tukey", "huber", "none"}, default="tukey"
        Weights of the residuals (scale: 1.4826 MAD of the normal residuals).
    normal_angle : float, default=60
        Matches whose normals differ by more than this (degrees) are rejected.
    n_points : int, default=2000
        Area-uniform sample points of the crop.
    n_iter : int, default=40
        Iterations of a refined fit (a short fit has ``n_iter_short``).
    n_iter_short : int, default=6
    n_modes : int, optional
        Modes used (default all).
    pose_prior_rotation : float, default=0.5
        Prior sd (radians) of the linearized rotation in the uncertainty.
    pose_prior_translation : float, default=0.5
        Prior sd of the translation in the uncertainty, times the model's length.
    max_variance_ratio : float, default=0.5
        Warn when the coefficients keep more than this fraction of the prior's
        shape variance.
    ambiguity_energy : float, default=10
        Warn when another placement's energy is within this of the best.
    min_sigma : float, default=0.005
        Floor of the estimated noise sd, times the model's length (a
        segmentation is rarely more accurate than 0.5 % of a bone's length;
        below that the residual is the meshes' own structure: faceting, ring
        patterns, and the fit would trust it).
    curved : bool, default=True
        Compare the crop with the model's Phong tessellation
        (:func:`phong_offset`) rather than its flat triangles.
    rim_margin : float, default=0.1
        In the leave-one-out completion residual (the uncertainty), the
        vertices closer than this to the crop's rim (times the model's
        length) count as missing.
    """

    sigma2: float | None = None
    scale: bool = False
    n_starts: int = 3
    n_positions: int = 5
    n_rotations: int = 4
    robust: str = "tukey"
    normal_angle: float = 60.0
    n_points: int = 2000
    n_iter: int = 40
    n_iter_short: int = 6
    n_modes: int | None = None
    pose_prior_rotation: float = 0.5
    pose_prior_translation: float = 0.5
    max_variance_ratio: float = 0.5
    ambiguity_energy: float = 10.0
    curved: bool = True
    min_sigma: float = 0.005
    rim_margin: float = 0.1

    def __post_init__(self):
        if self.sigma2 is not None and not (math.isfinite(self.sigma2) and self.sigma2 > 0):
            raise OptionError(f"sigma2 must be a positive variance (input units squared); "
                              f"got {self.sigma2}")
        if self.robust not in ROBUST:
            raise OptionError(f"robust must be one of {', '.join(ROBUST)}; got {self.robust!r}")
        for name in ("n_starts", "n_positions", "n_rotations", "n_iter", "n_iter_short"):
            if int(getattr(self, name)) < 1:
                raise OptionError(f"{name} must be at least 1; got {getattr(self, name)}")
        if int(self.n_points) < 20:
            raise OptionError(f"n_points must be at least 20; got {self.n_points}")
        if not 0 < self.normal_angle <= 180:
            raise OptionError(f"normal_angle must be in (0, 180] degrees; got "
                              f"{self.normal_angle}")
        if not (math.isfinite(self.rim_margin) and 0 <= self.rim_margin < 1):
            raise OptionError(f"rim_margin must be a fraction of the model's length in [0, 1); "
                              f"got {self.rim_margin}")
        if not (math.isfinite(self.min_sigma) and self.min_sigma >= 0):
            raise OptionError(f"min_sigma must be a non-negative fraction of the model's "
                              f"length; got {self.min_sigma}")
        for name in ("pose_prior_rotation", "pose_prior_translation", "max_variance_ratio",
                     "ambiguity_energy"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise OptionError(f"{name} must be a positive number; got {v}")


@dataclass
class PartialFit:
    """The result of :func:`fit_partial` (arrays in the input's frame and units).

    Attributes
    ----------
    points : (n_t, 3) the completed shape on the common triangulation
    faces : (n_f, 3) the common triangulation
    coefficients : (m,) mode coefficients ``b`` (``x = mean + sum b_i phi_i``)
    coefficients_sd : (m,) the same in standard deviations
    pose : (4, 4) model frame -> input frame (``scale`` times a rotation)
    scale : float, 1 unless fitted with ``scale=True``
    sd : (n_t,) posterior sd per vertex, ``sqrt(trace(Sigma_k) / 3)``
    sd_normal : (n_t,) posterior sd along the completed surface's normal
    observed : (n_t,) bool, the vertices the crop covers
    residual_rms, residual_p95 : distances from the crop's sample points to the
        completed surface (RMS and 95th percentile)
    inlier_fraction : fraction of the crop's sample points matched and kept
    sigma2 : the noise variance used, ``sigma2_estimated`` whether estimated
    variance_ratio : (m,) posterior / prior variance of each coefficient
    shape_variance_ratio : the prior's shape variance the coefficients keep
    pose_sd : dict, posterior sd of the translation (largest, input units) and of
        the rotation (largest, degrees)
    energy : the posterior energy of the kept fit
    residual_covariance : (n_t, 3, 3) the part of ``covariance`` that is the
        leave-one-out completion residual (:func:`completion_residual_covariance`)
    starts : list of dict, every start's placement and short-fit energy
    refined : list of dict, the refined starts (energy, distance of their
        completion to the kept one)
    warnings : list of str, why the completion may not be trusted (empty if none)
    """

    points: np.ndarray
    faces: np.ndarray
    coefficients: np.ndarray
    coefficients_sd: np.ndarray
    pose: np.ndarray
    scale: float
    sd: np.ndarray
    sd_normal: np.ndarray
    covariance: np.ndarray
    observed: np.ndarray
    residual_rms: float
    residual_p95: float
    inlier_fraction: float
    sigma2: float
    sigma2_estimated: bool
    variance_ratio: np.ndarray
    shape_variance_ratio: float
    pose_sd: dict
    energy: float
    residual_covariance: np.ndarray | None = None
    starts: list = field(default_factory=list)
    refined: list = field(default_factory=list)
    warnings: list = field(default_factory=list)

    @property
    def identifiable(self):
        """True when no warning was raised."""
        return not self.warnings

    def summary(self):
        """A JSON-able dict of the scalar results."""
        obs = self.observed
        return {
            "n_vertices": int(len(self.points)),
            "observed_vertices": int(obs.sum()),
            "observed_fraction": float(obs.mean()),
            "residual_rms": self.residual_rms,
            "residual_p95": self.residual_p95,
            "inlier_fraction": self.inlier_fraction,
            "sigma": math.sqrt(self.sigma2),
            "sigma_estimated": self.sigma2_estimated,
            "sd_observed_median": float(np.median(self.sd[obs])) if obs.any() else None,
            "sd_missing_median": float(np.median(self.sd[~obs])) if (~obs).any() else None,
            "sd_max": float(self.sd.max()),
            "coefficients_sd": self.coefficients_sd.tolist(),
            "coefficients": self.coefficients.tolist(),
            "variance_ratio": self.variance_ratio.tolist(),
            "shape_variance_ratio": self.shape_variance_ratio,
            "pose": self.pose.tolist(),
            "scale": self.scale,
            "pose_sd": self.pose_sd,
            "energy": self.energy,
            "identifiable": self.identifiable,
            "warnings": list(self.warnings),
            "refined_starts": self.refined,
            "n_starts_tried": len(self.starts),
            "sd_definition": "sd = sqrt(trace(Sigma_k)/3); sd_normal = sqrt(n^T Sigma_k n); "
                             "Sigma_k = posterior covariance of vertex k (coefficients and "
                             "linearized pose) + leave-one-out completion residual of the "
                             "training shapes at k + sigma^2 I (+ the spread of other "
                             "placements of about the same energy)",
        }


def crop_mesh(V, F, keep):
    """The faces of ``(V, F)`` whose three vertices are kept (``keep``, a boolean per
    vertex), re-indexed onto the vertices they use: ``(V', F')``."""
    V, F = np.asarray(V), np.asarray(F, dtype=np.int64)
    fk = np.asarray(keep, dtype=bool)[F].all(axis=1)
    used = np.unique(F[fk])
    remap = -np.ones(len(V), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return V[used], remap[F[fk]]


def check_partial_mesh(V, F, *, what="partial mesh"):
    """Coerce and check a crop ``(V, F)``: finite, triangles, non-empty, with area.

    Only what the fit needs is checked (no tube topology). Faces of zero area
    are dropped; raises :class:`InvalidGeometryError` when none is left.
    """
    V, F = as_mesh(V, F, what=what)
    a = face_areas(V, F)
    diag = float(np.linalg.norm(np.ptp(V, axis=0)))
    keep = a > tol.zero_area * max(diag, 1e-300) ** 2
    if not keep.any():
        raise InvalidGeometryError(f"{what}: all {len(F)} faces have zero area; a partial fit "
                                   f"needs a surface with area (check the file)")
    return V, np.ascontiguousarray(F[keep])


#: Phong tessellation's shape factor (Boubekeur and Alexa 2008)
PHONG_ALPHA = 0.75


def phong_offset(X, F, fid, bary, C):
    """Offsets ``(n, 3)`` from the points ``C`` (barycentric ``bary`` in faces ``fid`` of
    ``(X, F)``) to the Phong tessellation of the mesh.

    The tessellation ``(1 - alpha) C + alpha sum_i bary_i pi_i(C)``, with
    ``pi_i`` the projection onto the tangent plane at corner ``i`` (vertex
    normals), passes through the vertices and bulges like the smooth surface
    they sample: a coarse model compared with a finer crop is otherwise
    biased inwards by the faceting (on a 20-gon of radius 5, by up to 0.06).
    """
    N = _vertex_normals(X, F)[F[fid]]  # (n, 3, 3)
    V = X[F[fid]]
    h = np.einsum("ncd,ncd->nc", C[:, None, :] - V, N)  # heights above the tangent planes
    return -PHONG_ALPHA * np.einsum("nc,nc,ncd->nd", bary, h, N)


def _boundary_edge_mask(F):
    """``(n_f, 3)`` bool: edge opposite corner ``e`` of face ``f`` is a boundary edge."""
    E = np.stack([F[:, [1, 2]], F[:, [2, 0]], F[:, [0, 1]]], axis=1).reshape(-1, 2)
    key = np.sort(E, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return (counts[inv.reshape(-1)] == 1).reshape(-1, 3)


def _vertex_normals(X, F):
    n = np.zeros_like(X)
    fn = np.cross(X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 0]])
    for c in range(3):
        np.add.at(n, F[:, c], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def _skew_rows(A):
    """``(n, 3, 3)``: ``-[a]_x`` per row, the derivative of ``omega x a`` in ``omega``."""
    G = np.zeros((len(A), 3, 3))
    G[:, 0, 1], G[:, 0, 2] = A[:, 2], -A[:, 1]
    G[:, 1, 0], G[:, 1, 2] = -A[:, 2], A[:, 0]
    G[:, 2, 0], G[:, 2, 1] = A[:, 1], -A[:, 0]
    return G


def _robust_weights(r, scale, kind):
    if kind == "none":
        return np.ones_like(r)
    u = np.abs(r) / max(scale, 1e-300)
    if kind == "tukey":
        return np.where(u < _TUKEY_C, (1 - (u / _TUKEY_C) ** 2) ** 2, 0.0)
    return np.where(u <= _HUBER_C, 1.0, _HUBER_C / np.maximum(u, 1e-300))


class _Problem:
    """The model, the crop and the fixed quantities of one partial fit."""

    def __init__(self, model, faces, V, F, opts, rng):
        self.opts = opts
        self.mean, modes, sd = _model_arrays(model, opts.n_modes)
        self.faces = faces
        live = sd > tol.zero_mode * max(float(sd.max(initial=0.0)), 1e-300)
        # modes without variance (a rank-deficient population) are not fitted
        self.m = len(sd) if live.all() else int(np.argmin(live))
        self.sd_all = sd
        self.Phi = np.ascontiguousarray(
            (modes[: self.m] * sd[: self.m, None, None]).transpose(1, 0, 2))  # (n_t, m, 3)
        self.bnd = _boundary_edge_mask(faces)
        self.target = MeshTarget(V, F, n_points=opts.n_points, rng=rng)
        P = self.target.points
        sqd, fid, C = self.target.tree.squared_distance(self.target.V, self.target.F, P)
        if opts.curved:  # the crop's points on its own Phong tessellation
            tri = self.target.V[self.target.F[fid]]
            bary = barycentric(C, tri[:, 0], tri[:, 1], tri[:, 2])
            P = P + phong_offset(self.target.V, self.target.F, fid, bary, C)
        self.P = np.ascontiguousarray(P)
        self.Np = _face_normals(self.target.V, self.target.F)[fid]
        _, _, Wm = np.linalg.svd(self.mean - self.mean.mean(axis=0), full_matrices=False)
        ext = (self.mean - self.mean.mean(axis=0)) @ Wm[0]
        self.length = float(np.ptp(ext))
        self.cos_max = math.cos(math.radians(opts.normal_angle))
        self.noise = model_noise_variance(model)
        # the coefficients of a NEW shape: the prior of a Gaussian whose mean was
        # estimated from n_s shapes has variance (1 + 1 / n_s) times the sample's
        n_s = len(getattr(model, "scores_", ())) or 0
        self.prior_inflation = 1.0 + 1.0 / n_s if n_s else 1.0
        # one observation per model vertex in the crop's area (at the mean's vertex density),
        # spread over the sample points: the same for every placement
        n_t = len(self.mean)
        per_vertex = float(face_areas(self.mean, faces).sum()) / n_t
        n_equiv = min(float(face_areas(self.target.V, self.target.F).sum()) / per_vertex, n_t)
        self.a = max(n_equiv, 1.0) / len(self.P)

    def shape(self, beta):
        return self.mean + np.einsum("kmd,m->kd", self.Phi, beta) if self.m else self.mean.copy()

    def match(self, X, R, t, s):
        """Closest points of the crop's samples on the model ``X`` (model frame)."""
        Pm = ((self.P - t) @ R) / s
        sqd, fid, C = igl.point_mesh_squared_distance(Pm, X, self.faces)
        tri = X[self.faces[fid]]
        bary = barycentric(C, tri[:, 0], tri[:, 1], tri[:, 2])
        fn = _face_normals(X, self.faces)[fid]
        on_bnd = np.any(self.bnd[fid] & (bary < 1e-6), axis=1)
        agree = np.einsum("jd,jd->j", self.Np @ R, fn) >= self.cos_max
        ok = agree & ~on_bnd
        if self.opts.curved:
            C = C + phong_offset(X, self.faces, fid, bary, C)
        return Pm, fid, bary, C, fn, ok

    def weights(self, r_n, ok, sigma_fixed):
        r = r_n[ok]
        mad = 1.4826 * float(np.median(np.abs(r))) if len(r) else 0.0
        scale = max(mad, math.sqrt(sigma_fixed) if sigma_fixed else 0.0,
                    self.opts.min_sigma * self.length, 1e-9 * self.length)
        w = np.zeros_like(r_n)
        w[ok] = _robust_weights(r, scale, self.opts.robust)
        return w


def model_noise_variance(model, *, per_vertex=False):
    """Per-coordinate variance of a new shape off the model's span.

    The leave-one-out residual of the training shapes (the generalization
    error, eq. 39, with all modes): each training shape's part off the span of
    the others' modes, ``mean_i |r_i|^2 / (3 n_p)`` (a float), or with
    ``per_vertex`` ``mean_i |r_i(k)|^2 / 3`` for each vertex ``k`` (an
    ``(n_p,)`` array: a new shape's residual is larger where the population
    varies most). Computed in the model's coefficient space
    (``model.scores_``), where the training shapes lie exactly. 0 without
    scores or with fewer than 3 shapes.
    """
    S = getattr(model, "scores_", None)
    n_p = len(model.mean_)
    if S is None or len(S) < 3:
        return np.zeros(n_p) if per_vertex else 0.0
    S = np.asarray(S, dtype=np.float64)
    res = np.zeros((len(S), S.shape[1]))
    for i in range(len(S)):
        others = np.delete(S, i, axis=0)
        c = others.mean(axis=0)
        Q, sv, Wt = np.linalg.svd(others - c, full_matrices=False)
        W = Wt[sv > tol.zero_mode * max(float(sv.max(initial=0.0)), 1e-300)]
        d = S[i] - c
        res[i] = d - W.T @ (W @ d)
    if not per_vertex:
        return max(float(np.mean(np.sum(res ** 2, axis=1))), 0.0) / (3.0 * n_p)
    modes = np.asarray(model.modes_, dtype=np.float64)[: S.shape[1]]
    r_v = np.einsum("im,mpd->ipd", res, modes)  # (n_s, n_p, 3)
    return np.mean(np.sum(r_v ** 2, axis=2), axis=0) / 3.0


def completion_residual_covariance(model, observed, normals, sigma2, *, pose_prior,
                                   with_scale=False, n_modes=None):
    """Per-vertex covariance ``(n_p, 3, 3)`` of the error of a completion from the
    ``observed`` vertices, estimated by leave-one-out over the training shapes.

    For each training shape ``j``: the model of the others (in the model's
    coefficient space, ``model.scores_``) is fitted as :func:`fit_partial`
    fits a crop: the normal components (``normals``, ``(n_p, 3)``, model
    frame) of shape ``j``'s observed vertices, noise ``sigma2`` (model units),
    prior ``N(0, 1)`` on the coefficients and ``pose_prior`` (the inverse
    variances of a linearized rotation and translation, and scale with
    ``with_scale``) on the pose. Its error ``e_j = x_j - x_hat_j`` is what no
    model of that population predicts from that part: the part of a new
    shape off the model's span, and the variations the model's few shapes tie
    to the observed part by chance (with 5 shapes, a bone's length to its
    foot). Returns ``mean_j e_j(k) e_j(k)^T`` per vertex, times
    ``(t_{n_s, 0.975} / z_0.975)^2``: a variance estimated from ``n_s``
    residuals, widened so that 2 of its sd cover what the Student t
    predictive with ``n_s`` degrees of freedom covers (1.72x the variance
    for 5 shapes, 1.09x for 30). Zeros without scores or with fewer than 3
    shapes.
    """
    S = getattr(model, "scores_", None)
    n_p = len(model.mean_)
    out = np.zeros((n_p, 3, 3))
    if S is None or len(S) < 3:
        return out
    S = np.asarray(S, dtype=np.float64)
    k = S.shape[1] if n_modes is None else min(int(n_modes), S.shape[1])
    S = S[:, :k]
    modes = np.asarray(model.modes_, dtype=np.float64)[:k].reshape(k, -1)  # (k, 3 n_p)
    obs = np.asarray(observed, dtype=bool)
    if not obs.any():
        return out
    N = np.asarray(normals, dtype=np.float64)
    X = np.asarray(model.mean_, dtype=np.float64)
    c0 = X[obs].mean(axis=0)
    G = _pose_basis(X, c0, with_scale)  # (n_p, 3, q)
    Gn = np.einsum("kdq,kd->kq", G[obs], N[obs])
    for j in range(len(S)):
        others = np.delete(S, j, axis=0)
        c = others.mean(axis=0)
        _, sv, Wt = np.linalg.svd(others - c, full_matrices=False)
        live = sv > tol.zero_mode * max(float(sv.max(initial=0.0)), 1e-300)
        # the others' modes, times their sd, in vertex space
        Psi = ((Wt[live] * (sv[live] / math.sqrt(len(others) - 1))[:, None]) @ modes).reshape(
            -1, n_p, 3)
        d = ((S[j] - c) @ modes).reshape(n_p, 3)  # shape j about the others' mean
        An = np.einsum("mkd,kd->km", Psi[:, obs], N[obs])
        Bn = np.concatenate([An, Gn], axis=1)
        y = np.einsum("kd,kd->k", d[obs], N[obs])
        Lam = np.diag(np.concatenate([np.ones(len(Psi)), pose_prior])) + Bn.T @ Bn / sigma2
        sol = np.linalg.solve(Lam, Bn.T @ y / sigma2)
        pred = np.einsum("mkd,m->kd", Psi, sol[:len(Psi)]) + G @ sol[len(Psi):]
        e = d - pred
        out += np.einsum("kd,ke->kde", e, e)
    # a variance estimated from n_s residuals: the Gaussian of the same 95 % interval as
    # the Student t predictive with n_s degrees of freedom
    inflate = (stdtrit(len(S), 0.975) / ndtri(0.975)) ** 2
    return out * (inflate / len(S))


def _umeyama(S, T, w, with_scale):
    R, t = kabsch(S, T, w)
    if not with_scale:
        return R, t, 1.0
    wn = w / w.sum()
    cs, ct = wn @ S, wn @ T
    Sc, Tc = S - cs, T - ct
    s = float(np.sum(wn[:, None] * (Sc @ R.T) * Tc) / max(np.sum(wn * np.sum(Sc ** 2, axis=1)),
                                                           1e-300))
    s = float(np.clip(s, *SCALE_RANGE))
    return R, ct - s * (R @ cs), s


def _pose_basis(Y, c0, with_scale):
    """``(n, 3, 6|7)``: derivatives of ``Y`` under a rotation about ``c0``, a translation
    and (with scale) a log-scale about ``c0``."""
    G = [_skew_rows(Y - c0), np.broadcast_to(np.eye(3), (len(Y), 3, 3))]
    if with_scale:
        G.append((Y - c0)[:, :, None])
    return np.concatenate(G, axis=2)


def _pose_prior(prob):
    opts = prob.opts
    L = max(prob.length, 1e-300)
    return np.concatenate([np.full(3, opts.pose_prior_rotation ** -2),
                           np.full(3, (opts.pose_prior_translation * L) ** -2)]
                          + ([np.full(1, 0.25 ** -2)] if opts.scale else []))


def _run(prob, R, t, s, beta, n_iter, sigma2_fixed):
    """Alternate correspondence, pose (weighted Kabsch) and the joint Gaussian posterior
    of the coefficients and a pose increment (normal-only observations), from
    ``(R, t, s, beta)``."""
    opts = prob.opts
    m = prob.m
    sigma2 = sigma2_fixed
    prior = np.concatenate([np.full(m, 1.0 / prob.prior_inflation), _pose_prior(prob)])
    for _ in range(n_iter):
        X = prob.shape(beta)
        Pm, fid, bary, C, fn, ok = prob.match(X, R, t, s)
        if ok.sum() < 3:
            break
        r_n = np.einsum("jd,jd->j", Pm - C, fn) * s
        w = prob.weights(r_n, ok, sigma2_fixed)
        if w.sum() <= 0:
            break
        # pose: matched model points (model frame) onto the crop's points
        R2, t2, s2 = _umeyama(C, prob.P, w, opts.scale)
        Pm = ((prob.P - t2) @ R2) / s2
        r_n = np.einsum("jd,jd->j", Pm - C, fn) * s2
        if sigma2_fixed is None:
            sigma2 = max(float(np.sum(w * r_n ** 2) / w.sum()), prob.noise * s2 ** 2,
                         (opts.min_sigma * prob.length * s2) ** 2, (1e-6 * prob.length) ** 2)
        a = prob.a
        # the joint posterior: coefficients (absolute) and a pose increment about c0
        tri = prob.faces[fid]
        c0 = (w / w.sum()) @ C
        A = np.einsum("jc,jcmd->jdm", bary, prob.Phi[tri]) if m else np.zeros((len(C), 3, 0))
        mu = np.einsum("jc,jcd->jd", bary, prob.mean[tri])
        B = np.concatenate([A, _pose_basis(C, c0, opts.scale)], axis=2)
        Bn = np.einsum("jdq,jd->jq", B, fn)
        # the pose columns act on the current shape: the target is relative to it
        if opts.curved:
            mu = mu + (C - np.einsum("jc,jcd->jd", bary, X[tri]))
        res = np.einsum("jd,jd->j", Pm - mu, fn)
        k = a * s2 ** 2 / sigma2
        Lam = np.diag(prior) + k * (Bn.T * w) @ Bn
        sol = np.linalg.solve(Lam, k * (Bn.T * w) @ res)
        beta2 = sol[:m]
        om, tau = sol[m:m + 3], sol[m + 3:m + 6]
        ds = math.exp(float(np.clip(sol[m + 6], -0.5, 0.5))) if opts.scale else 1.0
        Rw = _rotation(om)
        R3 = R2 @ Rw
        t3 = t2 + s2 * (R2 @ (c0 + tau)) - s2 * ds * (R3 @ c0)
        s3 = float(np.clip(s2 * ds, *SCALE_RANGE))
        t3 = t3 + s2 * ds * (R3 @ c0) - s3 * (R3 @ c0)  # the clip keeps c0 in place
        change = (float(np.linalg.norm(beta2 - beta)) + float(np.linalg.norm(R3 - R))
                  + float(np.linalg.norm(t3 - t)) / max(prob.length, 1e-300) + abs(s3 - s))
        R, t, s, beta = R3, t3, s3, beta2
        if change < 1e-6:
            break
    return R, t, s, beta, sigma2


def _energy(prob, R, t, s, beta, sigma_ref2):
    """Posterior energy with the common noise scale ``sigma_ref2`` (module docstring)."""
    X = prob.shape(beta)
    Pm, fid, bary, C, fn, ok = prob.match(X, R, t, s)
    d2 = np.sum((Pm - C) ** 2, axis=1) * s ** 2
    cap = 9.0 * sigma_ref2
    rho = np.where(ok, np.minimum(d2, cap), cap)
    return float(prob.a * rho.sum() / sigma_ref2 + beta @ beta)


def _starts(prob):
    """Model -> crop placements (R, t): long axes matched both ways, shifted along and
    rotated about the axis; with a description of each."""
    opts = prob.opts
    mean = prob.mean
    a_area = vertex_areas(prob.target.V, prob.target.F)
    wc = a_area / a_area.sum()
    cc = wc @ prob.target.V
    Cc = (prob.target.V - cc) * np.sqrt(wc)[:, None]
    _, sv, Wc = np.linalg.svd(Cc, full_matrices=False)
    cm = mean.mean(axis=0)
    _, _, Wm = np.linalg.svd(mean - cm, full_matrices=False)
    if np.linalg.det(Wm) < 0:
        Wm[2] *= -1
    if np.linalg.det(Wc) < 0:
        Wc[2] *= -1
    pm = (mean - cm) @ Wm[0]
    pc = (prob.target.V - cc) @ Wc[0]
    crop_len = float(np.ptp(pc))
    lo, hi = float(pm.min()), float(pm.max())
    # the model's axis coordinate of the crop's middle, keeping the crop inside the model
    if crop_len >= hi - lo:
        centres = [0.5 * (lo + hi)]
    else:
        centres = np.linspace(lo + 0.5 * crop_len, hi - 0.5 * crop_len,
                              int(opts.n_positions)).tolist()
    crop_mid = cc + 0.5 * (pc.min() + pc.max()) * Wc[0]
    out = []
    for flip in (False, True):
        for k in range(int(opts.n_rotations)):
            ang = 2 * np.pi * k / int(opts.n_rotations)
            c, s_ = math.cos(ang), math.sin(ang)
            Rax = np.array([[1.0, 0, 0], [0, c, -s_], [0, s_, c]])  # about the first axis
            flip_m = np.diag([-1.0, 1.0, -1.0]) if flip else np.eye(3)  # long axis reversed
            R = Wc.T @ Rax @ flip_m @ Wm
            for z in centres:
                # the model point at axis coordinate z goes to the crop's middle; flipped, the
                # crop's middle is matched to the mirrored coordinate
                src = cm + z * Wm[0]
                t = crop_mid - R @ src
                out.append((R, t, {"flip": flip, "angle_deg": round(math.degrees(ang), 3),
                                   "axis_position": (z - lo) / max(hi - lo, 1e-300)}))
    return out, float(sv[0] / max(sv[1], 1e-300))


def _covariance(prob, R, t, s, beta, sigma2, res_cov):
    """Posterior covariance of the coefficients and a pose increment at ``(R, t, s, beta)``,
    and the per-vertex 3x3 covariances it gives (input frame), with the completion's
    residual covariance ``res_cov`` (model frame) and the noise added."""
    opts = prob.opts
    m = prob.m
    X = prob.shape(beta)
    Pm, fid, bary, C, fn, ok = prob.match(X, R, t, s)
    r_n = np.einsum("jd,jd->j", Pm - C, fn) * s
    w = prob.weights(r_n, ok, sigma2)
    c0 = (w / w.sum()) @ C if w.sum() > 0 else X.mean(axis=0)
    tri = prob.faces[fid]
    A = np.einsum("jc,jcmd->jdm", bary, prob.Phi[tri]) if m else np.zeros((len(C), 3, 0))
    Bn = np.einsum("jdq,jd->jq", np.concatenate([A, _pose_basis(C, c0, opts.scale)], axis=2),
                   fn)
    a = prob.a
    prior = np.concatenate([np.full(m, 1.0 / prob.prior_inflation), _pose_prior(prob)])
    Lam = np.diag(prior) + (a * s ** 2 / sigma2) * (Bn.T * w) @ Bn
    Cov = np.linalg.inv(0.5 * (Lam + Lam.T))
    Cov = 0.5 * (Cov + Cov.T)
    Bv = np.concatenate([prob.Phi.transpose(0, 2, 1), _pose_basis(X, c0, opts.scale)], axis=2)
    Sig = np.einsum("kdq,qr,ker->kde", Bv, Cov, Bv) + res_cov  # model frame
    Sig = s ** 2 * np.einsum("ij,kjl,ml->kim", R, Sig, R) + sigma2 * np.eye(3)
    rot_cov = Cov[m:m + 3, m:m + 3]
    tr_cov = Cov[m + 3:m + 6, m + 3:m + 6] * s ** 2
    pose_sd = {
        "translation": float(np.sqrt(max(np.linalg.eigvalsh(tr_cov).max(), 0.0))),
        "rotation_deg": float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(rot_cov).max(), 0.0)))),
    }
    return Sig, Cov[:m, :m], pose_sd, w, ok


@single_threaded_blas
def fit_partial(model, V, F, *, faces=None, sigma2=None, scale=False, n_starts=3,
                robust="tukey", rng=0, **options):
    """Fit a shape model to a cropped surface and complete it, with its uncertainty.

    See the module docstring for the method. ``V, F`` may be any open or
    closed surface (any number of boundary loops; not necessarily a tube).

    Parameters
    ----------
    model : ShapeModel
        A fitted model on the common triangulation (with ``faces_``, or pass
        ``faces``).
    V, F : (n, 3), (k, 3)
        The observed (cropped) surface, in any frame.
    faces : (n_f, 3) int, optional
        The common triangulation (default ``model.faces_``).
    sigma2 : float, optional
        Observation noise variance; default estimated from the residual.
    scale : bool, default=False
        Also fit a scale (recorded in :attr:`PartialFit.scale`).
    n_starts : int, default=3
        Starts refined fully.
    robust : {"tukey", "huber", "none"}, default="tukey"
    rng : int, default=0
        Seed of the crop's sample points.
    **options
        Further fields of :class:`PartialOptions`.

    Returns
    -------
    PartialFit
    """
    opts = PartialOptions(sigma2=sigma2, scale=bool(scale), n_starts=n_starts, robust=robust,
                          **options)
    faces = getattr(model, "faces_", None) if faces is None else faces
    if faces is None:
        raise TubecorrError("the model has no triangulation: pass faces= (the common "
                            "triangulation) or build it with ShapeModel(faces=...)")
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    n_t = len(model.mean_)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= n_t:
        raise TubecorrError(f"faces must be an (n_f, 3) triangulation of the model's {n_t} "
                            f"points; found shape {faces.shape}")
    V, F = check_partial_mesh(V, F)
    prob = _Problem(model, faces, V, F, opts, rng)
    mean_area = float(face_areas(prob.mean, faces).sum())
    crop_area = float(face_areas(V, F).sum())
    if crop_area < 1e-4 * mean_area:
        raise InvalidGeometryError(
            f"partial mesh: its area ({crop_area:.3g}) is below 0.01 % of the model's mean "
            f"surface ({mean_area:.3g}); it is too small to fit (check the units)")
    m = prob.m
    starts, elong = _starts(prob)
    short = []
    sig_fixed = opts.sigma2
    for R0, t0, info in starts:
        R, t, s, beta, s2 = _run(prob, R0, t0, 1.0, np.zeros(m), opts.n_iter_short, sig_fixed)
        short.append((R, t, s, beta, s2, info))
    # rank the short fits with one noise scale: the given one, else the median estimate
    ref = sig_fixed if sig_fixed else float(np.median([c[4] for c in short]))
    e_short = [_energy(prob, c[0], c[1], c[2], c[3], ref) for c in short]
    for c, e in zip(short, e_short, strict=True):
        c[5]["short_energy"] = e
    # the best starts, and the best of each end choice: both ends are refined before the
    # energy decides between them
    order = list(np.argsort(e_short)[: int(opts.n_starts)])
    for flip in (False, True):
        own = [j for j in np.argsort(e_short) if short[j][5]["flip"] == flip]
        if own and own[0] not in order:
            order.append(own[0])
    refined = []
    for i in order:
        R, t, s, beta, s2, info = short[i]
        R, t, s, beta, s2 = _run(prob, R, t, s, beta, opts.n_iter, sig_fixed)
        refined.append((R, t, s, beta, s2, info))
    ref = sig_fixed if sig_fixed else min(c[4] for c in refined)
    energies = [_energy(prob, c[0], c[1], c[2], c[3], ref) for c in refined]
    best = int(np.argmin(energies))
    R, t, s, beta, s2, info = refined[best]
    sigma2_used = sig_fixed if sig_fixed else s2
    pose = to_matrix(s * R, t)
    X = prob.shape(beta)
    Y = apply(pose, X)
    nrm = _vertex_normals(Y, faces)
    # observed vertices: within reach of the crop (a few sigma or one model edge)
    e_len = float(np.median(igl.edge_lengths(Y, faces)))
    reach = max(3.0 * math.sqrt(sigma2_used), e_len)
    sq_v, C_v = closest_on(prob.target, Y)
    _, fid_v, _ = prob.target.tree.squared_distance(prob.target.V, prob.target.F, Y)
    fnc = _face_normals(prob.target.V, prob.target.F)[fid_v]
    observed = (np.sqrt(sq_v) <= reach) & (np.einsum("kd,kd->k", nrm, fnc) >= prob.cos_max)
    # where the crop's rim lies on the model is only known up to the slide of the fit:
    # the residual is estimated from the vertices well inside the crop
    rim = np.unique(prob.target.F[_boundary_edge_mask(prob.target.F)[:, [1, 2, 0]]
                                  | _boundary_edge_mask(prob.target.F)[:, [2, 0, 1]]])
    inside = observed.copy()
    if len(rim) and opts.rim_margin > 0:
        d_rim, _ = cKDTree(prob.target.V[rim]).query(C_v)
        inside &= d_rim > opts.rim_margin * prob.length * s
    res_cov = completion_residual_covariance(
        model, inside, _vertex_normals(X, faces), sigma2_used / s ** 2,
        pose_prior=_pose_prior(prob), with_scale=opts.scale, n_modes=m)
    Sig, beta_cov, pose_sd, w, ok = _covariance(prob, R, t, s, beta, sigma2_used, res_cov)
    # placements of about the same energy: their spread joins the uncertainty (the
    # moments of the mixture of the refined fits, weighted exp(-dE / 2))
    p_mix = np.exp(-0.5 * (np.asarray(energies) - energies[best]))
    p_mix /= p_mix.sum()
    for j, c in enumerate(refined):
        if j != best and p_mix[j] > 1e-6:
            D = apply(to_matrix(c[2] * c[0], c[1]), prob.shape(c[3])) - Y
            Sig = Sig + p_mix[j] * np.einsum("kd,ke->kde", D, D)
    sd = np.sqrt(np.trace(Sig, axis1=1, axis2=2) / 3.0)
    sd_n = np.sqrt(np.maximum(np.einsum("kd,kde,ke->k", nrm, Sig, nrm), 0.0))
    # residual: the crop's points to the completed surface
    sqd, _, _ = igl.point_mesh_squared_distance(prob.P, Y, faces)
    dist = np.sqrt(sqd)
    # coefficients
    sd_modes = prob.sd_all
    b = np.zeros(len(sd_modes))
    b[:m] = beta * sd_modes[:m]
    z = np.zeros(len(sd_modes))
    z[:m] = beta
    vr = np.ones(len(sd_modes))
    vr[:m] = np.diag(beta_cov) if m else vr[:m]
    lam = sd_modes ** 2
    svr = float(np.sum(lam * vr) / lam.sum()) if lam.sum() > 0 else 1.0
    # the other refined starts: energy gap and how far their completion is
    ref_rows = []
    ambiguous = []
    for j, c in enumerate(refined):
        Yj = apply(to_matrix(c[2] * c[0], c[1]), prob.shape(c[3]))
        d = float(np.sqrt(np.mean(np.sum((Yj - Y) ** 2, axis=1))))
        ref_rows.append({**{k: v for k, v in c[5].items()}, "energy": energies[j],
                         "rms_to_kept": d, "kept": j == best})
        if j != best and energies[j] - energies[best] < opts.ambiguity_energy and d > max(
                5 * math.sqrt(sigma2_used), 0.05 * prob.length * s):
            ambiguous.append((energies[j] - energies[best], d))
    warnings = []
    if ambiguous:
        de, d = min(ambiguous)
        warnings.append(
            f"the pose is not determined by the crop: another placement of the model fits "
            f"about as well (energy {de:+.3g}, its completion {d:.3g} away on average); "
            f"the completion may be shifted, turned or flipped")
    if pose_sd["translation"] > POSE_SD_LENGTH * prob.length * s or \
            pose_sd["rotation_deg"] > POSE_SD_DEG:
        warnings.append(
            f"the crop does not fix the pose: its posterior sd is {pose_sd['translation']:.3g} "
            f"(translation) and {pose_sd['rotation_deg']:.3g} deg (rotation); the crop may "
            f"slide along or turn about its axis (e.g. a straight piece of shaft)")
    if m and svr > opts.max_variance_ratio:
        warnings.append(
            f"the crop barely determines the shape: the coefficients keep {100 * svr:.0f} % "
            f"of the model's prior variance; the completion is close to the mean shape and "
            f"its sd shows it")
    for wmsg in warnings:
        log.warning(wmsg)
    return PartialFit(
        points=Y, faces=faces, coefficients=b, coefficients_sd=z, pose=pose, scale=float(s),
        sd=sd, sd_normal=sd_n, covariance=Sig, observed=observed,
        residual_rms=float(np.sqrt(np.mean(sqd))), residual_p95=float(np.percentile(dist, 95)),
        inlier_fraction=float(np.mean(w > 0)), sigma2=float(sigma2_used),
        sigma2_estimated=sig_fixed is None, variance_ratio=vr, shape_variance_ratio=svr,
        pose_sd=pose_sd, energy=float(energies[best]),
        residual_covariance=s ** 2 * np.einsum("ij,kjl,ml->kim", R, res_cov, R),
        starts=[c[5] for c in short], refined=ref_rows, warnings=warnings)


#: files :func:`write_partial` writes into its folder
PARTIAL_FILES = ("completed.vtp", "completed.ply", "partial.json", "partial.png")


def write_partial(fit, out_dir, V, F, *, units=None, title=None):
    """Write a :class:`PartialFit` into ``out_dir`` (each file atomically).

    - ``completed.vtp``: the completed shape with point data ``posterior_sd``,
      ``posterior_sd_normal``, ``observed`` (0/1);
    - ``completed.ply``: the same; ``quality`` is ``posterior_sd`` (MeshLab's
      per-vertex quality), the other arrays as extra vertex properties;
    - ``partial.json``: :meth:`PartialFit.summary` with the units;
    - ``partial.png``: the crop and the completion coloured by ``posterior_sd``.

    Returns the paths written.
    """
    from pathlib import Path

    from igl_tubecorr._io import write_json
    from igl_tubecorr.mesh import write_mesh

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    obs = fit.observed.astype(np.float64)
    scal = {"posterior_sd": fit.sd, "posterior_sd_normal": fit.sd_normal, "observed": obs}
    write_mesh(out / "completed.vtp", fit.points, fit.faces, vertex_scalars=scal)
    write_mesh(out / "completed.ply", fit.points, fit.faces,
               vertex_scalars={"quality": fit.sd, **scal})
    write_json(out / "partial.json", {**fit.summary(), "units": units or "mesh units"})
    plot_partial(fit, V, F, out / "partial.png", units=units, title=title)
    return [out / n for n in PARTIAL_FILES]


def plot_partial(fit, V, F, path, *, units=None, title=None, dpi=100):
    """One page: the observed crop over the completed shape (grey), and the completion
    coloured by its posterior sd, in two views along the completion's long axis."""
    from matplotlib.colors import Normalize

    from igl_tubecorr.evaluation.plots import (
        VIEWS,
        _save,
        _scale_bar,
        draw_projected,
        pyplot,
        unit_label,
    )

    plt = pyplot()
    c, E, _ = principal_frame(fit.points)
    Rf = E.T
    W = (fit.points - c) @ Rf.T
    Wc = (np.asarray(V, dtype=np.float64) - c) @ Rf.T
    fig, axes = plt.subplots(2, 2, figsize=(11, 4.6))
    cmap = plt.get_cmap("viridis")
    norm = Normalize(vmin=0.0, vmax=max(float(np.percentile(fit.sd, 99)), 1e-12))
    grey = plt.get_cmap("Greys")
    for col, (view, axes_ix) in enumerate(VIEWS):
        ax = axes[0, col]
        draw_projected(ax, W, fit.faces, np.full(len(W), 0.25), Normalize(0, 1), grey,
                        axes_ix)
        draw_projected(ax, Wc, np.asarray(F), np.full(len(Wc), 0.8),
                        Normalize(0, 1), plt.get_cmap("Oranges"), axes_ix)
        ax.set_title(f"observed crop (orange) on the completion, {view}", fontsize=9)
        ax = axes[1, col]
        draw_projected(ax, W, fit.faces, fit.sd, norm, cmap, axes_ix)
        ax.set_title(f"completion coloured by posterior sd, {view}", fontsize=9)
    allw = np.concatenate([W, Wc])
    for ax, (_, (h, v, _)) in zip(axes.ravel(), VIEWS * 2, strict=True):
        lo, hi = allw.min(axis=0), allw.max(axis=0)
        span = float(max(hi[h] - lo[h], hi[v] - lo[v]))
        ax.set_xlim(lo[h] - 0.05 * span, hi[h] + 0.05 * span)
        ax.set_ylim(lo[v] - 0.08 * span, hi[v] + 0.05 * span)
        ax.set_aspect("equal")
        ax.axis("off")
        _scale_bar(ax, lo[h] - 0.05 * span, lo[v] - 0.05 * span, span, units)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=axes[1].tolist(), shrink=0.8,
                 label=f"posterior sd [{unit_label(units)}]")
    head = title or "partial fit"
    s = fit.summary()
    lines = [f"{head}: residual RMS {fit.residual_rms:.3g}, p95 {fit.residual_p95:.3g} "
             f"{unit_label(units)}; observed {100 * s['observed_fraction']:.0f} % of the model"]
    lines += [f"warning: {w}" for w in fit.warnings]
    fig.suptitle("\n".join(lines), fontsize=8, ha="left", x=0.02)
    return _save(fig, path, dpi)
