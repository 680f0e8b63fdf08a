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


def test_sd_includes_the_models_per_vertex_leave_one_out_residual(foot_crop):
    model, fit = foot_crop[3], foot_crop[-1]
    r2 = model_noise_variance(model, per_vertex=True)
    assert r2.shape == (len(model.mean_),) and np.all(r2 >= 0)
    # the per-vertex residual averages to the model's residual variance
    assert np.mean(r2) == pytest.approx(model_noise_variance(model), rel=1e-9)
    # it varies over the shape: larger at the ends than along the shaft
    assert r2.max() > 2 * np.median(r2)
    assert np.all(fit.sd ** 2 >= r2 * (1 - 1e-9))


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
