"""Where the per-shape work runs: here, in a process pool, or on a Dask cluster (issue 18).

The per-shape stages (load, clean-up, puncture, parametrize and fit in the
pipeline's preprocess stage; the evaluation's per-shape fits) are
independent tasks ``fn(*args)``. An :class:`Engine` runs a list of them

- ``serial``: in this process, one after the other (``jobs=1``);
- ``processes``: in a ``concurrent.futures.ProcessPoolExecutor`` of ``jobs``
  worker processes on this machine (``--jobs N``);
- ``dask``: on the workers of a ``dask.distributed`` cluster (``--dask
  ADDRESS`` for a running scheduler, ``--dask local`` for a ``LocalCluster``
  of ``jobs`` single-threaded worker processes, or ``client=`` in the API).

A task is the same function on the same inputs on every engine, so the
results do not depend on it. Dask is an optional extra (``pip install
'igl_tubecorr[dask]'``): it is imported only when a Dask engine is asked for,
and its absence is a clear :class:`~igl_tubecorr.errors.OptionError`.

Pointing it at a cluster: start a scheduler and workers the way the site
does it (``dask scheduler`` / ``dask worker ADDRESS`` by hand, or
``dask_jobqueue.SLURMCluster`` / ``PBSCluster`` in Python) on machines that
have igl_tubecorr installed and see the input files under the same paths,
then pass the scheduler's address (``--dask tcp://host:8786``) or the
``Client``. Only the per-shape work goes to the workers: the population's
optimization stays in the calling process (its evaluations are one BLAS-bound
chain over every shape, cheaper than shipping its arrays to workers; see
benchmarks/results/scale.md).

A ``LocalCluster`` starts without a dashboard, its scheduler's HTTP server on
a free local port, so two runs on one machine do not compete for a port
(``dashboard=True`` serves one on 127.0.0.1:8787, or the next free port:
:attr:`Engine.dashboard_link`). Every Dask worker imports the C extensions that must
not be first imported in a task thread (:mod:`igl_tubecorr._dask_worker`)
on its main thread before its first task. When the engine itself fails (a
cluster that cannot start, a scheduler that cannot be reached within
``distributed.comm.timeouts.connect`` or is lost, a task whose worker died on
each of its tries, ``distributed.scheduler.allowed-failures``), the error is
an :class:`~igl_tubecorr.errors.EngineError` naming the cause; a task's own
exception is raised as it is.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import itertools
import threading
from functools import partial

from igl_tubecorr.errors import EngineError, OptionError

__all__ = ["Engine", "make_engine", "require_dask"]

#: what a missing Dask says
_DASK_MISSING = (
    "the Dask engine needs dask.distributed, which is not installed; install the extra "
    "with: pip install 'igl_tubecorr[dask]' (or run without --dask / client=)")


def require_dask():
    """The ``distributed`` module, or :class:`OptionError` naming the extra to install."""
    try:
        import distributed
    except ImportError as e:
        raise OptionError(_DASK_MISSING) from e
    return distributed


class Engine:
    """Runs independent tasks ``fn(*args)`` serially, in processes or on Dask.

    Build one with :func:`make_engine`; use it as a context manager (a pool
    or a cluster it started is shut down on exit, a given ``Client`` is left
    open).
    """

    def __init__(self, kind, workers=1, *, client=None, closers=(), address=None,
                 dashboard_link=None):
        self.kind = kind
        self.workers = int(workers)
        self.client = client
        self.address = address
        #: the URL of the Dask dashboard, if one was asked for (else None)
        self.dashboard_link = dashboard_link
        self._closers = list(closers)  # what the engine started, closed in reverse order
        self._pool = None

    def __repr__(self):
        where = f" at {self.address}" if self.address else ""
        return f"Engine({self.kind}, workers={self.workers}{where})"

    def describe(self):
        """One line for logs and ``correspondence.json``: ``"processes (2 workers)"``."""
        if self.kind == "serial":
            return "serial"
        where = f" at {self.address}" if self.address else ""
        return f"{self.kind} ({self.workers} worker{'s' * (self.workers != 1)}{where})"

    # ------------------------------------------------------------- running
    def _executor(self):
        if self._pool is None:
            from igl_tubecorr._interrupt import ignore_interrupt

            # the workers ignore Ctrl-C: the parent reports it, in one line
            self._pool = concurrent.futures.ProcessPoolExecutor(
                max_workers=self.workers, initializer=ignore_interrupt)
        return self._pool

    def _stop_pool(self):
        """After Ctrl-C or an error: pending tasks cancelled, workers terminated."""
        from igl_tubecorr._interrupt import stop_pool

        if self._pool is not None:
            stop_pool(self._pool)
            self._pool = None

    def as_completed(self, fn, arglists):
        """``(k, result)`` pairs as the tasks ``fn(*arglists[k])`` finish.

        ``result`` is a zero-argument callable returning the task's value or
        raising its exception (as ``Future.result``), so a caller can record
        every failure and go on. Serial and single-task runs go in order.
        """
        arglists = [tuple(a) for a in arglists]
        if self.kind == "serial" or (self.kind == "processes" and len(arglists) <= 1):
            for k, a in enumerate(arglists):
                yield k, (lambda a=a: fn(*a))
            return
        if self.kind == "processes":
            from igl_tubecorr._interrupt import blocked_interrupt

            ex = self._executor()
            try:
                with blocked_interrupt():  # the workers are forked here: no Ctrl-C in between
                    futures = {ex.submit(fn, *a): k for k, a in enumerate(arglists)}
                for fut in concurrent.futures.as_completed(futures):
                    yield futures[fut], fut.result
            except BaseException:
                self._stop_pool()
                raise
            return
        distributed = require_dask()
        futures = [self.client.submit(fn, *a, pure=False) for a in arglists]
        index = {f.key: k for k, f in enumerate(futures)}
        n = len(futures)
        try:
            for fut in distributed.as_completed(futures):
                k = index[fut.key]
                yield k, (lambda fut=fut, k=k: _dask_result(fut.result, f"task {k + 1} of {n}"))
        finally:
            for f in futures:
                f.release()

    def map(self, fn, arglists):
        """``[fn(*a) for a in arglists]`` in order (the first failure is raised)."""
        out = {}
        for k, result in self.as_completed(fn, arglists):
            out[k] = result()
        return [out[k] for k in range(len(out))]

    def map_with_state(self, fn, arglists, init, initargs, *, local_state=None):
        """``[fn(state, *a) for a in arglists]`` with ``state = init(*initargs)`` per worker.

        For tasks that share a large read-only state (e.g. the evaluation's
        population and its mesh trees): each worker process builds it once
        (serially ``local_state`` is used when given). Results in order.
        """
        arglists = [tuple(a) for a in arglists]
        if self.kind == "serial":
            state = init(*initargs) if local_state is None else local_state
            return [fn(state, *a) for a in arglists]
        token = next(_TOKENS)
        if self.kind == "processes":
            with concurrent.futures.ProcessPoolExecutor(
                    max_workers=self.workers, initializer=_set_state,
                    initargs=(token, init, initargs)) as ex:
                return list(ex.map(_with_state, [token] * len(arglists),
                                   [None] * len(arglists), [None] * len(arglists),
                                   [fn] * len(arglists), arglists))
        require_dask()
        shared = self.client.scatter(tuple(initargs), broadcast=True, hash=False)
        futures = [self.client.submit(_with_state, token, init, shared, fn, a, pure=False)
                   for a in arglists]
        try:
            return _dask_result(lambda: self.client.gather(futures),
                                f"one of {len(futures)} tasks")
        finally:
            for f in futures:
                f.release()
            _forget(self.client, token)

    # ------------------------------------------------------------ closing
    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        while self._closers:
            close = self._closers.pop()
            try:
                close()
            except Exception:  # pragma: no cover - a cluster already gone
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# per-process worker state of map_with_state (processes: set by the pool's
# initializer; Dask: built on first use in each worker, keyed by a token)
_TOKENS = itertools.count(1)
_STATE = {}
_STATE_LOCK = threading.Lock()


def _set_state(token, init, initargs):
    from igl_tubecorr._interrupt import ignore_interrupt

    ignore_interrupt()
    _STATE[("proc", token)] = init(*initargs)


def _with_state(token, init, initargs, fn, args):
    if init is None:
        state = _STATE[("proc", token)]
    else:
        key = ("dask", token, id(init))
        with _STATE_LOCK:
            if key not in _STATE:
                _STATE[key] = init(*initargs)
            state = _STATE[key]
    return fn(state, *args)


def _drop_state(token):
    for k in [k for k in _STATE if k[0] == "dask" and k[1] == token]:
        del _STATE[k]


def _forget(client, token):
    try:
        client.run(_drop_state, token)
    except Exception:  # pragma: no cover - best effort
        pass


def _dask_result(get, what):
    """``get()``, with Dask's own failures (not the task's exceptions) as :class:`EngineError`.

    ``what`` names the task in the message (``"task 3 of 6"``).
    """
    from distributed import KilledWorker
    from distributed.comm import CommClosedError

    try:
        return get()
    except KilledWorker as e:
        raise EngineError(
            f"the Dask worker running {what} died on each of its tries (a worker process "
            "that ran out of memory or crashed in a C extension; its log has the cause); "
            "run again without --dask, or give the workers more memory") from e
    except (concurrent.futures.CancelledError, CommClosedError) as e:
        raise EngineError(
            f"lost the Dask scheduler while waiting for {what} ({type(e).__name__}); check "
            "that the scheduler is still running, then run again (--resume continues a "
            "correspond run)") from e


def _one_line(e):
    text = " ".join(str(e).split()) or "no message"
    return f"{type(e).__name__}: {text}"


def _local_cluster(distributed, jobs, dashboard):
    """A started ``(LocalCluster, Client)`` of ``jobs`` one-thread worker processes.

    No dashboard unless ``dashboard``; without it the scheduler's HTTP server
    (health and metrics routes only) listens on a free port of 127.0.0.1.
    """
    if dashboard:
        http = {"dashboard_address": "127.0.0.1:8787"}
    else:
        http = {"dashboard_address": None, "scheduler_kwargs": {"dashboard_address": "127.0.0.1:0"}}
    cluster = None
    try:
        cluster = distributed.LocalCluster(n_workers=jobs, threads_per_worker=1,
                                           processes=True, **http)
        return cluster, distributed.Client(cluster)
    except Exception as e:  # any failure of the start is reported, whatever its class
        if cluster is not None:
            try:
                cluster.close()
            except Exception:  # pragma: no cover - a cluster already gone
                pass
        raise EngineError(
            f"could not start a local Dask cluster of {jobs} worker{'s' * (jobs != 1)} "
            f"({_one_line(e)}); check the machine's free memory and the workers' log, or "
            "run without --dask (--jobs N runs local processes)") from e


#: seconds a local worker process is given to exit when the cluster closes (Dask's own
#: 4 s are too short on a loaded machine: the nanny then kills the worker)
WORKER_EXIT_TIMEOUT = 60.0


def _close_cluster(cluster):
    """Close a ``LocalCluster``: every worker asked to exit, given
    :data:`WORKER_EXIT_TIMEOUT`, then the scheduler."""
    async def close_workers():
        await asyncio.gather(*(w.close(timeout=WORKER_EXIT_TIMEOUT)
                               for w in list(cluster.workers.values())))

    try:
        cluster.sync(close_workers)
    finally:
        cluster.close()


def _prepare_workers(client):
    """Every worker of ``client`` (and every later one) imports the main-thread modules."""
    from igl_tubecorr._dask_worker import MainThreadImports, import_main_thread_modules

    if threading.current_thread() is threading.main_thread():
        import_main_thread_modules()  # workers that are threads of this process
    try:
        client.register_plugin(MainThreadImports())
    except Exception as e:  # a worker that died in the plugin's setup, a lost scheduler, ...
        raise EngineError(f"could not prepare the Dask workers ({_one_line(e)}); check the "
                          "workers' log, or run without --dask") from e


def make_engine(jobs=1, client=None, *, dashboard=False):
    """The engine of a run: ``client`` (Dask) if given, else ``jobs`` processes or serial.

    Parameters
    ----------
    jobs : int
        Worker processes on this machine (``1``: in this process); with
        ``client="local"`` the number of workers of the ``LocalCluster``.
    client : None, ``distributed.Client``, ``"local"`` or a scheduler address
        ``"local"`` starts a ``LocalCluster`` of ``jobs`` single-threaded
        worker processes (shut down with the engine); an address such as
        ``"tcp://host:8786"`` connects to a running scheduler (the client is
        closed with the engine, the cluster is not); a ``Client`` is used as
        it is.
    dashboard : bool
        With ``client="local"``: serve the Dask dashboard (default no
        dashboard); its URL is the engine's :attr:`~Engine.dashboard_link`.

    Raises
    ------
    OptionError
        ``jobs < 1`` or a ``client`` of another kind; Dask not installed.
    EngineError
        The local cluster did not start, or the scheduler could not be reached
        (within ``distributed.comm.timeouts.connect``, default 30 s).
    """
    jobs = int(jobs)
    if jobs < 1:
        raise OptionError(f"jobs must be at least 1; got {jobs}")
    if client is None:
        return Engine("processes", jobs) if jobs > 1 else Engine("serial")
    distributed = require_dask()
    if isinstance(client, str):
        spec = client.strip()
        if not spec:
            raise OptionError("--dask needs 'local' or a scheduler address "
                              "(e.g. tcp://host:8786); got an empty string")
        if spec == "local":
            cluster, c = _local_cluster(distributed, jobs, dashboard)
            engine = Engine("dask", jobs, client=c, address="local",
                            closers=(partial(_close_cluster, cluster), c.close),
                            dashboard_link=c.dashboard_link if dashboard else None)
        else:
            try:
                c = distributed.Client(spec)
            except (OSError, TimeoutError, ValueError) as e:
                raise EngineError(
                    f"cannot reach a Dask scheduler at {spec!r} ({_one_line(e)}); start one "
                    "(dask scheduler, or dask_jobqueue for SLURM/PBS) and pass its address, "
                    "or use --dask local") from e
            engine = Engine("dask", _n_workers(c), client=c, closers=(c.close,), address=spec,
                            dashboard_link=c.dashboard_link if dashboard else None)
        try:
            _prepare_workers(c)
        except BaseException:
            engine.close()
            raise
        return engine
    if not isinstance(client, distributed.Client):
        raise OptionError(
            f"client must be a dask.distributed Client, 'local' or a scheduler address; "
            f"got {type(client).__name__}")
    _prepare_workers(client)
    return Engine("dask", _n_workers(client), client=client)


def _n_workers(client):
    try:
        return max(1, len(client.scheduler_info().get("workers", {})))
    except Exception:  # pragma: no cover
        return 1
