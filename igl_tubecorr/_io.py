"""Safe writing of result files and folders.

Every file the library writes goes through :func:`atomic_path`: the content is
written to a temporary file in the same folder and renamed over the target
only once complete, so an interrupted or failed run never leaves a
half-written or corrupted output. :class:`AtomicBatch` extends that to a
group of files (all of them or none).

A folder a command writes (``correspond``, ``parametrize``, ``filter``) is an
:class:`OutputFolder`:

- it is **locked** for the run (:class:`FolderLock`, ``.tubecorr.lock``): a
  second run on the same folder refuses at once and names the process holding
  it; a lock left by a process that is gone is taken over, with a warning;
- the run records every file it writes in ``manifest.json`` *before* writing
  it, so at any moment the manifest lists every file of ours in the folder;
- an existing non-empty folder is refused unless ``overwrite`` (or
  ``resume``); then only files the manifest lists are replaced or removed, and
  the run refuses, naming them, if the places it writes hold anything else;
- no input of the run is ever written, replaced or deleted.

A folder read back (``CorrespondenceResult.load``, ``evaluate``, ``fit``) is
*input*: :func:`check_plain_name`, :func:`read_npz` and :func:`read_json`
validate its names, arrays and files with one-line errors.

Finally, :func:`output_names` is the one rule that names output files after
input files, for every command.
"""

from __future__ import annotations

import contextlib
import contextvars
import datetime
import json
import logging
import os
import socket
import sys
import tempfile
import zipfile
import zlib
from collections import Counter
from pathlib import Path

import numpy as np

from igl_tubecorr._interrupt import deferred_interrupt
from igl_tubecorr.errors import FolderLockedError, OutputConflictError, ResultFolderError

log = logging.getLogger(__name__)

#: the lock file of an output folder
LOCK_NAME = ".tubecorr.lock"
#: the list of files a run wrote into an output folder
MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = 1


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ------------------------------------------------------------- atomic files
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


# ---------------------------------------------------- how errors name options
_CLI_NAMES = contextvars.ContextVar("tubecorr_cli_option_names", default=False)


@contextlib.contextmanager
def cli_option_names():
    """Within the block, errors name options as the command line spells them
    (``--overwrite``), not as Python keywords (``overwrite=True``)."""
    token = _CLI_NAMES.set(True)
    try:
        yield
    finally:
        _CLI_NAMES.reset(token)


def option_name(name):
    """``"overwrite"`` -> ``"--overwrite"`` (CLI) or ``"overwrite=True"`` (Python);
    ``"out"`` -> ``"--out"`` or ``"out"``."""
    if _CLI_NAMES.get():
        return f"--{name.replace('_', '-')}"
    return name if name == "out" else f"{name}=True"


# ------------------------------------------------------------------- names
_SEPARATORS = {"/", "\\", "\0"}


def check_plain_name(name, *, what="name", where=None):
    """Return ``name`` if it is a plain file name; raise :class:`ResultFolderError` if not.

    A plain name is a non-empty string without path separators (``/``,
    ``\\``), NUL, ``..`` or a leading ``.``, and is not an absolute path:
    joined to a folder, it names a file *in* that folder. Names read from a
    result folder are checked with this before any file is opened.
    """
    src = f"{where}: " if where else ""
    if not isinstance(name, str):
        raise ResultFolderError(f"{src}{what} {name!r} is not a string; expected a plain "
                                f"file name")
    bad = None
    if not name:
        bad = "is empty"
    elif any(ch in name for ch in _SEPARATORS):
        bad = "contains a path separator"
    elif ".." in name:
        bad = "contains '..'"
    elif os.path.isabs(name) or (len(name) > 1 and name[1] == ":"):
        bad = "is an absolute path"
    elif name.startswith("."):
        bad = "starts with '.'"
    if bad is not None:
        raise ResultFolderError(
            f"{src}{what} {name!r} {bad}; a name must be a plain file name (no folders, "
            f"no '..', not absolute); the folder is damaged or not written by tubecorr")
    return name


def check_relative_path(rel, *, what="path", where=None):
    """``rel`` (a ``/``-separated path) if every part of it is a plain name."""
    if not isinstance(rel, str) or not rel:
        raise ResultFolderError(f"{where + ': ' if where else ''}{what} {rel!r} is not a "
                                f"relative path")
    for part in rel.split("/"):
        check_plain_name(part, what=what, where=where)
    return rel


def file_safe(raw, *, default="shape"):
    """``raw`` with every character other than letters, digits, ``-``, ``_``
    and ``.`` replaced by ``_``, runs of dots made one, and leading/trailing
    dots removed: a plain name (:func:`check_plain_name`)."""
    base = "".join(ch if (ch.isalnum() or ch in "-_.") else "_" for ch in str(raw))
    while ".." in base:
        base = base.replace("..", ".")
    base = base.strip(".")
    return base or default


def unique(names):
    """Equal names numbered in order: ``["a", "a", "b"] -> ["a", "a_2", "b"]``
    (case-insensitively, so that the files differ on every file system)."""
    out, seen = [], set()
    for base in names:
        name, k = base, 2
        while name.casefold() in seen:
            name = f"{base}_{k}"
            k += 1
        seen.add(name.casefold())
        out.append(name)
    return out


def output_names(sources, *, array_name="shape_{i:03d}"):
    """Names of the outputs of ``sources`` (file paths; other items are arrays).

    The one rule for every command that names files after its inputs:

    1. a file's name is its stem (``colon.vtk -> colon``), an array's
       ``shape_000``, ``shape_001``, ... by position;
    2. characters other than letters, digits, ``-``, ``_`` and ``.`` become
       ``_``;
    3. if two files' names are equal (ignoring case), *every* file's name
       gets its folder's name in front (``EdinGCA_3D_00020/colon.vtk ->
       EdinGCA_3D_00020_colon``), so all names of a population are formed
       the same way;
    4. names still equal are numbered in input order: ``x``, ``x_2``, ``x_3``.
    """
    sources = list(sources)
    is_file = [isinstance(s, (str, os.PathLike)) for s in sources]
    names = [file_safe(Path(s).stem) if f else array_name.format(i=i)
             for i, (s, f) in enumerate(zip(sources, is_file, strict=True))]
    count = Counter(n.casefold() for n, f in zip(names, is_file, strict=True) if f)
    if any(c > 1 for c in count.values()):
        for i, (s, f) in enumerate(zip(sources, is_file, strict=True)):
            parent = Path(os.path.abspath(s)).parent.name if f else ""
            if parent:
                names[i] = f"{file_safe(parent)}_{names[i]}"
    return unique(names)


# ------------------------------------------------------------ reading back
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


# -------------------------------------------------------------------- lock
def _now():
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _command_line():
    argv = [os.path.basename(sys.argv[0])] + sys.argv[1:] if sys.argv and sys.argv[0] else []
    text = " ".join(argv) or "python"
    return text if len(text) <= 300 else text[:297] + "..."


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    except OSError:
        return False
    return True


class FolderLock:
    """An exclusive lock on a folder, held for one run (``FOLDER/.tubecorr.lock``).

    A second :meth:`acquire` — from another process, or another run in this
    one — raises :class:`FolderLockedError` at once, naming the holder (pid,
    host, command, start time, which the lock file holds). The lock is an
    ``fcntl.flock`` on the lock file: the kernel releases it when its process
    ends, however it ends (even ``kill -9``), so "is the holder still running"
    is answered exactly — no pid that was reused by another program, no
    process on another machine sharing the folder (Linux NFS maps flock to
    POSIX locks), no clock, can pass for the holder. A lock file left by a
    process that died (its flock gone) is taken over with a warning. The file
    itself is removed on :meth:`release`; after taking the flock, the lock
    checks that the file is still the one at the path (a releaser may have
    removed it meanwhile). Where ``fcntl`` does not exist (Windows), the lock
    file is created with ``O_CREAT | O_EXCL`` and a lock whose pid is no
    longer alive on this host is taken over.
    """

    def __init__(self, folder, *, command=None):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.command = command or _command_line()
        self._fd = None

    def _info(self):
        return {"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                "started": _now()}

    @staticmethod
    def _parse(text):
        try:
            d = json.loads(text)
            return d if isinstance(d, dict) else {}
        except ValueError:
            return {}

    @staticmethod
    def describe(holder):
        """``pid 123 on host, started 2026-..., command: tubecorr ...``."""
        if not holder:
            return "a process that is starting (its details are not written yet)"
        return (f"pid {holder.get('pid', '?')} on {holder.get('host', '?')}, started "
                f"{holder.get('started', '?')}, command: {holder.get('command', '?')}")

    def holder(self):
        """What the lock file says about its holder (``{}`` if nothing)."""
        try:
            return self._parse(self.path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError):
            return {}

    def _refuse(self, holder):
        raise FolderLockedError(
            f"{self.folder} is in use by another run ({self.describe(holder)}); wait for it "
            f"to end or choose another folder (if that process is gone, delete {self.path})")

    def acquire(self):
        if self._fd is not None:
            raise FolderLockedError(f"{self.folder}: this lock is already held by this run")
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows
            return self._acquire_exclusive()
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = self._parse(_read_fd(fd))
                os.close(fd)
                self._refuse(holder)
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # released and removed meanwhile: try again on the new file
        previous = self._parse(_read_fd(fd))
        if previous:
            log.warning("%s: taking over the lock of a run that ended without releasing it "
                        "(%s; that process is gone)", self.folder, self.describe(previous))
        _write_fd(fd, json.dumps(self._info()))
        self._fd = fd
        return self

    def _acquire_exclusive(self):  # pragma: no cover - used where fcntl does not exist
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                holder = self.holder()
                if holder.get("host") == socket.gethostname() and isinstance(
                        holder.get("pid"), int) and not _pid_alive(holder["pid"]):
                    log.warning("%s: taking over the lock of a run that ended without "
                                "releasing it (%s; that process is gone)", self.folder,
                                self.describe(holder))
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(self.path)
                    continue
                self._refuse(holder)
            _write_fd(fd, json.dumps(self._info()))
            self._fd = fd
            return self
        self._refuse(self.holder())

    def release(self):
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
        finally:
            try:
                import fcntl

                fcntl.flock(fd, fcntl.LOCK_UN)
            except ImportError:  # pragma: no cover
                pass
            finally:
                os.close(fd)

    @property
    def held(self):
        return self._fd is not None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


def _read_fd(fd):
    try:
        return os.pread(fd, 1 << 16, 0).decode("utf-8", "replace")
    except OSError:
        return ""


def _write_fd(fd, text):
    os.ftruncate(fd, 0)
    os.pwrite(fd, text.encode("utf-8"), 0)


# ---------------------------------------------------------------- manifest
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
        import igl_tubecorr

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
            for p in self.inputs:
                if _same_path(p, path):
                    raise OutputConflictError(
                        f"{p} is an input of this run; it would be replaced by the output "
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
        import igl_tubecorr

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
            if any(_same_path(p, path) for p in self.inputs) or self._rel(path.parent) is None:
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


def _same_path(a, b):
    a, b = Path(a), Path(b)
    if os.path.abspath(a) == os.path.abspath(b):
        return True
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False
