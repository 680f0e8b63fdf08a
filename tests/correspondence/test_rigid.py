"""Rigid correspondence (§5): principal axes, ends, parameter rotations, full alignment."""

import numpy as np
import pytest
from support.tubes import tube_population

from igl_tubecorr.correspondence.chain import surface_with_derivatives
from igl_tubecorr.correspondence.objective import population_mdl
from igl_tubecorr.correspondence.rigid import principal_axes_init, rigid_correspondence
from igl_tubecorr.correspondence.surfaces import fit_surfaces
from igl_tubecorr.correspondence.transforms import ParamShape, quat_to_matrix
from igl_tubecorr.model.mdl import mesh_population_size as mesh_rms_radius

H = 2 * np.pi


def test_fused_surface_evaluation_matches_bspline_surface():
    shapes, _ = tube_population(1, seed=3)
    (surf,) = fit_surfaces(shapes, (12, 13))
    rng = np.random.default_rng(0)
    W = np.column_stack([rng.uniform(0, H, 200), rng.uniform(0, H, 200)])
    W[:3] = [[0.0, 0.0], [H - 1e-12, H], [np.pi, H]]
    X, D = surface_with_derivatives(surf, W)
    assert np.allclose(X, surf.evaluate(W), atol=1e-12)
    assert np.allclose(D, surf.derivatives(W), atol=1e-11)


def test_mesh_rms_radius_is_rigid_invariant_and_scales():
    shapes, _ = tube_population(3, seed=1)
    r = mesh_rms_radius(shapes)
    scaled = [ParamShape(2.5 * s.V + 7, s.F, s.u, s.height) for s in shapes]
    assert np.isclose(mesh_rms_radius(scaled), 2.5 * r)
    assert 1.0 < r < 20.0


def test_principal_axes_init_aligns_identical_posed_tubes():
    shapes, truth = tube_population(5, seed=2)
    surfs = fit_surfaces(shapes, (12, 13))
    rng = np.random.default_rng(0)
    U = np.column_stack([rng.uniform(0, H, 400), rng.uniform(0, H, 400)])
    states, info = principal_axes_init(shapes, surfs, U)
    r = info["reference"]
    # every pose maps the shape onto the reference: R_i R_i0 = R_r R_r0 (same base shape)
    for i, st in enumerate(states):
        Ri = st.R @ truth[i][2]
        Rr = states[r].R @ truth[r][2]
        assert np.allclose(Ri, Rr, atol=0.05), i
        # end choice: swapped exactly when the mesh parametrization was swapped
        # relative to the reference
        assert st.swap ^ states[r].swap == (truth[i][0] != truth[r][0])


@pytest.mark.parametrize("seed", [4, 5])
def test_rigid_recovers_poses_ends_and_rotations_of_identical_tubes(seed):
    shapes, truth = tube_population(6, seed=seed)
    states, info = rigid_correspondence(shapes, n_landmarks=800, n_init=300, grid=(12, 13))
    mdl = info["mdl"]
    assert mdl["rigid"] <= mdl["phi"] + 1e-9 <= mdl["phi_search"] + 1e-6
    assert mdl["rigid"] < 0.2 * mdl["initial"]
    # identical shapes: the model is (nearly) empty: every variance at noise level
    assert mdl["rigid"] < 1.0
    r = info["reference"]
    for i, st in enumerate(states):
        assert np.isclose(np.linalg.norm(st.q), 1.0)
        assert st.swap ^ states[r].swap == (truth[i][0] != truth[r][0])
        assert np.allclose(st.R @ truth[i][2], states[r].R @ truth[r][2], atol=0.02)
    # the recovered phi differ by the true parameter rotations (sign by the ends)
    U = np.array([[0.5, 2.0], [2.0, 4.0], [4.0, 1.0]])
    P0 = states[r].to_model(surface_points(shapes[r], states[r], U))
    for i, st in enumerate(states):
        Pi = st.to_model(surface_points(shapes[i], st, U))
        assert np.allclose(Pi, P0, atol=0.05 * info["size"]), i


def surface_points(shape, state, U):
    (surf,) = fit_surfaces([shape], (12, 13))
    return surf.evaluate(state.param_map(U))


def test_rigid_is_invariant_to_a_rigid_motion_of_the_population():
    shapes, _ = tube_population(4, seed=7, vary=0.3)
    R = quat_to_matrix([0.3, -0.2, 0.9, 0.1])
    moved = [ParamShape(s.V @ R.T + [1.0, -2.0, 3.0], s.F, s.u, s.height) for s in shapes]
    kw = dict(n_landmarks=600, n_init=300, grid=(12, 13))
    s1, i1 = rigid_correspondence(shapes, **kw)
    s2, i2 = rigid_correspondence(moved, **kw)
    assert np.isclose(i1["lambda_c"], i2["lambda_c"])
    assert [s.swap for s in s1] == [s.swap for s in s2]
    assert 2 * sum(s.swap for s in s1) <= len(s1)  # fewest swaps
    assert np.isclose(i1["mdl"]["rigid"], i2["mdl"]["rigid"], rtol=0.05)


def test_population_mdl_is_the_reported_rigid_mdl():
    shapes, _ = tube_population(4, seed=8, vary=0.3)
    states, info = rigid_correspondence(shapes, n_landmarks=600, n_init=300, grid=(12, 13))
    from igl_tubecorr.bspline import uniform_parameters

    U = uniform_parameters(600, H)
    mu = population_mdl(shapes, states, U, lambda_c=info["lambda_c"], grid=(12, 13))
    assert np.isclose(mu, info["mdl"]["rigid"], rtol=1e-9)
    # the end-swapped, rotated correspondence is far better than the raw one
    raw = [s.copy() for s in states]
    for s, t in zip(raw, states, strict=True):
        s.swap, s.phi = False, 0.0
        s.q = t.q
    assert population_mdl(shapes, raw, U, lambda_c=info["lambda_c"], grid=(12, 13)) > mu + 1.0


def test_population_mdl_on_the_meshes_and_bad_options():
    from igl_tubecorr.bspline import uniform_parameters
    from igl_tubecorr.errors import OptionError, TubecorrError

    shapes, _ = tube_population(3, seed=9, vary=0.3)
    states, info = rigid_correspondence(shapes, n_landmarks=300, n_init=200, grid=(12, 13))
    U = uniform_parameters(300, H)
    lc = info["lambda_c"]
    mu_s = population_mdl(shapes, states, U, lambda_c=lc, grid=(12, 13))
    mu_m = population_mdl(shapes, states, U, lambda_c=lc, on="mesh")
    assert np.isfinite(mu_m) and abs(mu_m - mu_s) < 0.25 * mu_s + 1.0
    with pytest.raises(OptionError):
        population_mdl(shapes, states, U, lambda_c=lc, on="nowhere")
    with pytest.raises(TubecorrError):
        rigid_correspondence(shapes[:1])
    with pytest.raises(TubecorrError):
        mixed = shapes[:2] + [ParamShape(shapes[2].V, shapes[2].F, shapes[2].u, 2 * H)]
        rigid_correspondence(mixed)


def test_procrustes_refine_undoes_a_wrong_axial_turn_phi_and_end_choice():
    from igl_tubecorr.correspondence.chain import population_landmarks
    from igl_tubecorr.correspondence.rigid import align_rotations, procrustes_refine
    from igl_tubecorr.correspondence.transforms import matrix_to_quat

    shapes, _ = tube_population(5, seed=3)
    surfs = fit_surfaces(shapes, (12, 13))
    rng = np.random.default_rng(1)
    U = np.column_stack([rng.uniform(0, H, 400), rng.uniform(0, H, 400)])
    states, info = principal_axes_init(shapes, surfs, U)
    states = align_rotations(surfs, states, U, reference=info["reference"])
    X = population_landmarks(surfs, states, U)
    spread = np.sum((X - X.mean(0)) ** 2)
    # one shape: turned 1 rad about the model's long axis, phi off by 1 rad and
    # its ends reversed (a wrong discrete choice the continuous stage cannot undo)
    i = (info["reference"] + 1) % 5
    c, s = np.cos(1.0), np.sin(1.0)
    Rz = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    bad = [st.copy() for st in states]
    bad[i].q = matrix_to_quat(Rz @ bad[i].R)
    bad[i].phi += 1.0
    bad[i].swap = not bad[i].swap
    Xb = population_landmarks(surfs, bad, U)
    assert np.sum((Xb - Xb.mean(0)) ** 2) > 10 * spread
    fixed, changed = procrustes_refine(surfs, bad, U, n_angles=36)
    assert changed == 0  # the last sweep found nothing left to change
    assert fixed[i].swap == states[i].swap
    Xf = population_landmarks(surfs, fixed, U)
    # identical tubes: the sweep brings them (within the 10-degree phi grid)
    # together, closer than the aligned input
    assert np.sum((Xf - Xf.mean(0)) ** 2) < 1.5 * spread
    D = Xf - Xf.mean(0)
    assert np.sqrt(np.mean(np.sum(D[i] ** 2, axis=1))) < 0.1 * mesh_rms_radius(shapes)


def test_procrustes_refine_keeps_phi_where_every_angle_ties():
    """Identical round tubes: every trial angle fits the mean equally well once the pose
    turns with it, so the choice is noise; ties keep the current angle (a remeshed
    twin of an axisymmetric disk phantom otherwise took another one, 1.8 mm apart)."""
    from igl_tubecorr.correspondence.rigid import procrustes_refine
    from igl_tubecorr.mesh._testing import tube
    from igl_tubecorr.parametrization import parametrize

    shapes = []
    for k in range(4):
        # straight round tubes of other radii: every turn about the axis fits alike
        V, F = tube(32, 20, radius=1.0 + 0.15 * k)
        c, s = np.cos(0.7 * k), np.sin(0.7 * k)
        Vk = V @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T + k
        shapes.append(ParamShape(Vk, F, parametrize(Vk, F).u, H))
    surfs = fit_surfaces(shapes, (12, 13))
    rng = np.random.default_rng(2)
    U = np.column_stack([rng.uniform(0, H, 400), rng.uniform(0, H, 400)])
    states, _ = principal_axes_init(shapes, surfs, U)
    for k, st in enumerate(states):
        st.phi = 0.3 * k
    fixed, _ = procrustes_refine(surfs, states, U, n_angles=36)
    d = np.angle(np.exp(1j * (np.array([s.phi for s in fixed]) - 0.3 * np.arange(4))))
    # the same angles up to the common gauge shift
    assert np.ptp(d) < 1e-9
