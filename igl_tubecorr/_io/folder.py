"""The folder a command writes: manifest, overwrite and resume rules, inputs never written."""

from __future__ import annotations

import contextlib
import logging
import os
from pathlib import Path

import igl_tubecorr
from igl_tubecorr._io.atomic import write_json
from igl_tubecorr._io.lock import LOCK_NAME, FolderLock
from igl_tubecorr._io.names import check_relative_path
from igl_tubecorr._io.optnames import option_name
from igl_tubecorr._io.read import read_json
from igl_tubecorr.errors import OutputConflictError, ResultFolderError

log = logging.getLogger(__name__)

__all__ = [
    "MANIFEST_NAME",
    "MANIFEST_FORMAT",
    "read_manifest",
    "DERIVED",
    "record_outputs",
    "OutputFolder",
    "same_path",
]


#: the list of files a run wrote into an output folder
MANIFEST_NAME = "manifest.json"


MANIFEST_FORMAT = 1


def read_manifest(root):
    """``{relative path: kind}`` of the files ``root/manifest.json`` lists, or
    ``None`` without a manifest. Every path is checked (plain names, no
    ``..``): a manifest is input too."""
    path = Path(root) / MANIFEST_NAME
    if not path.exists():
        return None
    way_out = (f"it lists the files tubecorr wrote, so nothing in {root} can be replaced "
               f"safely; move the folder's files you want to keep, delete the folder, or "
               f"choose another folder")
    m = read_json(path, way_out=way_out)
    files = m.get("files") if isinstance(m, dict) else None
    if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
        raise ResultFolderError(f"{path} is not a tubecorr manifest (no 'files' mapping); "
                                f"{way_out}")
    for rel in files:
        check_relative_path(rel, what="file", where=path)
    return dict(files)


#: kind of run -> kinds of output derived from its results: an ``--overwrite`` run removes
#: them with its own stale files (they describe the result it replaces)
DERIVED = {"correspond": ("evaluate", "stats")}


def record_outputs(root, rels, *, kind):
    """Add files written into a result folder by a later step (``kind``, e.g.
    ``"evaluate"``) to its manifest, when it has one: ``--overwrite`` of the
    result then knows them as tubecorr's (and removes them with the result they
    describe, :data:`DERIVED`). Files that do not exist, or that the manifest
    already gives to another kind, are left as they are. Atomic; returns the
    paths recorded."""
    root = Path(root)
    files = read_manifest(root)
    if files is None:
        return []
    added = []
    for rel in rels:
        rel = check_relative_path(str(rel), what="output file", where=root)
        if (root / rel).is_file() and files.get(rel, kind) == kind:
            files[rel] = kind
            added.append(rel)
    if added:
        write_json(root / MANIFEST_NAME, {
            "format": MANIFEST_FORMAT, "written_by": f"igl_tubecorr {igl_tubecorr.__version__}",
            "files": {k: files[k] for k in sorted(files)}})
    return added


class OutputFolder:
    """A folder a run writes into, under the data-safety rules (module docstring).

    Parameters
    ----------
    root : path
    kind : str
        The command writing (``"correspond"``, ``"parametrize"``...): recorded
        per file in the manifest; with ``overwrite``, files an earlier run of
        the same kind wrote and this run does not are removed at the end.
    places : iterable of str
        Where the run writes, relative to ``root``: files (``"model.npz"``)
        and folders the run owns entirely, with a trailing ``/``
        (``"inputs/"``). With ``overwrite`` or ``resume``, anything there that
        the manifest does not list is refused.
    inputs : iterable of path
        The run's input files: never written, replaced or deleted (an input
        that lies where the run writes is refused).
    overwrite, resume : bool
        Replace the results of an earlier run / continue it. Neither: a
        non-empty folder is refused.
    can_resume : bool, default=False
        Whether the command has ``resume`` (its refusal says so).
    command : str, optional
        Recorded in the lock (default: this process's command line).

    Use as a context manager (``with OutputFolder(...) as folder:``): on
    entry the folder is created if needed, locked and checked; :meth:`claim`
    gives the paths to write (recording them first); on a normal exit stale
    files are removed and the lock released; on an exception only the lock is
    released (and folders this run created, if still empty, removed).
    """

    def __init__(self, root, *, kind, places, inputs=(), overwrite=False, resume=False,
                 can_resume=False, command=None):
        self.root = Path(root)
        self.kind = str(kind)
        self.places = tuple(places)
        self.inputs = [Path(p) for p in inputs]
        self._input_set = PathSet(self.inputs)
        self.overwrite = bool(overwrite)
        self.resume = bool(resume)
        self.can_resume = bool(can_resume)
        self.lock = FolderLock(self.root, command=command)
        self._created = []
        self.old = {}
        self.files = {}
        self.claimed = set()
        self._open = False

    # ---- entering
    def __enter__(self):
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(success=exc_type is None)
        return False

    def open(self):
        out = option_name("out")
        if self.overwrite and self.resume:
            raise OutputConflictError(
                f"{option_name('resume')} and {option_name('overwrite')} contradict each other; "
                f"give one of them")
        if self.root.exists() and not self.root.is_dir():
            raise OutputConflictError(
                f"{out} {self.root} exists and is not a folder; give a folder path")
        self._make_dirs(self.root)
        try:
            self.lock.acquire()
        except BaseException:
            self._remove_created()
            raise
        try:
            self._check()
        except BaseException:
            self.lock.release()
            self._remove_created()
            raise
        self._open = True
        return self

    def _make_dirs(self, path):
        missing = []
        p = path
        while not p.exists():
            missing.append(p)
            if p.parent == p:
                break
            p = p.parent
        path.mkdir(parents=True, exist_ok=True)
        self._created.extend(missing)  # deepest first

    def _remove_created(self):
        for p in sorted(self._created, key=lambda p: len(p.parts), reverse=True):
            with contextlib.suppress(OSError):
                p.rmdir()
        self._created = []

    def _in_places(self, rel):
        return any(_in_place(rel, place) for place in self.places)

    def _rel(self, path):
        """``path`` relative to the root (``/``-separated), or None if outside it
        (both as written and with symbolic links resolved)."""
        for norm in (os.path.abspath, os.path.realpath):
            try:
                return Path(norm(path)).relative_to(norm(self.root)).as_posix()
            except ValueError:
                continue
        return None

    def _check(self):
        root = self.root
        entries = sorted(p.name for p in root.iterdir() if p.name != LOCK_NAME)
        old = read_manifest(root)
        if entries and not (self.overwrite or self.resume):
            how = f"add {option_name('overwrite')} to replace the results of an earlier run in it"
            if self.can_resume:
                how += f", {option_name('resume')} to continue the run in it"
            raise OutputConflictError(
                f"{option_name('out')} {root} already exists and is not empty; {how}, or "
                f"choose another folder")
        self.old = dict(old or {})
        self.files = dict(self.old)
        self._check_places(self.places)

    def add_places(self, *places):
        """More places to write (known only once the run is under way), checked
        as those given at the start."""
        new = [p for p in places if p not in self.places]
        self._check_places(new)
        self.places = self.places + tuple(new)

    def _check_places(self, places):
        root = self.root
        # inputs that lie where this run writes (or would delete)
        for p in self.inputs:
            rel = self._rel(p)
            if rel is None:
                continue
            if any(_in_place(rel, pl) for pl in places) or (
                    self.overwrite and self.old.get(rel) == self.kind):
                raise OutputConflictError(
                    f"{p} is an input of this run and lies in {root}, where the run writes "
                    f"its results (as {rel}); move it out of {root} or choose another folder")
        # what the places hold that no manifest lists
        foreign = []
        for place in places:
            p = root / place.rstrip("/")
            if place.endswith("/"):
                if p.is_symlink() or (p.exists() and not p.is_dir()):
                    foreign.append(place.rstrip("/"))
                    continue
                if not p.is_dir():
                    continue
                for q in sorted(p.rglob("*")):
                    rel = q.relative_to(root).as_posix()
                    if any(part.startswith(".") for part in q.relative_to(p).parts):
                        continue  # hidden: never written, replaced or removed by us
                    if q.is_dir() and not q.is_symlink():
                        continue  # its files are visited in turn
                    if rel not in self.old:
                        foreign.append(rel)
            elif p.exists() or p.is_symlink():
                if p.is_dir() or place not in self.old:
                    foreign.append(place)
        if foreign:
            shown = ", ".join(foreign[:6]) + (f", ... ({len(foreign)} in all)"
                                              if len(foreign) > 6 else "")
            raise OutputConflictError(
                f"{root} holds files that tubecorr did not write, where this run writes: "
                f"{shown}; {option_name('overwrite')} replaces only files listed in "
                f"{root / MANIFEST_NAME}: move these out of the folder, or choose another "
                f"folder")

    # ---- writing
    def claim(self, *rels):
        """Record ``rels`` (paths relative to the root, ``/``-separated) as
        written by this run and return their absolute paths.

        The manifest is updated *before* the files are written. A path outside
        the run's places, or one that is an input of the run, raises.
        """
        if not self._open:
            raise RuntimeError("claim() on an OutputFolder that is not open")
        paths, new = [], False
        for rel in rels:
            rel = check_relative_path(str(rel), what="output file", where=self.root)
            if not self._in_places(rel):
                raise RuntimeError(f"{rel} is not among the places of this {self.kind} run")
            path = self.root / rel
            if path in self._input_set:
                raise OutputConflictError(
                    f"{path} is an input of this run; it would be replaced by the output "
                    f"{rel}; move it out of {self.root} or choose another folder")
            if path.parent != self.root and not path.parent.is_dir():
                self._make_dirs(path.parent)
            if self.files.get(rel) != self.kind:
                self.files[rel] = self.kind
                new = True
            self.claimed.add(rel)
            paths.append(path)
        if new:
            self._write_manifest()
        return paths

    def path(self, rel):
        """:meth:`claim` for one path."""
        return self.claim(rel)[0]

    def keep(self, *rels):
        """Mark files of an earlier run as part of this run's result (not stale)."""
        for rel in rels:
            if rel in self.files:
                self.claimed.add(rel)

    def _write_manifest(self):
        files = {k: self.files[k] for k in sorted(self.files)}
        write_json(self.root / MANIFEST_NAME, {
            "format": MANIFEST_FORMAT, "written_by": f"igl_tubecorr {igl_tubecorr.__version__}",
            "files": files})

    def stale(self):
        """Files an earlier run of this kind wrote that this run did not (yet), and
        the files derived from that run's results (:data:`DERIVED`: e.g. the report
        ``tubecorr evaluate`` made of an earlier ``correspond`` result, which would
        describe a result that is no longer there)."""
        derived = DERIVED.get(self.kind, ())
        return sorted(rel for rel, kind in self.files.items()
                      if (kind == self.kind and rel not in self.claimed) or kind in derived)

    def remove_stale(self):
        """Remove :meth:`stale` files (``overwrite`` only), after a complete run."""
        if not self.overwrite:
            return []
        removed = []
        for rel in self.stale():
            path = self.root / rel
            if path in self._input_set or self._rel(path.parent) is None:
                continue
            if path.is_file() or path.is_symlink():
                log.info("removing %s (written by an earlier run, not part of this one)", path)
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
            del self.files[rel]
            removed.append(rel)
        return removed

    # ---- leaving
    def close(self, *, success):
        if not self._open:
            return
        self._open = False
        try:
            if success:
                removed = self.remove_stale()
                gone = [rel for rel in self.files if not (self.root / rel).exists()
                        and self.files[rel] == self.kind and rel in self.claimed]
                for rel in gone:
                    del self.files[rel]
                if removed or gone or set(self.files) != set(self.old):
                    self._write_manifest()
            elif set(self.files) != set(self.old):
                # keep the record of what exists; drop claims never written
                for rel in [r for r in self.files if r not in self.old
                            and not (self.root / r).exists()]:
                    del self.files[rel]
                if self.files or self.old:
                    self._write_manifest()
                else:
                    with contextlib.suppress(FileNotFoundError):
                        (self.root / MANIFEST_NAME).unlink()
        finally:
            self.lock.release()
            self._remove_created()


def _in_place(rel, place):
    return rel.startswith(place) if place.endswith("/") else rel == place


class PathSet:
    """Paths against which membership is :func:`same_path` with any of them, in
    constant time per query (a run's outputs against its inputs: hundreds of each)."""

    def __init__(self, paths):
        paths = [Path(p) for p in paths]
        self._abs = {os.path.abspath(p) for p in paths}
        self._real = {os.path.realpath(p) for p in paths}
        self._inodes = set()
        for p in paths:
            try:
                st = os.stat(p)
            except OSError:
                continue
            self._inodes.add((st.st_dev, st.st_ino))

    def __contains__(self, path):
        if os.path.abspath(path) in self._abs or os.path.realpath(path) in self._real:
            return True
        if not self._inodes:
            return False
        try:
            st = os.stat(path)
        except OSError:
            return False
        return (st.st_dev, st.st_ino) in self._inodes


def same_path(a, b):
    """Whether paths ``a`` and ``b`` name one file (the same path, link or inode)."""
    a, b = Path(a), Path(b)
    if os.path.abspath(a) == os.path.abspath(b):
        return True
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False
