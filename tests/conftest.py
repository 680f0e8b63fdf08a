import os
import warnings
from pathlib import Path

import pytest
from support.pipeline import varied_population

from igl_tubecorr._tol import tol

#: real meshes live beside the repository, in ../shared/data (never copied in);
#: TUBECORR_SHARED_DATA points elsewhere
SHARED_DATA = Path(
    os.environ.get("TUBECORR_SHARED_DATA")
    or Path(__file__).resolve().parents[1].parent / "shared" / "data"
)


def pytest_configure(config):
    if not SHARED_DATA.is_dir():
        warnings.warn(
            f"real meshes not found at {SHARED_DATA}: the tests on real anatomy are skipped "
            "(set TUBECORR_SHARED_DATA to the shared/data folder)",
            stacklevel=1,
        )


@pytest.fixture(autouse=True, scope="session")
def _strict_tolerances():
    tol.strict = True
    yield
    tol.strict = False


@pytest.fixture(scope="session")
def shared_data():
    """Path of ``../shared/data``; tests that need it are skipped when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real meshes not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def tube_files(tmp_path_factory):
    """``make(n, *, seed) -> [path]``: ``varied_population(n, seed=seed)`` written as PLY files."""

    def make(n, *, seed):
        import trimesh

        folder = tmp_path_factory.mktemp("meshes")
        paths = []
        for i, (V, F) in enumerate(varied_population(n, seed=seed)):
            p = folder / f"tube{i}.ply"
            trimesh.Trimesh(V, F, process=False).export(str(p))
            paths.append(str(p))
        return paths

    return make
