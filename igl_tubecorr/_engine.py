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
"""

from __future__ import annotations

import concurrent.futures
import itertools
import threading

from igl_tubecorr.errors import OptionError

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

    def __init__(self, kind, workers=1, *, client=None, owns=(), address=None):
        self.kind = kind
        self.workers = int(workers)
        self.client = client
        self.address = address
        self._owns = list(owns)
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
        try:
            for fut in distributed.as_completed(futures):
                yield index[fut.key], fut.result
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
            return self.client.gather(futures)
        finally:
            for f in futures:
                f.release()
            _forget(self.client, token)

    # ------------------------------------------------------------ closing
    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        while self._owns:
            obj = self._owns.pop()
            try:
                obj.close()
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


def make_engine(jobs=1, client=None):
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
            cluster = distributed.LocalCluster(n_workers=jobs, threads_per_worker=1,
                                               processes=True, dashboard_address=None)
            c = distributed.Client(cluster)
            return Engine("dask", jobs, client=c, owns=(cluster, c), address="local")
        try:
            c = distributed.Client(spec, timeout="20s")
        except (OSError, TimeoutError, ValueError) as e:
            raise OptionError(
                f"cannot reach a Dask scheduler at {spec!r} ({e}); start one (dask scheduler, "
                "or dask_jobqueue for SLURM/PBS) and pass its address, or use --dask local"
            ) from e
        return Engine("dask", _n_workers(c), client=c, owns=(c,), address=spec)
    if not isinstance(client, distributed.Client):
        raise OptionError(
            f"client must be a dask.distributed Client, 'local' or a scheduler address; "
            f"got {type(client).__name__}")
    return Engine("dask", _n_workers(client), client=client)


def _n_workers(client):
    try:
        return max(1, len(client.scheduler_info().get("workers", {})))
    except Exception:  # pragma: no cover
        return 1
