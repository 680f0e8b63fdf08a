"""``--dask`` and ``--dask-dashboard``, shared by the subcommands that run per-shape work on Dask.

The command starts (or connects to) the cluster once, before it writes
anything, and hands the ``Client`` to the library, so a cluster that cannot
start leaves no output behind. Dask's own log lines (scheduler and nanny
addresses, worker start and stop) are shown only with ``-v``; without it
Dask logs at WARNING, and a worker process that died (which Dask logs at
INFO) is one WARNING line: ``Worker process 6560 was killed by signal 6``.
"""

from __future__ import annotations

import contextlib
import logging
import sys

from igl_tubecorr.errors import OptionError


def add_dask_args(parser, *, what):
    """Add ``--dask ADDRESS`` (``what``: the work it takes) and ``--dask-dashboard``."""
    parser.add_argument("--dask", default=None, metavar="ADDRESS",
                        help=f"{what} on Dask workers: 'local' starts a LocalCluster of --jobs "
                             "one-thread worker processes, or the address of a running "
                             "scheduler (e.g. tcp://host:8786; dask-jobqueue for SLURM/PBS). "
                             "Needs pip install 'igl_tubecorr[dask]'; the result does not "
                             "depend on it. Dask's log lines are shown with -v")
    parser.add_argument("--dask-dashboard", action="store_true",
                        help="with --dask local: serve Dask's dashboard on "
                             "http://127.0.0.1:8787/status (or the next free port; the address "
                             "is printed); with an ADDRESS: print the scheduler's dashboard "
                             "address")


def check_dask_args(args):
    """The ``--dask`` options, checked before anything is read; imports Dask when asked for."""
    if getattr(args, "dask_dashboard", False) and args.dask is None:
        raise OptionError("--dask-dashboard needs --dask (e.g. --dask local --dask-dashboard)")
    if args.dask is None:
        return
    from igl_tubecorr._engine import require_dask

    if not args.dask.strip():
        raise OptionError("--dask needs 'local' or a scheduler address (e.g. "
                          "tcp://host:8786); got an empty string")
    require_dask()  # importing it sets Dask's loggers to its own defaults (INFO)
    logging.getLogger("distributed").setLevel(
        logging.INFO if getattr(args, "verbose", False) else logging.WARNING)


def _worker_deaths_only(record):
    """Filter of the nanny's logger: its warnings, and its INFO line of a worker process
    that died, raised to WARNING; nothing else."""
    if record.levelno >= logging.WARNING:
        return True
    message = record.getMessage()
    if message.startswith("Worker process ") and (" killed by " in message
                                                  or " exited with status " in message):
        record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True
    return False


@contextlib.contextmanager
def _worker_deaths_reported(verbose):
    """Within: a worker process that dies is a WARNING line (without ``verbose``; with it,
    Dask's INFO line is shown anyway)."""
    nanny = logging.getLogger("distributed.nanny")
    if verbose:
        yield
        return
    level = nanny.level
    nanny.setLevel(logging.INFO)
    nanny.addFilter(_worker_deaths_only)
    try:
        yield
    finally:
        nanny.removeFilter(_worker_deaths_only)
        nanny.setLevel(level)


@contextlib.contextmanager
def dask_client(args):
    """The run's ``Client`` (None without ``--dask``), started here and closed on exit.

    Raises :class:`~igl_tubecorr.errors.EngineError` (one line) when the
    cluster cannot start or the scheduler cannot be reached.
    """
    if args.dask is None:
        yield None
        return
    from igl_tubecorr._engine import make_engine

    # a cluster that cannot start is the one line of its EngineError; once it has started,
    # the death of a worker (also while the cluster closes) is reported
    engine = make_engine(args.jobs, args.dask, dashboard=args.dask_dashboard)
    with _worker_deaths_reported(getattr(args, "verbose", False)), engine:
        if engine.dashboard_link:
            print(f"tubecorr {args.command}: Dask dashboard at {engine.dashboard_link}",
                  file=sys.stderr, flush=True)
        yield engine.client
