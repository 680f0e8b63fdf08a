"""The correspondence pipeline: result folder, resume, checkpoints, point maps, inverse coords."""

import json
import re

import numpy as np
import pytest
from support.pipeline import (
    FAST,
    TWO_PI,
    bumpy_tube,
    posed_copies,
    varied_population,
)

from igl_tubecorr.correspondence import (
    CheckpointMismatchError,
    CorrespondenceResult,
    correspond,
    invert_param_map,
)
from igl_tubecorr.correspondence.options import PreprocessOptions
from igl_tubecorr.correspondence.pipeline import _preprocess
from igl_tubecorr.correspondence.result import _param_residual
from igl_tubecorr.errors import MeshFileError, OptionError


@pytest.fixture(scope="module")
def identical(tmp_path_factory):
    """Four copies of one asymmetric tube in random poses, vertex order
    permuted, corresponded with jobs=2."""
    V0, F0 = bumpy_tube()
    meshes, poses = posed_copies(V0, F0, 4, seed=1)
    out = tmp_path_factory.mktemp("identical") / "run"
    res = correspond(meshes, levels=1, out=out, jobs=2, template=(24, None), **FAST)
    return meshes, poses, res, out


@pytest.fixture(scope="module")
def varied(tmp_path_factory):
    """Five tubes whose bulge moves along them, two nonrigid levels."""
    meshes = varied_population(5, seed=2)
    out = tmp_path_factory.mktemp("varied") / "run"
    res = correspond(meshes, levels=2, out=out, template=(24, None), **FAST)
    return meshes, res, out


def _apply(T, X):
    return X @ T[:3, :3].T + T[:3, 3]


def _inv(T):
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def _closest_distance(P, V, F):
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(np.ascontiguousarray(P), V, F)
    return np.sqrt(d2)


def test_folder_layout(identical):
    _, _, res, out = identical
    names = res.names
    assert names == [f"shape_{i:03d}" for i in range(4)]
    for sub, ext in (("inputs", "ply"), ("corresponded", "ply"), ("coords", "npz")):
        assert sorted(p.name for p in (out / sub).iterdir()) == [f"{n}.{ext}" for n in names]
    assert (out / "checkpoints" / "manifest.json").is_file()
    # nothing half-written is left behind (atomic writes use hidden temporaries)
    assert not [p for p in out.rglob(".*")]
    with np.load(out / "model.npz") as z:
        keys = set(z.files)
        assert {"mean", "modes", "variances", "aligned", "poses", "template_u", "faces",
                "landmarks_u", "height", "names"} <= keys
        n_t = len(res.template_u)
        assert z["mean"].shape == (n_t, 3)
        assert z["aligned"].shape == (4, n_t, 3)
        assert z["modes"].shape[1:] == (n_t, 3)
        assert z["poses"].shape == (4, 4, 4)
        assert list(z["names"]) == names
        np.testing.assert_allclose(z["aligned"], res.aligned())
        # poses take the model frame to each input's frame
        for i in range(4):
            np.testing.assert_allclose(_apply(z["poses"][i], z["aligned"][i]),
                                       res.corresponded(i), atol=1e-9)
    info = json.loads((out / "correspondence.json").read_text())
    assert set(info["mdl"]) == {"initial", "rigid", "level_1"}
    assert {"igl_tubecorr", "numpy", "scipy", "libigl"} <= set(info["versions"])
    assert {"preprocess", "rigid", "level_1", "total"} <= set(info["timings"])
    assert info["options"]["levels"] == 1
    assert "rigid" in info["iterations"]


def test_corresponded_same_points_up_to_pose(identical):
    """Identical shapes in different poses: vertex k of every corresponded mesh,
    taken back to the analytic frame, is the same point."""
    meshes, poses, res, out = identical
    C = [_apply(_inv(poses[i]), res.corresponded(i)) for i in range(4)]
    size = np.sqrt(np.mean(np.sum((C[0] - C[0].mean(0)) ** 2, axis=1)))
    for i in range(1, 4):
        assert np.sqrt(np.mean(np.sum((C[i] - C[0]) ** 2, axis=1))) < 0.02 * size
    # every corresponded vertex lies on its input mesh, in the input's pose
    for i, (V, F) in enumerate(meshes):
        assert _closest_distance(res.corresponded(i), V, F).max() < 1e-6 * size
    # the PLY holds the same vertices and the template's faces
    from igl_tubecorr.mesh import read_mesh

    Vc, Fc = read_mesh(out / "corresponded" / f"{res.names[2]}.ply")
    np.testing.assert_allclose(Vc, res.corresponded(2), atol=1e-5 * size)
    np.testing.assert_array_equal(Fc, res.template_faces)


def test_load_round_trip(identical):
    _, _, res, out = identical
    back = CorrespondenceResult.load(out)
    assert back.names == res.names
    np.testing.assert_allclose(back.aligned(), res.aligned(), atol=1e-6)
    np.testing.assert_allclose(back.coords(1), res.coords(1), atol=1e-9)
    assert back.info["mdl"] == res.info["mdl"]


def test_jobs_do_not_change_the_shapes(identical):
    """The per-shape stage gives the same arrays with 1 and 2 processes (the
    fixture ran the whole pipeline with jobs=2)."""
    meshes, _, res, _ = identical
    opts = PreprocessOptions(height=TWO_PI, method="harmonic", n_samples=FAST["n_samples"])
    one = [p for p, _ in _preprocess(meshes, res.names, opts, jobs=1, progress=False)]
    two = [p for p, _ in _preprocess(meshes, res.names, opts, jobs=2, progress=False)]
    for a, b, s in zip(one, two, res.shapes, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(a[2], s.u)


def test_coords_invert_the_parameter_map(varied):
    _, res, _ = varied
    for i in range(len(res)):
        assert res.states[i].rho is not None
        W = res.coords(i)
        r = _param_residual(res.states[i].param_map(W), res.shapes[i].u)
        assert np.abs(r).max() < 1e-8
        assert np.all((W[:, 0] >= 0) & (W[:, 0] < TWO_PI))
        assert np.all((W[:, 1] >= 0) & (W[:, 1] <= TWO_PI))


def test_invert_param_map_swap_phi_rho():
    """A state with swapped ends, a rotation across the seam and a non-trivial
    one-to-one rho: the Newton inverse reproduces known common parameters."""
    from igl_tubecorr.bspline import CylinderGrid, Reparametrization
    from igl_tubecorr.correspondence import ShapeState

    g = CylinderGrid(6, 5)
    rho = Reparametrization(g)
    rng = np.random.default_rng(3)
    rho = rho.with_theta(0.15 * rng.standard_normal(rho.n_theta) * rho.theta_scale())
    assert rho.is_one_to_one(8)
    rng = np.random.default_rng(4)
    W = np.column_stack([rng.uniform(0, TWO_PI, 500), rng.uniform(0, TWO_PI, 500)])
    W[:5, 0] = [0.0, 1e-9, TWO_PI - 1e-9, np.pi, 0.5]  # at and near the seam
    W[5:10, 1] = [0.0, TWO_PI, 0.0, TWO_PI, 1e-9]  # on the ends
    for swap in (False, True):
        st = ShapeState(swap=swap, center=np.zeros(3), q=[1, 0, 0, 0], t=np.zeros(3),
                        phi=5.9, rho=rho)
        U = st.param_map(W)
        W2, res = invert_param_map(st, U, TWO_PI)
        assert res.max() < 1e-9
        d = _param_residual(W2, W)
        assert np.abs(d).max() < 1e-8


def test_map_points_round_trip(varied):
    meshes, res, _ = varied
    rng = np.random.default_rng(5)
    V, F = res.shapes[0].V, res.shapes[0].F
    f = rng.integers(len(F), size=300)
    b = rng.dirichlet(np.ones(3), size=300)
    P = np.einsum("nk,nkd->nd", b, V[F[f]])
    Q = res.map_points(0, 3, P)
    size = np.sqrt(np.mean(np.sum((V - V.mean(0)) ** 2, axis=1)))
    assert _closest_distance(Q, res.shapes[3].V, res.shapes[3].F).max() < 1e-9 * size
    assert np.abs(Q - P).max() > 0.1 * size  # really another mesh (another pose)
    R = res.map_points(3, 0, Q)
    np.testing.assert_allclose(R, P, atol=1e-7 * size)
    np.testing.assert_allclose(res.map_points(0, 0, P), P, atol=1e-7 * size)
    # the template's vertex k on shape 0 maps to vertex k on shape 3
    np.testing.assert_allclose(res.map_points(0, 3, res.corresponded(0)), res.corresponded(3),
                               atol=1e-6 * size)


def test_nonrigid_improves_rigid(varied):
    _, res, _ = varied
    mdl = res.info["mdl"]
    assert list(mdl) == ["initial", "rigid", "level_1", "level_2"]
    assert mdl["level_2"] < mdl["rigid"]


def test_resume_after_interruption(varied, tmp_path):
    """Stop after level 1 (an exception in the callback), resume: the same result
    as the uninterrupted run, without redoing the finished stages."""
    meshes, full, _ = varied
    out = tmp_path / "run"

    def stop(stage, states, info):
        if stage == "level_1":
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        correspond(meshes, levels=2, out=out, template=(24, None), callback=stop, **FAST)
    assert not (out / "correspondence.json").exists()
    assert (out / "checkpoints" / "level_1.json").is_file()
    seen = []
    res = correspond(meshes, levels=2, out=out, template=(24, None), resume=True,
                     callback=lambda stage, *_: seen.append(stage), **FAST)
    assert seen == ["level_2"]
    assert res.info["resumed"] == ["preprocess", "rigid", "level_1"]
    for a, b in zip(res.states, full.states, strict=True):
        assert a.to_dict() == b.to_dict()
    assert res.info["mdl"] == full.info["mdl"]
    assert (out / "correspondence.json").is_file()


def test_checkpoint_mismatch_refused(varied):
    meshes, _, out = varied
    with pytest.raises(CheckpointMismatchError, match=re.escape("option alpha_rho (0.2 then")):
        correspond(meshes, levels=2, out=out, resume=True, alpha_rho=0.5, **FAST)
    other = list(meshes)
    other[1] = (meshes[1][0] * 1.01, meshes[1][1])
    with pytest.raises(CheckpointMismatchError, match="content of 1 input"):
        correspond(other, levels=2, out=out, resume=True, **FAST)
    with pytest.raises(CheckpointMismatchError, match="the inputs"):
        correspond(meshes[:4], levels=2, out=out, resume=True, **FAST)


def test_bad_inputs_nothing_written(tmp_path):
    meshes = varied_population(2, seed=6)
    out = tmp_path / "run"
    with pytest.raises(MeshFileError, match="nothere.ply: file not found"):
        correspond([meshes[0], tmp_path / "nothere.ply"], out=out, **FAST)
    assert not out.exists()
    with pytest.raises(OptionError, match="at least 2 meshes"):
        correspond(meshes[:1], out=out)
    with pytest.raises(OptionError, match="unknown correspondence option 'bogus'"):
        correspond(meshes, out=out, bogus=1)
    with pytest.raises(OptionError, match="method must be one of"):
        correspond(meshes, out=out, method="conformal")
    assert not out.exists()


def test_bad_meshes_reported_together(tmp_path):
    """Every unusable mesh is named in one error, before anything is written."""
    meshes = varied_population(2, seed=7)
    V, F = meshes[0]
    bad = (np.vstack([V, np.full((1, 3), np.nan)]), F)
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=r"2 of 3 inputs cannot be used .*:\n  input 1 .*\n  "
                       r"input 2 "):
        correspond([meshes[1], bad, bad], out=out)
    assert not out.exists()
