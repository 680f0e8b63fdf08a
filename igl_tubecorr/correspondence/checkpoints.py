"""The checkpoints of a correspondence run (``OUT/checkpoints/``), for ``resume``.

A manifest (the inputs' SHA-256, the options that decide the result, the
finished stages) and one file per stage: ``preprocess.npz`` (every shape's
mesh, parametrization, surface fit, caps and the end stage's records),
``rigid.json`` and ``level_<L>.json`` (the shapes' states).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from igl_tubecorr import _io
from igl_tubecorr.correspondence.caps import CapMap
from igl_tubecorr.correspondence.transforms import ShapeState
from igl_tubecorr.errors import CheckpointMismatchError, ResultFolderError

__all__ = ["CHECKPOINT_FORMAT", "Checkpoints", "jsonable"]

#: version of the checkpoint format (``checkpoints/manifest.json``)
CHECKPOINT_FORMAT = 2


def jsonable(obj):
    """A JSON-serializable copy of ``obj`` (arrays -> lists, unknown -> repr)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    if isinstance(obj, Path):
        return str(obj)
    return repr(obj)


class Checkpoints:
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

    def save_shapes(self, names, prepared, seconds, ends=None, simplified=None):
        arrays = {"names": np.array(names), "seconds": np.float64(seconds)}
        if ends is not None:  # the end stage's records (JSON), saved with the shapes they turned
            arrays["ends"] = np.array(json.dumps(jsonable(ends)))
        if simplified:  # how the inputs over max_faces were simplified (JSON)
            arrays["simplified"] = np.array(json.dumps(jsonable(simplified)))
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

    def load_simplified(self):
        """The ``simplified`` records saved with the shapes (``{}`` if none were)."""
        path = self.folder / "preprocess.npz"
        raw = _io.read_npz(path, way_out=self._way_out())
        if "simplified" not in raw:
            return {}
        try:
            out = json.loads(str(raw["simplified"]))
        except (TypeError, ValueError) as e:
            raise ResultFolderError(f"{path}: the records of the simplified inputs are damaged "
                                    f"({e}); {self._way_out()}") from e
        if not isinstance(out, dict):
            raise ResultFolderError(f"{path}: the records of the simplified inputs are damaged "
                                    f"(not a mapping); {self._way_out()}")
        return out

    def save_states(self, stage, states, info, seconds):
        _io.write_json(self.out.path(f"checkpoints/{stage}.json"), {
            "stage": stage, "seconds": seconds, "info": jsonable(info),
            "states": [jsonable(s.to_dict()) for s in states]})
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
