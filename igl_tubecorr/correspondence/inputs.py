"""The inputs of a correspondence run: paths or ``(V, F)`` arrays, their names and hashes.

:func:`check_sources` coerces ``correspond``'s ``meshes`` to a list of paths
and ``(V, F)`` pairs and picks the names (the naming rule of
:func:`igl_tubecorr._io.output_names`); :func:`source_label` names an input in
a message; :func:`hash_source` is the SHA-256 of a file's bytes or of the
arrays, which the checkpoints record.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from igl_tubecorr import _io
from igl_tubecorr.correspondence.result import unique_names
from igl_tubecorr.errors import InvalidGeometryError, MeshError, MeshFileError, OptionError

__all__ = ["check_sources", "hash_source", "source_label"]


def source_label(source, i):
    if isinstance(source, (str, Path)):
        return str(source)
    return f"input {i} (arrays)"


def check_sources(meshes, names):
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


def hash_source(source):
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
