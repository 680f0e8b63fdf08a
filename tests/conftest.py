import os
import warnings
from pathlib import Path

import numpy as np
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


class PartialBones:
    """A small bone-phantom model from the ideal correspondence (7 bones, the model of
    the first 6) and the held-out shapes' true surfaces, for the partial-fit tests."""

    def __init__(self, n_around=20, n_rings=24):
        from igl_tubecorr.evaluation._geometry import generalized_procrustes
        from igl_tubecorr.model import ShapeModel
        from igl_tubecorr.phantoms.bones import ideal_faces, make_bones

        self.pop = make_bones(7, seed=3, n_vertices=1500)
        self.faces = ideal_faces(n_around, n_rings)
        self.truth = np.stack([self.pop.ideal_points(i, n_around, n_rings)
                               for i in range(len(self.pop))])
        aligned, _ = generalized_procrustes(self.truth[:-1])
        self.model = ShapeModel(faces=self.faces).fit(aligned)

    def held_out_surface(self, i=-1):
        """Shape ``i``'s true surface, finer than the model's triangulation (two
        midpoint subdivisions of its ideal points), and its axis fraction per vertex."""
        import trimesh

        tm = trimesh.Trimesh(self.truth[i], self.faces, process=False).subdivide().subdivide()
        V, F = np.asarray(tm.vertices), np.asarray(tm.faces, dtype=np.int64)
        return V, F, self.pop.axis_fraction(i % len(self.pop), V)


@pytest.fixture(scope="session")
def partial_bones():
    """:class:`PartialBones`, built once per session."""
    return PartialBones()
