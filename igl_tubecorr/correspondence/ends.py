"""Which end of every shape is the start, and its start pose, from the whole shape.

The rigid stage (§5) corresponds the two ends of every shape by the
parametrization and the principal axes of the *punctured* (or open) tube.
When the two ends of a shape differ only a little (long bones: a slightly
larger head bulb), that choice is close to a coin toss per shape, and a
shape-wide variation (a taper) or the removed caps mislead it. Here the
choice is made on the whole surface, before puncturing:

1. every surface is sampled (``n_samples`` area-uniform points, fixed seed),
   with its area centroid and principal axes; its two *tips* are the
   geodesic tips where :func:`igl_tubecorr.mesh.puncture` cuts (a closed
   surface) or the centroids of its two boundary loops (an open tube);
2. alignment = ICP on the *symmetric* closest-point distance (point to
   plane, libigl AABB trees), as a similarity (uniform scale free, so a long
   and a short bone overlap at both ends, where the end features are),
   started from the four proper principal-axes candidates of §5.1 (det +1);
   an alignment's *end choice* is which tip lands at which tip of the target;
3. the end labels of the population: every shape is aligned to up to
   ``max_anchors`` anchors (the reference, the shape whose principal extents
   are nearest the median, and others spread over the list); the residual
   difference between the two end choices of each pair is a vote, and the
   labels maximizing the agreement are the signs of the votes' leading
   eigenvector (synchronization over ``Z_2``). Aligning every shape greedily
   to one reference instead splits a population with a taper into two
   self-consistent halves;
4. the poses, with those ends, are refined against the population mean
   (``rounds``): the reference's triangulation with every vertex moved to the
   average of its closest points on the aligned shapes;
5. polish: both end choices of every shape are refined against the last
   mean by the same ICP on the midpoint quadrature of both surfaces (face
   centroids weighted by area, normals interpolated from the vertices), whose
   result does not depend on the triangulation the way random samples and
   face normals make it; the ambiguity residuals (7.) are taken from it. On
   nearly axisymmetric shapes the angle about the long axis is still noise
   (the objective's curvature about it is 1e-4 of its mean on the bone
   phantoms); there the second principal axis of the whole surface sets it,
   or for an axisymmetric shape the file frame (:func:`_settle_about_axis`;
   a remeshed twin's angle: 0.2 to 3.6 degrees off before, within 0.1 after);
6. cut points (closed shapes): each shape's cap centres are carried into the
   common frame and averaged per common end; carried back, they are where the
   pipeline punctures every closed shape (``puncture_at``: along geodesic
   circles, so that corresponding cuts are the same curves on two meshes of
   one surface), with a common cap length (:func:`_cut_points`);
7. ambiguity: in the last round both end choices of every shape are aligned
   to the mean; ``residuals = (r_chosen, r_swapped)``, over the whole surfaces
   or, for a population of closed shapes, over their two end regions only
   (``end_fraction``: the shaft between the ends varies over the population,
   a taper, and would decide the whole surfaces' residuals; the same scores
   give the synchronization's votes). If
   ``r_swapped - r_chosen <= margin`` the two ends cannot be told apart and the
   shape is *ambiguous*: a warning, and the rigid stage decides its end.

8. probe: a population of at least :data:`PROBE_FROM` open tubes is first
   decided on :data:`PROBE_SHAPES` of them (:func:`_probe`); if most of those
   are ambiguous, the population is end-symmetric, the pipeline will leave
   every end to the rigid stage, and the other shapes are not aligned.

The noise margin is relative to the mesh size: ``margin = AMBIGUITY_MARGIN``
(0.5 %) of the shape's median edge length. On exactly end-symmetric bones
(of 900 to 3000 vertices) the two residuals differ by at most 0.15 % of an
edge length (triangulation, sampling and ICP noise, measured); on the
default bone phantoms (bulbs 20 % apart) by 3 to 10 margins.

The user can decide instead: ``start_direction`` (a vector in every file's
frame; the start tip of a shape is the one farther along it) or
``start_points`` (one point per shape near its start end; the nearer tip is
the start). The poses are then aligned with the given end choices, so the
rigid stage starts from them.

:func:`choose_ends` is the end stage of the pipeline
(:mod:`~igl_tubecorr.correspondence.pipeline`), on the whole surfaces it
has read; :func:`cut_of` gives the cut of every closed shape in
correspondence, which the pipeline makes; :func:`orient_population` then
turns every decided shape's parametrization so that its start loop
(``u1 = 0``) is at the chosen start end, and records the choices for
``correspondence.json`` (``ends``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import igl
import numpy as np

from igl_tubecorr._geometry import (
    SampledSurface,
    axial_stiffness,
    icp,
    median_edge,
    principal_frame,
    rodrigues,
    sample_weights,
    stable_frame,
    symmetric_rms,
)
from igl_tubecorr.correspondence.surfaces import fit_surfaces
from igl_tubecorr.correspondence.transforms import PROPER_SIGNS, ParamShape, swap_ends
from igl_tubecorr.correspondence.user_ends import parse_start_direction, start_points_for
from igl_tubecorr.errors import OptionError
from igl_tubecorr.mesh import boundary_loops
from igl_tubecorr.mesh.puncturing import cap_centres

log = logging.getLogger(__name__)

__all__ = [
    "AMBIGUITY_MARGIN",
    "CLOSED_END_FRACTION",
    "EndChoice",
    "choose_ends",
    "cut_of",
    "orient_population",
    "shape_tips",
]

#: objective curvature about the long axis (over its mean) below which that angle is flat
AXIAL_FLAT = 1e-3

#: Gauss-Newton steps of the final polish of every pose (midpoint quadrature), at most
POLISH_ITERS = 10
#: the polish stops when a step turns by less than this (radians; and moves and scales
#: by less than this relative to the target's size): 2e-5 of a 100 mm bone is 2 um
POLISH_STEP = 2e-5
#: samples of the polish's quadratures at most (finer meshes are lumped into cells,
#: :meth:`~igl_tubecorr._geometry.SampledSurface.quadrature`)
QUADRATURE_POINTS = 3000
#: faces of the population mean at most (a finer reference is decimated for it)
MEAN_FACES = 4000
#: samples per shape of the pairwise alignments of the synchronization (they only need
#: the sign of each pair's preference)
SYNC_SAMPLES = 200

#: ambiguity margin, as a fraction of a shape's median edge length
AMBIGUITY_MARGIN = 0.005

#: shapes of the probe of a large population of open tubes (:func:`_probe`), and the
#: population size from which it is probed first (the probe costs at most a quarter of
#: the stage when the population turns out to have distinct ends)
PROBE_SHAPES = 8
PROBE_FROM = 4 * PROBE_SHAPES

#: the end regions that score the end choices of a population of closed shapes: this
#: fraction of the tip-to-tip length at each end (:func:`choose_ends`'s ``end_fraction``)
CLOSED_END_FRACTION = 0.15

#: how each end was chosen (recorded in correspondence.json)
METHODS = ("whole-shape", "ambiguous-default", "start-direction", "start-points")


@dataclass
class EndChoice:
    """The start end of one shape and its start pose.

    Attributes
    ----------
    name : str
    tips : (2, 3) the shape's two tips in its file frame
    start : int, 0 or 1: which tip is the start end (``u1 = 0``)
    method : one of :data:`METHODS`
    residuals : (2,) RMS symmetric closest-point distance to the mean after the
        best alignment with the population's end choice and with the ends swapped
        (``inf`` when no candidate converged to that end choice)
    margin : float, the ambiguity margin used (input units)
    R, t : the pose ``x -> R x + t`` from the file frame into the common frame
    cut_points : (2, 3) or None; a closed shape's puncture centres (ordered
        like ``tips``) in correspondence with the other shapes' (file frame)
    cut_length : float or None; the length that ``cap_fraction`` scales to
        the cap radius (:func:`_cut_points`)
    """

    name: str
    tips: np.ndarray
    start: int
    method: str
    residuals: np.ndarray
    margin: float
    R: np.ndarray
    t: np.ndarray
    cut_points: np.ndarray = None
    cut_length: float = None

    @property
    def ambiguous(self):
        return self.method == "ambiguous-default"

    @property
    def start_tip(self):
        return self.tips[self.start]

    def flipped(self):
        """The same choice with the other tip as start (the global gauge): the same
        pairing of ends with the population's, so the same ``residuals`` (with the
        population's end choice, then swapped)."""
        return EndChoice(self.name, self.tips, 1 - self.start, self.method,
                         self.residuals.copy(), self.margin, self.R, self.t,
                         self.cut_points, self.cut_length)

    def to_dict(self):
        def f(x):
            x = float(x)
            return x if np.isfinite(x) else None

        return {
            "start_tip": [float(v) for v in self.tips[self.start]],
            "end_tip": [float(v) for v in self.tips[1 - self.start]],
            "method": self.method,
            "ambiguous": self.ambiguous,
            "residual_start": f(self.residuals[0]),
            "residual_swapped": f(self.residuals[1]),
            "margin": float(self.margin),
        }


# ------------------------------------------------------------ geometry
def shape_tips(V, F):
    """The two tips of a shape, ``(2, 3)``.

    A closed surface: the cap centres of :func:`igl_tubecorr.mesh.puncture`
    (the geodesic tips moved to the poles of their ends,
    :func:`igl_tubecorr.mesh.puncturing.cap_centres`). An open tube: the
    centroids of its two boundary loops (longest two, if there are more).
    """
    return _tips_and_length(V, F)[0]


def _tips_and_length(V, F):
    """``(tips (2, 3), length)``: a closed surface's cap centres (where
    :func:`~igl_tubecorr.mesh.puncture` cuts: the geodesic tips moved to the
    poles of their ends) and their edge-path distance; an open tube's loop
    centroids and None."""
    loops = boundary_loops(V, F)
    if len(loops) == 0:
        c, length = cap_centres(V, F)
        return np.asarray(V, dtype=np.float64)[c].copy(), length
    loops = sorted(loops, key=len, reverse=True)[:2]
    if len(loops) < 2:
        raise OptionError(
            "choosing the ends needs a closed surface or a tube with two boundary loops; "
            "found one boundary loop")
    return np.stack([V[lp].mean(axis=0) for lp in loops]).astype(np.float64), None



def _about_axis(E_src, E_tgt, R, axis, signed=False):
    """The rotation about ``axis`` (radians) that turns the shape's second principal
    axis (``R E_src[:, 1]``, common frame) onto the target's (the nearer of its two
    signs, unless ``signed``: both second axes come from the file frame, whose sign
    is not arbitrary), or None when either is along the axis. The frames are
    :func:`~igl_tubecorr._geometry.stable_frame`'s: for a nearly axisymmetric shape
    its second axis comes from the file frame."""
    a = axis / np.linalg.norm(axis)
    u = R @ E_src[:, 1]
    v = E_tgt[:, 1]
    u = u - (u @ a) * a
    v = v - (v @ a) * a
    if np.linalg.norm(u) < 0.5 or np.linalg.norm(v) < 0.5:
        return None  # the second axis is not across the long one
    ang = np.arctan2(np.cross(u, v) @ a, u @ v)
    if signed:
        return float(ang)
    # the principal axes' signs are arbitrary: the nearer of ang and ang -+ pi
    return float((ang + np.pi / 2) % np.pi - np.pi / 2)


def _candidates(src, tgt):
    """The four proper principal-axes poses of ``src`` onto ``tgt`` (§5.1)."""
    out = []
    sc = np.sqrt(tgt.area / src.area)
    for s in PROPER_SIGNS:
        R = tgt.E @ np.diag(s) @ src.E.T
        out.append((R, tgt.c - sc * R @ src.c, sc))
    return out


def _end_choice(tips_i, R, t, sc, tips_t):
    """0 if tip 0 of the shape lands nearer the target's tip 0 than tip 1 does, else 1."""
    m = sc * tips_i @ R.T + t
    keep = np.sum((m - tips_t) ** 2)
    swap = np.sum((m[::-1] - tips_t) ** 2)
    return 0 if keep <= swap else 1


def _flips(src, R, t, sc):
    """The pose ``(R, t, s)`` and the two poses turned 180 degrees about ``src``'s
    minor principal axes through its centroid (the other end choice)."""
    out = [(R, t, sc)]
    for k in (1, 2):
        a = src.E[:, k]
        H = 2 * np.outer(a, a) - np.eye(3)  # half turn about a
        out.append((R @ H, sc * R @ (src.c - H @ src.c) + t, sc))
    return out


def _end_masks(P, tips, fraction):
    """Samples within ``fraction`` of the tip-to-tip length of either tip (along the tip axis)."""
    a = tips[1] - tips[0]
    s = (P - tips[0]) @ a / max(float(a @ a), 1e-300)
    return (s < fraction) | (s > 1 - fraction)


def _end_rms(src, tips_i, tgt, tips_t, R, t, sc, fraction):
    """RMS symmetric closest-point distance over the two end regions only (the samples'
    weights, if any: a quadrature's areas)."""
    X = sc * src.P @ R.T + t
    d1, _, _ = tgt.closest(X)
    Y = (tgt.P - t) @ R / sc
    d2, _, _ = src.closest(Y)
    m1, m2 = _end_masks(src.P, tips_i, fraction), _end_masks(tgt.P, tips_t, fraction)
    w1, w2 = sample_weights(src), sample_weights(tgt)
    return float(np.sqrt(0.5 * (np.average(d1[m1], weights=w1[m1])
                                + np.average(d2[m2], weights=w2[m2]))))


def _align(src, tips_i, tgt, tips_t, starts, required=None, end_fraction=None):
    """Best pose of ``src`` onto ``tgt`` per end choice: ``{e: (score, R, t, s)}``.

    The pose of each end choice is the ICP result with the least residual
    over the whole surfaces; its score is that residual, or with
    ``end_fraction`` the residual over the two end regions only.
    """
    best = {}
    for R0, t0, s0 in starts:
        R, t, sc, rms = icp(src, tgt, R0, t0, s0)
        e = _end_choice(tips_i, R, t, sc, tips_t)
        if required is not None and e != required:
            continue
        if e not in best or rms < best[e][0]:
            best[e] = (rms, R, t, sc)
    if end_fraction:
        best = {e: (_end_rms(src, tips_i, tgt, tips_t, R, t, sc, end_fraction), R, t, sc)
                for e, (_, R, t, sc) in best.items()}
    return best


def _mean_base(ref):
    """The triangulation of the population mean: the reference's, decimated to
    :data:`MEAN_FACES` faces if finer, with the reference's samples carried onto it
    (barycentric coordinates of their closest points, ``bary_P``)."""
    base = ref
    if len(ref.F) > MEAN_FACES:
        U, G, _, _ = igl.decimate(np.asfortranarray(ref.V),
                                  np.asfortranarray(ref.F, dtype=np.int32), MEAN_FACES)
        base = object.__new__(SampledSurface)
        base.V = np.ascontiguousarray(U, dtype=np.float64)
        base.F = np.ascontiguousarray(G, dtype=np.int64)
        base.edge = ref.edge
        base.tree = igl.AABB()
        base.tree.init(base.V, base.F)
    _, fi, C = base.tree.squared_distance(base.V, base.F, ref.P)
    bc = igl.barycentric_coordinates(
        np.ascontiguousarray(ref.P if base is ref else C),
        *(np.ascontiguousarray(base.V[base.F[fi, k]]) for k in range(3)))

    def bary_P(Vm):
        return np.einsum("ik,ikj->ij", bc, Vm[base.F[fi]])

    base.bary_P = bary_P
    base.Vc = base.V
    return base


def _mean_surface(ref, surfaces, poses):
    """The reference's triangulation with each vertex at the mean of its closest
    points on the aligned shapes (common frame)."""
    acc = np.zeros_like(ref.V)
    for s, (R, t, sc) in zip(surfaces, poses, strict=True):
        Y = (ref.Vc - t) @ R / sc      # mean vertices in the shape's frame
        _, _, C = s.closest(Y)
        acc += sc * C @ R.T + t
    M = object.__new__(SampledSurface)
    M.V = np.ascontiguousarray(acc / len(surfaces))
    M.F = ref.F
    a, b, c = M.V[M.F[:, 0]], M.V[M.F[:, 1]], M.V[M.F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    # samples: the reference's barycentric samples carried to the mean
    M.P = ref.bary_P(M.V)
    M.w, M.Pn, M.vn = None, None, None
    M.c, E, M.ext = principal_frame((a + b + c) / 3, area)
    M.E, M.edge, M.area = stable_frame(E, M.ext), ref.edge, area.sum()
    M.file_frame = M.E is not E
    nm = np.cross(b - a, c - a)
    M.normals = nm / np.maximum(np.linalg.norm(nm, axis=1), 1e-300)[:, None]
    M.tree = igl.AABB()
    M.tree.init(M.V, M.F)
    M.Vc = M.V
    M.bary_P = ref.bary_P
    return M


def _user_starts(names, tips, start_direction, start_points):
    """Start tip per shape from the user's direction or points, or None."""
    if start_direction is not None and start_points is not None:
        raise OptionError("give a start direction or start points, not both")
    if start_direction is not None:
        d = parse_start_direction(start_direction)
        starts, bad = [], []
        for n, T in zip(names, tips, strict=True):
            proj = T @ d
            if abs(proj[0] - proj[1]) < 0.05 * np.linalg.norm(T[0] - T[1]):
                bad.append(n)
            starts.append(int(np.argmax(proj)))
        if bad:
            raise OptionError(
                f"start direction {np.round(d, 3).tolist()}: the two ends of {len(bad)} "
                f"shape(s) {bad[:5]} are (nearly) level along it (their tip-to-tip axis is "
                f"within 3 degrees of perpendicular to it); give the shapes' common long "
                f"direction, or one point per shape with start points")
        return starts, "start-direction"
    if start_points is not None:
        pts = start_points_for(names, start_points)
        starts = []
        for n, T, p in zip(names, tips, pts, strict=True):
            d = np.linalg.norm(T - p, axis=1)
            if abs(d[0] - d[1]) < 0.05 * np.linalg.norm(T[0] - T[1]):
                raise OptionError(
                    f"start point of {n} ({np.round(p, 3).tolist()}) is about as far from both "
                    f"ends ({d[0]:.4g} and {d[1]:.4g}); give a point near the start end")
            starts.append(int(np.argmin(d)))
        return starts, "start-points"
    return None, None


def choose_ends(meshes, *, names=None, start_direction=None, start_points=None,
                n_samples=1000, rounds=2, margin=AMBIGUITY_MARGIN, reference=None, seed=0,
                end_fraction="auto", max_anchors=6):
    """Start end and start pose of every shape from the whole surface.

    Parameters
    ----------
    meshes : list of (V, F)
        Closed surfaces (before puncturing) or open tubes, oriented, in their
        file frames.
    names : list of str, optional
    start_direction : (3,) or "X,Y,Z", optional
        The start tip of every shape is the one farther along it.
    start_points : path or mapping name -> (3,), optional
        One point near the start end of every shape (CSV ``name,x,y,z``).
    n_samples : int, default=1000
        Surface samples per shape for the alignment.
    rounds : int, default=2
        Refinements against the population mean after the labels.
    margin : float, default=AMBIGUITY_MARGIN
        Ambiguity margin as a fraction of each shape's median edge length.
    reference : int, optional
        Reference shape (default: principal extents nearest the median).
    seed : int
        Seed of the surface samples (the result is deterministic).
    end_fraction : float, None or "auto"
        Score the end choices by the residual over the two end regions only
        (this fraction of the tip-to-tip length at each end); None: over the
        whole surface. ``"auto"`` (the default): :data:`CLOSED_END_FRACTION`
        when every shape is closed, else the whole surface. A closed shape's
        ends are anatomical ends (a long bone's head and condyles), while the
        shaft between them varies over the population as a whole (a taper), which
        a similarity cannot absorb and which then decides the whole surface's
        residual: a bone phantom with a taper of -0.11 (sd 0.05) fitted the
        mean 1 % better with its ends swapped, and its end regions 16 % worse.
        The ends of an open tube are where its segmentation stops; what tells
        them apart is along it (the disks' flange), so there the whole surface
        scores.
    max_anchors : int, default=6
        Anchors of the synchronization (cost ``n x max_anchors`` alignments).

    Returns
    -------
    list of EndChoice
        Before any global gauge: for the whole-shape choice the start tips
        correspond to the reference's tip 0. The pipeline may flip every
        whole-shape choice together (:func:`majority_gauge`).
    """
    n = len(meshes)
    names = [f"shape_{i:03d}" for i in range(n)] if names is None else list(names)
    if n < 1:
        raise OptionError("choose_ends needs at least one shape")
    tl = [_tips_and_length(V, F) for V, F in meshes]
    tips = [t for t, _ in tl]
    lengths = [ln for _, ln in tl]
    if isinstance(end_fraction, str):
        if end_fraction != "auto":
            raise OptionError(f"end_fraction must be a number, None or 'auto'; got "
                              f"{end_fraction!r}")
        end_fraction = (CLOSED_END_FRACTION if all(ln is not None for ln in lengths)
                        else None)
    starts, user_method = _user_starts(names, tips, start_direction, start_points)
    if starts is None and n >= PROBE_FROM and all(ln is None for ln in lengths):
        probed = _probe(meshes, names, tips, n_samples=n_samples, rounds=rounds,
                        margin=margin, seed=seed, end_fraction=end_fraction,
                        max_anchors=max_anchors)
        if probed is not None:
            return probed
    rng = np.random.default_rng(seed)
    surfs = [SampledSurface(V, F, n_samples, rng) for V, F in meshes]
    ext = np.array([s.ext for s in surfs])
    r = (int(np.argmin(np.linalg.norm(ext - np.median(ext, axis=0), axis=1)))
         if reference is None else int(reference))
    ref = surfs[r]
    base = _mean_base(ref)

    # the end labels: user-given, or a synchronization of pairwise alignments
    labels, sync = None, None
    if starts is None:
        labels, sync = _synchronize(surfs, tips, r, max_anchors=max_anchors,
                                    end_fraction=end_fraction)

    def required(i):
        """End choice of shape ``i`` relative to the reference (0: tip 0 <-> tip 0)."""
        if starts is not None:
            return 0 if starts[i] == starts[r] else 1
        return 0 if labels[i] == labels[r] else 1

    def pick(b, e, fallback):
        return b[e][1:] if e in b else fallback

    # round 0: every shape onto the reference, with its end choice
    poses = [None] * n
    poses[r] = (np.eye(3), np.zeros(3), 1.0)
    for i in range(n):
        if i == r:
            continue
        b = sync[(i, r)] if sync is not None and (i, r) in sync else _align(
            surfs[i], tips[i], ref, tips[r], _candidates(surfs[i], ref),
            end_fraction=end_fraction)
        poses[i] = pick(b, required(i), _candidates(surfs[i], ref)[0])
    # refinement against the population mean, the end choices kept
    tgt, tgt_tips = ref, tips[r]
    for rnd in range(int(rounds) + 1):
        tgt = _mean_surface(base, surfs, poses)
        acc = np.zeros((2, 3))
        for i in range(n):
            R, t, sc = poses[i]
            m = sc * tips[i] @ R.T + t
            acc += m if required(i) == 0 else m[::-1]
        tgt_tips = acc / n
        last = rnd == int(rounds)
        best = []
        for i in range(n):
            # the last round tries both end choices, to measure how distinct they are
            b = _align(surfs[i], tips[i], tgt, tgt_tips,
                       _flips(surfs[i], *poses[i]) if last else [poses[i]],
                       required=None if last else required(i), end_fraction=end_fraction)
            poses[i] = pick(b, required(i), poses[i])
            best.append(b)
    # polish: both end choices of every shape against the last mean by the midpoint
    # quadrature of both surfaces (triangulation-independent, unlike the random samples),
    # and their residuals from it: on the disk phantoms the random samples' residuals of a
    # shape and of its remeshed twin differed by 11 %, enough to decide their ends apart
    tq = tgt.quadrature(QUADRATURE_POINTS)
    for i in range(n):
        sq = surfs[i].quadrature(QUADRATURE_POINTS)
        polished = {}
        for e, (score, R, t, sc) in best[i].items():
            R, t, sc, _ = icp(sq, tq, R, t, sc, iters=POLISH_ITERS, tol=0.0, last=True,
                              step_tol=POLISH_STEP)
            if e == required(i):
                # the other end choice only gives its residual, which the angle about the
                # axis hardly changes where the settling turns it (a flat objective; the
                # unsettled residual is the lower by about 1 % on a disk phantom, which
                # can only make a shape ambiguous, never flip it)
                R, t, sc = _settle_about_axis(sq, tq, R, t, sc)
            if _end_choice(tips[i], R, t, sc, tgt_tips) != e:
                continue  # the polish turned it over: keep the unpolished one
            score = (_end_rms(sq, tips[i], tq, tgt_tips, R, t, sc, end_fraction)
                     if end_fraction else symmetric_rms(sq, tq, R, t, sc))
            polished[e] = (score, R, t, sc)
        best[i] = {**best[i], **polished}
        poses[i] = pick(best[i], required(i), poses[i])
    cuts = _cut_points(tips, lengths, poses, required)
    out = []
    for i in range(n):
        e = required(i)
        b = best[i]
        res = np.array([b[k][0] if k in b else np.inf for k in (e, 1 - e)])
        m_abs = float(margin) * surfs[i].edge
        if starts is not None:
            start, method = starts[i], user_method
        else:
            start, method = e, "whole-shape"   # tip ``e`` is the one at the mean's tip 0
            if not res[1] - res[0] > m_abs:
                method = "ambiguous-default"
                log.warning("%s", ambiguity_text(names[i], res[0], res[1], m_abs))
        # the rigid start pose: the similarity's rotation, centroid mapped alike
        R, t, sc = poses[i]
        t = t + (sc - 1.0) * R @ surfs[i].c
        out.append(EndChoice(names[i], tips[i], int(start), method, res, m_abs, R, t,
                             *cuts[i]))
    return out


def _probe(meshes, names, tips, **options):
    """The end choices of an end-symmetric population of open tubes from a sample, or None.

    Most shapes of such a population (the beam phantoms: 153 of 200) are
    ambiguous, and then the pipeline leaves every shape's end to the rigid
    stage (:func:`orient_population`), whatever the end stage found. So
    :data:`PROBE_SHAPES` shapes spread over the list are decided first
    (:func:`choose_ends` on them alone); if most of them are ambiguous, the
    population is taken as end-symmetric: the probe's choices, and every other
    shape ambiguous with no residuals measured and no pose (the rigid stage starts
    on its own). Else None: the whole population is decided. Open tubes only: a
    closed shape needs the poses for its cut in correspondence.
    """
    n = len(meshes)
    idx = np.unique(np.round(np.linspace(0, n - 1, PROBE_SHAPES)).astype(int))
    sub = choose_ends([meshes[k] for k in idx], names=[names[k] for k in idx], **options)
    n_amb = sum(c.ambiguous for c in sub)
    if not 2 * n_amb > len(sub):
        return None
    log.warning("%d of %d shapes probed have ends that the whole shape cannot tell apart: "
                "the population is taken as end-symmetric, the ends of the other %d are not "
                "measured", n_amb, len(sub), n - len(sub))
    by = dict(zip(idx.tolist(), sub, strict=True))
    out = []
    for k, (V, F) in enumerate(meshes):
        if k in by:
            out.append(by[k])
            continue
        out.append(EndChoice(names[k], tips[k], 0, "ambiguous-default", np.full(2, np.nan),
                             float(options["margin"]) * median_edge(V, F), np.eye(3),
                             np.zeros(3)))
    return out


def _settle_about_axis(sq, tq, R, t, sc):
    """Fix the rotation about the long axis where the surfaces cannot.

    On a nearly axisymmetric shape the distance to the mean changes by
    1e-4 of itself over 2 degrees about the long axis (the bone phantoms,
    measured), far less than two triangulations of one surface change it: the
    ICP's angle about that axis is noise (a remeshed twin 0.2 to 3.6 degrees
    from its original). The principal axes of the whole surface are integrals
    that two triangulations agree on to O(h^2) (twins' second axes within 0.1
    degree, measured), and they stay defined while the two minor extents are
    :data:`~igl_tubecorr._geometry.MINOR_GAP` apart. So when the objective's curvature
    about the long axis is below :data:`AXIAL_FLAT` of its mean, the angle about the axis is
    the one that brings the shape's second principal axis onto the mean's,
    and the pose is polished again with that rotation held. Closer than that
    (an axisymmetric shape: the disk phantoms) the angle is arbitrary and the
    file frame decides it (:func:`~igl_tubecorr._geometry.stable_frame`), so a remeshed
    copy in the same pose gets the same one (the disks' twin: 0.91 -> 0.025 mm median).
    """
    axis = tq.E[:, 0]
    if axial_stiffness(sq, tq, R, t, sc, axis) >= AXIAL_FLAT:
        return R, t, sc
    ang = _about_axis(sq.E, tq.E, R, axis,
                      signed=sq.file_frame and tq.file_frame)
    if ang is None:
        return R, t, sc
    Q = rodrigues(ang * axis)
    c = sc * sq.c @ R.T + t   # the shape's centroid stays where it is
    R, t = Q @ R, Q @ (t - c) + c
    R, t, sc, _ = icp(sq, tq, R, t, sc, iters=POLISH_ITERS, tol=0.0, last=True, freeze=axis,
                      step_tol=POLISH_STEP)
    return R, t, sc


def _cut_points(tips, lengths, poses, required):
    """Where to puncture every closed shape so that the cuts correspond.

    Each shape's own cap centres (``tips``) depend on its triangulation (they
    are vertices, found by edge-path sweeps), so two meshes of one surface
    would be cut up to an edge length apart. Instead the centres of the
    closed shapes are carried into the common frame by their similarity poses
    and averaged per common end; that mean point, carried back into each
    shape's frame, is its cut centre (``puncture_at`` projects it onto the
    surface). The cut length (the cap radius is ``cap_fraction`` times it)
    is likewise common: the median over the closed shapes of their scaled
    centre-to-centre length, divided by the shape's scale.

    Returns ``[(points (2, 3) ordered like tips, length) or (None, None)]``.
    """
    closed = [i for i, ln in enumerate(lengths) if ln is not None]
    if not closed:
        return [(None, None)] * len(tips)
    acc = np.zeros((2, 3))
    scaled = []
    for i in closed:
        R, t, sc = poses[i]
        m = sc * tips[i] @ R.T + t
        acc += m if required(i) == 0 else m[::-1]
        scaled.append(sc * lengths[i])
    T = acc / len(closed)
    L = float(np.median(scaled))
    out = []
    for i in range(len(tips)):
        if lengths[i] is None:
            out.append((None, None))
            continue
        R, t, sc = poses[i]
        P = (T - t) @ R / sc
        out.append((P if required(i) == 0 else P[::-1].copy(), L / sc))
    return out


def _synchronize(surfs, tips, r, *, max_anchors, end_fraction):
    """End labels (+1/-1 per shape: which tip is "end A") from pairwise alignments.

    Every shape is aligned to every anchor (the reference ``r`` and up to
    ``max_anchors - 1`` others, evenly spread over the list) from the four
    principal-axes candidates; ``s_ia = r_ia(swapped) - r_ia(kept)`` says how
    much better shape ``i`` fits anchor ``a`` with tip 0 at tip 0. The labels
    maximizing the agreement ``sum s_ia l_i l_a`` are approximated by the signs of
    the leading eigenvector of the symmetric matrix ``s`` (synchronization over
    ``Z_2``): a whole-population decision, not the greedy one of a single
    reference, which a shape-wide variation (a taper, say) can split into two
    self-consistent halves. Returns the labels and the pairwise results
    ``{(i, a): {e: (score, R, t, s)}}``.
    """
    n = len(surfs)
    # the pairwise alignments only need the sign of the preference: fewer samples
    surfs = [s.coarse(min(len(s.P), max(100, SYNC_SAMPLES))) for s in surfs]
    others = [k for k in range(n) if k != r]
    k = max(0, min(int(max_anchors) - 1, len(others)))
    idx = np.unique(np.round(np.linspace(0, len(others) - 1, k)).astype(int)) if k else []
    anchors = [r] + [others[j] for j in idx]
    W = np.zeros((n, n))
    pairs = {}
    for a in anchors:
        for i in range(n):
            if i == a or (i in anchors and (a, i) in pairs):
                continue
            b = _align(surfs[i], tips[i], surfs[a], tips[a], _candidates(surfs[i], surfs[a]),
                       end_fraction=end_fraction)
            pairs[(i, a)] = b
            r0 = b[0][0] if 0 in b else 2 * b[1][0]
            r1 = b[1][0] if 1 in b else 2 * b[0][0]
            W[i, a] = W[a, i] = r1 - r0
    w, v = np.linalg.eigh(W)
    lead = v[:, int(np.argmax(w))]
    labels = np.where(lead >= 0, 1, -1)
    if labels[r] < 0:
        labels = -labels
    return labels, pairs


def ambiguity_text(name, res_population, res_swapped, margin):
    """The warning of a shape whose end the whole shape does not decide.

    ``res_population`` and ``res_swapped`` are its alignment residuals to the
    population's mean with the population's end choice and with its ends
    swapped; the whole shape decides only when the swapped choice fits worse by
    more than ``margin`` (in the mesh's units). The text says which of the two
    cases it is: the two choices fit about equally, or the swapped one fits
    better (the shape disagrees with the population's end labels).
    """
    nums = (f"alignment residual {res_population:.4g} with the population's end choice, "
            f"{res_swapped:.4g} with the ends swapped")
    if res_swapped < res_population - margin:
        why = (f"{nums}: the swapped choice fits better, against the population's end "
               f"labels")
    else:
        why = f"{nums}: within the margin of {margin:.4g} of each other"
    return (f"{name}: the whole shape does not decide its ends ({why}); its end is chosen "
            f"by the rigid stage")


def majority_gauge(choices, default_starts):
    """Flip every whole-shape choice together if most shapes would change their start.

    Swapping the start end of every shape at once is a global gauge (the same
    correspondence); this keeps each shape's default start (its
    parametrization's own start loop, ``default_starts[i]`` the tip index it
    is at) for the majority. User-given choices are never flipped.
    """
    decided = [k for k, c in enumerate(choices) if c.method == "whole-shape"]
    changes = sum(choices[k].start != default_starts[k] for k in decided)
    if 2 * changes > len(decided):
        return [c.flipped() if c.method in ("whole-shape", "ambiguous-default") else c
                for c in choices]
    return list(choices)


# ------------------------------------------------------------ the pipeline's end stage
def _start_loop_tip(V, u, tips):
    """Index of the tip nearest the start loop (``u1 = 0``) of a parametrized tube."""
    lo = u[:, 1] <= u[:, 1].min() + 1e-9 * max(1.0, float(u[:, 1].max()))
    c = V[lo].mean(axis=0)
    return int(np.argmin(np.linalg.norm(tips - c, axis=1)))


def _swap_parametrization(V, F, u, height):
    """The other end as start: ``(u0, u1) -> (-u0 mod 2 pi, h - u1)``.

    Orientation preserving (the faces stay counter-clockwise in the unrolled
    domain). ``u0 = 0`` stays at the vertex where it was (now on the end
    loop): the rigid stage's parameter rotation ``phi`` is searched anyway,
    and the caps' disk maps stay valid unchanged (:func:`_swap_caps`).
    """
    return np.ascontiguousarray(swap_ends(u, height))


def _swap_caps(caps):
    """The caps of a shape whose parametrization was end-swapped.

    A cap's disk map puts its rim vertex at ``(cos u0, s sin u0)`` with
    ``s = -1`` at end 0, ``+1`` at end 1 (:mod:`~igl_tubecorr.correspondence.caps`);
    under ``u0 -> -u0`` and the end exchanged, ``(cos(-u0), -s sin(-u0))`` is the
    same point: the disk maps are unchanged, only their ends are exchanged.
    """
    if caps is None:
        return None
    out = [None, None]
    for c in caps:
        out[1 - int(c.end)] = replace(c, end=1 - int(c.end))
    return tuple(out)


def cut_of(choice, cap_fraction):
    """The cut in correspondence of a closed shape: ``{"points", "radius"}`` or None.

    The cap radius is ``cap_fraction`` times the population's common
    tip-to-tip length carried into the shape (:func:`_cut_points`), so that
    the caps of all shapes are the same part of the common shape.
    """
    if choice.cut_points is None:
        return None
    return {"points": choice.cut_points, "radius": cap_fraction * choice.cut_length}


def orient_population(prepared, choices, names, *, height, grid, n_samples, cut_names=()):
    """Turn every decided shape's parametrization to its chosen start end; the records.

    ``prepared`` is the per-shape stage's ``[(V, F, u, P, caps)]`` (every
    shape parametrized, closed ones cut in correspondence), ``choices`` the
    :func:`choose_ends` of their whole surfaces and ``cut_names`` the shapes
    cut at their corresponding points. The choices are put in the majority
    gauge (:func:`majority_gauge`); for every shape whose chosen start is not
    its parametrization's start loop, ``u`` is swapped end for end
    (orientation preserving) and its surface refitted. (Reordering the control
    grid would give the same surface exactly, without the fit's sampling noise;
    the refit keeps the nonrigid optimization on the surfaces it has been
    measured on: on the demo disks the reordered grids took the levels to
    another optimum of the same MDL, 4.755 against 4.746.)

    Returns ``(prepared, records)``; ``records[i]`` (JSON-ready) holds the
    choice (:meth:`EndChoice.to_dict`), ``"swapped_parametrization"`` and the
    rigid stage's start: ``"fixed"`` (the end is decided; the rigid stage must
    not swap it) and ``"pose"`` (``R``, ``t``: file frame -> common frame).
    """
    cut_names = set(cut_names)
    defaults = [_start_loop_tip(p[0], p[2], c.tips) for p, c in
                zip(prepared, choices, strict=True)]
    choices = majority_gauge(choices, defaults)
    n_amb = sum(c.ambiguous for c in choices)
    # most shapes end-symmetric (e.g. plain tubes): the few decided ones cannot anchor the
    # others' ends, so every shape's end is left to the rigid stage, which decides them
    # jointly by the MDL (measured: cylinders phantoms with a remeshed twin, 6 of 7
    # ambiguous: twin 52 mm apart when 1 decided shape anchored the rest, 0.01 mm when the
    # rigid stage chose every end)
    demote = 2 * n_amb > len(choices)
    out, records = [], []
    for p, c, d, name in zip(prepared, choices, defaults, names, strict=True):
        V, F, u, P, *rest = p
        amb = c.ambiguous or demote
        swapped = (not amb) and c.start != d
        if swapped:
            u = _swap_parametrization(V, F, u, height)
            P = np.ascontiguousarray(fit_surfaces(
                [ParamShape(V=V, F=F, u=u, height=height, name=name)], grid,
                n_samples=n_samples)[0].P, dtype=np.float64)
            rest = [_swap_caps(r) for r in rest]
        out.append((V, F, u, P, *rest))
        rec = c.to_dict()
        rec.update({"name": name, "swapped_parametrization": bool(swapped),
                    "cut_in_correspondence": name in cut_names,
                    "fixed": not amb,
                    "pose": {"R": c.R.tolist(), "t": [float(x) for x in c.t]}})
        if demote and not c.ambiguous:
            rec["left_to_rigid_stage"] = "most shapes of the population are ambiguous"
        records.append(rec)
    if demote:
        log.warning("%d of %d shapes have ends that the whole shape cannot tell apart; the "
                    "rigid stage chooses every shape's end (give --start-direction or "
                    "--start-points to decide them)", n_amb, len(choices))
    elif n_amb:
        log.warning("%d of %d shapes have ends that the whole shape cannot tell apart; the "
                    "rigid stage chooses theirs (flag 'ambiguous' in correspondence.json)",
                    n_amb, len(choices))
    log.info("ends: %s", ", ".join(f"{c.name}: {c.method}" for c in choices))
    return out, records


def rigid_hints(records):
    """The rigid stage's start from the end records: ``(poses, fixed)`` or ``(None, None)``."""
    if not records:
        return None, None
    poses = [(np.asarray(r["pose"]["R"], dtype=np.float64),
              np.asarray(r["pose"]["t"], dtype=np.float64)) for r in records]
    fixed = [bool(r["fixed"]) for r in records]
    if not any(fixed):
        return None, None  # every shape ambiguous: the rigid stage starts on its own
    return poses, fixed


def final_records(records, prepared, states):
    """The end records for ``correspondence.json`` once the rigid stage has run.

    For an ambiguous shape the rigid stage chose the end (its ``swap``); its
    ``start_tip``/``end_tip`` are set from that choice. The rigid stage's
    start pose is dropped (it is in the checkpoints).
    """
    out = []
    for rec, (V, _, u, *_), st in zip(records, prepared, states, strict=True):
        r = {k: v for k, v in rec.items() if k != "pose"}
        if not rec["fixed"]:
            tips = np.array([rec["start_tip"], rec["end_tip"]], dtype=np.float64)
            k = _start_loop_tip(V, u, tips)
            if st.swap:
                k = 1 - k
            r["start_tip"], r["end_tip"] = tips[k].tolist(), tips[1 - k].tolist()
        out.append(r)
    return out
