"""Shared fixtures of the statistics tests: bulge populations in ideal correspondence
(the phantoms' equal parameters), as arrays or as a minimal result folder."""

import numpy as np
import pytest

from igl_tubecorr._io import write_json, write_npz
from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.phantoms.bulges import bulge_shapes

#: the stretch of u1 / h where the generator puts the bulge
START, STOP = 0.4, 0.6


class Bulges:
    """Shapes of :func:`bulge_shapes` at the template parameters (ideal correspondence)."""

    def __init__(self, n_around=24, n_along=41):
        self.U, self.F = cylinder_template(n_around=n_around, n_along=n_along)
        t = self.U[:, 1] / (2 * np.pi)
        #: the points where the generator changes the radius
        self.truth = (t > START) & (t < STOP)

    def shapes(self, bulges, seed=0):
        return np.stack([s.evaluate(self.U) for s in bulge_shapes(bulges, seed=seed)])

    def folder(self, path, X, names=None, units="mm"):
        n = len(X)
        names = np.array(names or [f"s{i:02d}" for i in range(n)])
        path.mkdir(parents=True, exist_ok=True)
        write_npz(path / "model.npz", aligned=X, poses=np.tile(np.eye(4), (n, 1, 1)),
                  faces=self.F, names=names, template_u=self.U)
        write_json(path / "correspondence.json", {"format_version": 2, "names": names.tolist(),
                                                  "options": {"units": units}})
        write_json(path / "manifest.json", {"format": 1, "files": {
            "model.npz": "correspond", "correspondence.json": "correspond"}})
        return path, list(names)


@pytest.fixture(scope="session")
def bulges():
    return Bulges()


def dice(a, b):
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    return 2 * np.sum(a & b) / max(np.sum(a) + np.sum(b), 1)


@pytest.fixture(scope="session")
def dice_of():
    return dice
