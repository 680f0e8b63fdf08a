"""Partial fits (issue 26): a crop of a held-out bone completed by the model, with sd."""

import re

import igl
import numpy as np
import pytest

from igl_tubecorr.errors import InvalidGeometryError, OptionError
from igl_tubecorr.evaluation._geometry import apply
from igl_tubecorr.evaluation.partial import (
    PartialOptions,
    crop_mesh,
    fit_partial,
    model_noise_variance,
    write_partial,
)

FAST = {"n_positions": 3, "n_rotations": 4, "n_points": 800, "n_iter": 25}


@pytest.fixture(scope="module")
def foot_crop(partial_bones):
    b = partial_bones
    pop, faces, truth, model = b.pop, b.faces, b.truth, b.model
    V, F, zf = b.held_out_surface()
    Vc, Fc = crop_mesh(V, F, zf < 0.7)  # the foot end and the shaft: the head is missing
    fit = fit_partial(model, Vc, Fc, **FAST)
    return pop, faces, truth, model, V, F, Vc, Fc, fit


def test_crop_of_one_end_completes_below_the_mean_shape_error(foot_crop):
    pop, faces, truth, model, V, F, Vc, Fc, fit = foot_crop
    miss = ~fit.observed
    assert 0.2 < miss.mean() < 0.6
    err = np.sqrt(igl.point_mesh_squared_distance(fit.points, V, F)[0])
    mean_placed = apply(fit.pose, model.mean_)
    err_mean = np.sqrt(igl.point_mesh_squared_distance(mean_placed, V, F)[0])
    assert err[miss].mean() < 0.8 * err_mean[miss].mean()
    # not landed on the other end: the completion's tips are the truth's (pole vertices)
    T = truth[-1]
    L = pop.shapes[-1].length
    assert np.linalg.norm(fit.points[0] - T[0]) < 0.05 * L  # foot tip, observed
    assert np.linalg.norm(fit.points[-1] - T[-1]) < 0.05 * L  # head tip, completed
    assert fit.residual_rms < 0.05 * L and fit.residual_p95 >= fit.residual_rms * 0.5


def test_posterior_sd_larger_where_the_shape_was_not_seen(foot_crop):
    fit = foot_crop[-1]
    obs = fit.observed
    assert np.median(fit.sd[~obs]) > 1.5 * np.median(fit.sd[obs])
    assert np.all(np.isfinite(fit.sd)) and np.all(fit.sd > 0)
    assert np.all(fit.sd_normal <= fit.sd * np.sqrt(3) + 1e-12)
    # the per-vertex covariance is symmetric positive semi-definite
    np.testing.assert_allclose(fit.covariance, fit.covariance.transpose(0, 2, 1), atol=1e-12)
    assert np.linalg.eigvalsh(fit.covariance).min() > -1e-12


def test_models_per_vertex_leave_one_out_residual(foot_crop):
    model = foot_crop[3]
    r2 = model_noise_variance(model, per_vertex=True)
    assert r2.shape == (len(model.mean_),) and np.all(r2 >= 0)
    # the per-vertex residual averages to the model's residual variance
    assert np.mean(r2) == pytest.approx(model_noise_variance(model), rel=1e-9)
    # it varies over the shape: larger at the ends than along the shaft
    assert r2.max() > 2 * np.median(r2)


def test_sd_includes_the_leave_one_out_completion_residual(foot_crop):
    """The covariance is the posterior's plus the completion residual (positive
    semi-definite each), larger where the crop did not reach; the true surface lies
    within 2 sd on most missing vertices."""
    V, F, fit = foot_crop[4], foot_crop[5], foot_crop[-1]
    E = fit.residual_covariance
    assert E.shape == fit.covariance.shape
    assert np.linalg.eigvalsh(E).min() > -1e-9
    assert np.linalg.eigvalsh(fit.covariance - E).min() > -1e-9
    tr = np.trace(E, axis1=1, axis2=2)
    miss = ~fit.observed
    assert np.median(tr[miss]) > 4 * np.median(tr[~miss])
    d = np.sqrt(igl.point_mesh_squared_distance(fit.points, V, F)[0])
    assert np.mean(d[miss] <= 2 * fit.sd_normal[miss]) >= 0.8


def _toy_model(coupled, n_s=8, seed=0):
    """Shapes of 40 points on a line, the first 20 observed: one mode moving the observed
    points, another the missing ones; ``coupled``: both by the same coefficient."""
    from igl_tubecorr.model import ShapeModel

    rng = np.random.default_rng(seed)
    base = np.column_stack([np.linspace(0, 40, 40), np.zeros(40), np.zeros(40)])
    u = np.zeros((40, 3))
    v = np.zeros((40, 3))
    u[:20, 1] = np.sin(np.linspace(0, 3, 20))
    v[20:, 1] = np.cos(np.linspace(0, 3, 20))
    a = rng.standard_normal(n_s)
    b = a if coupled else rng.standard_normal(n_s)
    X = np.stack([base + ai * u + bi * v for ai, bi in zip(a, b, strict=True)])
    return ShapeModel().fit(X), b


def test_completion_residual_zero_when_the_missing_part_follows_the_observed_one():
    from igl_tubecorr.evaluation.partial import completion_residual_covariance

    obs = np.arange(40) < 20
    N = np.tile([0.0, 1.0, 0.0], (40, 1))
    fixed_pose = np.full(6, 1e12)  # the pose known: only the shape is predicted
    m_c, _ = _toy_model(coupled=True)
    m_i, b = _toy_model(coupled=False)
    E_c = completion_residual_covariance(m_c, obs, N, 1e-8, pose_prior=fixed_pose)
    E_i = completion_residual_covariance(m_i, obs, N, 1e-8, pose_prior=fixed_pose)
    assert np.abs(E_c).max() < 1e-6
    # independent: the missing part is not predicted, its residual is of the order of
    # the population's own spread there (var(b) cos^2), and nothing on the observed part
    spread = np.var(b) * np.cos(np.linspace(0, 3, 20)) ** 2
    assert np.all(E_i[20:, 1, 1] > 0.3 * spread - 1e-9)
    assert np.median(E_i[20:, 1, 1] / np.maximum(spread, 1e-12)) > 0.8
    assert np.abs(E_i[:20]).max() < 1e-6
    # nothing observed: zeros, as for a model without scores
    assert not completion_residual_covariance(m_i, ~obs & obs, N, 1e-8,
                                              pose_prior=fixed_pose).any()


def test_in_span_crop_is_completed_exactly(partial_bones):
    """A training shape (in the model's span), cropped at 70 % from the head: the
    completion is the shape itself, in its pose."""
    pop, model = partial_bones.pop, partial_bones.model
    V, F, zf = partial_bones.held_out_surface(0)
    Vc, Fc = crop_mesh(V, F, zf > 0.3)
    fit = fit_partial(model, Vc, Fc, sigma2=1e-4, **FAST)
    err = np.sqrt(igl.point_mesh_squared_distance(fit.points, V, F)[0])
    assert err.max() < 0.02 * pop.shapes[0].length


def test_a_short_straight_shaft_gets_a_warning_and_large_sd(partial_bones):
    model = partial_bones.model
    V, F, zf = partial_bones.held_out_surface()
    Vc, Fc = crop_mesh(V, F, (zf > 0.45) & (zf < 0.55))
    fit = fit_partial(model, Vc, Fc, **FAST)
    assert fit.warnings and not fit.identifiable
    assert any("pose" in w or "shape" in w for w in fit.warnings)
    # the missing ends are far more uncertain than the piece seen
    assert np.median(fit.sd[~fit.observed]) > 2 * np.median(fit.sd[fit.observed])


def test_outputs_open_in_vtk_and_pymeshlab(foot_crop, tmp_path):
    import pymeshlab
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    *_, Vc, Fc, fit = foot_crop
    paths = write_partial(fit, tmp_path / "out", Vc, Fc, units="mm")
    assert all(p.is_file() for p in paths)
    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(str(tmp_path / "out" / "completed.vtp"))
    r.Update()
    pd = r.GetOutput()
    assert pd.GetNumberOfPoints() == len(fit.points)
    sd = vtk_to_numpy(pd.GetPointData().GetArray("posterior_sd"))
    np.testing.assert_allclose(sd, fit.sd)
    obs = vtk_to_numpy(pd.GetPointData().GetArray("observed"))
    np.testing.assert_array_equal(obs > 0.5, fit.observed)
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(tmp_path / "out" / "completed.ply"))
    q = ms.current_mesh().vertex_scalar_array()
    np.testing.assert_allclose(q, fit.sd, rtol=1e-6)
    png = (tmp_path / "out" / "partial.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10000


def test_bad_inputs_one_clear_error(partial_bones):
    pop, model = partial_bones.pop, partial_bones.model
    V, F = pop.meshes[0]
    with pytest.raises(InvalidGeometryError, match="NaN or infinite"):
        fit_partial(model, np.full_like(V, np.nan), F)
    with pytest.raises(InvalidGeometryError, match="non-empty"):
        fit_partial(model, V, F[:0])
    with pytest.raises(OptionError, match=re.escape("robust must be one of tukey, huber, none")):
        PartialOptions(robust="cauchy")
    with pytest.raises(OptionError, match="sigma2 must be a positive variance"):
        fit_partial(model, V, F, sigma2=-1.0)
