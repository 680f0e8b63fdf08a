"""The result of a correspondence run, as objects and as a folder (paper §2, eq. 2).

:class:`CorrespondenceResult` holds, for every shape ``i`` of a population,
the tube-ready mesh with its cylindrical parametrization (a
``ParamShape``) and the optimized transform (a ``ShapeState``: end swap,
parameter-space rotation, reparametrization ``rho`` and rigid pose). From
them it derives

- the corresponded shapes: the common triangulation of the cylinder
  (:func:`~igl_tubecorr.correspondence.template.cylinder_template`) mapped
  through each shape, vertex ``k`` the same point on every shape;
- the per-vertex correspondence coordinates of every input mesh (the inverse
  of the shape's parameter map at its vertices);
- the point map between two meshes, ``q = x_j o x_i^{-1}(p)`` (§2);
- the shape model of the aligned corresponded shapes.

:meth:`CorrespondenceResult.save` writes the result folder described in
``ARCHITECTURE.md`` and :meth:`CorrespondenceResult.load` reads it back.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from pathlib import Path

import igl
import numpy as np

from igl_tubecorr import _io
from igl_tubecorr._geometry import angle_diff, barycentric, wrap_angle
from igl_tubecorr.bspline import uniform_parameters
from igl_tubecorr.correspondence import caps as _caps
from igl_tubecorr.correspondence.template import (
    EDGE_FACTOR,
    MAX_TEMPLATE_VERTICES,
    add_caps,
    cylinder_template,
    population_template,
)
from igl_tubecorr.correspondence.transforms import (  # noqa: F401 (re-exported)
    ParamShape,
    ShapeState,
    _param_residual,
    invert_param_map,
)
from igl_tubecorr.errors import ResultFolderError, TubecorrError
from igl_tubecorr.mesh import read_mesh, write_mesh
from igl_tubecorr.model import ShapeModel
from igl_tubecorr.parametrization.locate import Locator, interpolate

log = logging.getLogger(__name__)

#: faces of the shapes whose point-location trees a result keeps (about 0.25 kB a face:
#: 200 beams of 6k faces, 1.2M, raised the run's peak by 0.3 GB; beyond, they are rebuilt)
LOCATOR_FACES = 1_500_000

#: the result folder's format version (``correspondence.json["format_version"]``).
#: 1: the first layout (key ``"format"``); 2: adds ``rigid.npz``, the rigid
#: stage's result, and the key ``"format_version"``.
FORMAT_VERSION = 2
#: the versions :class:`ResultFolder` reads
READABLE_VERSIONS = (1, 2)

#: the sub-folders and files of a result folder written by :meth:`CorrespondenceResult.save`
LAYOUT = ("inputs", "corresponded", "coords", "model.npz", "rigid.npz", "correspondence.json")

#: where ``correspond`` writes in its folder (``_io.OutputFolder`` places): with
#: ``overwrite`` or ``resume``, a file there that the folder's manifest does not
#: list is refused, named
RESULT_PLACES = ("inputs/", "corresponded/", "coords/", "checkpoints/", "model.npz",
                 "rigid.npz", "correspondence.json")

#: what a damaged folder's error says to do
WAY_OUT = ("the folder is damaged or not written by this version: run 'tubecorr correspond' "
           "on it again with --overwrite to start again")

#: shapes and dtypes of the arrays of ``model.npz`` this version promises (checked
#: by :meth:`ResultFolder.model`; see ``igl_tubecorr._io.read_npz``)
MODEL_SPEC = {
    "aligned": ("f", ("n_s", "n_t", 3)), "poses": ("f", ("n_s", 4, 4)),
    "faces": ("i", (None, 3)), "mean": ("f", ("n_t", 3)), "modes": ("f", ("k", "n_t", 3)),
    "variances": ("f", ("k",)), "template_u": ("f", ("n_t", 2)),
    "landmarks_u": ("f", (None, 2)), "height": ("f", ()), "names": ("U", ("n_s",)),
}

#: arrays every ``model.npz`` has (:meth:`ResultFolder.model` checks them)
MODEL_KEYS = ("aligned", "poses", "faces")
#: arrays of ``rigid.npz``: the rigid stage's aligned shapes and poses on the
#: same template, and its per-shape states (``ShapeState`` fields, ``rho = None``)
RIGID_KEYS = ("aligned", "poses", "names", "swap", "center", "q", "t", "phi", "height")
#: their shapes and dtypes (see ``igl_tubecorr._io.read_npz``)
RIGID_SPEC = {"aligned": ("f", ("n_s", "n_t", 3)), "poses": ("f", ("n_s", 4, 4)),
              "names": ("U", ("n_s",)), "swap": ("b", ("n_s",)), "center": ("f", ("n_s", 3)),
              "q": ("f", ("n_s", 4)), "t": ("f", ("n_s", 3)), "phi": ("f", ("n_s",)),
              "height": ("f", ())}


def read_npz(path, *, what=None):
    """All arrays of an ``.npz`` file as a dict (no pickles).

    Raises :class:`ResultFolderError` when the file is missing (naming
    ``what`` it should be) or unreadable.
    """
    path = Path(path)
    if not path.is_file():
        raise ResultFolderError(
            f"{path} not found; expected the {what or path.name} written by "
            f"'tubecorr correspond'")
    # a truncated or corrupt file (BadZipFile, zlib.error, ...): one line naming it
    return _io.read_npz(path, way_out=WAY_OUT)


def check_model_arrays(d, path, *, min_shapes=3):
    """Check and coerce the arrays of a ``model.npz`` (``aligned``, ``poses``, ``faces``)."""
    missing = [k for k in MODEL_KEYS if k not in d]
    if missing:
        raise ResultFolderError(
            f"{path} lacks {', '.join(missing)}; expected arrays {', '.join(MODEL_KEYS)} "
            f"(re-run 'tubecorr correspond' with this version)")
    # every array the folder's version promises, with its shape and dtype
    d.update(_io.check_arrays(d, {k: v for k, v in MODEL_SPEC.items() if k in d}, path,
                              way_out=WAY_OUT))
    F = d["faces"]
    if F.size and (F.min() < 0 or F.max() >= d["aligned"].shape[1]):
        raise ResultFolderError(
            f"{path}: 'faces' index vertices {int(F.min())}..{int(F.max())}, but the shapes "
            f"have {d['aligned'].shape[1]} points; {WAY_OUT}")
    X = np.ascontiguousarray(d["aligned"], dtype=np.float64)
    if X.ndim != 3 or X.shape[2] != 3 or len(X) < min_shapes:
        raise ResultFolderError(
            f"{path}: 'aligned' must be (n_s >= {min_shapes}, n_t, 3); found {X.shape}")
    d["aligned"] = X
    d["poses"] = np.ascontiguousarray(d["poses"], dtype=np.float64)
    if d["poses"].shape != (len(X), 4, 4):
        raise ResultFolderError(
            f"{path}: 'poses' must be ({len(X)}, 4, 4); found {d['poses'].shape}")
    d["faces"] = np.ascontiguousarray(d["faces"], dtype=np.int64)
    return d


class ResultFolder:
    """The files of a result folder (layout and format in ARCHITECTURE.md).

    The one place that knows where each part of a folder lives and how it is
    read; :meth:`CorrespondenceResult.save` writes through it, and
    :meth:`CorrespondenceResult.load` and ``igl_tubecorr.evaluation`` read
    through it. Every reader raises :class:`ResultFolderError` naming the
    missing or bad file.
    """

    def __init__(self, path):
        self.path = Path(path)

    def __repr__(self):
        return f"ResultFolder({str(self.path)!r})"

    # ----------------------------------------------------- where things are
    @property
    def info_path(self):
        return self.path / "correspondence.json"

    @property
    def model_path(self):
        return self.path / "model.npz"

    @property
    def rigid_path(self):
        return self.path / "rigid.npz"

    # a name read from a folder is input: it must be a plain file name, or the path
    # would leave the folder (``../../outside/secret``)
    def input_path(self, name):
        return self.path / "inputs" / f"{self._plain(name)}.ply"

    def corresponded_path(self, name):
        return self.path / "corresponded" / f"{self._plain(name)}.ply"

    def coords_path(self, name):
        return self.path / "coords" / f"{self._plain(name)}.npz"

    def _plain(self, name):
        return _io.check_plain_name(name, what="shape name", where=self.path)

    # -------------------------------------------------------------- reading
    def check_exists(self):
        """``self``; :class:`ResultFolderError` if the folder does not exist."""
        if not self.path.is_dir():
            raise ResultFolderError(
                f"result folder {self.path} not found; give the --out folder of "
                f"'tubecorr correspond'")
        return self

    @staticmethod
    def version(info):
        """The format version of a parsed ``correspondence.json`` (None if it has none)."""
        return info.get("format_version", info.get("format"))

    def info(self, *, required=True):
        """``correspondence.json`` as a dict, its format version checked.

        With ``required=False`` a missing file gives ``{}`` and a file without
        a version number is accepted (folders assembled by hand).
        """
        js = self.info_path
        if not js.is_file():
            if not required:
                return {}
            raise ResultFolderError(
                f"{self.path} is not a complete correspondence result: correspondence.json is "
                f"missing (run 'tubecorr correspond ... --out {self.path}', or --resume it)")
        info = _io.read_json(js, way_out=WAY_OUT)
        if not isinstance(info, dict):
            raise ResultFolderError(f"{js} must hold a JSON object; found {type(info).__name__}")
        names = info.get("names", [])
        if not isinstance(names, list):
            raise ResultFolderError(f"{js}: 'names' must be a list of shape names; {WAY_OUT}")
        for name in names:
            _io.check_plain_name(name, what="shape name", where=js)
        version = self.version(info)
        if version not in READABLE_VERSIONS and (required or version is not None):
            raise ResultFolderError(
                f"{js} has format version {version!r}; this version of igl_tubecorr reads "
                f"versions {list(READABLE_VERSIONS)} (re-run the correspondence)")
        return info

    def model(self, *, min_shapes=3):
        """The arrays of ``model.npz`` (``aligned``, ``poses``, ``faces`` checked)."""
        return check_model_arrays(read_npz(self.model_path, what="model.npz"),
                                  self.model_path, min_shapes=min_shapes)

    def rigid(self):
        """The arrays of ``rigid.npz`` (:data:`RIGID_KEYS`), or None if the folder has none.

        Folders of format version 1 have none.
        """
        if not self.rigid_path.is_file():
            return None
        d = read_npz(self.rigid_path, what="rigid.npz")
        missing = [k for k in RIGID_KEYS if k not in d]
        if missing:
            raise ResultFolderError(
                f"{self.rigid_path} lacks {', '.join(missing)}; expected arrays "
                f"{', '.join(RIGID_KEYS)} (re-run 'tubecorr correspond')")
        # the shapes and dtypes this version writes (a received folder is input)
        d.update(_io.check_arrays(d, RIGID_SPEC, self.rigid_path, way_out=WAY_OUT))
        for k in ("names",):
            for name in d[k]:
                self._plain(str(name))
        return d

    def rigid_states(self):
        """The rigid stage's ``ShapeState`` of every shape (from ``rigid.npz``), or None."""
        d = self.rigid()
        if d is None:
            return None
        h = float(d["height"])
        return [ShapeState(swap=bool(d["swap"][i]), center=d["center"][i], q=d["q"][i],
                           t=d["t"][i], phi=float(d["phi"][i]), height=h)
                for i in range(len(d["swap"]))]

    def input_mesh(self, name):
        """``(V, F)`` of ``inputs/<name>.ply``."""
        p = self.input_path(name)
        if not p.is_file():
            raise ResultFolderError(
                f"{p} not found; the folder holds the input meshes as inputs/<name>.ply for "
                f"every shape")
        return read_mesh(p)

    # -------------------------------------------------------------- writing
    def write_rigid(self, names, aligned, poses, states, *, write_npz=_io.write_npz):
        """Write ``rigid.npz`` (atomically, or with ``write_npz`` of a batch): the rigid
        stage's shapes, poses and states."""
        write_npz(
            self.rigid_path, aligned=np.asarray(aligned, dtype=np.float64),
            poses=np.asarray(poses, dtype=np.float64), names=np.array(list(names)),
            swap=np.array([bool(s.swap) for s in states]),
            center=np.array([s.center for s in states], dtype=np.float64),
            q=np.array([s.q for s in states], dtype=np.float64),
            t=np.array([s.t for s in states], dtype=np.float64),
            phi=np.array([s.phi for s in states], dtype=np.float64),
            height=np.float64(states[0].height))


def _face_parameters(F, u, faces, bary):
    """Mesh parameters of points given by face and barycentric coordinates.

    The corners' angles are unwrapped relative to the first corner before
    interpolating (seam-aware), and the result wrapped to ``[0, 2 pi)``.
    """
    c = u[F[faces]]  # (n, 3, 2)
    c0 = c[:, :1, 0]
    c[:, :, 0] = c0 + angle_diff(c[:, :, 0] - c0)
    P = np.einsum("nk,nkd->nd", bary, c)
    P[:, 0] = wrap_angle(P[:, 0])
    return P


def unique_names(names):
    """Make names unique and file-safe: ``["a", "a", "b"] -> ["a", "a_2", "b"]``
    (the last steps of the one naming rule, :func:`igl_tubecorr._io.output_names`)."""
    return _io.unique([_io.file_safe(n) for n in names])


class CorrespondenceResult:
    """Dense correspondence of a population of tubes, with its model (§2, eq. 2).

    Parameters
    ----------
    names : list of str
        One unique, file-safe name per shape.
    shapes : list of ParamShape
        The tube-ready meshes ``(V, F)`` in their input pose and units with
        their cylindrical parametrization ``u`` (``(n_v, 2)``).
    states : list of ShapeState
        The optimized transforms (pose, end swap, rotation ``phi``, ``rho``).
    info : dict
        Options, MDL per stage, iterations, timings and versions (what
        ``correspondence.json`` holds).
    template : "auto", tuple (n_around, n_along or None) or dict, default="auto"
        The common triangulation. ``"auto"``: spread evenly over the mean
        shape's surface (:func:`~igl_tubecorr.correspondence.template.population_template`)
        with 3/4 of the inputs' median edge length, at most ``max_template_vertices``
        vertices; a tuple: the regular grid of ``cylinder_template``; a dict
        ``{"u": (n_t, 2), "faces": (n_f, 3)}``: given (e.g. read back from a
        folder). When every shape is a punctured closed input (its
        ``ParamShape.caps`` set), the template is closed: cap patches in
        extended coordinates (:mod:`igl_tubecorr.correspondence.caps`).
    rigid_states : list of ShapeState, optional
        The rigid stage's transforms (§5): saved as ``rigid.npz`` so that the
        rigid correspondence can be evaluated next to the final one
        (:meth:`rigid`).
    max_template_vertices : int, default=20000
        Memory bound of the ``"auto"`` template.

    Attributes
    ----------
    height : float
    closed : bool
        The shapes are closed (the template and the corresponded meshes too).
    template_u : (n_t, 2) float64
        Common (extended) parameters of the template's vertices.
    template_faces : (n_f, 3) int64
    """

    def __init__(self, names, shapes, states, info=None, *, template="auto",
                 rigid_states=None, max_template_vertices=MAX_TEMPLATE_VERTICES):
        if not (len(names) == len(shapes) == len(states)):
            raise TubecorrError(
                f"names, shapes and states must have one entry per shape; found "
                f"{len(names)}, {len(shapes)} and {len(states)}")
        if len(set(names)) != len(names):
            raise TubecorrError(f"shape names must be unique; found {list(names)}")
        self.names = list(names)
        self.shapes = list(shapes)
        self.states = list(states)
        self.info = dict(info or {})
        self.height = float(shapes[0].height) if shapes else 2 * np.pi
        self._set_template(template, max_template_vertices)
        if rigid_states is not None and len(rigid_states) != len(shapes):
            raise TubecorrError(
                f"rigid_states must have one entry per shape; found {len(rigid_states)} for "
                f"{len(shapes)} shapes")
        self.rigid_states = None if rigid_states is None else list(rigid_states)
        self._cache = {}
        # the point-location trees of the shapes' parametrizations, kept while their
        # faces stay within LOCATOR_FACES (the rigid result of :meth:`rigid` shares them:
        # the same shapes)
        self._locators = OrderedDict()

    # ------------------------------------------------------------ template
    def _set_template(self, template, max_template_vertices):
        with_caps = [getattr(s, "caps", None) is not None for s in self.shapes]
        self.closed = bool(with_caps) and all(with_caps)
        if any(with_caps) and not self.closed:
            # recorded in correspondence.json (for the report); warned once per result
            mixed = {"closed": sum(with_caps), "open": len(with_caps) - sum(with_caps)}
            if self.info.get("caps_left_out") != mixed:
                log.warning("%d of %d shapes are closed and %d open: the common triangulation "
                            "is an open tube, the caps are left out", mixed["closed"],
                            len(with_caps), mixed["open"])
            self.info["caps_left_out"] = mixed
        self.max_template_vertices = int(max_template_vertices)
        self._template_info = {}
        if isinstance(template, str):
            if template != "auto":
                raise TubecorrError(f"template must be 'auto', (n_around, n_along) or "
                                    f"{{'u': ..., 'faces': ...}}; got {template!r}")
            self._template_spec = "auto"
            self._template_arrays = None
        elif isinstance(template, dict):
            self._template_spec = "given"
            self._template_arrays = (np.ascontiguousarray(template["u"], dtype=np.float64),
                                     np.ascontiguousarray(template["faces"], dtype=np.int64))
            self._template_info = dict(template.get("info") or {})
        else:
            self._template_spec = (int(template[0]),
                                   None if template[1] is None else int(template[1]))
            U, Ft = cylinder_template(self.height, n_around=self._template_spec[0],
                                      n_along=self._template_spec[1])
            if self.closed:
                U, Ft = add_caps(U, Ft, self.height)
            self._template_arrays = (U, Ft)
            self._template_info = {"kind": "regular", "n_around": self._template_spec[0],
                                   "n_along": self._template_spec[1]}

    @property
    def template(self):
        """What rebuilds this result's common triangulation: ``(n_around, n_along)``
        for the regular grid, else ``{"u", "faces", "info"}`` (the arrays)."""
        if isinstance(self._template_spec, tuple):
            return self._template_spec
        return {"u": self.template_u, "faces": self.template_faces,
                "info": self.template_info}

    @property
    def template_u(self):
        return self._template()[0]

    @property
    def template_faces(self):
        return self._template()[1]

    @property
    def template_info(self):
        """How the template was made (kind, edge length, vertex count)."""
        self._template()
        return dict(self._template_info)

    def input_edge_length(self):
        """Median edge length of the input meshes (caps included), the median over shapes."""
        meds = []
        for i in range(len(self)):
            V, F, _ = self.input_surface(i)
            e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
            meds.append(float(np.median(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1))))
        return float(np.median(meds))

    def mean_points(self, W):
        """The mean of the aligned shapes at common parameters ``W``, model frame."""
        W = np.ascontiguousarray(W, dtype=np.float64)
        acc = np.zeros((len(W), 3))
        for i, st in enumerate(self.states):
            acc += st.to_model(self.sample(i, W))
        return acc / max(len(self), 1)

    def _template(self):
        if self._template_arrays is None:
            edge = self.input_edge_length()
            U, Ft, info = population_template(
                self.mean_points, self.height, closed=self.closed,
                edge_length=EDGE_FACTOR * edge, max_vertices=self.max_template_vertices)
            self._template_arrays = (U, Ft)
            self._template_info = {"kind": "mean-surface", "input_edge_length": edge, **info}
            log.info("common triangulation: %d vertices spread over the mean surface "
                     "(edge %.4g, inputs' median edge %.4g)", len(U), info["edge_length"], edge)
        return self._template_arrays

    def __len__(self):
        return len(self.shapes)

    def __repr__(self):
        return (f"CorrespondenceResult({len(self)} shapes, template "
                f"{len(self.template_u)} vertices, height {self.height:.4g})")

    def _index(self, i):
        if isinstance(i, str):
            if i not in self.names:
                raise TubecorrError(f"no shape named {i!r}; the names are {self.names}")
            return self.names.index(i)
        i = int(i)
        if not -len(self) <= i < len(self):
            raise TubecorrError(f"shape index {i} out of range for {len(self)} shapes")
        return i % len(self)

    # ------------------------------------------------------------------ shapes
    def sample(self, i, W):
        """Points of input mesh ``i`` at common parameters ``W`` (``(n, 2)``),
        in the input's own pose and units: ``x_i(W)`` through the mesh's
        piecewise-linear parametrization (points lie on the mesh)."""
        i = self._index(i)
        s = self.shapes[i]
        W = np.ascontiguousarray(W, dtype=np.float64)
        cap = _caps.is_cap_point(W, self.height)
        if not cap.any():
            return self._sample_tube(i, self.states[i].param_map(W))
        if getattr(s, "caps", None) is None:
            raise TubecorrError(
                f"shape {self.names[i]!r} has no caps but {int(cap.sum())} of the points are "
                f"on a cap (u1 < 0 or u1 > h)")
        X = np.zeros((len(W), 3))
        if (~cap).any():
            X[~cap] = self._sample_tube(i, self.states[i].param_map(W[~cap]))
        X[cap] = _caps.sample_caps(s.caps, self.states[i], W[cap], self.height)
        return X

    def _sample_tube(self, i, U):
        """Points of tube ``i`` at its own parameters ``U`` (``sample_surface``, with the
        shape's point-location tree kept)."""
        s = self.shapes[i]
        loc = self._locators.get(i)
        if loc is None:
            loc = self._locators[i] = Locator(s.F, s.u)
            kept = sum(len(self.shapes[k].F) for k in self._locators)
            while kept > LOCATOR_FACES and len(self._locators) > 1:
                k, _ = self._locators.popitem(last=False)
                kept -= len(self.shapes[k].F)
        else:
            self._locators.move_to_end(i)
        face, bary = loc.locate(U)
        return interpolate(s.V, s.F, face, bary)

    def input_surface(self, i):
        """The input mesh of shape ``i`` as written to ``inputs/<name>.ply``:
        ``(V, F, u)``, the closed surface with its caps for a closed input (own
        extended coordinates ``u``), else the tube."""
        i = self._index(i)
        s = self.shapes[i]
        if getattr(s, "caps", None) is not None:
            return _caps.closed_surface(s.V, s.F, s.u, s.caps, self.height)
        return s.V, s.F, s.u

    def corresponded(self, i):
        """The common template mapped through shape ``i``: ``(n_t, 3)``.

        Vertex ``k`` is the point of input mesh ``i`` at common parameter
        ``template_u[k]``: it lies on the mesh, in the input's pose and units,
        and is the same anatomical point on every shape.
        """
        i = self._index(i)
        key = ("corresponded", i)
        if key not in self._cache:
            self._cache[key] = self.sample(i, self.template_u)
        return self._cache[key].copy()

    def aligned(self):
        """The corresponded shapes in the model frame: ``(n_s, n_t, 3)``."""
        return np.stack([
            np.asarray(self.states[i].to_model(self.corresponded(i)), dtype=np.float64)
            for i in range(len(self))
        ])

    def poses(self):
        """Rigid transforms model frame -> input frame of every shape, ``(n_s, 4, 4)``."""
        return np.stack([np.asarray(s.pose_matrix(), dtype=np.float64) for s in self.states])

    def rigid(self):
        """The rigid stage's correspondence as a result of its own (None without ``rigid_states``).

        Same shapes, names and template, the rigid transforms: its
        :meth:`aligned` and :meth:`poses` are what ``rigid.npz`` holds.
        """
        if self.rigid_states is None:
            return None
        if "rigid" not in self._cache:
            self._cache["rigid"] = CorrespondenceResult(
                self.names, self.shapes, self.rigid_states,
                {k: v for k, v in self.info.items() if k == "caps_left_out"},
                template=self.template)
            self._cache["rigid"]._locators = self._locators
        return self._cache["rigid"]

    def model(self):
        """:class:`igl_tubecorr.model.ShapeModel` of :meth:`aligned`, with the
        template's faces (so its mean and modes are meshes)."""
        return ShapeModel(faces=self.template_faces).fit(self.aligned())

    # ----------------------------------------------------------- coordinates
    def coords(self, i):
        """Correspondence coordinates of the vertices of input mesh ``i``: ``(n_v, 2)``.

        Row ``v`` is the common parameter ``w`` with ``param_map_i(w) = u_v``
        (the vertex's own mesh parameter), found by
        :func:`invert_param_map`. Vertices with equal coordinates on two
        meshes correspond. For a closed input the rows cover its caps too
        (:meth:`input_surface`; extended coordinates,
        :func:`~igl_tubecorr.correspondence.caps.own_to_common`).
        """
        i = self._index(i)
        key = ("coords", i)
        if key not in self._cache:
            u = self.input_surface(i)[2]
            W, res = _caps.own_to_common(self.states[i], u, self.height)
            self._cache[key] = (W, res)
        return self._cache[key][0].copy()

    def to_common(self, i, U):
        """Common parameters of mesh parameters ``U`` (``(n, 2)``) of shape ``i``."""
        i = self._index(i)
        return invert_param_map(self.states[i], U, self.height)[0]

    def locate_points(self, i, P):
        """Mesh parameters of the points of mesh ``i`` closest to ``P`` (``(n, 3)``).

        Returns ``(U (n, 2), distance (n,))``: the closest point's face and
        barycentric coordinates interpolate the face's corner parameters
        (seam-aware).
        """
        i = self._index(i)
        s = self.shapes[i]
        P = np.ascontiguousarray(P, dtype=np.float64).reshape(-1, 3)
        if not np.all(np.isfinite(P)):
            raise TubecorrError("points contain NaN or infinite coordinates")
        sqrD, I, C = igl.point_mesh_squared_distance(P, s.V, s.F)
        I = np.asarray(I, dtype=np.int64)
        tri = s.V[s.F[I]]
        bary = barycentric(C, tri[:, 0], tri[:, 1], tri[:, 2])
        return _face_parameters(s.F, s.u, I, bary), np.sqrt(np.maximum(sqrD, 0.0))

    def map_points(self, i, j, P):
        """Map points of mesh ``i`` to their corresponding points on mesh ``j``.

        ``q = x_j o x_i^{-1}(p)`` (§2): each ``p`` is projected to its closest
        point on mesh ``i``; its face and barycentric coordinates give its
        mesh parameter, the inverse parameter map of shape ``i`` its common
        parameter, and shape ``j``'s map the point on mesh ``j``.

        Parameters
        ----------
        i, j : int or str
            Shape indices or names.
        P : (n, 3) array_like
            Points on (or near) mesh ``i``, in its input pose.

        Returns
        -------
        Q : (n, 3) float64, on mesh ``j`` in its input pose.
        """
        i, j = self._index(i), self._index(j)
        U, _ = self.locate_points(i, P)
        W = self.to_common(i, U)
        return self.sample(j, W)

    # ------------------------------------------------------------ the folder
    def landmarks_u(self):
        """The landmark parameters of the last stage's MDL, ``(n_p, 2)``."""
        if "landmarks_u" in self._cache:
            return self._cache["landmarks_u"]

        n = int(self.info.get("n_landmarks_final") or self.info.get("options", {}).get(
            "n_landmarks", 4000))
        return uniform_parameters(n, self.height)

    def save(self, out, *, overwrite=False):
        """Write the result folder (layout in ``ARCHITECTURE.md``) into ``out``.

        All or nothing: every file is written to a temporary file first and
        all are renamed into place together (Ctrl-C held back meanwhile);
        ``correspondence.json`` is removed first and renamed last, so a folder
        that has it is complete. The folder follows the rules of
        :func:`~igl_tubecorr.correspondence.correspond`: locked while written,
        every file listed in ``manifest.json`` before it is written; an
        existing non-empty folder needs ``overwrite``, which replaces only
        files tubecorr wrote (and removes those of an earlier result this one
        does not write again: other shapes' files, a ``rigid.npz`` when this
        result has no rigid stage); files tubecorr did not write are refused.

        ``out`` may also be an open :class:`igl_tubecorr._io.OutputFolder`
        (how ``correspond`` saves into the folder it holds).
        """
        if isinstance(out, _io.OutputFolder):
            return self._save(out)
        with _io.OutputFolder(out, kind="correspond", places=RESULT_PLACES,
                              overwrite=overwrite) as target:
            return self._save(target)

    def _save(self, target):
        folder = ResultFolder(target.root)
        out = folder.path
        rigid = self.rigid()
        m = self.model()
        rels = [f"{sub}/{name}.{ext}" for name in self.names
                for sub, ext in (("inputs", "ply"), ("corresponded", "ply"), ("coords", "npz"))]
        rels += ["model.npz", "correspondence.json"] + (["rigid.npz"] if rigid is not None else [])
        target.claim(*rels)  # recorded before they are written
        with _io.AtomicBatch() as batch:
            batch.unlink(folder.info_path)  # the folder is complete once it is back
            for i, name in enumerate(self.names):
                s = self.shapes[i]
                Vi, Fi, ui = self.input_surface(i)
                write_mesh(batch.path(folder.input_path(name)), Vi, Fi, uv=ui)
                write_mesh(batch.path(folder.corresponded_path(name)), self.corresponded(i),
                           self.template_faces, uv=self.template_u)
                W = self.coords(i)
                extra = {}
                if getattr(s, "caps", None) is not None:
                    extra = {"n_tube_vertices": np.int64(len(s.V)),
                             "n_tube_faces": np.int64(len(s.F)),
                             **s.caps[0].to_arrays("cap0"), **s.caps[1].to_arrays("cap1")}
                batch.write_npz(folder.coords_path(name), coords=W, u=ui,
                                residual=self._cache[("coords", i)][1], height=self.height,
                                **extra)
            batch.write_npz(
                folder.model_path,
                mean=m.mean_, modes=m.modes_, variances=m.variances_, aligned=self.aligned(),
                poses=self.poses(), template_u=self.template_u, faces=self.template_faces,
                landmarks_u=self.landmarks_u(), height=np.float64(self.height),
                names=np.array(self.names),
            )
            if rigid is not None:
                folder.write_rigid(self.names, rigid.aligned(), rigid.poses(),
                                   self.rigid_states, write_npz=batch.write_npz)
            info = dict(self.info)
            info.pop("format", None)
            info["format_version"] = FORMAT_VERSION
            info["names"] = self.names
            tpl = self.template
            info["template"] = list(tpl) if isinstance(tpl, tuple) else self.template_info
            info["closed"] = self.closed
            info["height"] = self.height
            info["states"] = [st.to_dict() for st in self.states]
            info["model"] = {
                "n_modes": int(m.n_modes_),
                "n_modes_99": int(m.n_modes_for(0.99)),
                "total_variance": float(np.sum(m.variances_)),
            }
            batch.write_json(folder.info_path, info)
        # files of an earlier result this one does not write again (other shapes, a
        # rigid.npz) are removed by the OutputFolder when the run ends (overwrite only)
        log.info("wrote the result folder %s", out)
        return out

    @classmethod
    def load(cls, out):
        """Read a result folder written by :meth:`save` (format versions 1 and 2)."""
        folder = ResultFolder(out)
        out = folder.path
        info = folder.info()
        try:
            height = float(info["height"])
            names = list(info["names"])
        except (KeyError, TypeError, ValueError) as e:
            raise ResultFolderError(f"{folder.info_path} lacks or garbles {e}; {WAY_OUT}") from e
        shapes = []
        for name in names:
            p = folder.input_path(name)
            if not p.is_file():
                raise ResultFolderError(f"{out} is incomplete: {p} is missing")
            c = folder.coords_path(name)
            if not c.is_file():
                raise ResultFolderError(f"{out} is incomplete: {c} is missing")
            V, F = folder.input_mesh(name)
            z = read_npz(c)
            u = np.array(z["u"], dtype=np.float64)
            if len(u) != len(V):
                raise ResultFolderError(
                    f"{c} has {len(u)} parameters for the {len(V)} vertices of {p}")
            caps = None
            if "n_tube_vertices" in z:
                nv, nf = int(z["n_tube_vertices"]), int(z["n_tube_faces"])
                caps = tuple(_caps.CapMap.from_arrays(z, f"cap{k}") for k in (0, 1))
                V, F = _caps.split_closed_surface(V, F, nv, nf)
                u = np.ascontiguousarray(u[:nv])
            shapes.append(ParamShape(V=V, F=F, u=u, height=height, name=name, caps=caps))
        try:
            states = [ShapeState.from_dict(d) for d in info.pop("states")]
        except (AttributeError, KeyError, TypeError, ValueError, IndexError) as e:
            raise ResultFolderError(f"{folder.info_path}: the shapes' states are missing or "
                                    f"damaged ({type(e).__name__}: {e}); {WAY_OUT}") from e
        if len(states) != len(shapes):
            raise ResultFolderError(f"{folder.info_path}: {len(states)} states for "
                                    f"{len(shapes)} shapes; {WAY_OUT}")
        template = info.get("template", (64, None))
        template = tuple(template) if isinstance(template, list) else "auto"
        arrays = read_npz(folder.model_path) if folder.model_path.is_file() else {}
        if "template_u" in arrays and "faces" in arrays:
            # the template as written (an "auto" one depends on the states: never recompute)
            tinfo = info.get("template") if isinstance(info.get("template"), dict) else {}
            template = {"u": np.array(arrays["template_u"]), "faces": np.array(arrays["faces"]),
                        "info": tinfo}
        rigid = folder.rigid_states()
        if rigid is not None and len(rigid) != len(shapes):
            raise ResultFolderError(
                f"{folder.rigid_path} has {len(rigid)} shapes; {folder.info_path} names "
                f"{len(shapes)} (the folder mixes runs: re-run the correspondence)")
        res = cls(info["names"], shapes, states, info, template=template, rigid_states=rigid)
        if "landmarks_u" in arrays:
            res._cache["landmarks_u"] = np.array(arrays["landmarks_u"])
        return res
