from pathlib import Path

import pytest

from igl_tubecorr._tol import tol

#: real meshes live beside the repository, in ../shared/data (never copied in)
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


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
