"""Distances to the full source of a simplified input (correspondence.json["simplified"])."""

from __future__ import annotations

import logging

import numpy as np

from igl_tubecorr._io import write_json, write_npz
from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.evaluation import evaluate_correspondence, load_result, to_model_frame
from igl_tubecorr.evaluation._geometry import apply, to_matrix
from igl_tubecorr.mesh import write_mesh
from igl_tubecorr.model import ShapeModel

H = 2 * np.pi


def _folder(tmp_path, simplified):
    """A result folder of 5 exactly corresponded tubes, their inputs the template meshes."""
    U, F = cylinder_template(H, n_around=16, n_along=7)
    rng = np.random.default_rng(0)
    s = U[:, 1] / H
    X = np.stack([np.column_stack([r * np.cos(U[:, 0]), 0.8 * r * np.sin(U[:, 0]), L * s])
                  for r, L in zip(1 + 0.2 * rng.standard_normal(5),
                                  4 + 0.5 * rng.standard_normal(5), strict=True)])
    names = [f"s{i}" for i in range(len(X))]
    poses = np.stack([to_matrix(np.eye(3), [3.0 * i, 0.0, 1.0]) for i in range(len(X))])
    out = tmp_path / "run"
    for n, x, P in zip(names, X, poses, strict=True):
        write_mesh(out / "inputs" / f"{n}.ply", apply(P, x), F)
    m = ShapeModel().fit(X)
    write_npz(out / "model.npz", mean=m.mean_, modes=m.modes_, variances=m.variances_,
              aligned=X, poses=poses, template_u=U, faces=F, height=np.float64(H),
              names=np.array(names))
    write_json(out / "correspondence.json", {"names": names, "simplified": simplified})
    return out, X, F, poses


def _bulged(x, F, P, d):
    """Shape ``x`` with its middle ring pushed out by ``d`` (no mode of the model
    makes a bulge), in the input frame."""
    r = np.linalg.norm(x[:, :2], axis=1, keepdims=True)
    z = x[:, 2] / x[:, 2].max()
    y = x.copy()
    y[:, :2] *= (r + d * (np.abs(z - 0.5) < 0.1)[:, None]) / r
    return apply(P, y), F


def test_listed_source_replaces_the_stored_mesh_in_the_measures(tmp_path):
    src = tmp_path / "full_s0.ply"
    out, X, F, poses = _folder(tmp_path, {"s0": {"source": str(src), "faces_in": 10 ** 6,
                                                "faces_out": 224, "hausdorff": 0.1}})
    write_mesh(src, *_bulged(X[0], F, poses[0], 0.5))
    res = load_result(out)
    assert np.allclose(res["meshes"][0][0], apply(poses[0], X[0]))  # the stored mesh kept
    assert not np.allclose(res["measure_meshes"][0][0], res["meshes"][0][0])
    for i in range(1, 5):
        assert res["measure_meshes"][i][0] is res["meshes"][i][0]
    metrics = evaluate_correspondence(
        res["aligned"], res["faces"], to_model_frame(res["measure_meshes"], res["poses"]),
        n_samples=20, n_points=400, max_modes=2, measures=("reconstruction",))
    R = np.array(metrics["per_shape"]["reconstruction"])
    # the full model fits the stored shapes exactly, not s0's source with its bulge
    assert np.all(R[-1, 1:] < 0.01)
    assert R[-1, 0] > 0.03


def test_missing_source_warns_and_keeps_the_stored_mesh(tmp_path, caplog):
    gone = tmp_path / "moved_away.ply"
    out, *_ = _folder(tmp_path, {"s2": {"source": str(gone), "faces_in": 10 ** 6,
                                       "faces_out": 224, "hausdorff": 0.1}})
    with caplog.at_level(logging.WARNING, logger="igl_tubecorr.evaluation.folder"):
        res = load_result(out)
    assert res["measure_meshes"][2][0] is res["meshes"][2][0]
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(lines) == 1 and "s2" in lines[0] and str(gone) in lines[0]
    assert "missing" in lines[0]


def test_no_simplified_key_measures_the_stored_meshes(tmp_path):
    out, *_ = _folder(tmp_path, None)
    res = load_result(out)
    assert all(a[0] is b[0] for a, b in zip(res["measure_meshes"], res["meshes"], strict=True))
