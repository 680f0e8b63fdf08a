"""Dask runs that lose no worker, survive a killed one, and fail in one line (issue 28)."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from igl_tubecorr import _engine
from igl_tubecorr.cli.main import main
from igl_tubecorr.errors import EngineError

distributed = pytest.importorskip("distributed")

#: the coarsest run that still corresponds the shapes: the rigid stage only
COARSE = ["--levels", "0", "--landmarks", "200", "--template", "12"]

#: what a worker that died or a damaged heap leaves on stderr
DEATH_SIGNS = ("Worker process", "malloc", "corrupt", "double free", "Fatal Python error",
               "Traceback", "still alive")


def _tubecorr(args, env):
    return subprocess.run([sys.executable, "-m", "igl_tubecorr", *args], env=env,
                          capture_output=True, text=True, timeout=900)


def _same_npz(a, b):
    a, b = np.load(a), np.load(b)
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k


def test_genus_population_on_dask_loses_no_worker(genus_meshes, worker_env, tmp_path):
    """--fix-topology imports pymeshlab in the workers: none may die, also when they close.

    A worker that dies is one WARNING line ("Worker process 123 was killed by signal 6"),
    glibc's heap checks print "malloc..." or "corrupted ..." from the worker itself.
    """
    out = tmp_path / "run"
    r = _tubecorr(["correspond", *genus_meshes[:2], "--puncture", "--fix-topology", "--dask",
                   "local", "--jobs", "2", *COARSE, "--quiet", "--out", str(out)], worker_env)
    assert r.returncode == 0, r.stderr
    for sign in DEATH_SIGNS:
        assert sign not in r.stderr, r.stderr
    # Dask is quiet without -v: no scheduler, nanny or dashboard lines
    assert not [line for line in r.stderr.splitlines() if "distributed." in line], r.stderr
    assert (out / "model.npz").is_file()


def _kill_one_busy_worker(client, stop, killed):
    """Kill the process of the first worker seen running a per-shape task (once)."""
    pids = client.run(os.getpid)
    while not stop.is_set():
        busy = [(w, keys) for w, keys in client.processing().items() if keys]
        for w, keys in busy:
            key = str(keys[0])
            if "_load_one" in key and w in pids:
                os.kill(pids[w], signal.SIGKILL)
                killed.append(key)
                return
        time.sleep(0.02)


@pytest.mark.slow
def test_a_worker_killed_mid_run_gives_the_same_model(genus_meshes, worker_env, tmp_path):
    """A worker killed while it runs a task: the task is run again, the model is bit-identical."""
    common = [*genus_meshes, "--puncture", "--fix-topology", *COARSE, "--quiet"]
    plain, hit = tmp_path / "plain", tmp_path / "hit"
    assert main(["correspond", *common, "--out", str(plain)]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        stop, killed = threading.Event(), []
        watcher = threading.Thread(target=_kill_one_busy_worker, args=(client, stop, killed))
        watcher.start()
        try:
            rc = main(["correspond", *common, "--dask", cluster.scheduler_address,
                       "--out", str(hit)])
        finally:
            stop.set()
            watcher.join()
        assert rc == 0
        assert killed, "no worker was killed while it ran a task"
        assert len(client.scheduler_info()["workers"]) == 2  # the nanny restarted it
    _same_npz(plain / "model.npz", hit / "model.npz")


def test_a_task_whose_worker_dies_on_every_try_is_one_line(genus_meshes, worker_env, tmp_path,
                                                           capsys):
    """No retry left (allowed-failures 0): the killed worker's task stops the run, one line,
    exit 1, no result written."""
    import dask

    out = tmp_path / "run"
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                     dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        stop, killed = threading.Event(), []
        watcher = threading.Thread(target=_kill_one_busy_worker, args=(client, stop, killed))
        watcher.start()
        try:
            rc = main(["correspond", *genus_meshes, "--puncture", "--fix-topology", *COARSE,
                       "--dask", cluster.scheduler_address, "--out", str(out)])
        finally:
            stop.set()
            watcher.join()
    assert killed and rc == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("tubecorr correspond: error: the Dask worker running task ")
    assert "died on each of its tries" in err[0]
    written = sorted(p.name for p in out.rglob("*")) if out.exists() else []
    assert not {"model.npz", "correspondence.json"} & set(written), written


def test_a_cluster_that_cannot_start_is_one_line(genus_meshes, worker_env, tmp_path):
    """A worker process that dies while the cluster starts: one line, exit 1, nothing
    written."""
    die = tmp_path / "die_at_start.py"
    die.write_text("import os\nos._exit(3)\n")
    env = dict(worker_env, DASK_DISTRIBUTED__WORKER__PRELOAD=f'["{die}"]')
    out = tmp_path / "run"
    r = _tubecorr(["correspond", *genus_meshes, "--dask", "local", "--jobs", "2",
                   *COARSE, "--out", str(out)], env)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("tubecorr correspond: error: could not start a local Dask "
                               "cluster of 2 workers (RuntimeError: Nanny failed to start.)")
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_a_scheduler_that_cannot_be_reached_is_one_line(genus_meshes, tmp_path, capsys):
    import dask

    out = tmp_path / "run"
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        rc = main(["correspond", *genus_meshes, "--dask", "tcp://127.0.0.1:1",
                   "--out", str(out)])
    assert rc == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("tubecorr correspond: error: cannot reach a Dask scheduler at "
                             "'tcp://127.0.0.1:1' (OSError: Timed out trying to connect")
    assert not out.exists()


def test_a_task_that_kills_its_worker_on_every_try_is_an_engine_error(worker_env):
    """The scheduler gives up after ``allowed-failures`` retries: EngineError naming it."""
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 1}), \
            _engine.make_engine(1, "local") as engine:
        assert engine.dashboard_link is None
        assert engine.map(abs, [(-2,), (3,)]) == [2, 3]
        with pytest.raises(EngineError, match=r"the Dask worker running task 1 of 1 died on "
                                              r"each of its tries"):
            engine.map(os._exit, [(3,)])


def test_dask_dashboard_only_when_asked(worker_env):
    with _engine.make_engine(1, "local", dashboard=True) as engine:
        assert engine.dashboard_link.startswith("http://127.0.0.1:")
        assert engine.dashboard_link.endswith("/status")


def test_dask_logs_at_warning_without_v_and_worker_deaths_stay_visible():
    import argparse
    import logging

    from igl_tubecorr.cli import _dask_options

    dask_logger = logging.getLogger("distributed")
    before = dask_logger.level
    try:
        for verbose, level in ((False, logging.WARNING), (True, logging.INFO)):
            args = argparse.Namespace(dask="local", dask_dashboard=False, verbose=verbose)
            _dask_options.check_dask_args(args)
            assert dask_logger.level == level
            assert logging.getLogger("distributed.scheduler").getEffectiveLevel() == level
    finally:
        dask_logger.setLevel(before)

    def record(msg, level=logging.INFO):
        return logging.LogRecord("distributed.nanny", level, __file__, 1, msg, (), None)

    death = record("Worker process %d was killed by signal %d")
    death.args = (123, 6)
    assert _dask_options._worker_deaths_only(death) and death.levelname == "WARNING"
    assert _dask_options._worker_deaths_only(record("Worker process 9 exited with status 3"))
    assert not _dask_options._worker_deaths_only(record("Start Nanny at: 'tcp://127.0.0.1:1'"))
    assert _dask_options._worker_deaths_only(record("Restarting worker", logging.WARNING))
