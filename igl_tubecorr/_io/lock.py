"""The lock of an output folder (``.tubecorr.lock``, an ``fcntl.flock`` naming its holder)."""

from __future__ import annotations

import contextlib
import datetime
import json
import logging
import os
import socket
import sys
from pathlib import Path

from igl_tubecorr.errors import FolderLockedError

log = logging.getLogger(__name__)

__all__ = [
    "LOCK_NAME",
    "FolderLock",
]


#: the lock file of an output folder
LOCK_NAME = ".tubecorr.lock"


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
            import fcntl  # POSIX only: imported where the lock is taken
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
                import fcntl  # POSIX only: imported where the lock is taken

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
