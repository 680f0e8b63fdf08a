"""Where the per-shape work runs (igl_tubecorr._engine): serial, processes, Dask (issue 18)."""

import sys
from pathlib import Path

import numpy as np
import pytest

import igl_tubecorr
from igl_tubecorr import _engine
from igl_tubecorr.cli.main import main
from igl_tubecorr.errors import OptionError


def _square(x):
    return x * x


def _boom(x):
    if x == 2:
        raise ValueError(f"bad input {x}")
    return x


def _state_task(state, k):
    return state["base"] + k


def _make_state(base):
    return {"base": base}


@pytest.mark.parametrize("jobs", [1, 2])
def test_engine_maps_in_order_and_reports_each_failure(jobs):
    with _engine.make_engine(jobs) as eng:
        assert eng.kind == ("serial" if jobs == 1 else "processes")
        assert eng.map(_square, [(k,) for k in range(5)]) == [0, 1, 4, 9, 16]
        outcomes = {}
        for k, result in eng.as_completed(_boom, [(k,) for k in range(4)]):
            try:
                outcomes[k] = result()
            except ValueError as e:
                outcomes[k] = str(e)
        assert outcomes == {0: 0, 1: 1, 2: "bad input 2", 3: 3}
        assert eng.map_with_state(_state_task, [(1,), (2,)], _make_state, (10,)) == [11, 12]


def test_engine_rejects_bad_jobs_and_clients():
    with pytest.raises(OptionError, match="jobs must be at least 1"):
        _engine.make_engine(0)
    pytest.importorskip("distributed")
    with pytest.raises(OptionError, match="Client, 'local' or a scheduler address"):
        _engine.make_engine(1, client=3.5)
    with pytest.raises(OptionError, match="empty string"):
        _engine.make_engine(1, client="  ")


def test_missing_dask_names_the_extra(mesh_files, monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import fails as if not installed
    with pytest.raises(OptionError, match=r"igl_tubecorr\[dask\]"):
        _engine.require_dask()
    # the CLI refuses before reading anything, one line, nothing written
    out = tmp_path / "run"
    assert main(["correspond", *mesh_files, "--out", str(out), "--dask", "local"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "igl_tubecorr[dask]" in err[0]
    assert not out.exists()


@pytest.fixture(scope="module")
def mesh_files(tube_files):
    return tube_files(4, seed=5)


def test_dask_local_gives_the_same_model_as_a_plain_run(mesh_files, tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    # the LocalCluster's worker processes import this copy of the package
    root = str(Path(igl_tubecorr.__file__).resolve().parents[1])
    monkeypatch.setenv("PYTHONPATH", root)
    # rigid only: the engine changes only where the per-shape stage runs
    common = ["--levels", "0", "--landmarks", "300", "--template", "16", "--quiet"]
    plain, dask = tmp_path / "plain", tmp_path / "dask"
    assert main(["correspond", *mesh_files, "--out", str(plain), *common]) == 0
    assert main(["correspond", *mesh_files, "--out", str(dask), "--dask", "local",
                 "--jobs", "2", *common]) == 0
    a, b = np.load(plain / "model.npz"), np.load(dask / "model.npz")
    assert sorted(a.files) == sorted(b.files)
    compared = 0
    for k in a.files:
        if a[k].dtype.kind == "f":
            scale = max(1.0, float(np.abs(a[k]).max(initial=0.0)))
            np.testing.assert_allclose(b[k], a[k], rtol=0, atol=1e-9 * scale, err_msg=k)
            compared += 1
        else:
            np.testing.assert_array_equal(b[k], a[k], err_msg=k)
    assert compared >= 3


def test_api_client_runs_the_preprocess_on_the_given_client(mesh_files):
    distributed = pytest.importorskip("distributed")
    from igl_tubecorr.correspondence.options import CorrespondOptions
    from igl_tubecorr.correspondence.pipeline import _preprocess

    pre = CorrespondOptions.from_keywords().preprocess
    names = [Path(p).stem for p in mesh_files[:2]]
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=2,
                            dashboard_address=None) as client:
        got = [p for p, _ in _preprocess(mesh_files[:2], names, pre, jobs=1, progress=False,
                                         client=client)]
        assert client.status == "running"  # a given client is left open
    ref = [p for p, _ in _preprocess(mesh_files[:2], names, pre, jobs=1, progress=False)]
    for g, r in zip(got, ref, strict=True):
        for x, y in zip(g[:4], r[:4], strict=True):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)


def test_evaluation_on_a_dask_client_equals_the_plain_one():
    distributed = pytest.importorskip("distributed")
    from support.folders import _population

    from igl_tubecorr.evaluation import evaluate_correspondence

    U, F, X = _population(n=5)
    meshes = [(x, F) for x in X]
    kw = dict(n_samples=8, n_points=200, max_modes=2, rng=4)
    one = evaluate_correspondence(X, F, meshes, **kw)
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=2,
                            dashboard_address=None) as client:
        two = evaluate_correspondence(X, F, meshes, client=client, **kw)
    for meas in ("compactness", "reconstruction", "generalization", "specificity"):
        np.testing.assert_allclose(two[meas]["value"], one[meas]["value"], rtol=1e-12,
                                   err_msg=meas)
