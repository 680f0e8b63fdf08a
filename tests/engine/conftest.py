"""Fixtures of the engine tests: a small population of closed shapes with handles."""

import os
from pathlib import Path

import pytest
from support.shapes import handled_capsule

import igl_tubecorr

#: the folder that holds this copy of the package (the Dask workers must import it)
PACKAGE_ROOT = str(Path(igl_tubecorr.__file__).resolve().parents[1])


@pytest.fixture(scope="session")
def genus_meshes(tmp_path_factory):
    """Three closed capsules of genus 1, 2 and 3 (segmentation-like, one with a speck), as
    PLY files: --fix-topology removes their handles, which is the pymeshlab work a Dask
    worker must survive."""
    import trimesh

    folder = tmp_path_factory.mktemp("genus")
    paths = []
    for i, (g, length, radius) in enumerate([(1, 6.0, 1.0), (2, 6.5, 0.95), (3, 7.0, 1.05)]):
        V, F = handled_capsule(g, speck=i == 0, length=length, radius=radius, pitch=0.15)
        p = folder / f"capsule{i}.ply"
        trimesh.Trimesh(V, F, process=False).export(str(p))
        paths.append(str(p))
    return paths


@pytest.fixture
def worker_env(monkeypatch):
    """The environment of a Dask run: its worker processes import this copy of the package
    and dump a Python traceback on a fatal signal."""
    monkeypatch.setenv("PYTHONPATH", PACKAGE_ROOT)
    monkeypatch.setenv("PYTHONFAULTHANDLER", "1")
    return dict(os.environ)
