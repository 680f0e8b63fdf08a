"""Holding Ctrl-C back for a moment (no numpy here: the CLI uses it while starting up)."""

from __future__ import annotations

import contextlib
import signal
import threading


@contextlib.contextmanager
def deferred_interrupt():
    """Hold Ctrl-C (SIGINT) back while the block runs; deliver it afterwards.

    For short steps that must not be cut in two: renaming a batch of finished
    files into place, or importing a library that catches ``BaseException``
    around its own imports (trimesh does, in 144 places: a Ctrl-C there is
    swallowed and leaves the library half-imported). Outside the main thread
    it does nothing (signal handlers can only be set there).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received = []
    try:
        old = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    except ValueError:  # pragma: no cover - not the main interpreter
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if received and old is not signal.SIG_IGN:
            raise KeyboardInterrupt


def ignore_interrupt():
    """Initializer of worker processes: Ctrl-C (sent by a terminal to the whole
    process group) is the parent's to handle; a worker that got it too would
    print its own traceback (``Process ForkProcess-1: ... KeyboardInterrupt``).
    (A Ctrl-C that came while the worker was forked, inside
    :func:`blocked_interrupt`, was held pending: now ignored, it is dropped.)"""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@contextlib.contextmanager
def blocked_interrupt():
    """Block SIGINT in this thread while the block runs (workers forked meanwhile
    inherit the block until :func:`ignore_interrupt` runs in them); a Ctrl-C that
    came meanwhile is delivered when the block ends."""
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - Windows
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def stop_pool(executor):
    """Shut a ``ProcessPoolExecutor`` down at once: pending tasks cancelled, its
    workers terminated (after Ctrl-C or an error, no waiting for running ones)."""
    # (shutdown forgets the processes: take them first)
    procs = list((getattr(executor, "_processes", None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.terminate()
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.join(timeout=5)
