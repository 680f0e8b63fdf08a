"""Phantom populations with a known ideal correspondence (paper §7.1, Table 1, Fig. 7).

:func:`make_population` draws ``n`` analytic shapes of one kind (their shape
parameters vary across the population), remeshes each to an irregular
triangulation (:func:`~igl_tubecorr.phantoms.mesher.remesh`) and puts it in a
random rigid pose. The :class:`PhantomPopulation` keeps the analytic shapes
and the poses, so the *ideal* correspondence (equal cylinder parameters on
every shape) can be evaluated anywhere: :meth:`PhantomPopulation.ideal_points`
and :meth:`PhantomPopulation.ideal_landmarks`.

Randomness: shape ``i`` of a population depends only on ``(seed, kind, i)``
and the options, not on ``n``: the first 10 shapes of ``n=30`` are the
shapes of ``n=10``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from igl_tubecorr._geometry import TWO_PI
from igl_tubecorr._io import write_json, write_npz
from igl_tubecorr._tol import tol
from igl_tubecorr.errors import OptionError, ResultFolderError
from igl_tubecorr.mesh import read_mesh, write_mesh
from igl_tubecorr.phantoms.mesher import mesh_quality, remesh
from igl_tubecorr.phantoms.shapes import SHAPES as _ANALYTIC_SHAPES
from igl_tubecorr.phantoms.vessels import VESSEL_DEFAULTS, RoundVessel, draw_vessel_params

logger = logging.getLogger(__name__)

KINDS = ("disks", "beams", "cylinders", "vessels")
#: the shape class of each kind
SHAPES = {**_ANALYTIC_SHAPES, RoundVessel.kind: RoundVessel}

#: file written beside the meshes
INDEX_FILE = "phantoms.json"
#: per-vertex exact ideal parameters of the written meshes
VERTEX_PARAMS_FILE = "phantoms_vertex_params.npz"
FORMAT_VERSION = 1

#: default population options of each kind (lengths in mm, angles in degrees)
DEFAULTS = {
    "disks": {
        "length": 100.0,
        "radius": 10.0,
        "disk_radius": 20.0,
        "thickness": 4.0,
        "fillet": 1.0,
        # the disk's mid-plane, as a fraction of the length, uniform in this range
        "position_range": (0.2, 0.8),
    },
    "beams": {
        "length": 100.0,
        "corner_radius": 1.5,
        "width_range": (10.0, 20.0),
        "depth_range": (10.0, 20.0),
    },
    "cylinders": {
        "length": 100.0,
        "width_range": (14.0, 26.0),
        "height_range": (14.0, 26.0),
        "bend_range_deg": (0.0, 90.0),
    },
    "vessels": VESSEL_DEFAULTS,
}


def _kind_index(kind):
    if kind not in KINDS:
        raise OptionError(f"unknown phantom kind {kind!r}; expected one of {', '.join(KINDS)}")
    return KINDS.index(kind)


def _options(kind, given):
    opts = dict(DEFAULTS[kind])
    unknown = sorted(set(given) - set(opts))
    if unknown:
        raise OptionError(
            f"unknown option(s) {', '.join(unknown)} for {kind} phantoms; "
            f"valid options: {', '.join(sorted(opts))}"
        )
    for k, v in given.items():
        if k.endswith("_range") or k.endswith("_range_deg"):
            lo, hi = (float(x) for x in v)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise OptionError(f"{k} must be a (low, high) pair with low <= high; got {v}")
            opts[k] = (lo, hi)
        else:
            opts[k] = float(v)
    return opts


def _draw_params(kind, opts, rng):
    """The shape parameters of one shape (keyword arguments of its class)."""
    if kind == "disks":
        lo, hi = opts["position_range"]
        return {
            "position": float(opts["length"] * rng.uniform(lo, hi)),
            "length": opts["length"],
            "radius": opts["radius"],
            "disk_radius": opts["disk_radius"],
            "thickness": opts["thickness"],
            "fillet": opts["fillet"],
        }
    if kind == "beams":
        return {
            "width": float(rng.uniform(*opts["width_range"])),
            "depth": float(rng.uniform(*opts["depth_range"])),
            "length": opts["length"],
            "corner_radius": opts["corner_radius"],
        }
    if kind == "vessels":
        return draw_vessel_params(opts, rng)
    lo, hi = opts["bend_range_deg"]
    return {
        "width": float(rng.uniform(*opts["width_range"])),
        "height": float(rng.uniform(*opts["height_range"])),
        "bend": float(np.radians(rng.uniform(lo, hi))),
        "length": opts["length"],
    }


def random_rotation(rng):
    """A rotation matrix ``(3, 3)`` uniform on SO(3) (normalized Gaussian quaternion)."""
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _centre(shape):
    """Area-weighted centroid of the analytic surface (midpoint rule), ``(3,)``."""
    u0 = (np.arange(64) + 0.5) * (TWO_PI / 64)
    t = (np.arange(256) + 0.5) / 256
    U = np.column_stack([np.repeat(u0, t.size), np.tile(t, u0.size)])
    X = shape._surface(U[:, 0], U[:, 1])
    D = shape._derivatives(U[:, 0], U[:, 1])
    w = np.linalg.norm(np.cross(D[:, :, 0], D[:, :, 1]), axis=1)
    return (w[:, None] * X).sum(axis=0) / w.sum()


def _apply(pose, X):
    return X @ pose[:3, :3].T + pose[:3, 3]


class PhantomPopulation:
    """A population of phantom tubes and its ideal correspondence.

    Attributes
    ----------
    kind : str
        ``"disks"``, ``"beams"`` or ``"cylinders"``.
    names : list of str
        ``<kind>_000``, ``<kind>_001``, ...
    shapes : list of AnalyticTube
        The analytic shapes, in their analytic frame.
    meshes : list of (V, F)
        The posed irregular meshes, ``V (n_v, 3)`` float64, ``F (n_f, 3)``
        int64, outward oriented.
    vertex_params : list of (n_v, 2) float64
        Each mesh vertex's exact ideal parameter ``(u0, t)``, ``t = u1 / h``
        in ``[0, 1]`` (use :meth:`vertex_u` for ``u1`` at a given height).
    poses : (n, 4, 4) float64
        Rigid motions, analytic frame -> posed: ``X_posed = R X + t``.
    params : list of dict
        Per-shape shape parameters (``shapes[i].params``).
    seed : int
    options : dict
        The population options (``n_vertices``, ``translation`` and the
        kind's shape options).
    twin_of : (n,) int64
        ``twin_of[i]`` is the shape that shape ``i`` is a remeshed twin of
        (the same surface, another triangulation and pose), or -1.
    """

    def __init__(self, kind, shapes, meshes, vertex_params, poses, *, seed, options,
                 twin_of=None):
        self.kind = kind
        self.shapes = list(shapes)
        self.meshes = list(meshes)
        self.vertex_params = list(vertex_params)
        self.poses = np.ascontiguousarray(poses, dtype=np.float64)
        self.seed = seed
        self.options = dict(options)
        self.names = [f"{kind}_{i:03d}" for i in range(len(self.shapes))]
        n = len(self.shapes)
        self.twin_of = np.full(n, -1, np.int64) if twin_of is None else np.asarray(
            twin_of, dtype=np.int64)

    def __len__(self):
        return len(self.shapes)

    def __repr__(self):
        return f"PhantomPopulation(kind={self.kind!r}, n={len(self)}, seed={self.seed})"

    @property
    def params(self):
        return [s.params for s in self.shapes]

    def _check_index(self, i):
        i = int(i)
        if not 0 <= i < len(self.shapes):
            raise OptionError(f"shape index {i} out of range; the population has {len(self)}")
        return i

    def surface(self, i, U, *, height=TWO_PI):
        """Points of shape ``i`` at cylinder parameters ``U`` in its analytic (unposed) frame.

        Parameters
        ----------
        i : int
        U : (m, 2) array_like
            ``u0`` the angle (mod ``2 pi``), ``u1`` in ``[0, height]``.
        height : float, default=2*pi

        Returns
        -------
        X : (m, 3) float64
        """
        return self.shapes[self._check_index(i)].evaluate(U, height=height)

    def ideal_points(self, i, U, *, height=TWO_PI):
        """Posed points ``(m, 3)`` of shape ``i`` at ``U``: ``poses[i]`` applied to :meth:`surface`.

        Equal ``U`` on two shapes are ideally corresponding points.
        """
        i = self._check_index(i)
        return _apply(self.poses[i], self.surface(i, U, height=height))

    def ideal_landmarks(self, U, *, height=TWO_PI, posed=True):
        """Ideal landmarks of every shape at ``U``: ``(n, m, 3)`` float64.

        ``ideal_landmarks(U)[i, k]`` is the point of shape ``i`` at ``U[k]``,
        in the pose of its mesh (``posed=True``, default) or in the common
        analytic frame (``posed=False``). The ideal correspondence's model is
        built from the posed landmarks after rigid alignment, as for any
        correspondence.
        """
        point = self.ideal_points if posed else self.surface
        return np.stack([point(i, U, height=height) for i in range(len(self))])

    def vertex_u(self, i, *, height=TWO_PI):
        """Exact ideal parameters ``(u0, u1)`` of the vertices of mesh ``i``: ``(n_v, 2)``."""
        T = self.vertex_params[self._check_index(i)].copy()
        T[:, 1] *= float(height)
        return T

    def unposed_mesh(self, i):
        """Mesh ``i`` in the analytic frame: ``(V, F)``, ``V`` exactly on the surface."""
        i = self._check_index(i)
        T = self.vertex_params[i]
        return self.shapes[i]._surface(T[:, 0], T[:, 1]), self.meshes[i][1]

    def quality(self, i):
        """:func:`~igl_tubecorr.phantoms.mesher.mesh_quality` of mesh ``i`` (a dict)."""
        return mesh_quality(*self.meshes[self._check_index(i)])

    # -- files -------------------------------------------------------------------------

    def save(self, directory):
        """Write the meshes and the ideal correspondence into ``directory``.

        Writes ``<name>.ply`` per shape (posed mesh), ``phantoms.json`` (kind,
        seed, n, options, per-shape name, class, parameters and pose: all
        that is needed to rebuild the ideal map) and
        ``phantoms_vertex_params.npz`` (each vertex's exact ideal parameter
        ``(u0, t)``, arrays named after the shapes). Every file is written
        atomically.

        Returns
        -------
        list of pathlib.Path
            The mesh files written.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        paths = []
        for name, (V, F) in zip(self.names, self.meshes, strict=True):
            path = directory / f"{name}.ply"
            write_mesh(path, V, F)
            paths.append(path)
        write_npz(
            directory / VERTEX_PARAMS_FILE, **dict(zip(self.names, self.vertex_params, strict=True))
        )
        index = {
            "format": "igl_tubecorr phantoms",
            "version": FORMAT_VERSION,
            "kind": self.kind,
            "seed": self.seed,
            "n": len(self),
            "options": {k: list(v) if isinstance(v, tuple) else v for k, v in self.options.items()},
            "parameter_convention": (
                "U = (u0, u1), u0 in [0, 2pi), u1 in [0, h]; equal U is the ideal "
                "correspondence; pose maps the analytic frame to the mesh file's frame"
            ),
            "shapes": [
                {
                    "name": name,
                    "file": f"{name}.ply",
                    "class": type(shape).__name__,
                    "params": shape.params,
                    "pose": pose.tolist(),
                    "twin_of": int(twin),
                }
                for name, shape, pose, twin in zip(
                    self.names, self.shapes, self.poses, self.twin_of, strict=True)
            ],
        }
        write_json(directory / INDEX_FILE, index)
        logger.info("wrote %d %s phantoms to %s", len(self), self.kind, directory)
        return paths

    @classmethod
    def load(cls, directory):
        """Read a folder written by :meth:`save`.

        Raises
        ------
        ResultFolderError
            If ``phantoms.json`` or a mesh file is missing or of another format.
        """
        directory = Path(directory)
        index_path = directory / INDEX_FILE
        if not index_path.is_file():
            raise ResultFolderError(
                f"{directory} is not a phantom folder: {INDEX_FILE} not found "
                f"(write one with `tubecorr phantoms KIND --out {directory}`)"
            )
        try:
            index = json.loads(index_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise ResultFolderError(f"cannot read {index_path}: {e}") from e
        if index.get("format") != "igl_tubecorr phantoms" or index.get("version") != FORMAT_VERSION:
            raise ResultFolderError(
                f"{index_path} is not a phantom index of version {FORMAT_VERSION} "
                f"(found format {index.get('format')!r}, version {index.get('version')!r})"
            )
        try:
            return cls._from_index(directory, index_path, index)
        except (KeyError, TypeError, IndexError) as e:
            raise ResultFolderError(
                f"{index_path} is incomplete or malformed ({type(e).__name__}: {e}); "
                "rewrite the folder with `tubecorr phantoms`"
            ) from e

    @classmethod
    def _from_index(cls, directory, index_path, index):
        kind = index["kind"]
        if kind not in SHAPES:
            raise ResultFolderError(
                f"{index_path} names an unknown phantom kind {kind!r}; "
                f"expected one of {', '.join(KINDS)}"
            )
        shape_cls = SHAPES[kind]
        vp_path = directory / VERTEX_PARAMS_FILE
        if not vp_path.is_file():
            raise ResultFolderError(f"phantom folder {directory} lacks {VERTEX_PARAMS_FILE}")
        shapes, meshes, vps, poses = [], [], [], []
        with np.load(vp_path) as vparams:
            for entry in index["shapes"]:
                shapes.append(shape_cls(**entry["params"]))
                pose = np.array(entry["pose"], dtype=np.float64)
                if pose.shape != (4, 4):
                    raise ResultFolderError(
                        f"pose of {entry['name']} in {index_path} has shape {pose.shape}; "
                        "expected (4, 4)"
                    )
                poses.append(pose)
                path = directory / entry["file"]
                if not path.is_file():
                    raise ResultFolderError(
                        f"phantom mesh {path} listed in {index_path} is missing"
                    )
                meshes.append(read_mesh(path))
                if entry["name"] not in vparams:
                    raise ResultFolderError(
                        f"vertex parameters of {entry['name']} not found in {vp_path}"
                    )
                vps.append(np.asarray(vparams[entry["name"]], dtype=np.float64))
                if len(vps[-1]) != len(meshes[-1][0]):
                    raise ResultFolderError(
                        f"{path} has {len(meshes[-1][0])} vertices but {vp_path} holds "
                        f"{len(vps[-1])} vertex parameters for it"
                    )
        options = {k: tuple(v) if isinstance(v, list) else v for k, v in index["options"].items()}
        twin_of = [int(entry.get("twin_of", -1)) for entry in index["shapes"]]
        return cls(kind, shapes, meshes, vps, np.stack(poses), seed=index["seed"], options=options,
                   twin_of=twin_of)


def make_population(
    kind,
    n=30,
    *,
    seed=0,
    n_vertices=3000,
    translation=40.0,
    n_relax=8,
    progress=False,
    twins=0,
    **options,
):
    """A population of ``n`` phantom tubes of one kind in random rigid poses (paper §7.1).

    Parameters
    ----------
    kind : {"disks", "beams", "cylinders", "vessels"}
        ``disks``: tubes carrying a thin flange whose axial position varies
        (uniform over ``position_range``, default the middle 60% of the
        length); ``beams``: straight tubes of rounded-rectangular section,
        width and depth each uniform in ``width_range`` / ``depth_range``
        (default 10–20 mm); ``cylinders``: tubes of elliptic section around a
        circular-arc centreline, the ellipse's width and height uniform in
        ``width_range`` / ``height_range`` (default 14–26 mm) and the bend
        uniform in ``bend_range_deg`` (default 0–90 degrees). All are 100 mm
        long by default; ``vessels``: round tubes on a helical arch with two
        side bumps and a dimple at fixed angles of a rotation-minimizing
        frame (:mod:`igl_tubecorr.phantoms.vessels`). See
        :mod:`igl_tubecorr.phantoms.shapes` for each map and its ideal
        correspondence.
    n : int, default=30
        Number of shapes (the paper uses 30).
    seed : int, default=0
        Shape ``i`` depends only on ``(seed, kind, i)`` and the options.
    n_vertices : int, default=3000
        Approximate vertex count of each irregular mesh.
    translation : float, default=40.0
        The pose's translation is uniform in ``[-translation, translation]^3``
        (mm); its rotation is uniform on SO(3). The pose rotates about the
        shape's area centroid, then translates.
    n_relax : int, default=8
        Relaxation steps of the mesher (fewer: faster, less regular triangles).
    progress : bool, default=False
        Show a tqdm bar on stderr.
    twins : int, default=0
        Append remeshed twins of the first ``twins`` shapes: shape ``n + j``
        is shape ``j``'s surface with another irregular triangulation and
        another pose (``twin_of[n + j] == j``); their correspondence should
        coincide on the surface.
    **options
        Shape options of the kind (see ``DEFAULTS[kind]``), e.g.
        ``position_range=(0.3, 0.7)``, ``width_range=(12, 18)``,
        ``bend_range_deg=(0, 45)``, ``length=80``.

    Returns
    -------
    PhantomPopulation

    Examples
    --------
    >>> pop = make_population("disks", 3, n_vertices=500)
    >>> len(pop.meshes), pop.poses.shape
    (3, (3, 4, 4))
    >>> pop.ideal_landmarks([[0.0, 1.0], [1.0, 2.0]]).shape
    (3, 2, 3)
    """
    k = _kind_index(kind)
    n = int(n)
    if n < 1:
        raise OptionError(f"a phantom population needs n >= 1 shapes; got {n}")
    seed = int(seed)
    if seed < 0:
        raise OptionError(f"seed must be a non-negative integer; got {seed}")
    translation = float(translation)
    if not np.isfinite(translation) or translation < 0:
        raise OptionError(f"translation must be a non-negative number (mm); got {translation}")
    twins = int(twins)
    if not 0 <= twins <= n:
        raise OptionError(f"twins must be between 0 and n={n}; got {twins}")
    opts = _options(kind, options)
    shape_cls = SHAPES[kind]
    shapes, meshes, vps, poses = [], [], [], []
    twin_of = np.array([-1] * n + list(range(twins)), dtype=np.int64)
    it = range(n + twins)
    if progress:
        it = tqdm(it, desc=f"{kind} phantoms", unit="shape")
    for i in it:
        src, twin = (i, 0) if i < n else (i - n, 2)
        rng_shape = np.random.default_rng([seed, k, src, 0])
        rng_pose = np.random.default_rng([seed, k, src, 1 + twin])
        rng_mesh = np.random.default_rng([seed, k, src, 2 + twin])
        shape = shape_cls(**_draw_params(kind, opts, rng_shape))
        V, F, T = remesh(shape, n_vertices, rng=rng_mesh, n_relax=n_relax)
        if tol.strict:
            q = mesh_quality(V, F)
            if not (
                q["euler"] == 0
                and q["n_boundary_loops"] == 2
                and q["manifold"]
                and q["consistent"]
                and q["n_components"] == 1
                and q["min_area"] > 0
            ):
                raise RuntimeError(f"phantom {kind} {i} is not a valid tube: {q}")
        R = random_rotation(rng_pose)
        t = rng_pose.uniform(-translation, translation, 3)
        pose = np.eye(4)
        pose[:3, :3] = R
        pose[:3, 3] = t - R @ _centre(shape)
        shapes.append(shape)
        meshes.append((np.ascontiguousarray(_apply(pose, V)), F))
        vps.append(T)
        poses.append(pose)
    options_out = {
        "n_vertices": int(n_vertices),
        "translation": translation,
        "n_relax": int(n_relax),
        "twins": twins,
        **opts,
    }
    pop = PhantomPopulation(
        kind, shapes, meshes, vps, np.stack(poses), seed=seed, options=options_out,
        twin_of=twin_of,
    )
    logger.info("made %r", pop)
    return pop
