"""Atomic writes: every file the library writes is complete or absent."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from igl_tubecorr._interrupt import deferred_interrupt

__all__ = [
    "atomic_path",
    "write_text",
    "write_json",
    "write_npz",
    "AtomicBatch",
]


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path, *, suffix=None):
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    ``suffix`` defaults to the target's own suffix, so writers that choose the
    format by extension (trimesh, meshio, matplotlib) still work.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_beside(path, suffix)
    try:
        yield tmp
        # mkstemp creates the file 0600; give it the permissions a plain open() would
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _temp_beside(path, suffix=None):
    if suffix is None:
        suffix = "".join(path.suffixes) or ".tmp"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    return Path(tmp)


def write_text(path, text):
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def write_json(path, obj):
    """Write ``obj`` as indented JSON atomically (numpy scalars/arrays allowed)."""
    write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def write_npz(path, **arrays):
    """Write a compressed ``.npz`` atomically."""
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)


class AtomicBatch:
    """Several files written all or none.

    :meth:`path` gives a temporary file beside each target; :meth:`commit`
    renames them all into place (in the order :meth:`path` was called, with
    Ctrl-C held back), :meth:`discard` deletes them. Used as a context
    manager, it commits when the block ends normally and discards on an
    exception. Files passed to :meth:`unlink` are removed at the start of the
    commit (e.g. the file that marks a folder complete, rewritten last).
    """

    def __init__(self):
        self._pending = []
        self._unlink = []
        self.committed = []

    def path(self, target, *, suffix=None):
        """A temporary path to write ``target``'s content to."""
        target = Path(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = _temp_beside(target, suffix)
        self._pending.append((tmp, target))
        return tmp

    def unlink(self, target):
        """Remove ``target`` (if present) at the start of the commit."""
        self._unlink.append(Path(target))

    def write_text(self, target, text):
        self.path(target).write_text(text, encoding="utf-8")

    def write_json(self, target, obj):
        self.write_text(target, json.dumps(obj, indent=2, default=_json_default) + "\n")

    def write_npz(self, target, **arrays):
        np.savez_compressed(self.path(target, suffix=".npz"), **arrays)

    def commit(self):
        mode = 0o666 & ~_umask()
        with deferred_interrupt():
            for p in self._unlink:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(p)
            for tmp, target in self._pending:
                os.chmod(tmp, mode)
                os.replace(tmp, target)
                self.committed.append(target)
            self._pending = []

    def discard(self):
        for tmp, _ in self._pending:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        self._pending = []

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.commit()
        else:
            self.discard()
        return False
