"""A result folder in the ARCHITECTURE.md layout, built from exactly corresponded shapes."""

from __future__ import annotations

import numpy as np

from igl_tubecorr._io import write_json, write_npz
from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.evaluation._geometry import apply, to_matrix
from igl_tubecorr.mesh import write_mesh as write_ply
from igl_tubecorr.model import ShapeModel

H = 2 * np.pi


def _population(n=6, seed=0, n_around=16, n_along=7):
    U, F = cylinder_template(H, n_around=n_around, n_along=n_along)
    rng = np.random.default_rng(seed)
    s = U[:, 1] / H
    X = []
    for _ in range(n):
        r = 1.0 + 0.2 * rng.standard_normal()
        L = 4.0 + 0.5 * rng.standard_normal()
        bend = 0.3 * rng.standard_normal()
        X.append(np.column_stack([r * np.cos(U[:, 0]) + bend * s**2,
                                  0.8 * r * np.sin(U[:, 0]), L * s]))
    return U, F, np.stack(X)


def _rot(angle, axis):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def make_folder(tmp_path, *, with_json=True):
    """A result folder in the ARCHITECTURE.md layout with exactly corresponded shapes."""
    U, F, X = _population()
    out = tmp_path / "run"
    names = [f"s{i}" for i in range(len(X))]
    poses = np.stack([to_matrix(_rot(0.3 * i, [1, 2, 3]), [i, -2.0 * i, 5.0])
                      for i in range(len(X))])
    for n, x, P in zip(names, X, poses, strict=True):
        write_ply(out / "inputs" / f"{n}.ply", apply(P, x), F)
    m = ShapeModel().fit(X)
    write_npz(out / "model.npz", mean=m.mean_, modes=m.modes_, variances=m.variances_,
              aligned=X, poses=poses, template_u=U, faces=F, height=np.float64(H),
              names=np.array(names))
    if with_json:
        write_json(out / "correspondence.json",
                   {"lambda_c": 1e-4, "mdl": {"initial": 12.5, "rigid": 9.25, "level_1": 7.125}})
    return out, U, F, X, poses
