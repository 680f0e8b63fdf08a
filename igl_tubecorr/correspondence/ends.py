"""Which end of every shape is the start, and its start pose, from the whole shape (issue 11).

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
   to the mean; ``residuals = (r_chosen, r_swapped)``. If
   ``r_swapped - r_chosen <= margin`` the two ends cannot be told apart and the
   shape is *ambiguous*: a warning, and the rigid stage keeps deciding it as
   before.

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

:func:`orient_population` is the pipeline's stage: it punctures the closed
shapes again at their cut points, turns every decided shape's
parametrization so that its start loop (``u1 = 0``) is at the chosen start
end, and records the choices for ``correspondence.json`` (``ends``).
"""

from __future__ import annotations

import csv
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from igl_tubecorr.correspondence.transforms import PROPER_SIGNS
from igl_tubecorr.errors import OptionError, TubecorrError

log = logging.getLogger(__name__)

__all__ = [
    "AMBIGUITY_MARGIN",
    "EndChoice",
    "choose_ends",
    "parse_start_direction",
    "read_start_points",
    "shape_tips",
]

#: objective curvature about the long axis (over its mean) below which that angle is flat
AXIAL_FLAT = 1e-3
#: relative gap of the two minor principal extents for the minor axes to be defined
MINOR_GAP = 0.005

#: Gauss-Newton steps of the final polish of every pose (midpoint quadrature)
POLISH_ITERS = 10

#: ambiguity margin, as a fraction of a shape's median edge length
AMBIGUITY_MARGIN = 0.005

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


# ------------------------------------------------------------ user options
def parse_start_direction(value):
    """``"X,Y,Z"`` or a 3-sequence -> unit vector ``(3,)``; clear error otherwise."""
    if isinstance(value, str):
        parts = [p for p in value.replace(" ", "").split(",") if p != ""]
        try:
            d = np.array([float(p) for p in parts], dtype=np.float64)
        except ValueError:
            d = np.array([])
        if d.shape != (3,):
            raise OptionError(
                f"start direction must be three numbers X,Y,Z (e.g. 0,0,1); got {value!r}")
    else:
        try:
            d = np.asarray(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as e:
            raise OptionError(f"start_direction must be 3 numbers; got {value!r}") from e
        if d.shape != (3,):
            raise OptionError(f"start_direction must be 3 numbers (x, y, z); got {value!r}")
    n = float(np.linalg.norm(d))
    if not np.all(np.isfinite(d)) or n == 0:
        raise OptionError(
            f"start direction must be a finite, nonzero vector (e.g. 0,0,1); got {value!r}")
    return d / n


def read_start_points(path):
    """Read ``name,x,y,z`` rows (a header row ``name,x,y,z`` is allowed) -> ``{name: (3,)}``."""
    p = Path(path)
    if not p.is_file():
        raise OptionError(f"start points file {p} not found; give a CSV file of name,x,y,z rows")
    out = {}
    with open(p, newline="", encoding="utf-8") as fh:
        for k, row in enumerate(csv.reader(fh), start=1):
            cells = [c.strip() for c in row]
            if not cells or all(c == "" for c in cells) or cells[0].startswith("#"):
                continue
            if k == 1 and [c.lower() for c in cells] == ["name", "x", "y", "z"]:
                continue
            if len(cells) != 4:
                raise OptionError(
                    f"{p}, line {k}: expected 4 fields name,x,y,z; found {len(cells)} "
                    f"({','.join(cells)!r})")
            try:
                xyz = np.array([float(c) for c in cells[1:]], dtype=np.float64)
            except ValueError:
                xyz = np.array([np.nan])
            if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
                raise OptionError(
                    f"{p}, line {k}: x,y,z must be finite numbers; found {','.join(cells[1:])!r}")
            if cells[0] in out:
                raise OptionError(f"{p}, line {k}: shape {cells[0]!r} is given twice")
            out[cells[0]] = xyz
    if not out:
        raise OptionError(f"start points file {p} has no name,x,y,z rows")
    return out


def _start_points_for(names, start_points):
    """``start_points`` (a path, or a mapping name -> xyz) as one point per shape."""
    if isinstance(start_points, (str, Path)):
        start_points = read_start_points(start_points)
    try:
        pts = {str(k): np.asarray(v, dtype=np.float64).reshape(3) for k, v in
               dict(start_points).items()}
    except (TypeError, ValueError) as e:
        raise OptionError(
            f"start_points must map every shape name to a point (x, y, z); {e}") from e
    unknown = sorted(set(pts) - set(names))
    missing = [n for n in names if n not in pts]
    if unknown or missing:
        parts = []
        if unknown:
            parts.append(f"unknown shape name(s) {unknown[:5]}")
        if missing:
            parts.append(f"no point for {missing[:5]}")
        raise OptionError(
            f"start points: {'; '.join(parts)}; give one name,x,y,z row per shape, named "
            f"as the shapes are (the file stems: {list(names)[:5]}...)")
    return [pts[n] for n in names]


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
    from igl_tubecorr.mesh import boundary_loops

    loops = boundary_loops(V, F)
    if len(loops) == 0:
        from igl_tubecorr.mesh.puncturing import cap_centres

        c, length = cap_centres(V, F)
        return np.asarray(V, dtype=np.float64)[c].copy(), length
    loops = sorted(loops, key=len, reverse=True)[:2]
    if len(loops) < 2:
        raise OptionError(
            "choosing the ends needs a closed surface or a tube with two boundary loops; "
            "found one boundary loop")
    return np.stack([V[lp].mean(axis=0) for lp in loops]).astype(np.float64), None


class _Surface:
    """One shape for the alignment: samples, AABB tree, principal frame."""

    def __init__(self, V, F, n_samples, rng):
        import igl

        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        a, b, c = self.V[self.F[:, 0]], self.V[self.F[:, 1]], self.V[self.F[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        self.area = float(area.sum())
        k = rng.choice(len(self.F), size=int(n_samples), p=area / area.sum())
        r1, r2 = rng.random(len(k)), rng.random(len(k))
        s = np.sqrt(r1)
        self.P = ((1 - s)[:, None] * a[k] + (s * (1 - r2))[:, None] * b[k]
                  + (s * r2)[:, None] * c[k])
        cent = (a + b + c) / 3
        self.c = (area[:, None] * cent).sum(axis=0) / area.sum()
        D = cent - self.c
        C = (area[:, None] * D).T @ D / area.sum()
        w, E = np.linalg.eigh(C)
        order = np.argsort(w)[::-1]
        self.ext = np.sqrt(np.clip(w[order], 0, None))
        E = E[:, order]
        if np.linalg.det(E) < 0:
            E[:, 2] *= -1
        self.E = _stable_frame(E, self.ext)
        self.file_frame = self.E is not E
        e = np.concatenate([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                            np.linalg.norm(a - c, axis=1)])
        self.edge = float(np.median(e))
        n = np.cross(b - a, c - a)
        self.normals = n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
        self.tree = igl.AABB()
        self.tree.init(self.V, self.F)

    def coarse(self, k):
        """The same surface with only its first ``k`` samples (a random subset)."""
        c = object.__new__(_Surface)
        c.__dict__.update(self.__dict__)
        c.P = self.P[: int(k)]
        return c

    def quadrature(self):
        """The same surface with its face centroids as samples, weighted by area.

        Random samples make the alignment of two triangulations of one surface
        differ by their sampling noise (about 0.01 rad about the long axis of
        a nearly round bone with 1000 samples, measured); the midpoint rule
        over all faces is a quadrature of the same surface integral for any
        triangulation, so the final poses of the twins agree to its O(h^2).
        """
        q = object.__new__(_Surface)
        q.__dict__.update(self.__dict__)
        from igl_tubecorr._geometry import face_areas

        area = face_areas(self.V, self.F)
        q.P = np.ascontiguousarray(self.V[self.F].mean(axis=1))
        q.w = area / area.mean()
        q.Pf = np.arange(len(self.F))
        import igl

        # the planes of point-to-plane: normals interpolated from the vertices, which
        # approximate the smooth surface's to O(h^2) (the faces' own only to O(h), and
        # multiplied by residuals of millimetres that noise decides the weak rotations)
        q.vn = np.ascontiguousarray(igl.per_vertex_normals(
            self.V, self.F, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_AREA))
        return q

    def plane_normals(self, f, C):
        """Normals at closest points ``C`` on faces ``f`` (interpolated if ``vn``)."""
        vn = getattr(self, "vn", None)
        if vn is None:
            return self.normals[f]
        import igl

        T = self.F[f]
        bc = igl.barycentric_coordinates(np.ascontiguousarray(C), self.V[T[:, 0]],
                                         self.V[T[:, 1]], self.V[T[:, 2]])
        n = np.einsum("ik,ikj->ij", bc, vn[T])
        ln = np.linalg.norm(n, axis=1)
        # a degenerate face (no barycentric coordinates) or cancelling vertex normals:
        # the face's own normal
        bad = ~np.isfinite(ln) | (ln < 1e-6)
        n[bad] = self.normals[f[bad]]
        ln[bad] = 1.0
        return n / ln[:, None]

    def closest(self, Q):
        """Squared distances and closest points of ``Q`` on this surface (own frame)."""
        d2, _, C = self.tree.squared_distance(self.V, self.F, np.ascontiguousarray(Q))
        return d2, C


def _stable_frame(E, ext):
    """The principal frame ``E`` (columns, det +1), its minor axes made stable.

    When the two minor extents are within :data:`MINOR_GAP` of each other (a
    nearly axisymmetric shape) the minor eigenvectors are decided by noise: a
    remeshed copy gets others (the disk phantoms: extents 0.05 % apart, the
    copy's second axis 50 degrees off). They are then taken from the file
    frame: the second axis is the file axis least aligned with the major one,
    made orthogonal to it. Such a shape's angle about its long axis is then
    the same for a remeshed copy in the same pose (:func:`_settle_about_axis`).
    """
    if ext[1] - ext[2] >= MINOR_GAP * max(ext[1], 1e-300):
        return E
    from igl_tubecorr._geometry import perpendicular

    a = E[:, 0]
    e1 = perpendicular(a)
    return np.column_stack([a, e1, np.cross(a, e1)])


def _kabsch(A, B):
    """``R, t`` minimizing ``sum |R a + t - b|^2`` (proper rotation)."""
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((B - cb).T @ (A - ca))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return R, cb - R @ ca


def _rotvec(w):
    """Rotation matrix of the rotation vector ``w`` (Rodrigues)."""
    th = float(np.linalg.norm(w))
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _icp(src, tgt, R, t, sc=1.0, *, iters=30, tol=1e-4, scale=True, last=False, freeze=None):
    """Symmetric point-to-plane ICP of ``src`` onto ``tgt`` from ``x -> R x + t``.

    Both one-sided closest-point sets are used (``src`` samples to ``tgt`` and
    ``tgt`` samples to ``src``), each pair weighted by its plane distance
    along the closest face's normal (Gauss-Newton on the linearized motion).
    With ``scale`` the motion is a similarity ``x -> s R x + t``: shapes of
    different sizes (a long and a short bone) then overlap at both ends,
    where the end features are, instead of the short one sitting inside the
    long one. Returns ``(R, t, s, rms)``, ``rms`` the RMS of the two
    one-sided closest-point distances at the returned similarity: the iterate
    of least ``rms`` or, with ``last``, the last one (the Gauss-Newton fixed
    point of the point-to-plane objective; ``rms`` measures point to point, and
    its least iterate can be an early one). ``freeze`` (a unit axis, common
    frame): no rotation about it (a stiff penalty on that component).
    """
    prev = np.inf
    best = (np.inf, R, t, sc)
    w1 = getattr(src, "w", None)
    w2 = getattr(tgt, "w", None)
    w1 = np.ones(len(src.P)) if w1 is None else w1
    w2 = np.ones(len(tgt.P)) if w2 is None else w2
    sw = np.sqrt(np.concatenate([w1, w2]))
    for _ in range(iters):
        X = sc * src.P @ R.T + t
        d1, f1, C1 = tgt.tree.squared_distance(tgt.V, tgt.F, np.ascontiguousarray(X))
        Y = (tgt.P - t) @ R / sc        # tgt samples in src's frame
        d2, f2, C2 = src.tree.squared_distance(src.V, src.F, np.ascontiguousarray(Y))
        rms = float(np.sqrt(0.5 * (np.average(d1, weights=w1) + np.average(d2, weights=w2))))
        if rms < best[0]:
            best = (rms, R, t, sc)
        if prev - rms <= tol * max(rms, 1e-300):
            break
        prev = rms
        # pairs (x, y, n): moving point x (common frame) should reach the plane (y, n)
        x = np.concatenate([X, sc * C2 @ R.T + t])
        y = np.concatenate([C1, tgt.P])
        if getattr(tgt, "Pf", None) is not None:
            # the target's own normals at its samples for the second term too: the
            # planes are then the same for every shape aligned to this target (the
            # twins' surfaces only enter through their closest points)
            n2 = tgt.plane_normals(tgt.Pf, tgt.P)
        else:
            n2 = src.plane_normals(f2, C2) @ R.T
        nrm = np.concatenate([tgt.plane_normals(f1, C1), n2])
        o = y.mean(axis=0)
        xc = x - o
        cols = [np.cross(xc, nrm), nrm]
        if scale:
            cols.append(np.einsum("ij,ij->i", xc, nrm)[:, None])
        A = np.hstack(cols) * sw[:, None]
        r = np.einsum("ij,ij->i", y - x, nrm) * sw
        ok = np.isfinite(A).all(axis=1) & np.isfinite(r)
        A, r = A[ok], r[ok]
        k = A.shape[1]
        AtA = A.T @ A + 1e-12 * np.eye(k)
        if freeze is not None:
            AtA[:3, :3] += 1e6 * np.trace(AtA[:3, :3]) * np.outer(freeze, freeze)
        sol, *_ = np.linalg.lstsq(AtA, A.T @ r, rcond=None)
        Q = _rotvec(sol[:3])
        g = 1.0 + (float(sol[6]) if scale else 0.0)
        g = min(max(g, 0.5), 2.0)
        # x -> g Q (x - o) + o + tau
        R = Q @ R
        sc = sc * g
        t = g * Q @ (t - o) + o + sol[3:6]
    if last:
        return R, t, sc, best[0]
    rms, R, t, sc = best
    return R, t, sc, rms


def _axial_stiffness(src, tgt, R, t, sc, axis):
    """How well the symmetric point-to-plane objective fixes the rotation about ``axis``:
    its Gauss-Newton curvature about the axis over the mean curvature about three
    orthogonal axes (through the target samples' centroid), at one similarity."""
    X = sc * src.P @ R.T + t
    _, f1, C1 = tgt.tree.squared_distance(tgt.V, tgt.F, np.ascontiguousarray(X))
    Y = (tgt.P - t) @ R / sc
    _, _, C2 = src.tree.squared_distance(src.V, src.F, np.ascontiguousarray(Y))
    x = np.concatenate([X, sc * C2 @ R.T + t])
    y = np.concatenate([C1, tgt.P])
    nrm = np.concatenate([tgt.plane_normals(f1, C1), tgt.plane_normals(tgt.Pf, tgt.P)])
    w = np.concatenate([src.w, tgt.w])
    J = np.cross(x - y.mean(axis=0), nrm)
    H = (w[:, None] * J).T @ J
    return float(axis @ H @ axis / (np.trace(H) / 3))


def _about_axis(E_src, E_tgt, R, axis, signed=False):
    """The rotation about ``axis`` (radians) that turns the shape's second principal
    axis (``R E_src[:, 1]``, common frame) onto the target's (the nearer of its two
    signs, unless ``signed``: both second axes come from the file frame, whose sign
    is not arbitrary), or None when either is along the axis. The frames are
    :func:`_stable_frame`'s: for a nearly axisymmetric shape its second axis comes
    from the file frame."""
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


def _rms(src, tgt, R, t, sc):
    """The symmetric RMS closest-point distance of :func:`_icp` at one similarity."""
    w1 = getattr(src, "w", None)
    w2 = getattr(tgt, "w", None)
    X = sc * src.P @ R.T + t
    d1, _, _ = tgt.tree.squared_distance(tgt.V, tgt.F, np.ascontiguousarray(X))
    Y = (tgt.P - t) @ R / sc
    d2, _, _ = src.tree.squared_distance(src.V, src.F, np.ascontiguousarray(Y))
    return float(np.sqrt(0.5 * (np.average(d1, weights=w1) + np.average(d2, weights=w2))))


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
    """RMS symmetric closest-point distance over the two end regions only."""
    X = sc * src.P @ R.T + t
    d1, _, _ = tgt.tree.squared_distance(tgt.V, tgt.F, np.ascontiguousarray(X))
    Y = (tgt.P - t) @ R / sc
    d2, _, _ = src.tree.squared_distance(src.V, src.F, np.ascontiguousarray(Y))
    m1, m2 = _end_masks(src.P, tips_i, fraction), _end_masks(tgt.P, tips_t, fraction)
    return float(np.sqrt(0.5 * (d1[m1].mean() + d2[m2].mean())))


def _align(src, tips_i, tgt, tips_t, starts, required=None, end_fraction=None):
    """Best pose of ``src`` onto ``tgt`` per end choice: ``{e: (score, R, t, s)}``.

    The pose of each end choice is the ICP result with the least residual
    over the whole surfaces; its score is that residual, or with
    ``end_fraction`` the residual over the two end regions only.
    """
    best = {}
    for R0, t0, s0 in starts:
        R, t, sc, rms = _icp(src, tgt, R0, t0, s0)
        e = _end_choice(tips_i, R, t, sc, tips_t)
        if required is not None and e != required:
            continue
        if e not in best or rms < best[e][0]:
            best[e] = (rms, R, t, sc)
    if end_fraction:
        best = {e: (_end_rms(src, tips_i, tgt, tips_t, R, t, sc, end_fraction), R, t, sc)
                for e, (_, R, t, sc) in best.items()}
    return best


def _mean_surface(ref, surfaces, poses):
    """The reference's triangulation with each vertex at the mean of its closest
    points on the aligned shapes (common frame)."""
    import igl

    acc = np.zeros_like(ref.V)
    for s, (R, t, sc) in zip(surfaces, poses, strict=True):
        Y = (ref.Vc - t) @ R / sc      # mean vertices in the shape's frame
        _, C = s.closest(Y)
        acc += sc * C @ R.T + t
    M = object.__new__(_Surface)
    M.V = np.ascontiguousarray(acc / len(surfaces))
    M.F = ref.F
    a, b, c = M.V[M.F[:, 0]], M.V[M.F[:, 1]], M.V[M.F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    # samples: the reference's barycentric samples carried to the mean
    M.P = ref.bary_P(M.V)
    cent = (a + b + c) / 3
    M.c = (area[:, None] * cent).sum(axis=0) / area.sum()
    D = cent - M.c
    w, E = np.linalg.eigh((area[:, None] * D).T @ D / area.sum())
    order = np.argsort(w)[::-1]
    E = E[:, order]
    if np.linalg.det(E) < 0:
        E[:, 2] *= -1
    M.ext = np.sqrt(np.clip(w[order], 0, None))
    M.E, M.edge, M.area = _stable_frame(E, M.ext), ref.edge, area.sum()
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
        pts = _start_points_for(names, start_points)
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
                end_fraction=None, max_anchors=8):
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
    end_fraction : float, optional
        Score the end choices by the residual over the two end regions only
        (this fraction of the tip-to-tip length at each end); default the
        whole surface.
    max_anchors : int, default=8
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
    starts, user_method = _user_starts(names, tips, start_direction, start_points)
    rng = np.random.default_rng(seed)
    surfs = [_Surface(V, F, n_samples, rng) for V, F in meshes]
    ext = np.array([s.ext for s in surfs])
    r = (int(np.argmin(np.linalg.norm(ext - np.median(ext, axis=0), axis=1)))
         if reference is None else int(reference))
    ref = surfs[r]
    # barycentric coordinates of the reference samples, to carry them to the mean
    _, fi, _ = ref.tree.squared_distance(ref.V, ref.F, ref.P)
    import igl

    bc = igl.barycentric_coordinates(
        np.ascontiguousarray(ref.P), *(np.ascontiguousarray(ref.V[ref.F[fi, k]])
                                       for k in range(3)))

    def bary_P(Vm):
        return np.einsum("ik,ikj->ij", bc, Vm[ref.F[fi]])

    ref.bary_P = bary_P
    ref.Vc = ref.V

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
        tgt = _mean_surface(ref, surfs, poses)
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
    tq = tgt.quadrature()
    for i in range(n):
        sq = surfs[i].quadrature()
        polished = {}
        for e, (score, R, t, sc) in best[i].items():
            R, t, sc, _ = _icp(sq, tq, R, t, sc, iters=POLISH_ITERS, tol=0.0, last=True)
            R, t, sc = _settle_about_axis(sq, tq, R, t, sc)
            if _end_choice(tips[i], R, t, sc, tgt_tips) != e:
                continue  # the polish turned it over: keep the unpolished one
            polished[e] = (score if end_fraction else _rms(sq, tq, R, t, sc), R, t, sc)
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
                log.warning(
                    "%s: the whole shape does not decide its ends: alignment residual %.4g "
                    "with the population's end choice, %.4g with the ends swapped, and the "
                    "swapped choice must fit worse by more than a margin of %.4g (%g x its "
                    "median edge length); its end is chosen by the rigid stage", names[i],
                    res[0], res[1], m_abs, float(margin))
        # the rigid start pose: the similarity's rotation, centroid mapped alike
        R, t, sc = poses[i]
        t = t + (sc - 1.0) * R @ surfs[i].c
        out.append(EndChoice(names[i], tips[i], int(start), method, res, m_abs, R, t,
                             *cuts[i]))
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
    :data:`MINOR_GAP` apart. So when the objective's curvature about the long
    axis is below :data:`AXIAL_FLAT` of its mean, the angle about the axis is
    the one that brings the shape's second principal axis onto the mean's,
    and the pose is polished again with that rotation held. Closer than that
    (an axisymmetric shape: the disk phantoms) the angle is arbitrary and the
    file frame decides it (:func:`_stable_frame`), so a remeshed copy in the
    same pose gets the same one (the disks' twin: 0.91 -> 0.025 mm median).
    """
    axis = tq.E[:, 0]
    if _axial_stiffness(sq, tq, R, t, sc, axis) >= AXIAL_FLAT:
        return R, t, sc
    ang = _about_axis(sq.E, tq.E, R, axis,
                      signed=getattr(sq, "file_frame", False) and getattr(tq, "file_frame", False))
    if ang is None:
        return R, t, sc
    Q = _rotvec(ang * axis)
    c = sc * sq.c @ R.T + t   # the shape's centroid stays where it is
    R, t = Q @ R, Q @ (t - c) + c
    R, t, sc, _ = _icp(sq, tq, R, t, sc, iters=POLISH_ITERS, tol=0.0, last=True, freeze=axis)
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
    surfs = [s.coarse(max(100, len(s.P) // 3)) for s in surfs]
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
#: ``correspond(ends=...)``: who chooses the ends
END_MODES = ("whole-shape", "rigid")


@dataclass(frozen=True)
class EndOptions:
    """How :func:`~igl_tubecorr.correspondence.pipeline.correspond` chooses the ends.

    Attributes
    ----------
    mode : {"whole-shape", "rigid"}
        ``"whole-shape"`` (default): :func:`choose_ends` on the whole surfaces
        (closed ones before puncturing), the parametrizations turned so that
        every shape's start loop is its chosen start end, and the rigid stage
        started from the alignment's poses with those ends fixed.
        ``"rigid"``: the rigid stage alone chooses (the behaviour before
        issue 11); ``start_direction``/``start_points`` need ``"whole-shape"``.
    start_direction : (3,) unit vector or None
    start_points : tuple of (name, (x, y, z)) or None
    """

    mode: str = "whole-shape"
    start_direction: tuple | None = None
    start_points: tuple | None = None

    def __post_init__(self):
        if self.mode not in END_MODES:
            raise OptionError(f"ends must be one of {list(END_MODES)}; got {self.mode!r}")
        if self.start_direction is not None and self.start_points is not None:
            raise OptionError("give a start direction or start points, not both")
        if self.start_direction is not None:
            d = parse_start_direction(self.start_direction)
            object.__setattr__(self, "start_direction", tuple(float(x) for x in d))
        if self.start_points is not None:
            sp = self.start_points
            if isinstance(sp, (str, Path)):
                sp = read_start_points(sp)
            elif isinstance(sp, tuple) and all(isinstance(r, tuple) and len(r) == 2 for r in sp):
                sp = dict(sp)
            try:
                pts = tuple(sorted((str(k), tuple(float(x) for x in np.asarray(
                    v, dtype=np.float64).reshape(3))) for k, v in dict(sp).items()))
            except (TypeError, ValueError) as e:
                raise OptionError(
                    f"start_points must be a CSV path or a mapping name -> (x, y, z); {e}") from e
            if any(not np.all(np.isfinite(p)) for _, p in pts):
                raise OptionError("start_points must be finite numbers")
            object.__setattr__(self, "start_points", pts)
        if self.mode == "rigid" and (self.start_direction is not None or
                                     self.start_points is not None):
            raise OptionError(
                "a start direction or start points need ends='whole-shape' (with ends='rigid' "
                "the rigid stage chooses the ends by itself)")

    def check_names(self, names):
        """Unknown or missing start-point names -> OptionError (before any work)."""
        if self.start_points is not None:
            _start_points_for(list(names), dict(self.start_points))

    def record(self):
        return {"mode": self.mode, "start_direction": None if self.start_direction is None
                else list(self.start_direction),
                "start_points": None if self.start_points is None
                else {k: list(v) for k, v in self.start_points}}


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
    from igl_tubecorr.correspondence.transforms import swap_ends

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
    from dataclasses import replace

    out = [None, None]
    for c in caps:
        out[1 - int(c.end)] = replace(c, end=1 - int(c.end))
    return tuple(out)


def orient_population(sources, names, prepared, *, load, height, grid, n_samples, options,
                      recut=None, dropped=None):
    """The pipeline's end stage: choose, turn the parametrizations, give the rigid stage its start.

    ``prepared`` is the per-shape stage's ``[(V, F, u, P, caps)]`` (tubes, or closed
    shapes loaded whole: ``u`` None). ``recut(idx, cuts, failed)`` punctures
    the closed ones (:func:`_cut_points`), each at its own tips when its cut in
    correspondence fails; with a list ``dropped`` (``--skip-invalid``) a shape
    that cannot be punctured at all leaves the population, ``(index,
    message)`` appended there, else its error is raised. The
    whole surfaces are read again (closed ones without puncturing) and
    :func:`choose_ends` decides; for every shape whose chosen start is not
    its parametrization's start loop, ``u`` is swapped end for end
    (orientation preserving) and its surface refitted.

    Returns ``(prepared, records)``; ``records[i]`` (JSON-ready) holds the
    choice (:meth:`EndChoice.to_dict`), ``"swapped_parametrization"`` and the
    rigid stage's start: ``"fixed"`` (the end is decided; the rigid stage must
    not swap it) and ``"pose"`` (``R``, ``t``: file frame -> common frame).
    """
    from igl_tubecorr.correspondence.optimize import fit_surfaces
    from igl_tubecorr.correspondence.transforms import ParamShape
    from igl_tubecorr.mesh import load_mesh

    whole = []
    for src, (V, F, u, *_) in zip(sources, prepared, strict=True):
        if u is None:  # a closed input, loaded whole (the pipeline's defer_closed)
            whole.append((V, F))
        elif load.puncture:
            Vw, Fw = load_mesh(str(src) if isinstance(src, Path) else src,
                               repair=load.repair, largest_component=load.largest_component,
                               puncture=False, require_tube=False)
            whole.append((Vw, Fw))
        else:
            whole.append((V, F))
    sp = None if options.start_points is None else dict(options.start_points)
    choices = choose_ends(whole, names=names, start_direction=options.start_direction,
                          start_points=sp)
    deferred = [i for i, p in enumerate(prepared) if p[2] is None]
    if deferred and (recut is None or not load.puncture):
        raise TubecorrError("orient_population got closed shapes loaded whole but no way to "
                            "puncture them (recut)")
    recut_names = []
    if recut is not None and load.puncture:
        # puncture the closed shapes (again, unless loaded whole) at corresponding points
        # (issue 11: a shape and its remeshed twin are cut along the same curves)
        idx = [i for i, (p, c) in enumerate(zip(prepared, choices, strict=True))
               if c.cut_points is not None and (p[2] is None or p[4] is not None)]
        prepared = list(prepared)
        if idx:
            cuts = [{"points": choices[i].cut_points,
                     "radius": load.cap_fraction * choices[i].cut_length} for i in idx]
            failed = []
            new = recut(idx, cuts, failed)
            for i, p in zip(idx, new, strict=True):
                if p is not None:
                    prepared[i] = p
                    recut_names.append(names[i])
            for k, msg in failed:
                log.warning("%s: puncturing at the corresponding points failed (%s); it is "
                            "punctured at its own tips instead, as before (a remeshed twin "
                            "is then cut up to an edge length apart)", names[idx[k]], msg)
        left = [i for i in deferred if prepared[i][2] is None]
        if left:  # loaded whole and not cut in correspondence: their own puncture
            failed = [] if dropped is not None else None
            new = recut(left, [None] * len(left), failed)
            for i, p in zip(left, new, strict=True):
                if p is not None:
                    prepared[i] = p
            if failed:
                # --skip-invalid: these cannot be punctured at all; they leave the population
                gone = {left[k] for k, _ in failed}
                dropped.extend((left[k], msg) for k, msg in failed)
                keep = [i for i in range(len(prepared)) if i not in gone]
                prepared = [prepared[i] for i in keep]
                choices = [choices[i] for i in keep]
                names = [names[i] for i in keep]
                recut_names = [n for n in recut_names if n in set(names)]
    defaults = [_start_loop_tip(p[0], p[2], c.tips) for p, c in
                zip(prepared, choices, strict=True)]
    choices = majority_gauge(choices, defaults)
    n_amb = sum(c.ambiguous for c in choices)
    # most shapes end-symmetric (e.g. plain tubes): the few decided ones cannot anchor the
    # others' ends, so every shape's end is left to the rigid stage, which decides them
    # jointly by the MDL, as before this stage existed (measured: cylinders phantoms with a
    # remeshed twin, 6 of 7 ambiguous: twin 52 mm apart when 1 decided shape anchored the
    # rest, 0.01 mm when the rigid stage chose every end)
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
                    "cut_in_correspondence": name in recut_names,
                    "fixed": not amb,
                    "pose": {"R": c.R.tolist(), "t": [float(x) for x in c.t]}})
        if demote and not c.ambiguous:
            rec["left_to_rigid_stage"] = "most shapes of the population are ambiguous"
        records.append(rec)
    if demote:
        log.warning("%d of %d shapes have ends that the whole shape cannot tell apart; the "
                    "rigid stage chooses every shape's end, as before (give --start-direction "
                    "or --start-points to decide them)", n_amb, len(choices))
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
        return None, None  # every shape ambiguous: the rigid stage as before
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
