"""Reading a folder back as input: JSON and npz files checked, one line naming a damaged file."""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from igl_tubecorr.errors import ResultFolderError

__all__ = [
    "read_json",
    "read_npz",
    "check_arrays",
]


def _way_out(way_out):
    return f"; {way_out}" if way_out else ""


def read_json(path, *, what=None, way_out=None):
    """The parsed JSON of ``path``; a missing, unreadable or corrupt file raises
    :class:`ResultFolderError` in one line naming it (and ``way_out``)."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultFolderError(f"{path} is missing{_way_out(way_out)}") from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ResultFolderError(
            f"{path} is corrupt or truncated ({what + ': ' if what else ''}"
            f"{type(e).__name__}: {' '.join(str(e).split())}){_way_out(way_out)}") from e


_KINDS = {"f": "a float array", "i": "an integer array", "U": "an array of strings",
          "b": "a boolean array"}


def read_npz(path, spec=None, *, dims=None, way_out=None, optional=()):
    """Arrays of ``path`` checked against ``spec``; one-line errors.

    Parameters
    ----------
    path : path of an ``.npz`` (read with ``allow_pickle=False``)
    spec : dict, optional
        ``{key: (kind, shape)}`` with ``kind`` ``"f"`` (float, returned as
        float64), ``"i"`` (integer, returned as int64; floats with whole
        values are accepted), ``"U"`` (strings) or ``"b"``, and ``shape`` a
        tuple of ints, dimension names (``"n_t"``: the same length wherever
        the name appears) or ``None`` (any). Keys in ``optional`` may be
        absent. Without ``spec`` every array is returned as stored.
    dims : dict, optional
        Known dimension lengths (filled in with the ones found).
    way_out : str, optional
        What to do about a bad file, appended to every message.

    Returns
    -------
    dict of arrays (C-contiguous); ``dims`` is updated in place.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = list(z.files)
            wanted = keys if spec is None else [k for k in spec if k in keys]
            arrays = {k: np.asarray(z[k]) for k in wanted}
    except FileNotFoundError:
        raise ResultFolderError(f"{path} is missing{_way_out(way_out)}") from None
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as e:
        # a damaged archive: truncated, bad CRC, not a zip, a member cut short
        raise ResultFolderError(
            f"{path} is corrupt or truncated ({type(e).__name__}: "
            f"{' '.join(str(e).split())}){_way_out(way_out)}") from e
    if spec is None:
        return arrays
    return check_arrays(arrays, spec, path, dims=dims, way_out=way_out, optional=optional,
                        keys=keys)


def check_arrays(arrays, spec, path, *, dims=None, way_out=None, optional=(), keys=None):
    """The arrays of ``spec`` (see :func:`read_npz`) from ``arrays``, checked and
    coerced; :class:`ResultFolderError` naming ``path`` otherwise."""
    dims = {} if dims is None else dims
    keys = list(arrays) if keys is None else keys
    missing = [k for k in spec if k not in arrays and k not in optional]
    if missing:
        raise ResultFolderError(
            f"{path} lacks the array(s) {', '.join(missing)} (it holds "
            f"{', '.join(keys) or 'nothing'}){_way_out(way_out)}")
    out = {}
    for key, (kind, shape) in spec.items():
        if key not in arrays:
            continue
        a = arrays[key]
        label = _KINDS[kind]
        if kind == "i" and a.dtype.kind == "f":  # integers stored as floats: whole values only
            ok = bool(np.all(np.isfinite(a))) and bool(np.all(a == np.round(a)))
        else:
            ok = a.dtype.kind in {"f": "fiu", "i": "iu", "U": "U", "b": "b"}[kind]
        if not ok:
            raise ResultFolderError(
                f"{path}: '{key}' must be {label}; found dtype {a.dtype}{_way_out(way_out)}")
        if shape is not None:
            expected = _shape_text(shape)
            if a.ndim != len(shape):
                raise ResultFolderError(
                    f"{path}: '{key}' must have shape {expected}; found {a.shape}"
                    f"{_way_out(way_out)}")
            for n, d in zip(a.shape, shape, strict=True):
                if d is None:
                    continue
                if isinstance(d, str):
                    d = dims.setdefault(d, n)
                if n != d:
                    raise ResultFolderError(
                        f"{path}: '{key}' must have shape {expected} with "
                        f"{_dims_text(shape, dims)}; found {a.shape}{_way_out(way_out)}")
        if kind == "f":
            a = a.astype(np.float64)
            if not np.all(np.isfinite(a)):
                raise ResultFolderError(
                    f"{path}: '{key}' holds NaN or infinite values{_way_out(way_out)}")
        elif kind == "i":
            a = a.astype(np.int64)
        out[key] = np.asarray(a, order="C")  # (ascontiguousarray makes 0-d arrays 1-d)
    return out


def _shape_text(shape):
    return "(" + ", ".join("any" if d is None else str(d) for d in shape) + (
        ",)" if len(shape) == 1 else ")")


def _dims_text(shape, dims):
    named = [d for d in shape if isinstance(d, str) and d in dims]
    return ", ".join(f"{d} = {dims[d]}" for d in dict.fromkeys(named)) or "those lengths"
