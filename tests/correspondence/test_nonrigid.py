"""Multiresolution nonrigid correspondence (§6): MDL decreases, rho stays one-to-one."""

import json

import numpy as np
import pytest
from support.tubes import tube_population

from igl_tubecorr.bspline import Reparametrization, uniform_parameters
from igl_tubecorr.correspondence.nonrigid import nonrigid_correspondence, rho_grid_for_level
from igl_tubecorr.correspondence.objective import population_mdl
from igl_tubecorr.correspondence.rigid import rigid_correspondence
from igl_tubecorr.correspondence.surfaces import fit_surfaces
from igl_tubecorr.correspondence.transforms import ParamShape, ShapeState
from igl_tubecorr.errors import OptionError

H = 2 * np.pi
GRID = (12, 13)


@pytest.fixture(scope="module")
def warped():
    """Tubes whose mesh parametrizations are warped along the axis (ideal = unwarped).

    Returns the shapes (with fitted surfaces), the rigid states and info.
    """
    shapes, _ = tube_population(6, seed=3, vary=0.3, warp_amp=0.5)
    surfs = fit_surfaces(shapes, GRID)
    shapes = [ParamShape(s.V, s.F, s.u, s.height, s.name, surface=f) for s, f in
              zip(shapes, surfs, strict=True)]
    states, info = rigid_correspondence(shapes, n_landmarks=600, n_init=300)
    return shapes, states, info


def test_level_grids_refine_exactly():
    g1, g2, g3 = (rho_grid_for_level(L, H) for L in (1, 2, 3))
    assert (g1.m0, g1.m1) == (4, 5)
    assert (g2.m0, g2.m1) == (8, 9) and (g3.m0, g3.m1) == (16, 17)
    g = rho_grid_for_level(2, 3 * H, (6, 4))
    assert (g.m0, g.m1, g.height) == (12, 7, 3 * H)


def test_nonrigid_lowers_the_mdl_and_keeps_rho_one_to_one(warped):
    shapes, states, info = warped
    seen = []
    out, ni = nonrigid_correspondence(
        shapes, states, levels=2, lambda_c=info["lambda_c"], n_p0=150, maxiter=60,
        n_eval=600, callback=lambda L, st, rec: seen.append((L, len(st), rec["mdl_after"])),
    )
    U = uniform_parameters(600, H)
    mu_r = population_mdl(shapes, states, U, lambda_c=info["lambda_c"])
    mu_n = population_mdl(shapes, out, U, lambda_c=info["lambda_c"])
    assert np.isclose(mu_r, ni["mdl"]["start"])
    assert np.isclose(mu_n, ni["mdl"]["level_2"])
    # the warps are invisible to a rigid correspondence; rho undoes part of them
    assert mu_n < 0.9 * mu_r
    assert [L for L, _, _ in seen] == [1, 2] and all(k == 6 for _, k, _ in seen)
    for rec in ni["levels"]:
        assert rec["mdl_after"] < rec["mdl_before"]
        assert rec["min_jacobian_det"] > 0 and rec["min_jacobian_det_dense"] > 0
    for s in out:
        assert (s.rho.grid.m0, s.rho.grid.m1) == (8, 9)
        assert s.rho.is_one_to_one(8)
        assert np.isclose(np.linalg.norm(s.q), 1.0)
    # the checkpoint form round-trips
    back = [ShapeState.from_dict(json.loads(json.dumps(s.to_dict()))) for s in out]
    assert np.isclose(population_mdl(shapes, back, U, lambda_c=info["lambda_c"]), mu_n)
    # the mean u0 shift (gauge) stays put
    shift = np.mean([np.mean(np.angle(np.exp(1j * (s.rho.evaluate(U)[:, 0] - U[:, 0]))))
                     for s in out])
    assert abs(shift) < 0.05


def test_resume_from_a_level_refines_the_checkpointed_rho(warped):
    shapes, states, info = warped
    kw = dict(lambda_c=info["lambda_c"], n_p0=100, maxiter=15, n_eval=300)
    s1, _ = nonrigid_correspondence(shapes, states, levels=1, **kw)
    s2, i2 = nonrigid_correspondence(shapes, s1, levels=2, start_level=2, **kw)
    assert [rec["level"] for rec in i2["levels"]] == [2]
    assert (s2[0].rho.grid.m0, s2[0].rho.grid.m1) == (8, 9)
    assert np.isclose(i2["mdl"]["start"], nonrigid_correspondence(
        shapes, s1, levels=1, start_level=2, **kw)[1]["mdl"]["start"])


def test_a_folding_start_is_refused_and_bad_options_raise(warped):
    shapes, states, info = warped
    with pytest.raises(OptionError):
        nonrigid_correspondence(shapes, states, levels=0, lambda_c=info["lambda_c"])
    with pytest.raises(OptionError):
        nonrigid_correspondence(shapes, states, lambda_c=-1.0)
    g = rho_grid_for_level(1, H)
    bad = [s.copy() for s in states]
    theta = np.zeros(Reparametrization(g).n_theta)
    theta[: g.m0 * (g.m1 + 2)] = 3.0 * np.sin(np.arange(g.m0 * (g.m1 + 2)))  # folds
    bad[0].rho = Reparametrization(g, theta)
    assert not bad[0].rho.is_one_to_one(3)
    from igl_tubecorr.errors import FoldedReparametrizationError

    with pytest.raises(FoldedReparametrizationError):
        nonrigid_correspondence(shapes, bad, levels=1, lambda_c=info["lambda_c"],
                                n_p0=50, maxiter=3, n_eval=100)


@pytest.mark.slow
def test_disks_phantom_nonrigid_beats_rigid_and_reaches_the_ideal():
    """Paper Table 1 in small: the flange slides along the tube; rho must follow it."""
    from igl_tubecorr.correspondence.objective import Objective
    from igl_tubecorr.correspondence.optimize import minimize
    from igl_tubecorr.correspondence.transforms import matrix_to_quat
    from igl_tubecorr.model import mdl_gradient
    from igl_tubecorr.parametrization import parametrize
    from igl_tubecorr.phantoms import make_population

    pop = make_population("disks", 8, seed=0)
    shapes = [ParamShape(V, F, parametrize(V, F).u, H, f"d{i}")
              for i, (V, F) in enumerate(pop.meshes)]
    surfs = fit_surfaces(shapes)
    shapes = [ParamShape(s.V, s.F, s.u, H, s.name, surface=f)
              for s, f in zip(shapes, surfs, strict=True)]
    rs, ri = rigid_correspondence(shapes)  # the paper's defaults throughout
    lc = ri["lambda_c"]
    ns, _ = nonrigid_correspondence(shapes, rs, lambda_c=lc)
    U = uniform_parameters(4000, H)
    mu_r = population_mdl(shapes, rs, U, lambda_c=lc)
    mu_n = population_mdl(shapes, ns, U, lambda_c=lc)

    class Ideal:  # the phantom's analytic points; only the poses are optimized
        def __init__(self, i):
            self.i = i

        def evaluate(self, W):
            return pop.ideal_points(self.i, W)

        def derivatives(self, W):
            return np.zeros((len(W), 3, 2))

    st = [ShapeState(False, pop.ideal_points(i, U).mean(0),
                     matrix_to_quat(pop.poses[i][:3, :3].T), np.zeros(3), 0.0)
          for i in range(len(pop))]
    obj = Objective([Ideal(i) for i in range(len(pop))], st, U, lambda_c=lc,
                    scale=ri["size"], free=("q", "t"))
    x, _ = minimize(obj, obj.pack(), gtol=1e-3, maxiter=200)
    mu_i = float(mdl_gradient(np.stack([s.to_model(pop.ideal_points(i, U))
                                        for i, s in enumerate(obj.unpack(x))]), lc)[0])
    assert mu_n < 0.5 * mu_r
    assert mu_n < 1.05 * mu_i
    assert all(s.rho.is_one_to_one(8) for s in ns)
