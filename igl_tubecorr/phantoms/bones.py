"""Closed, nearly end-symmetric "long bone" phantoms with a known head.

A long bone is a shaft with a bulb at each end. The two ends of a real bone
differ only a little in size (a fibula's head and its ankle end, a femur's
head and its condyles), so the principal axes cannot tell them apart and a
method that picks the ends by the size of the openings, or by the
parametrization, flips some shapes end to end. These phantoms make that
failure measurable: every shape is closed (genus 0, to be punctured), its
*head* tip is known, and some shapes are stored "upside down".

The surface (local frame: axis ``z``, head at ``+z``, tips at ``z = +-L/2``)
is a surface of revolution about ``z`` with an angular bump:

``x(z, theta) = rho(z, theta) (cos theta, sin theta, 0) + (0, 0, z)``

with ``rho = r_shaft (1 + a_head B_head(z) + a_foot B_foot(z) (1 + k C(theta)))``
times a round end factor ``sqrt(1 - s^2)`` over the last ``end`` of each end
(``s`` from 0 where the rounding starts to 1 at the tip). ``B`` are smooth
bumps centred near the ends, ``a_foot = (1 - bulb_difference) a_head`` (the
foot bulb is smaller, by 10 to 20 % by default) and ``C(theta)`` is a
condyle-like lobe on one side of the foot end. The mesh is a ring
triangulation of the analytic surface (rings along the meridian spaced evenly
in arc length, each ring with as many vertices as its circumference needs,
random phases and jitter), closed by one pole vertex at each tip: every
vertex lies exactly on the surface, so a remeshed *twin* (another seed, other
rings) is the same surface with another triangulation.

Two documented variants (the default is neither):

- ``correlation=c`` (allometric bones): the length, the shaft radius, the
  bulb and the condyle lobe share one size factor, every pair of their
  relative deviations correlated by ``c`` (:func:`bone_parameter_covariance`).
  Real long bones are like that: forensic stature regressions and
  allometric studies of femora, tibiae and humeri typically report
  correlations of about 0.7 to 0.9 between the bone's length, its head
  diameter, its shaft width and its condylar (epicondylar) breadth, and
  use them to predict a missing length from a fragment. In the default
  population only the overall size is shared (by the length and the shaft
  radius: a correlation of ``size_sd^2 / (size_sd^2 + length_sd^2)``, 0.88
  with the defaults) and the bulb and the lobe are independent of it.
- ``open_tips=f``: the bone without its tips, an open tube cut square at
  ``f`` of the length from each tip (a bone tube whose two ends differ: the
  head bulb at one rim, the smaller foot bulb with its lobe at the other).

>>> from igl_tubecorr.phantoms.bones import make_bones
>>> pop = make_bones(3, seed=1, n_vertices=800)
>>> len(pop), pop.names[0]
(3, 'bones_000')
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from igl_tubecorr import _io
from igl_tubecorr.errors import OptionError, ResultFolderError
from igl_tubecorr.mesh import read_mesh, write_mesh
from igl_tubecorr.phantoms.population import random_rotation

INDEX_FILE = "bones.json"
FORMAT_VERSION = 1

#: defaults of :func:`make_bones` (lengths in mm)
BONE_DEFAULTS = {
    "length": 100.0,          # tip to tip
    "size_sd": 0.08,          # overall size (length and radii together), relative
    "length_sd": 0.03,        # relative, on top of the size
    "shaft_radius": 5.0,
    "shaft_radius_sd": 0.03,  # relative, on top of the size
    "bulb": 0.9,              # head bulb: 1 + bulb times the shaft radius
    "bulb_sd": 0.05,          # relative
    "bulb_difference": 0.2,   # foot bulb (1 - this) times the head's
    "condyle": 0.3,           # foot lobe amplitude, relative to the local radius
    "bulb_width": 0.6,        # bulb half-width, in bulb radii
    "taper_sd": 0.05,         # shaft taper (radius change from foot to head, relative), sd
    "dome": 0.0,              # head tip rounded over (1 + dome) bulb radii (it sticks out)
    "flat_foot": False,       # foot tip flattened (a squarer end, like condyles)
    "max_tilt_deg": 20.0,     # "scanner" poses: tilt of the axis about a random axis
}


@dataclass
class BoneShape:
    """One analytic bone (see the module docstring); lengths in input units."""

    length: float = 100.0
    shaft_radius: float = 5.0
    bulb: float = 0.9
    bulb_difference: float = 0.15
    condyle: float = 0.25
    condyle_angle: float = 0.0
    bulb_width: float = 1.2
    taper: float = 0.0
    dome: float = 0.0
    flat_foot: bool = False

    def __post_init__(self):
        for k in ("length", "shaft_radius"):
            v = float(getattr(self, k))
            if not (np.isfinite(v) and v > 0):
                raise OptionError(f"bone {k} must be a positive number; got {v}")
        if self.length < 6 * self.shaft_radius * (1 + self.bulb):
            raise OptionError(
                f"a bone of length {self.length:g} is too short for its bulbs (radius "
                f"{self.shaft_radius * (1 + self.bulb):g}); make it at least 6 bulb radii long")

    @property
    def half(self):
        return 0.5 * self.length

    @property
    def end(self):
        """Length of the rounded part at each end (the head bulb's radius)."""
        return self.shaft_radius * (1 + self.bulb)

    def params(self):
        return {k: float(getattr(self, k)) for k in (
            "length", "shaft_radius", "bulb", "bulb_difference", "condyle", "condyle_angle",
            "bulb_width", "taper", "dome")} | {"flat_foot": bool(self.flat_foot)}

    def radius(self, z, theta):
        """``rho(z, theta)``, elementwise."""
        z = np.asarray(z, dtype=np.float64)
        theta = np.asarray(theta, dtype=np.float64)
        h, e, r = self.half, self.end, self.shaft_radius
        w = self.bulb_width * e
        b_head = np.exp(-(((z - (h - e)) / w) ** 2))
        b_foot = np.exp(-(((z + (h - e)) / w) ** 2))
        lobe = np.exp(-(1 - np.cos(theta - self.condyle_angle)) / 0.35)
        a_foot = self.bulb * (1 - self.bulb_difference)
        shaft = 1 + 0.5 * self.taper * np.clip(z / (h - e), -1, 1)
        rho = r * (shaft + self.bulb * b_head + a_foot * b_foot * (1 + self.condyle * lobe))
        e_head = e * (1 + self.dome)
        s_h = np.clip((z - (h - e_head)) / e_head, 0.0, 1.0)
        s_f = np.clip((-z - (h - e)) / e, 0.0, 1.0)
        p = 4.0 if self.flat_foot else 2.0
        end = np.where(z > 0, np.clip(1 - s_h ** 2, 0.0, None) ** 0.5,
                       np.clip(1 - s_f ** p, 0.0, None) ** (1 / p))
        return rho * end

    def evaluate(self, z, theta):
        rho = self.radius(z, theta)
        return np.stack([rho * np.cos(theta), rho * np.sin(theta), np.asarray(z) + 0 * rho],
                        axis=-1)


def _meridian(shape, n=4000):
    """Arc length ``S(z)`` of the mean meridian (``theta``-averaged radius), tabulated."""
    z = np.linspace(-shape.half, shape.half, n)
    th = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    rho = shape.radius(z[:, None], th[None, :]).mean(axis=1)
    ds = np.hypot(np.diff(z), np.diff(rho))
    return z, rho, np.concatenate([[0.0], np.cumsum(ds)])


def ideal_local_points(shape, n_around, n_rings, open_tips=0.0):
    """Points of ``shape`` at equal fractions of its mean meridian's arc length and equal
    angles (the ideal correspondence), local frame: ``(2 + n_around n_rings, 3)``, the
    foot pole first and the head pole last. With ``open_tips`` (the open variant):
    ``(n_around n_rings, 3)``, the first and last rings on the cut planes."""
    if open_tips:
        z_tab, _, S, s_end = _open_arc(shape, open_tips)
        z = np.interp(np.linspace(0, s_end, n_rings), S, z_tab)
        th = 2 * np.pi * np.arange(n_around) / n_around
        return shape.evaluate(np.repeat(z, n_around), np.tile(th, n_rings))
    z_tab, _, S = _meridian(shape)
    z = np.interp(np.linspace(0, S[-1], n_rings + 2)[1:-1], S, z_tab)
    th = 2 * np.pi * np.arange(n_around) / n_around
    ring = shape.evaluate(np.repeat(z, n_around), np.tile(th, n_rings))
    return np.concatenate([[[0, 0, -shape.half]], ring, [[0, 0, shape.half]]])


def ideal_faces(n_around, n_rings, open_tips=0.0):
    """Faces (outward) of the points of :func:`ideal_local_points`: ``n_rings`` rings of
    ``n_around`` vertices (ring-major, from vertex 1) closed by a pole at each end; with
    ``open_tips``, the rings alone (from vertex 0), an open tube."""
    k = np.arange(n_around)
    k1 = (k + 1) % n_around
    if open_tips:
        parts = []
        for r in range(n_rings - 1):
            a, b = r * n_around + k, (r + 1) * n_around + k
            a1, b1 = r * n_around + k1, (r + 1) * n_around + k1
            parts += [np.stack([a, a1, b1], axis=1), np.stack([a, b1, b], axis=1)]
        return np.concatenate(parts).astype(np.int64)
    ring = lambda r: 1 + r * n_around + np.arange(n_around)  # noqa: E731
    top = 1 + n_rings * n_around
    parts = [np.stack([np.zeros(n_around, dtype=np.int64), ring(0)[k1], ring(0)[k]], axis=1)]
    for r in range(n_rings - 1):
        a, b = ring(r), ring(r + 1)
        parts += [np.stack([a[k], a[k1], b[k1]], axis=1), np.stack([a[k], b[k1], b[k]], axis=1)]
    a = ring(n_rings - 1)
    parts.append(np.stack([np.full(n_around, top), a[k], a[k1]], axis=1))
    return np.concatenate(parts).astype(np.int64)


def mesh_bone(shape, n_vertices=3000, *, rng=None, jitter=0.25):
    """A closed ring triangulation of ``shape`` with about ``n_vertices`` vertices.

    Rings at arc-length spacing ``delta`` along the mean meridian (the first
    and last at ``delta`` from the tips, which are single pole vertices),
    ``max(6, round(2 pi rho / delta))`` vertices per ring at a random phase,
    jittered by ``jitter * delta`` along and around; consecutive rings are
    stitched by angle. Faces are outward oriented.

    Returns ``(V, F)`` float64 / int64, with ``V[0]`` the foot pole
    (``z = -L/2``) and ``V[-1]`` the head pole.
    """
    rng = np.random.default_rng(rng)
    z_tab, rho_tab, S = _meridian(shape)
    area = float(np.trapezoid(2 * np.pi * rho_tab, S))
    delta = np.sqrt(area / (max(int(n_vertices), 50) * np.sqrt(3) / 2))
    n_rings = max(3, int(round(S[-1] / delta)) - 1)
    s_rings = np.linspace(0, S[-1], n_rings + 2)[1:-1]
    ds = S[-1] / (n_rings + 1)
    s_rings = s_rings + rng.uniform(-jitter, jitter, n_rings) * ds
    z_rings = np.interp(s_rings, S, z_tab)
    rho_rings = np.interp(s_rings, S, rho_tab)
    verts = [np.array([[0.0, 0.0, -shape.half]])]
    rings = _ring_vertices(shape, z_rings, rho_rings, delta, jitter, rng, verts, start=1)
    verts.append(np.array([[0.0, 0.0, shape.half]]))
    V = np.concatenate(verts)
    top = len(V) - 1
    faces = []
    # foot pole fan: looking from below (-z) the outward normal points to -z,
    # so the ring order (counter-clockwise seen from +z) is reversed
    idx, _ = rings[0]
    faces += [[0, idx[(k + 1) % len(idx)], idx[k]] for k in range(len(idx))]
    for (ia, ta), (ib, tb) in zip(rings[:-1], rings[1:], strict=True):
        faces += _stitch(ia, ta, ib, tb)
    idx, _ = rings[-1]
    faces += [[top, idx[k], idx[(k + 1) % len(idx)]] for k in range(len(idx))]
    return np.ascontiguousarray(V, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def _tip_cut(shape, open_tips):
    """``(z_foot, z_head)``: the planes cutting ``open_tips`` of the length off each tip."""
    cut = float(open_tips) * shape.length
    return -shape.half + cut, shape.half - cut


def _open_arc(shape, open_tips):
    """The mean meridian between the cut planes: ``(z, S)``, ``S`` its arc length from the
    foot-side cut."""
    z_tab, rho_tab, S = _meridian(shape)
    z0, z1 = _tip_cut(shape, open_tips)
    s0, s1 = np.interp([z0, z1], z_tab, S)
    return z_tab, rho_tab, S - s0, s1 - s0


def mesh_open_bone(shape, open_tips, n_vertices=3000, *, rng=None, jitter=0.25):
    """An open ring triangulation (a tube) of ``shape`` cut ``open_tips`` of its length from
    each tip: rings as in :func:`mesh_bone`, the first and last exactly on the cut planes
    (the two boundary loops), no poles. Returns ``(V, F)``, the foot-side rim first."""
    if not 0 < float(open_tips) < 0.25:
        raise OptionError(f"open_tips must be a fraction of the length in (0, 0.25); got "
                          f"{open_tips}")
    rng = np.random.default_rng(rng)
    z_tab, rho_tab, S, s_end = _open_arc(shape, open_tips)
    inside = (S >= 0) & (S <= s_end)
    area = float(np.trapezoid(2 * np.pi * rho_tab[inside], S[inside]))
    delta = np.sqrt(area / (max(int(n_vertices), 50) * np.sqrt(3) / 2))
    n_rings = max(3, int(round(s_end / delta)) + 1)
    s_rings = np.linspace(0, s_end, n_rings)
    ds = s_end / (n_rings - 1)
    s_rings[1:-1] += rng.uniform(-jitter, jitter, n_rings - 2) * ds
    z_rings = np.interp(s_rings, S, z_tab)
    rho_rings = np.interp(s_rings, S, rho_tab)
    verts = []
    rings = _ring_vertices(shape, z_rings, rho_rings, delta, jitter, rng, verts, start=0)
    faces = []
    for (ia, ta), (ib, tb) in zip(rings[:-1], rings[1:], strict=True):
        faces += _stitch(ia, ta, ib, tb)
    return (np.ascontiguousarray(np.concatenate(verts), dtype=np.float64),
            np.asarray(faces, dtype=np.int64))


def _ring_vertices(shape, z_rings, rho_rings, delta, jitter, rng, verts, *, start):
    """Rings of vertices at heights ``z_rings`` (about ``delta`` apart, jittered angles).

    Appends each ring's vertices to ``verts`` and returns ``[(indices, angles)]``,
    indices counted from ``start``.
    """
    rings = []
    for zr, rr in zip(z_rings, rho_rings, strict=True):
        m = max(6, int(round(2 * np.pi * rr / delta)))
        th = (np.arange(m) + rng.uniform(0, 1) + rng.uniform(-jitter, jitter, m)) * (2 * np.pi / m)
        th = np.sort(np.mod(th, 2 * np.pi))
        verts.append(shape.evaluate(np.full(m, zr), th))
        rings.append((np.arange(start, start + m), th))
        start += m
    return rings


def _stitch(ia, ta, ib, tb):
    """Triangles between ring ``a`` (lower) and ring ``b`` (upper), outward oriented."""
    na, nb = len(ia), len(ib)
    # unroll both rings from the angle of a's first vertex
    t0 = ta[0]
    ua = np.mod(ta - t0, 2 * np.pi)
    ub = np.mod(tb - t0, 2 * np.pi)
    jb = int(np.argmin(ub))
    i = j = 0
    out = []
    while i < na or j < nb:
        a0, a1 = ia[i % na], ia[(i + 1) % na]
        b0, b1 = ib[(jb + j) % nb], ib[(jb + j + 1) % nb]
        ua_next = ua[(i + 1) % na] + (2 * np.pi if i + 1 >= na else 0.0)
        ub_next = ub[(jb + j + 1) % nb] + (2 * np.pi if jb + j + 1 >= nb else 0.0)
        if (ua_next <= ub_next and i < na) or j >= nb:
            out.append([a0, a1, b0])
            i += 1
        else:
            out.append([a0, b1, b0])
            j += 1
    return out


def _rotation(axis, angle):
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@dataclass
class BonePopulation:
    """A population of bone phantoms with its truth.

    ``meshes[i]`` is in its file frame: ``x_file = R_i x_local + t_i``;
    ``heads[i]`` / ``feet[i]`` are the head and foot tips in the file frame,
    ``head_vertex[i]`` the head pole's vertex index, ``upside_down[i]`` whether
    the shape was turned 180 degrees (head down) before its pose, and
    ``twin_of[i]`` the index of the shape it is a remeshed twin of (or -1).
    ``open_tips`` (0 for closed bones) is the fraction of the length cut off
    each tip of the open variant; its tips ``heads`` / ``feet`` are then those
    of the analytic bone (beyond the rims) and ``head_vertex`` a vertex of the
    head-side rim.
    """

    names: list
    meshes: list
    shapes: list
    rotations: np.ndarray
    translations: np.ndarray
    upside_down: np.ndarray
    twin_of: np.ndarray
    seed: int
    options: dict = field(default_factory=dict)
    open_tips: float = 0.0

    def __len__(self):
        return len(self.meshes)

    @property
    def heads(self):
        return np.array([R @ [0, 0, s.half] + t for R, t, s in
                         zip(self.rotations, self.translations, self.shapes, strict=True)])

    @property
    def feet(self):
        return np.array([R @ [0, 0, -s.half] + t for R, t, s in
                         zip(self.rotations, self.translations, self.shapes, strict=True)])

    @property
    def head_vertex(self):
        return np.array([len(V) - 1 for V, _ in self.meshes], dtype=np.int64)

    def ideal_points(self, i, n_around=24, n_rings=30):
        """Shape ``i``'s points of the ideal correspondence, file frame: the foot pole,
        ``n_rings`` rings of ``n_around`` points (equal fractions of the mean
        meridian's arc length, equal angles) and the head pole; faces
        :func:`ideal_faces` (of the open variant: the rings alone, the first and last on
        the cut planes; faces ``ideal_faces(n_around, n_rings, open_tips)``)."""
        return ideal_local_points(self.shapes[i], n_around, n_rings, self.open_tips) \
            @ self.rotations[i].T + self.translations[i]

    def axis_fraction(self, i, V):
        """Axis coordinate of the points ``V`` (file frame of shape ``i``) as a fraction
        of its length: 0 at the foot tip, 1 at the head tip."""
        loc = (np.asarray(V, dtype=np.float64) - self.translations[i]) @ self.rotations[i]
        return loc[:, 2] / self.shapes[i].length + 0.5

    def save(self, directory):
        """Write ``<name>.ply`` per shape and ``bones.json`` (the truth) to ``directory``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        for name, (V, F) in zip(self.names, self.meshes, strict=True):
            write_mesh(d / f"{name}.ply", V, F)
        _io.write_json(d / INDEX_FILE, {
            "format": FORMAT_VERSION, "kind": "bones", "seed": self.seed,
            "options": self.options,
            "shapes": [{
                "name": n, "file": f"{n}.ply", "params": s.params(),
                "rotation": R.tolist(), "translation": t.tolist(),
                "upside_down": bool(u), "twin_of": int(w),
                "head": h.tolist(), "foot": f.tolist(), "head_vertex": int(hv),
            } for n, s, R, t, u, w, h, f, hv in zip(
                self.names, self.shapes, self.rotations, self.translations, self.upside_down,
                self.twin_of, self.heads, self.feet, self.head_vertex, strict=True)],
        })

    @classmethod
    def load(cls, directory):
        d = Path(directory)
        p = d / INDEX_FILE
        if not p.is_file():
            raise ResultFolderError(
                f"{d}: no {INDEX_FILE}; write a bone population with "
                f"'tubecorr phantoms bones --out {d}'")
        try:
            idx = json.loads(p.read_text(encoding="utf-8"))
            rows = idx["shapes"]
            meshes = [read_mesh(d / r["file"]) for r in rows]
            return cls(
                names=[r["name"] for r in rows], meshes=meshes,
                shapes=[BoneShape(**r["params"]) for r in rows],
                rotations=np.array([r["rotation"] for r in rows], dtype=np.float64),
                translations=np.array([r["translation"] for r in rows], dtype=np.float64),
                upside_down=np.array([r["upside_down"] for r in rows], dtype=bool),
                twin_of=np.array([r["twin_of"] for r in rows], dtype=np.int64),
                seed=int(idx.get("seed", 0)), options=dict(idx.get("options", {})),
                open_tips=float(idx.get("options", {}).get("open_tips", 0.0)))
        except (KeyError, TypeError, ValueError) as e:
            raise ResultFolderError(f"{p} is not a bone population index ({e})") from e


#: the parameters :func:`bone_parameter_covariance` describes (relative deviations)
SIZE_PARAMETERS = ("length", "shaft_radius", "bulb", "condyle")

#: relative sd of the condyle lobe's amplitude
CONDYLE_SD = 0.1


def bone_parameter_covariance(correlation=None, **overrides):
    """The covariance ``(4, 4)`` of the relative deviations of :data:`SIZE_PARAMETERS` in
    the population :func:`make_bones` draws (to first order in the sds).

    Default (``correlation=None``): the length and the shaft radius share the
    overall size (``size_sd``) on top of their own ``length_sd`` and
    ``shaft_radius_sd``; the bulb (``bulb_sd``) and the lobe
    (:data:`CONDYLE_SD`) are independent. With ``correlation=c``: the same four
    total sds, every pair correlated by ``c`` (one shared size factor with
    loading ``sqrt(c)``). The best prediction of one parameter from the others
    is the Gaussian conditional of this covariance.
    """
    o = {**BONE_DEFAULTS, **overrides}
    vs, vl, vr = o["size_sd"] ** 2, o["length_sd"] ** 2, o["shaft_radius_sd"] ** 2
    if correlation is None:
        C = np.diag([vs + vl, vs + vr, o["bulb_sd"] ** 2, CONDYLE_SD ** 2])
        C[0, 1] = C[1, 0] = vs
        return C
    sd = np.sqrt([vs + vl, vs + vr, o["bulb_sd"] ** 2, CONDYLE_SD ** 2])
    c = float(correlation)
    return np.outer(sd, sd) * (c + (1 - c) * np.eye(4))


def _check_correlation(correlation):
    if correlation is None:
        return None
    c = float(correlation)
    if not (np.isfinite(c) and 0 <= c < 1):
        raise OptionError(f"correlation must be in [0, 1) (typical of long bones: 0.7 to 0.9); "
                          f"got {correlation}")
    return c


def make_bones(n=8, *, seed=0, n_vertices=3000, upside_down=None, poses="random", twins=0,
               correlation=None, open_tips=0.0, progress=False, **overrides):
    """A population of ``n`` bone phantoms (plus ``twins`` remeshed twins).

    Parameters
    ----------
    n : int
        Distinct shapes (parameters drawn around :data:`BONE_DEFAULTS`).
    seed : int
    n_vertices : int
        Approximate vertices per mesh.
    upside_down : int or None
        How many shapes are turned 180 degrees (head down) before their pose;
        default ``n // 2`` (every other shape, the odd ones).
    poses : {"random", "scanner"}
        ``"random"``: a uniformly random rotation per shape; ``"scanner"``:
        the head-foot axis along ``+z`` (head up, or down when upside down)
        tilted by at most ``max_tilt_deg``, as in scanner frames that share
        a head-foot axis (``--start-direction 0,0,1`` then means "head").
        Translations are random within a few lengths either way.
    twins : int
        Append remeshed twins of the first ``twins`` shapes: the same surface
        (same parameters), another triangulation (another mesh seed, slightly
        different vertex count), another pose.
    **overrides
        Values of :data:`BONE_DEFAULTS`.
    correlation : float in [0, 1), optional
        The allometric variant (module docstring): the relative deviations of
        the length, the shaft radius, the bulb and the condyle lobe are drawn
        as ``sd_k (sqrt(c) z + sqrt(1 - c) e_k)``, one size factor ``z`` for
        the shape and ``e_k`` its own, with the default population's total
        sds (:func:`bone_parameter_covariance`): every pair correlated by
        ``c``. ``0.8`` to ``0.9`` is typical of real long bones. Default
        None: the default population, drawn exactly as without this option.
    open_tips : float in (0, 0.25), optional
        Mesh every bone as an open tube, ``open_tips`` of its length cut off
        each tip (:func:`mesh_open_bone`). Default 0: closed bones.
    """
    unknown = set(overrides) - set(BONE_DEFAULTS)
    if unknown:
        raise OptionError(f"unknown bone options {sorted(unknown)}; known: "
                          f"{sorted(BONE_DEFAULTS)}")
    if int(n) < 1:
        raise OptionError(f"need at least one bone; got n={n}")
    if poses not in ("random", "scanner"):
        raise OptionError(f"poses must be 'random' or 'scanner'; got {poses!r}")
    if not 0 <= int(twins) <= int(n):
        raise OptionError(f"twins must be between 0 and n={n}; got {twins}")
    o = {**BONE_DEFAULTS, **overrides}
    n = int(n)
    rng = np.random.default_rng(seed)
    n_up = n // 2 if upside_down is None else int(upside_down)
    if not 0 <= n_up <= n + int(twins):
        raise OptionError(f"upside_down must be between 0 and {n + int(twins)}; got {upside_down}")
    corr = _check_correlation(correlation)
    open_tips = float(open_tips)
    if open_tips:
        if not 0 < open_tips < 0.25:
            raise OptionError(f"open_tips must be a fraction of the length in (0, 0.25); got "
                              f"{open_tips}")
        o["open_tips"] = open_tips
    if corr is not None:
        o["correlation"] = corr
    shapes = [] if corr is None else _correlated_shapes(n, o, corr, rng)
    for _ in range(n if corr is None else 0):
        size = 1 + o["size_sd"] * rng.standard_normal()
        shapes.append(BoneShape(
            length=size * o["length"] * (1 + o["length_sd"] * rng.standard_normal()),
            shaft_radius=size * o["shaft_radius"] * (
                1 + o["shaft_radius_sd"] * rng.standard_normal()),
            bulb=o["bulb"] * (1 + o["bulb_sd"] * rng.standard_normal()),
            bulb_difference=o["bulb_difference"],
            condyle=o["condyle"] * (1 + CONDYLE_SD * rng.standard_normal()),
            condyle_angle=0.2 * rng.standard_normal(), bulb_width=o["bulb_width"],
            taper=o["taper_sd"] * rng.standard_normal(), dome=o["dome"],
            flat_foot=bool(o["flat_foot"])))
    total = n + int(twins)
    src = list(range(n)) + list(range(int(twins)))
    twin_of = np.array([-1] * n + list(range(int(twins))), dtype=np.int64)
    # the odd ones (then the even ones) upside down
    order = list(range(1, total, 2)) + list(range(0, total, 2))
    up = np.zeros(total, dtype=bool)
    up[order[:n_up]] = True
    from tqdm.auto import tqdm  # 0.2 s to import (-X importtime): only with progress

    meshes, rots, trans, used = [], [], [], []
    for i in tqdm(range(total), desc="bones", disable=not progress):
        s = shapes[src[i]]
        nv = n_vertices if twin_of[i] < 0 else int(n_vertices * rng.uniform(0.8, 1.25))
        V, F = mesh_open_bone(s, open_tips, nv, rng=rng) if open_tips else mesh_bone(
            s, nv, rng=rng)
        if poses == "random":
            R = random_rotation(rng)
        else:
            axis = np.array([*rng.standard_normal(2), 0.0])
            R = _rotation(axis, np.radians(o["max_tilt_deg"]) * rng.uniform(0, 1))
            R = R @ _rotation([0, 0, 1], rng.uniform(0, 2 * np.pi))
        if up[i]:
            R = R @ _rotation([1, 0, 0], np.pi)
        t = rng.uniform(-2, 2, 3) * s.length
        meshes.append((np.ascontiguousarray(V @ R.T + t), F))
        rots.append(R)
        trans.append(t)
        used.append(s)
    names = [f"bones_{i:03d}" for i in range(total)]
    return BonePopulation(
        names=names, meshes=meshes, shapes=used, rotations=np.array(rots),
        translations=np.array(trans), upside_down=up, twin_of=twin_of, seed=int(seed),
        options={"n": n, "n_vertices": int(n_vertices), "poses": poses, "twins": int(twins),
                 "upside_down": int(n_up), **o}, open_tips=open_tips)


def _correlated_shapes(n, o, c, rng):
    """``n`` shapes of the allometric variant (:func:`make_bones`, ``correlation``)."""
    sd = np.sqrt(np.diag(bone_parameter_covariance(c, **{
        k: o[k] for k in ("size_sd", "length_sd", "shaft_radius_sd", "bulb_sd")})))
    shapes = []
    for _ in range(n):
        dev = sd * (np.sqrt(c) * rng.standard_normal() + np.sqrt(1 - c) * rng.standard_normal(4))
        shapes.append(BoneShape(
            length=o["length"] * (1 + dev[0]), shaft_radius=o["shaft_radius"] * (1 + dev[1]),
            bulb=o["bulb"] * (1 + dev[2]), bulb_difference=o["bulb_difference"],
            condyle=o["condyle"] * (1 + dev[3]), condyle_angle=0.2 * rng.standard_normal(),
            bulb_width=o["bulb_width"], taper=o["taper_sd"] * rng.standard_normal(),
            dome=o["dome"], flat_foot=bool(o["flat_foot"])))
    return shapes
