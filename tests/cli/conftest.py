"""Fixtures of the command-line tests: small tube meshes and one real result folder."""

import pytest

from igl_tubecorr.mesh import write_mesh
from igl_tubecorr.mesh._testing import bent, tube


@pytest.fixture(scope="module")
def mesh_files(tube_files):
    """Four varied tubes as PLY files, the inputs of the correspond and convergence runs."""
    return tube_files(4, seed=11)


def write_tubes(folder, n=5):
    """``n`` bent tubes of growing radius as PLY files in ``folder``; their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        V, F = tube(16, 12, radius=1 + 0.1 * i, curve=bent(4.0, 0.3 * i))
        p = folder / f"t{i}.ply"
        write_mesh(p, V, F)
        paths.append(p)
    return paths


@pytest.fixture(scope="session")
def small_tubes(tmp_path_factory):
    return write_tubes(tmp_path_factory.mktemp("tubes"))


@pytest.fixture(scope="session")
def small_run(tmp_path_factory, small_tubes):
    """A result folder of 'tubecorr correspond' on five small tubes (rigid stage only)."""
    from igl_tubecorr.correspondence import correspond

    out = tmp_path_factory.mktemp("run") / "run"
    correspond(small_tubes, out=out, levels=0, n_landmarks=200, template=(12, None))
    return out
