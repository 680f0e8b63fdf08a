"""The whole correspondence pipeline, from mesh files to a result folder (paper §2, Fig. 1).

:func:`correspond` turns its keywords into one
:class:`~igl_tubecorr.correspondence.options.CorrespondOptions` (validated
once, one frozen object per stage) and runs, in order,

1. per shape, in parallel (``jobs``): loading and validation
   (:func:`igl_tubecorr.mesh.load_mesh`, with optional repair, largest
   component and puncturing), the cylindrical parametrization
   (:func:`igl_tubecorr.parametrization.parametrize`, §3.1) and the B-spline
   surface fit ``x~_i`` (§3.2);
2. the population size and ``lambda_c``, once
   (:func:`igl_tubecorr.model.mdl.mesh_population_size`,
   :func:`igl_tubecorr.model.mdl.resolve_lambda_c`);
3. the rigid correspondence (§5, Fig. 1a):
   :func:`igl_tubecorr.correspondence.rigid.run_rigid`;
4. the multiresolution nonrigid correspondence (§6, Fig. 1b), one level at a
   time: :func:`igl_tubecorr.correspondence.nonrigid.run_level`;

and returns a :class:`~igl_tubecorr.correspondence.result.CorrespondenceResult`
(also written as a folder when ``out`` is given). After every stage the
state is checkpointed under ``OUT/checkpoints/`` (stages ``preprocess``,
``rigid``, ``level_1``, ...); ``resume=True`` continues an interrupted run
from the last finished stage, after checking that the checkpoints were made
from the same inputs (SHA-256 of each file or array) and the same options.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import logging
import platform
import sys
import time
from pathlib import Path

import numpy as np

from igl_tubecorr import _io
from igl_tubecorr.correspondence.optimize import (
    default_surface_grid,
    fit_surfaces,
    population_mdl,
)
from igl_tubecorr.correspondence.result import RESULT_PLACES, CorrespondenceResult, unique_names
from igl_tubecorr.correspondence.transforms import ParamShape, ShapeState
from igl_tubecorr.errors import (
    CheckpointMismatchError,
    InvalidGeometryError,
    MeshError,
    MeshFileError,
    OptionError,
    ResultFolderError,
)
from igl_tubecorr.model.mdl import mesh_population_size, resolve_lambda_c

log = logging.getLogger(__name__)

#: version of the checkpoint format (``checkpoints/manifest.json``)
CHECKPOINT_FORMAT = 2

__all__ = ["correspond", "CheckpointMismatchError", "versions"]


# ---------------------------------------------------------------- inputs
def _source_label(source, i):
    if isinstance(source, (str, Path)):
        return str(source)
    return f"input {i} (arrays)"


def _check_sources(meshes, names):
    """Coerce ``meshes`` to a list of paths / ``(V, F)`` pairs and pick names."""
    if isinstance(meshes, (str, Path)):
        meshes = [meshes]
    try:
        meshes = list(meshes)
    except TypeError:
        raise OptionError(
            f"meshes must be a sequence of mesh file paths or (V, F) pairs; got "
            f"{type(meshes).__name__}") from None
    if len(meshes) < 2:
        raise OptionError(
            f"a correspondence needs at least 2 meshes; got {len(meshes)}")
    sources = []
    for i, m in enumerate(meshes):
        if isinstance(m, (str, Path)):
            p = Path(m)
            if not p.is_file():
                raise MeshFileError(
                    f"{p}: file not found (or not a regular file); give the path of a "
                    f"mesh file (PLY, OBJ, STL, OFF, VTK, VTP)")
            sources.append(p)
        elif isinstance(m, (tuple, list)) and len(m) == 2:
            # faces given as floats must hold whole numbers, as load_mesh checks them
            # (a cast to int64 would truncate 2.7 to 2 silently); the rest of the
            # validation is load_mesh's, with every input's errors reported together
            F0 = np.asarray(m[1])
            if F0.size and not np.issubdtype(F0.dtype, np.integer):
                Ff = np.asarray(F0, dtype=np.float64)
                if not np.all(np.isfinite(Ff)) or np.any(Ff != np.round(Ff)):
                    raise InvalidGeometryError(
                        f"input {i} (arrays): face indices must be integers; got non-integer "
                        f"values; pass the faces as an integer array of 0-based vertex indices")
            V = np.ascontiguousarray(m[0], dtype=np.float64)
            F = np.ascontiguousarray(F0, dtype=np.int64)
            sources.append((V, F))
        else:
            raise MeshError(
                f"input {i}: expected a mesh file path or a (V, F) pair; got "
                f"{type(m).__name__}")
    if names is None:
        names = _io.output_names(sources)  # the one naming rule (README)
    else:
        names = [str(n) for n in names]
        if len(names) != len(sources):
            raise OptionError(
                f"got {len(names)} names for {len(sources)} meshes; give one name per mesh")
    return sources, unique_names(names)


def _hash_source(source):
    h = hashlib.sha256()
    if isinstance(source, Path):
        with open(source, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    else:
        V, F = source
        h.update(str(V.shape).encode())
        h.update(V.tobytes())
        h.update(str(F.shape).encode())
        h.update(F.tobytes())
    return h.hexdigest()


def _preprocess_one(source, name, opts, cut=None, defer_closed=False):
    """Load, validate, parametrize and fit one mesh (runs in a worker process).

    ``opts`` is a :class:`~igl_tubecorr.correspondence.options.PreprocessOptions`.
    Returns ``(V, F, u, P, caps)`` with ``P`` the control points of the
    B-spline approximation ``x~`` (§3.2) on the surface grid and ``caps`` the
    two removed caps of a punctured closed input with their disk maps
    (:func:`igl_tubecorr.correspondence.caps.make_cap_maps`), else None.
    ``cut``: the corresponding cut points and radius of a closed input
    (:func:`igl_tubecorr.correspondence.caps.load_with_caps`). With
    ``defer_closed`` (and no ``cut``) a closed genus-0 input that would be
    punctured is only loaded: ``(V, F, None, None, None)``, the whole surface,
    which the end stage cuts at corresponding points
    (:func:`igl_tubecorr.correspondence.ends.orient_population`).
    """
    from igl_tubecorr.correspondence.caps import load_whole, load_with_caps, make_cap_maps
    from igl_tubecorr.parametrization import parametrize

    src = str(source) if isinstance(source, Path) else source
    if defer_closed and cut is None and opts.load.puncture:
        V0, F0, closed = load_whole(src, **opts.load.kwargs())
        if closed:
            return (np.ascontiguousarray(V0, dtype=np.float64),
                    np.ascontiguousarray(F0, dtype=np.int64), None, None, None)
    V, F, punctured = load_with_caps(src, cut=cut, **opts.load.kwargs())
    par = parametrize(V, F, method=opts.method, height=opts.height,
                      **dict(opts.parametrize_options))
    F = np.ascontiguousarray(getattr(par, "F", None) if getattr(par, "F", None) is not None
                             else F, dtype=np.int64)
    V = np.ascontiguousarray(V, dtype=np.float64)
    u = np.ascontiguousarray(par.u, dtype=np.float64)
    surface = fit_surfaces([ParamShape(V=V, F=F, u=u, height=opts.height, name=name)],
                           opts.grid, n_samples=opts.n_samples)[0]
    caps = None
    if punctured is not None:
        caps = make_cap_maps(punctured, u, opts.height,
                             flipped=not np.array_equal(F, punctured.F))
    return V, F, u, np.ascontiguousarray(surface.P, dtype=np.float64), caps


class _Prepared(tuple):
    """``(V, F, u, P, caps)`` of :func:`_preprocess_one`, with ``simplified``: how its input
    was simplified when loaded (:func:`igl_tubecorr.mesh.load.recording_simplifications`),
    or None."""

    simplified = None


def _preprocess_recorded(*args):
    """:func:`_preprocess_one`, with the simplification of its input recorded."""
    from igl_tubecorr.mesh.load import recording_simplifications

    with recording_simplifications() as records:
        out = _Prepared(_preprocess_one(*args))
    out.simplified = records[0] if records else None
    return out


def _simplified_records(sources, names, prepared):
    """``correspondence.json``'s ``simplified``: ``{name: {source, faces_in, faces_out,
    hausdorff}}`` of the inputs simplified when loaded."""
    out = {}
    for s, n, p in zip(sources, names, prepared, strict=True):
        rec = getattr(p, "simplified", None)
        if rec:
            out[n] = {"source": str(Path(s).resolve()) if isinstance(s, Path) else None,
                      **{k: rec[k] for k in ("faces_in", "faces_out", "hausdorff")}}
            log.info("%s: simplified %d -> %d faces (over max_faces), Hausdorff distance to "
                     "the input %.3g", n, rec["faces_in"], rec["faces_out"], rec["hausdorff"])
    return out


def _preprocess(sources, names, opts, *, jobs, progress, skipped=None, client=None,
                cuts=None, desc="load + parametrize", defer_closed=False, log_skips=True):
    """Run :func:`_preprocess_one` for every input (in ``jobs`` processes, or on Dask).

    ``client`` (a ``distributed.Client``, ``"local"`` or a scheduler address)
    sends the inputs to Dask workers (:mod:`igl_tubecorr._engine`); the
    result does not depend on where they ran.

    Every input is tried; if any fails, one error naming every failed input is
    raised (of the first failure's class), one line per input, so bad inputs
    are all reported at once and nothing is written. Given a list
    ``skipped``, the failed inputs are logged instead (one warning line
    each), appended to it as ``(index, message)`` and get None in the result.
    """
    from tqdm.auto import tqdm

    n = len(sources)
    results = [None] * n
    errors = []
    cuts = [None] * n if cuts is None else list(cuts)
    bar = tqdm(total=n, desc=desc, unit="shape", disable=not progress,
               file=sys.stderr)

    def record(k, fn):
        try:
            results[k] = fn()
        except (MeshError, ValueError) as e:
            errors.append((k, e))
        bar.update(1)

    from igl_tubecorr._engine import make_engine

    try:
        with make_engine(min(jobs, n), client) as engine:
            log.info("preprocess: %d inputs, %s", n, engine.describe())
            for k, result in engine.as_completed(
                    _preprocess_recorded, [(sources[k], names[k], opts, cuts[k], defer_closed)
                                      for k in range(n)]):
                record(k, result)
    finally:
        bar.close()
    errors.sort(key=lambda ke: ke[0])
    if errors and skipped is not None:
        for k, e in errors:
            msg = " ".join(str(e).split())
            if log_skips:
                log.warning("skipped %s: %s", _source_label(sources[k], k), msg)
            skipped.append((k, msg))
        return results
    if errors:
        parts = [f"{_source_label(sources[k], k)}: {' '.join(str(e).split())}"
                 for k, e in errors]
        if len(errors) > 1:
            msg = (f"{len(errors)} of {n} inputs cannot be used (--skip-invalid / "
                   "skip_invalid=True goes on without them):\n  " + "\n  ".join(parts))
        else:
            msg = parts[0]
        cls = type(errors[0][1])
        try:
            err = cls(msg)
        except TypeError:
            err = MeshError(msg)
        raise err from errors[0][1]
    return results


def _without(sources, names, bad, when=""):
    """``(records, keep)`` for the inputs ``bad`` ``[(index, message)]`` that leave the
    population (``--skip-invalid``): their ``correspondence.json`` records and the kept
    indices; raises unless at least 2 are kept."""
    records = [{"name": names[k], "input": _source_label(sources[k], k), "reason": msg}
               for k, msg in bad]
    gone = {k for k, _ in bad}
    keep = [k for k in range(len(sources)) if k not in gone]
    if len(keep) < 2:
        raise MeshError(
            f"only {len(keep)} of {len(sources)} inputs can be used ({len(bad)} skipped"
            f"{when}); a correspondence needs at least 2: fix the inputs (see the skipped "
            "lines above)")
    return records, keep


def _quality_control(result, sources, height):
    """QC figures per shape (:mod:`igl_tubecorr.correspondence.qc`), warnings logged."""
    from igl_tubecorr.correspondence import qc

    names = result.names
    per = [qc.shape_qc(s.V, s.F, s.u, height=height, surface=s.surface, name=n)
           for s, n in zip(result.shapes, names, strict=True)]
    qc.population_qc(names, per, aligned=result.aligned(),
                     swapped=[st.swap for st in result.states])
    out = {}
    for n, s, q in zip(names, sources, per, strict=True):
        q = dict(q)
        q["input"] = str(s) if isinstance(s, Path) else "arrays"
        out[n] = _jsonable(q)
    return out


# ------------------------------------------------------------ checkpoints
def _jsonable(obj):
    """A JSON-serializable copy of ``obj`` (arrays -> lists, unknown -> repr)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    if isinstance(obj, Path):
        return str(obj)
    return repr(obj)


class _Checkpoints:
    """The ``OUT/checkpoints/`` folder: a manifest and one file per stage.

    Written through the result folder's :class:`igl_tubecorr._io.OutputFolder`
    (every file recorded before it is written); read back as input (a damaged
    file gives one line naming it, and how to start over).
    """

    def __init__(self, out, inputs, options):
        self.out = out  # an open OutputFolder
        self.folder = Path(out.root) / "checkpoints"
        self.inputs = inputs
        self.options = options
        self.manifest = self.folder / "manifest.json"

    @staticmethod
    def _way_out():
        return (f"start again with {_io.option_name('overwrite')} (instead of "
                f"{_io.option_name('resume')})")

    def check(self):
        """On resume: refuse checkpoints of other inputs/options, or none at all;
        return the finished stages."""
        if not self.manifest.is_file():
            raise ResultFolderError(
                f"nothing to resume in {self.out.root}: it holds no checkpoints "
                f"({self.manifest} is missing); run without {_io.option_name('resume')} "
                f"(with {_io.option_name('overwrite')} if the folder is not empty)")
        m = _io.read_json(self.manifest, way_out=self._way_out())
        try:
            old_names = [d["name"] for d in m.get("inputs", [])]
            old_sha = [d["sha256"] for d in m.get("inputs", [])]
            old_opt = dict(m.get("options", {}))
            stages = [str(st) for st in m.get("stages", [])]
        except (AttributeError, KeyError, TypeError, ValueError) as e:
            raise ResultFolderError(
                f"{self.manifest} is not a checkpoint manifest ({type(e).__name__}: {e}); "
                f"{self._way_out()}") from e
        diffs = []
        if m.get("format") != CHECKPOINT_FORMAT:
            diffs.append(f"checkpoint format {m.get('format')!r} (expected {CHECKPOINT_FORMAT})")
        new_names = [d["name"] for d in self.inputs]
        if old_names != new_names:
            diffs.append(f"the inputs ({len(old_names)} shapes {old_names[:5]}... vs "
                         f"{len(new_names)} {new_names[:5]}...)")
        else:
            changed = [b["name"] for a, b in zip(old_sha, self.inputs, strict=True)
                       if a != b["sha256"]]
            if changed:
                diffs.append(f"the content of {len(changed)} input(s): {changed[:5]}")
        for k in sorted(set(old_opt) | set(self.options)):
            if old_opt.get(k) != self.options.get(k):
                diffs.append(f"option {k} ({old_opt.get(k)!r} then, {self.options.get(k)!r} now)")
        if diffs:
            raise CheckpointMismatchError(
                f"cannot resume from {self.folder}: its checkpoints were made with different "
                f"{'; '.join(diffs)}. Run again with the original inputs and options, or "
                f"{self._way_out()}")
        done = [st for st in stages if (self.folder / self._file(st)).is_file()]
        self.out.keep("checkpoints/manifest.json", *(f"checkpoints/{self._file(st)}"
                                                     for st in done))
        return done

    @staticmethod
    def _file(stage):
        return f"{stage}.npz" if stage == "preprocess" else f"{stage}.json"

    def _write_manifest(self, stages):
        _io.write_json(self.out.path("checkpoints/manifest.json"), {
            "format": CHECKPOINT_FORMAT, "inputs": self.inputs, "options": self.options,
            "stages": stages})

    def reset(self):
        """Forget earlier checkpoints (a fresh run); files of an earlier run that
        this one does not write again are removed at its end."""
        self._write_manifest([])

    def stages(self):
        m = _io.read_json(self.manifest, way_out=self._way_out())
        return list(m.get("stages", []))

    def _add_stage(self, stage):
        stages = [s for s in self.stages() if s != stage]
        if stage.startswith("level_"):
            # later levels computed from other earlier ones are now invalid
            lv = int(stage.split("_")[1])
            stages = [s for s in stages if not (s.startswith("level_") and
                                                 int(s.split("_")[1]) > lv)]
        self._write_manifest(stages + [stage])

    def save_shapes(self, names, prepared, seconds, ends=None):
        arrays = {"names": np.array(names), "seconds": np.float64(seconds)}
        if ends is not None:  # the end stage's records (JSON), saved with the shapes they turned
            arrays["ends"] = np.array(json.dumps(_jsonable(ends)))
        for k, (V, F, u, P, caps) in enumerate(prepared):
            arrays[f"V_{k}"], arrays[f"F_{k}"], arrays[f"u_{k}"] = V, F, u
            arrays[f"P_{k}"] = P
            for c in caps or ():
                arrays.update(c.to_arrays(f"cap{c.end}_{k}"))
        _io.write_npz(self.out.path("checkpoints/preprocess.npz"), **arrays)
        self._add_stage("preprocess")

    def load_shapes(self, n, names=None):
        """``(prepared, seconds, names, ends)`` of the shapes kept (fewer than ``n`` if
        skipped), checked against the arrays this version writes (one line naming the file
        if not); ``ends`` the end stage's records, or None."""
        from igl_tubecorr.correspondence.caps import CapMap

        path = self.folder / "preprocess.npz"
        raw = _io.read_npz(path, way_out=self._way_out())
        kept = None
        if "names" in raw:
            kept = [str(x) for x in _io.check_arrays(
                raw, {"names": ("U", (None,))}, path, way_out=self._way_out())["names"]]
            if len(kept) > n or (names is not None and not set(kept) <= set(names)):
                raise ResultFolderError(f"{path} holds the shapes {kept[:5]}, not those of "
                                        f"this run; {self._way_out()}")
        m = n if kept is None else len(kept)
        spec = {"seconds": ("f", ())}
        for k in range(m):
            spec.update({f"V_{k}": ("f", (f"nv{k}", 3)), f"F_{k}": ("i", (None, 3)),
                         f"u_{k}": ("f", (f"nv{k}", 2)), f"P_{k}": ("f", (None, 3))})
        z = _io.check_arrays(raw, spec, path, way_out=self._way_out())
        prepared = []
        for k in range(m):
            V, F = z[f"V_{k}"], z[f"F_{k}"]
            if F.size and (F.min() < 0 or F.max() >= len(V)):
                raise ResultFolderError(f"{path}: 'F_{k}' has vertex indices out of range; "
                                        f"{self._way_out()}")
            caps = None
            if f"cap0_{k}_end" in raw:
                try:
                    caps = tuple(CapMap.from_arrays(raw, f"cap{e}_{k}") for e in (0, 1))
                except (KeyError, TypeError, ValueError, IndexError) as e:
                    raise ResultFolderError(f"{path}: the caps of shape {k} are damaged "
                                            f"({type(e).__name__}: {e}); "
                                            f"{self._way_out()}") from e
            prepared.append((V, F, z[f"u_{k}"], z[f"P_{k}"], caps))
        ends = None
        if "ends" in raw:
            try:
                ends = json.loads(str(raw["ends"]))
            except (TypeError, ValueError) as e:
                raise ResultFolderError(f"{path}: the end records are damaged ({e}); "
                                        f"{self._way_out()}") from e
        return prepared, float(z["seconds"]), kept, ends

    def save_states(self, stage, states, info, seconds):
        _io.write_json(self.out.path(f"checkpoints/{stage}.json"), {
            "stage": stage, "seconds": seconds, "info": _jsonable(info),
            "states": [_jsonable(s.to_dict()) for s in states]})
        self._add_stage(stage)

    def load_states(self, stage, n):
        path = self.folder / f"{stage}.json"
        d = _io.read_json(path, way_out=self._way_out())
        try:
            states = [ShapeState.from_dict(s) for s in d["states"]]
            info, seconds = dict(d.get("info", {})), float(d.get("seconds", 0.0))
            if stage == "rigid":  # the principal-axes start, for the MDL per stage
                init = [ShapeState.from_dict(s) for s in info["initial_states"]]
                if len(init) != n:
                    raise ValueError(f"{len(init)} initial states for {n} shapes")
        except (AttributeError, KeyError, TypeError, ValueError, IndexError) as e:
            what = f"key {e}" if isinstance(e, KeyError) else f"{type(e).__name__}: {e}"
            raise ResultFolderError(f"{path} is not a checkpoint of this version "
                                    f"({what} missing or wrong); {self._way_out()}") from e
        if len(states) != n:
            raise ResultFolderError(f"{path} holds {len(states)} shapes, not {n}; "
                                    f"{self._way_out()}")
        return states, info, seconds


# ------------------------------------------------------------- records
def versions():
    """Versions of igl_tubecorr and the libraries the results depend on."""
    import scipy

    import igl_tubecorr

    def dist(name):
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            return None

    return {"igl_tubecorr": igl_tubecorr.__version__, "numpy": np.__version__,
            "scipy": scipy.__version__, "libigl": dist("libigl"),
            "python": platform.python_version()}


def _iterations(info):
    """Iteration counts in an optimizer report: an int, or a dict of them per sub-step."""
    if not isinstance(info, dict):
        return None
    it = info.get("iterations", info.get("nit"))
    if isinstance(it, (int, np.integer)):
        return int(it)
    if isinstance(it, dict):
        out = {}
        for k, v in it.items():
            if isinstance(v, dict):
                v = v.get("iterations", v.get("nit"))
            if isinstance(v, (int, np.integer)):
                out[str(k)] = int(v)
        return out or None
    return None


def _level(L):
    """The stage key of nonrigid level ``L`` (checkpoints, ``info["mdl"]``, timings)."""
    return f"level_{int(L)}"


def _record(opts):
    """The options that decide the result, as recorded in the checkpoints' manifest.

    ``levels`` is not among them (a run can be extended by more levels),
    nor ``jobs`` (the result does not depend on it) nor ``units`` (a label).
    """
    pre = opts.preprocess
    return {
        "height": pre.height, "lambda_c": opts.lambda_c, "alpha_rho": opts.nonrigid.alpha_rho,
        "method": pre.method, "puncture": pre.load.puncture,
        "cap_fraction": pre.load.cap_fraction, "largest_component": pre.load.largest_component,
        "repair": pre.load.repair, "remesh": pre.load.remesh,
        "fix_topology": pre.load.fix_topology, "max_faces": pre.load.max_faces,
        "n_landmarks": opts.n_landmarks,
        "parametrize_options": _jsonable(dict(pre.parametrize_options)),
        "optimizer_options": _jsonable(dict(opts.extra)),
    }


def _surface_grid(grid, height):
    """The surface grid of the fits (``PreprocessOptions.grid``) as a CylinderGrid."""
    if grid is None:
        return default_surface_grid(height)
    if isinstance(grid, (tuple, list)):
        from igl_tubecorr.bspline import CylinderGrid

        return CylinderGrid(int(grid[0]), int(grid[1]), float(height))
    return grid


# ----------------------------------------------------------- the pipeline
def _deadline(t0, time_limit):
    """``time.perf_counter()`` value of the run's time limit, or None."""
    if time_limit is None:
        return None
    try:
        tl = float(time_limit)
    except (TypeError, ValueError):
        tl = float("nan")
    if not np.isfinite(tl) or tl <= 0:
        raise OptionError(
            f"time_limit must be a positive number of seconds (e.g. 600); got {time_limit!r}")
    return t0 + tl


def _convergence(stage_info):
    """Per stage: how it stopped and whether it converged (the report's and the CLI's summary)."""
    out = {}
    for key, rec in stage_info.items():
        if key == "rigid":
            its = rec.get("iterations", {})
            full = its.get("full", {})
            out[key] = {"stop": full.get("stop"), "converged": full.get("converged"),
                        "iterations": full.get("iterations"), "maxiter": full.get("maxiter")}
        else:
            out[key] = {k: rec.get(k) for k in
                        ("stop", "converged", "iterations", "maxiter", "max_gradient", "gtol")}
    return out


def correspond(meshes, *, names=None, height=2 * np.pi, levels=3, lambda_c=None,
               alpha_rho=0.2, method="harmonic", puncture=False, largest_component=False,
               repair=False, n_landmarks=4000, template="auto", out=None, resume=False,
               jobs=1, progress=False, callback=None, parametrize_options=None,
               cap_fraction=0.05, units=None, time_limit=None, remesh=None,
               fix_topology=False, max_faces=200_000, skip_invalid=False, overwrite=False,
               ends="whole-shape",
               start_direction=None, start_points=None, client=None, **optimizer_options):
    """Dense MDL correspondence of a population of tubes (paper §2, Fig. 1).

    Parameters
    ----------
    meshes : sequence of path or (V, F)
        At least two tubes (or closed genus-0 shapes with ``puncture=True``).
        Paths in any format :func:`igl_tubecorr.mesh.load_mesh` reads.
    names : sequence of str, optional
        One per mesh; default the file stems (``shape_000``... for arrays;
        colliding stems get their folder's name in front), made unique and
        file-safe.
    height : float, default=2*pi
        Height ``h`` of the parameter cylinder ``C_h`` (§3.1).
    levels : int, default=3
        Nonrigid resolution levels (§6; 0 stops after the rigid stage).
    lambda_c : float, optional
        MDL cut-off variance (eq. 15) in squared input units; default
        ``(0.01 * size)^2`` with ``size`` the population's area-weighted RMS
        radius (:func:`igl_tubecorr.model.mdl.mesh_population_size`).
    alpha_rho : float, default=0.2
        Weight of the Dirichlet regularizer of ``rho`` (eq. 33).
    method : {"harmonic", "progressive"}, default="harmonic"
        Cylindrical parametrization (§3.1).
    puncture, largest_component, repair : bool, default=False
        Passed to :func:`igl_tubecorr.mesh.load_mesh`.
    cap_fraction : float, default=0.05
        With ``puncture``: the cap radius as a fraction of the geodesic length
        between the tube's tips (:func:`igl_tubecorr.mesh.puncture`).
    remesh : None, True or float, default=None
        Isotropic remeshing of every input (for sliver meshes): True for the
        edge from each mesh, or an edge length in the meshes' units
        (:func:`igl_tubecorr.mesh.cleanup.remesh`).
    fix_topology : bool, default=False
        Drop tiny components and remove small handles of closed inputs
        (:func:`igl_tubecorr.mesh.cleanup.fix_topology`).
    max_faces : int, default=200_000
        An input with more faces is simplified once, when loaded, to half of
        them (:func:`igl_tubecorr.mesh.cleanup.simplify`); the result's
        ``info["simplified"]`` names each with its source path, face counts
        and Hausdorff distance to the input. 0: never.
    skip_invalid : bool, default=False
        Go on without the inputs that cannot be loaded or parametrized (one
        warning line each; listed in ``info["skipped"]`` and
        ``correspondence.json``) as long as two remain; by default any bad
        input stops the run before anything is written.
    n_landmarks : int, default=4000
        Landmarks of the rigid stage (§5), and of the MDL reported per stage
        in ``info["mdl"]`` (every stage measured by the same function on the
        same landmarks and ``lambda_c``, so the numbers compare).
    template : "auto" or (int, int or None), default="auto"
        The common triangulation. ``"auto"``: spread evenly over the mean
        shape's surface, edge length 3/4 of the inputs' median edge length, at
        most 20,000 vertices
        (:func:`igl_tubecorr.correspondence.template.population_template`);
        ``(n_around, n_along)``: the regular grid of
        :func:`igl_tubecorr.correspondence.template.cylinder_template`. For
        closed inputs (``puncture``) both get two cap patches, so the
        corresponded meshes are closed and cover the whole input.
    out : path, optional
        Write the result folder here (layout in ``ARCHITECTURE.md``) and
        checkpoint every stage under ``out/checkpoints/``.
        The folder is locked for the run (a second run on it raises
        :class:`~igl_tubecorr.errors.FolderLockedError` naming the first) and
        every file written is listed in ``out/manifest.json``. An existing
        non-empty folder needs ``overwrite`` or ``resume``
        (:class:`~igl_tubecorr.errors.OutputConflictError` otherwise); an input
        file is never written over.
    resume : bool, default=False
        Continue from the checkpoints in ``out``. They must have been made from
        the same inputs (file contents) and options (``levels`` aside: a run can
        be extended by more levels), else :class:`CheckpointMismatchError`; a
        folder without checkpoints raises
        :class:`~igl_tubecorr.errors.ResultFolderError` and is left unchanged.
    overwrite : bool, default=False
        Replace the result in ``out``: the files its manifest lists are
        replaced, or removed if this run does not write them again; a file in
        ``inputs/``, ``corresponded/``, ``coords/``, ``checkpoints/`` (or
        ``model.npz``, ``correspondence.json``) that tubecorr did not write is
        refused, named. Other files (notes, reports) are left alone.
    jobs : int, default=1
        Processes for the per-shape stages (loading, parametrization); 1 runs
        them in this process. The result does not depend on ``jobs``.
    client : None, ``distributed.Client``, ``"local"`` or a scheduler address
        Run the per-shape stages on Dask workers instead (``pip install
        'igl_tubecorr[dask]'``): ``"local"`` starts a ``LocalCluster`` of
        ``jobs`` workers for the call, an address (``"tcp://host:8786"``)
        connects to a running scheduler, a ``Client`` is used as it is. The
        workers need igl_tubecorr and the input paths; the optimization stays
        in this process. The result does not depend on it.
    progress : bool, default=False
        Progress bars per stage (tqdm, on stderr).
    callback : callable, optional
        ``callback(stage, states, info)`` after each optimization stage
        (``"rigid"``, ``"level_1"``, ...) once its checkpoint is written.
    parametrize_options : dict, optional
        Extra keyword options of :func:`igl_tubecorr.parametrization.parametrize`.
    units : str, optional
        The meshes' length unit (e.g. ``"mm"``), recorded in
        ``info["options"]["units"]`` for reports; it changes no computation.
    **optimizer_options
        Options of one stage, routed by
        :func:`igl_tubecorr.correspondence.options.split_options`: of the
        rigid stage (:class:`~igl_tubecorr.correspondence.options.RigidOptions`:
        ``gtol``, ``n_init``, ``n_angles``, ``reference``, ``minor_axes_swap``,
        ``coarse_first``, ``procrustes``, and ``rigid_maxiter`` for its
        ``maxiter``), of the nonrigid stage
        (:class:`~igl_tubecorr.correspondence.options.NonrigidOptions`:
        ``n_p0``, ``gtol0``, ``rho_grid0``, ``surface_grid0``, ``maxiter``
        (an int or one cap per level), ``gauge_weight``, ``fold_samples``,
        ``maxcor``), of both (``alpha_tau``), or of the surface fits (``grid``,
        ``n_samples``). Unknown names raise :class:`OptionError`.

    ends : {"whole-shape", "rigid"}, default="whole-shape"
        Who chooses which end of every shape is the start (``u1 = 0``):
        ``"whole-shape"``: rigid alignment of the whole surfaces (closed ones
        before puncturing; :mod:`igl_tubecorr.correspondence.ends`), which
        also gives the rigid stage its start poses; a shape whose ends the
        alignment cannot tell apart is left to the rigid stage (a warning,
        and ``ambiguous`` in ``info["ends"]``). ``"rigid"``: the rigid stage
        alone (the behaviour before issue 11).
    start_direction : (x, y, z) or "X,Y,Z", optional
        The start end of every shape is the one farther along this direction
        in its file's frame (scanner frames share a head-foot axis).
    start_points : path or mapping, optional
        One point near the start end of every shape: a CSV file of
        ``name,x,y,z`` rows or a mapping ``name -> (x, y, z)``; names as the
        shapes' ``names``.
    time_limit : float, optional
        Wall-clock bound of the run in seconds, from the call (``--time-limit``).
        A nonrigid level that is running when it passes stops after its
        current iteration (its record's ``stop`` is ``"time_limit"``), the
        later levels are skipped (``info["skipped_levels"]``) and a
        :class:`~igl_tubecorr.errors.ConvergenceWarning` says so; the result
        is that of the last level run. Loading and the rigid stage always run
        to the end. Not part of the checkpointed options: ``resume`` may
        change it.
    maxiter, gtol0, ... : optimizer options
        Routed to their stage (:func:`~igl_tubecorr.correspondence.options.split_options`):
        ``maxiter`` is the nonrigid iteration cap per level (an int, or one per
        level such as ``(400, 200, 100)``), ``gtol0`` its gradient tolerance
        (level ``L`` stops at ``gtol0 * 2^-L``), ``rigid_maxiter`` and ``gtol``
        the rigid stage's.

    Returns
    -------
    CorrespondenceResult
        ``info`` holds ``options``, ``mdl`` (per stage: ``initial`` =
        parametrization with principal-axes alignment, ``rigid``,
        ``level_1``...), ``iterations``, ``timings`` (seconds per stage,
        ``total``), ``versions`` and the optimizer's own reports under
        ``stages``.

    Examples
    --------
    >>> from igl_tubecorr.phantoms import make_population      # doctest: +SKIP
    >>> pop = make_population("disks", 6, seed=0)              # doctest: +SKIP
    >>> res = correspond(pop.meshes, levels=1)                 # doctest: +SKIP
    >>> res.corresponded(0).shape                              # doctest: +SKIP
    (2112, 3)
    """
    # the stages are imported here, not at module level: importing the package
    # stays as cheap as before (the option dataclasses cost ~5 ms to create)
    from igl_tubecorr.correspondence.options import CorrespondOptions

    t0 = time.perf_counter()
    opts = CorrespondOptions.from_keywords(
        height=height, method=method, repair=repair, largest_component=largest_component,
        puncture=puncture, cap_fraction=cap_fraction, remesh=remesh, fix_topology=fix_topology,
        max_faces=max_faces, parametrize_options=parametrize_options,
        alpha_rho=alpha_rho, levels=levels, lambda_c=lambda_c, n_landmarks=n_landmarks,
        template=template, jobs=jobs, units=units, **optimizer_options)
    if resume and out is None:
        raise OptionError("resume=True needs the output folder (out) that holds the checkpoints")
    deadline = _deadline(t0, time_limit)
    if overwrite and out is None:
        raise OptionError("overwrite=True needs the output folder (out) to write into")
    from igl_tubecorr.correspondence.ends import EndOptions

    end_opts = EndOptions(mode=ends, start_direction=start_direction, start_points=start_points)
    sources, names = _check_sources(meshes, names)
    end_opts.check_names(names)
    if out is None:
        return _run(opts, sources, names, None, resume=False, progress=progress,
                    callback=callback, t0=t0, deadline=deadline, time_limit=time_limit,
                    skip_invalid=skip_invalid, end_opts=end_opts, client=client)
    # the result folder: locked for this run, every file recorded in its manifest
    # before it is written, nothing replaced that tubecorr did not write (or an input)
    with _io.OutputFolder(out, kind="correspond", places=RESULT_PLACES,
                          inputs=[s for s in sources if isinstance(s, Path)],
                          overwrite=overwrite, resume=resume, can_resume=True) as folder:
        return _run(opts, sources, names, folder, resume=resume, progress=progress,
                    callback=callback, t0=t0, deadline=deadline, time_limit=time_limit,
                    skip_invalid=skip_invalid, end_opts=end_opts, client=client)


def _run(opts, sources, names, folder, *, resume, progress, callback, t0, deadline,
         time_limit, skip_invalid, end_opts, client=None):
    """:func:`correspond` once its inputs are checked and its folder (if any) is open."""
    from igl_tubecorr.correspondence import ends as ends_stage
    from igl_tubecorr.correspondence import nonrigid, rigid

    pre, levels, height = opts.preprocess, opts.levels, opts.preprocess.height
    record = _record(opts)
    record["ends"] = end_opts.record()

    ckpt, done = None, []
    if folder is not None:
        inputs = [{"name": n, "sha256": _hash_source(s)} for n, s in zip(names, sources,
                                                                         strict=True)]
        ckpt = _Checkpoints(folder, inputs, record)
        if resume:
            done = ckpt.check()
    timings, stage_info, resumed = {}, {}, []

    # 1. per shape: load, validate, parametrize, fit x~
    all_names, skipped_inputs, end_records, simplified = list(names), [], None, {}
    if "preprocess" in done:
        prepared, timings["preprocess"], kept, end_records = ckpt.load_shapes(len(sources),
                                                                              names)
        if kept is not None and len(kept) < len(names):
            skipped_inputs = [{"name": n, "input": _source_label(s, k),
                               "reason": "skipped before"}
                              for k, (n, s) in enumerate(zip(names, sources, strict=True))
                              if n not in kept]
            keep_idx = [names.index(n) for n in kept]
            sources = [sources[k] for k in keep_idx]
            names = list(kept)
        resumed.append("preprocess")
    else:
        t = time.perf_counter()
        bad = [] if skip_invalid else None
        # closed inputs are only loaded here: the end stage punctures them at corresponding
        # points and parametrizes them then (once)
        prepared = _preprocess(sources, names, pre, jobs=opts.jobs, progress=progress,
                               skipped=bad, client=client,
                               defer_closed=end_opts.mode == "whole-shape")
        timings["preprocess"] = time.perf_counter() - t
        simplified = _simplified_records(sources, names, prepared)
        if bad:
            skipped_inputs, keep_idx = _without(sources, names, bad)
            sources = [sources[k] for k in keep_idx]
            names = [names[k] for k in keep_idx]
            prepared = [prepared[k] for k in keep_idx]
        if end_opts.mode == "whole-shape":
            # 1b. the ends and start poses from the whole shapes (issue 11)
            t = time.perf_counter()
            def recut(idx, cuts, failed=None):
                """Closed shapes ``idx`` punctured (at corresponding points, or with
                ``None`` cuts at their own tips); with a list ``failed`` a shape that
                fails gets None and ``(position in idx, message)`` there."""
                return _preprocess([sources[k] for k in idx], [names[k] for k in idx], pre,
                                   jobs=opts.jobs, progress=progress, client=client,
                                   cuts=cuts, desc="puncture in correspondence",
                                   skipped=failed, log_skips=False)

            dropped = []
            prepared, end_records = ends_stage.orient_population(
                sources, names, prepared, load=pre.load, height=height, grid=pre.grid,
                n_samples=pre.n_samples, options=end_opts, recut=recut,
                dropped=dropped if skip_invalid else None)
            if dropped:
                # closed inputs that could not be punctured at all (--skip-invalid)
                for k, msg in dropped:
                    log.warning("skipped %s: %s", _source_label(sources[k], k), msg)
                records, keep_idx = _without(sources, names, dropped, " when puncturing")
                skipped_inputs += records
                sources = [sources[k] for k in keep_idx]
                names = [names[k] for k in keep_idx]
            timings["ends"] = time.perf_counter() - t
        if ckpt is not None:
            if not done:
                ckpt.reset()
            ckpt.save_shapes(names, prepared, timings["preprocess"], ends=end_records)
    from igl_tubecorr.bspline import BSplineSurface

    grid = _surface_grid(pre.grid, height)
    shapes = [ParamShape(V=V, F=F, u=u, height=height, name=n, surface=BSplineSurface(grid, P),
                         caps=caps)
              for (V, F, u, P, caps), n in zip(prepared, names, strict=True)]
    surfaces = [s.surface for s in shapes]

    # 2. the population's size and lambda_c, once for every stage
    size = mesh_population_size(shapes)
    lc = resolve_lambda_c(opts.lambda_c, size)

    # 3. rigid correspondence (§5)
    if "rigid" in done:
        states, stage_info["rigid"], timings["rigid"] = ckpt.load_states("rigid", len(names))
        resumed.append("rigid")
    else:
        t = time.perf_counter()
        start_poses, fixed_ends = ends_stage.rigid_hints(end_records)
        states, info = rigid.run_rigid(shapes, surfaces, lambda_c=lc, scale=size,
                                       n_landmarks=opts.n_landmarks, options=opts.rigid,
                                       progress=progress, start_poses=start_poses,
                                       fixed_ends=fixed_ends)
        timings["rigid"] = time.perf_counter() - t
        stage_info["rigid"] = info
        if ckpt is not None:
            ckpt.save_states("rigid", states, info, timings["rigid"])
        if callback is not None:
            callback("rigid", states, info)
    rigid_states = states

    # 4. nonrigid levels (§6), each from the previous one
    level_states, resuming, skipped = {}, True, []
    for lv in range(1, levels + 1):
        key = _level(lv)
        resuming = resuming and key in done
        if not resuming and deadline is not None and (
                skipped or time.perf_counter() > deadline):
            skipped.append(lv)
            continue
        if resuming:
            states, stage_info[key], timings[key] = ckpt.load_states(key, len(names))
            resumed.append(key)
        else:
            t = time.perf_counter()
            states, rec = nonrigid.run_level(surfaces, states, lv, height=height, lambda_c=lc,
                                             scale=size, options=opts.nonrigid,
                                             progress=progress, deadline=deadline)
            timings[key] = time.perf_counter() - t
            stage_info[key] = rec
            if ckpt is not None:
                ckpt.save_states(key, states, rec, timings[key])
            if callback is not None:
                callback(key, [s.copy() for s in states], rec)
        level_states[key] = states

    if skipped:
        import warnings

        from igl_tubecorr.errors import ConvergenceWarning

        warnings.warn(
            f"the time limit of {time_limit:g} s was reached: nonrigid level"
            f"{'s' if len(skipped) > 1 else ''} {', '.join(map(str, skipped))} skipped; the "
            f"result is that of {'the rigid stage' if not level_states else list(level_states)[-1]}"
            f" (give more time with --time-limit, or resume with --resume)",
            ConvergenceWarning, stacklevel=2)

    # MDL per stage, all on the same landmarks with the same lambda_c
    from igl_tubecorr.bspline import uniform_parameters

    U = uniform_parameters(opts.n_landmarks, height)
    initial = [ShapeState.from_dict(d) for d in stage_info["rigid"]["initial_states"]]
    mdl = {"initial": float(population_mdl(shapes, initial, U, lambda_c=lc)),
           "rigid": float(population_mdl(shapes, rigid_states, U, lambda_c=lc))}
    for key, st in level_states.items():
        mdl[key] = float(population_mdl(shapes, st, U, lambda_c=lc))
    timings["total"] = time.perf_counter() - t0

    info = {
        "skipped": skipped_inputs,
        "simplified": simplified,
        "inputs_given": len(all_names),
        "options": {**record, "levels": levels,
                    "template": (opts.template if isinstance(opts.template, str)
                                 else list(opts.template)),
                    "jobs": opts.jobs, "units": opts.units, "lambda_c_used": lc},
        "lambda_c": lc,
        "mdl": mdl,
        "mdl_landmarks": opts.n_landmarks,
        "iterations": {k: _iterations(v) for k, v in stage_info.items()
                       if _iterations(v) is not None},
        "timings": timings,
        "resumed": resumed,
        "versions": versions(),
        "stages": _jsonable(stage_info),
        "n_landmarks_final": opts.n_landmarks,
        "time_limit": None if time_limit is None else float(time_limit),
        "skipped_levels": skipped,
        "convergence": _convergence(stage_info),
    }
    if end_records is not None:
        info["ends"] = ends_stage.final_records(end_records, prepared, rigid_states)
    result = CorrespondenceResult(names, shapes, states, info, template=opts.template,
                                  rigid_states=rigid_states)
    # per-shape quality control (figures + one warning line per suspect shape)
    t = time.perf_counter()
    result.info["qc"] = _quality_control(result, sources, height)
    timings["qc"] = time.perf_counter() - t
    if folder is not None:
        result.save(folder)
    return result
