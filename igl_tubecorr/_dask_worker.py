"""What every Dask worker of a run does before its first task (imported only with Dask).

A Dask worker runs its tasks in a thread pool, not in its process's main
thread, and ends those threads when it closes; a process-pool worker
(``--jobs``) runs them in its main thread. That difference matters for
pymeshlab: ``import pymeshlab`` loads MeshLab's plugins into a process-wide
``PluginManager`` (a static object of ``libmeshlab-common.so``), and every
plugin is a Qt ``QObject`` tied to the thread that imported it. When that
thread is a pool thread, Qt frees the thread's ``QThreadData`` once the thread
has ended, and at process exit the ``PluginManager``'s destructor unloads the
plugins, whose ``~QObject`` decrements the freed block's reference count: a
write into freed heap memory (valgrind: "Invalid read of size 4 at
QThreadData::deref() ... by PluginManager::~PluginManager() ... block free'd").
glibc then finds a damaged free list and aborts the worker
("malloc_consolidate(): unaligned fastbin chunk detected", SIGABRT), or the
damage goes unnoticed. The per-shape stage imports pymeshlab only for
``--fix-topology`` and ``--remesh``, which is why only those runs lost
workers.

:class:`MainThreadImports` imports such modules in the worker's main thread
(a ``WorkerPlugin``'s ``setup`` runs on the worker's event loop, the main
thread of a worker process), on every worker that joins, before it is given a
task; the caller imports them in its own thread too, which covers clusters
whose workers are threads of the calling process.
"""

from __future__ import annotations

import importlib

import distributed

#: C extensions whose first import must happen on a thread that lives as long as the process
MAIN_THREAD_MODULES = ("pymeshlab",)


def import_main_thread_modules():
    """Import :data:`MAIN_THREAD_MODULES` in the calling thread (a no-op once imported)."""
    for name in MAIN_THREAD_MODULES:
        importlib.import_module(name)


class MainThreadImports(distributed.WorkerPlugin):
    """Worker plugin: :func:`import_main_thread_modules` on the worker's main thread."""

    name = "igl_tubecorr-main-thread-imports"

    def setup(self, worker):
        import_main_thread_modules()
