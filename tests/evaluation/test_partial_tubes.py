"""Partial fits on open bone tubes (ends that differ): a 70 % crop of either end completes
at the right end, and the missing end's sd covers its error; a crop that keeps the round
head without the foot's lobe is warned (its angle about the axis is not fixed)."""

import igl
import numpy as np
import pytest

from igl_tubecorr.evaluation._geometry import generalized_procrustes
from igl_tubecorr.evaluation.partial import crop_mesh, fit_partial
from igl_tubecorr.model import ShapeModel
from igl_tubecorr.phantoms.bones import ideal_faces, make_bones

FAST = {"n_positions": 3, "n_rotations": 4, "n_points": 800, "n_iter": 25}
OPEN, AROUND, RINGS = 0.03, 20, 24


@pytest.fixture(scope="module")
def bone_tubes():
    """Eight allometric open bone tubes: the model of the first seven, the eighth held
    out (its input mesh, in its own pose)."""
    pop = make_bones(8, seed=4, n_vertices=1500, correlation=0.85, open_tips=OPEN)
    truth = np.stack([pop.ideal_points(i, AROUND, RINGS) for i in range(len(pop))])
    faces = ideal_faces(AROUND, RINGS, OPEN)
    aligned, _ = generalized_procrustes(truth[:-1])
    model = ShapeModel(faces=faces).fit(aligned)
    V, F = pop.meshes[-1]
    frac = (pop.axis_fraction(len(pop) - 1, V) - OPEN) / (1 - 2 * OPEN)
    return model, truth[-1], V, F, frac


@pytest.mark.parametrize("keep", ["foot", "head"])
def test_crop_of_either_end_is_completed_at_that_end(bone_tubes, keep):
    model, T, V, F, frac = bone_tubes
    Vc, Fc = crop_mesh(V, F, frac <= 0.7 if keep == "foot" else frac >= 0.3)
    fit = fit_partial(model, Vc, Fc, **FAST)
    foot_rim, head_rim = T[:AROUND].mean(axis=0), T[-AROUND:].mean(axis=0)
    got_foot, got_head = fit.points[:AROUND].mean(axis=0), fit.points[-AROUND:].mean(axis=0)
    L = np.linalg.norm(head_rim - foot_rim)
    # the model's foot rim on the truth's foot rim, not on its head rim
    assert np.linalg.norm(got_foot - foot_rim) < 0.1 * L
    assert np.linalg.norm(got_head - head_rim) < 0.1 * L
    kept = foot_rim if keep == "foot" else head_rim
    assert np.linalg.norm((got_foot if keep == "foot" else got_head) - kept) < 0.02 * L
    # the missing part: its sd larger than the observed part's, and the true surface
    # within 2 sd on most of its vertices
    miss = ~fit.observed
    assert 0.15 < miss.mean() < 0.5
    if keep == "foot":
        assert not fit.warnings
        assert np.median(fit.sd_normal[miss]) > 1.5 * np.median(fit.sd_normal[~miss])
    else:  # the foot's lobe is missing: nothing fixes the angle about the round head
        assert any("pose" in w for w in fit.warnings)
        assert np.median(fit.sd_normal[miss]) > np.median(fit.sd_normal[~miss])
    d = np.sqrt(igl.point_mesh_squared_distance(fit.points, V, F)[0])
    assert np.mean(d[miss] <= 2 * fit.sd_normal[miss]) >= 0.8
