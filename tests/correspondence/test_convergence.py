"""Convergence of the optimizer (issue 15): preconditioning, stop reasons, the fold barrier,
warnings, and the options that control them."""
import re
import warnings

import numpy as np
import pytest
from support.analytic import WavyTube, _random_state

from igl_tubecorr.correspondence.objective import Objective
from igl_tubecorr.correspondence.optimize import minimize, warn_unconverged
from igl_tubecorr.errors import ConvergenceWarning, OptionError


def _population(n_s=4, seed=21, theta_scale=0.02, rg=(4, 5)):
    from igl_tubecorr.bspline import (
        CylinderGrid,
        Reparametrization,
        fit_surface,
        uniform_parameters,
    )

    rng = np.random.default_rng(seed)
    sg = CylinderGrid(8, 7)
    U = uniform_parameters(300)
    surfs = [fit_surface(U, WavyTube(0.3 + 0.05 * i, 0.1, 0.02 * i).evaluate(U), sg)
             for i in range(n_s)]
    g = CylinderGrid(*rg)
    n_theta = Reparametrization(g).n_theta
    states = []
    for i in range(n_s):
        st = _random_state(rng, swap=bool(i % 2))
        st.q /= np.linalg.norm(st.q)
        st.rho = Reparametrization(g, rng.normal(size=n_theta) * theta_scale)
        states.append(st)
    return surfs, states, U, g


def _objective(barrier=(1.0, 0.25), **kw):
    from igl_tubecorr.bspline import dirichlet_matrix

    surfs, states, U, g = _population(**kw)
    return Objective(surfs, states, U, lambda_c=1e-3, scale=1.3, free=("q", "t", "theta"),
                     alpha_tau=50.0, alpha_rho=0.2, H=dirichlet_matrix(g), gauge_weight=2.0,
                     fold_check=lambda r: r.is_one_to_one(3, U=U), fold_samples=3,
                     fold_barrier=barrier)


def test_fold_barrier_gradient_matches_finite_differences():
    # rhos strong enough that some Jacobian determinants fall below delta = 0.9
    obj = _objective(barrier=(1.0, 0.9), theta_scale=0.15)
    th = np.array([s.rho.theta for s in obj.states])
    val, grad = obj.chain.fold_barrier(th, 0.9)
    assert val.shape == (obj.n_s,) and grad.shape == th.shape
    assert np.all(val > 0), "the test needs active barriers"
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(20):
        i, j = rng.integers(obj.n_s), rng.integers(th.shape[1])
        e = np.zeros_like(th)
        e[i, j] = h
        fd = (obj.chain.fold_barrier(th + e, 0.9)[0][i]
              - obj.chain.fold_barrier(th - e, 0.9)[0][i]) / (2 * h)
        assert np.isclose(grad[i, j], fd, rtol=1e-5, atol=1e-9), (i, j, grad[i, j], fd)


def test_fold_barrier_is_zero_for_mild_rhos_and_grows_towards_a_fold():
    obj = _objective(theta_scale=0.0)
    th = np.zeros((obj.n_s, len(obj.states[0].rho.theta)))
    val, grad = obj.chain.fold_barrier(th, 0.25)
    assert np.all(val == 0) and np.all(grad == 0)
    # a displacement field scaled towards its fold: the barrier rises without bound
    rng = np.random.default_rng(0)
    d = rng.normal(size=th.shape)
    dets = lambda s: obj.chain.min_jacobian_det(s * d)  # noqa: E731
    lo, hi = 0.0, 1.0
    while np.all(dets(hi) > 0):
        hi *= 2
    for _ in range(60):  # bisect the first fold
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.all(dets(mid) > 0) else (lo, mid)
    vals = [obj.chain.fold_barrier(s * lo * d, 0.25)[0].max() for s in (0.9, 0.99, 0.9999)]
    assert vals[0] < vals[1] < vals[2]


def test_objective_with_barrier_gradient_matches_finite_differences():
    obj = _objective(barrier=(1.0, 0.9), theta_scale=0.15)
    x = obj.pack()
    f, g = obj(x)
    rng = np.random.default_rng(5)
    h = 1e-6
    for j in rng.choice(len(x), 15, replace=False):
        e = np.zeros_like(x)
        e[j] = h
        fd = (obj(x + e)[0] - obj(x - e)[0]) / (2 * h)
        assert np.isclose(g[j], fd, rtol=1e-4, atol=1e-6), (j, g[j], fd)


def test_motion_scales_match_pose_units_to_rho_units():
    obj = _objective()
    x = obj.pack()
    d = obj.motion_scales(x).reshape(obj.n_s, obj.block)
    assert np.all(d[:, 7:] == 1.0)  # rho keeps its unit (one knot spacing)
    assert np.all((d[:, :7] > 1e-4) & (d[:, :7] < 1.0))  # a pose unit moves more than a knot
    # deterministic
    assert np.array_equal(d.ravel(), obj.motion_scales(x))
    # the RMS landmark motion of a unit pose step (in the new units) is that of a unit
    # rho step on average: check on the translations with the exact Jacobian (identity)
    n_p = len(obj.U)
    t_motion = d[:, 4] * obj.scale * np.sqrt(n_p)  # |dX/dy| for one translation component
    rng = np.random.default_rng(1)
    th = np.array([s.rho.theta for s in obj.states])
    base, _ = obj.chain.forward(*_arrays(obj, x), theta=th)
    motions = []
    for j in rng.choice(th.shape[1], 10, replace=False):
        e = np.zeros_like(th)
        e[:, j] = 1e-6 * obj.theta_scale[j]
        moved, _ = obj.chain.forward(*_arrays(obj, x), theta=th + e)
        motions.append(np.linalg.norm(moved - base, axis=(1, 2)) / 1e-6)
    rho_rms = np.sqrt(np.mean(np.square(motions), axis=0))
    assert np.allclose(t_motion, rho_rms, rtol=0.5), (t_motion, rho_rms)


def _arrays(obj, x):
    a = obj._arrays(x)
    return a["q"], a["t"], obj._centers, a["phi"], obj._swaps


def test_preconditioned_minimize_reaches_the_gradient_tolerance_where_plain_lbfgs_does_not():
    # measured on this population: 804 iterations preconditioned, 2334 without
    obj = _objective()
    x0 = obj.pack()
    x, info = minimize(obj, x0, gtol=3e-3, maxiter=1500, flat_rtol=0.0)
    assert info["stop"] == "gtol" and info["converged"], info
    assert info["max_gradient"] <= 3e-3
    assert info["f"] < obj(x0)[0]
    plain = _objective()
    _, info_plain = minimize(plain, plain.pack(), gtol=3e-3, maxiter=1500, flat_rtol=0.0,
                             precondition=False)
    assert info_plain["stop"] == "maxiter", info_plain


def test_minimize_reports_the_cap_and_the_time_limit():
    obj = _objective()
    x0 = obj.pack()
    _, info = minimize(obj, x0, gtol=1e-12, maxiter=3, flat_rtol=0.0)
    assert info["stop"] == "maxiter" and not info["converged"] and info["iterations"] == 3
    import time

    _, info = minimize(obj, x0, gtol=1e-12, maxiter=1000, deadline=time.perf_counter() - 1)
    assert info["stop"] == "time_limit" and not info["converged"]
    assert info["iterations"] == 1  # the deadline is checked after each iteration


def test_minimize_stops_where_the_objective_flattens():
    obj = _objective()
    x0 = obj.pack()
    # a loose relative-decrease test and an unreachable gradient tolerance
    _, info = minimize(obj, x0, gtol=1e-14, maxiter=5000, flat_window=5, flat_rtol=1e-3)
    assert info["stop"] == "flat" and info["converged"]
    assert info["iterations"] < 5000


def test_warn_unconverged_names_the_stage_and_the_way_out():
    with pytest.warns(ConvergenceWarning, match=re.escape(
            "nonrigid level 2 stopped at its iteration cap (200) before converging; "
            "largest gradient component 0.01 against the tolerance 0.0025; raise the cap")):
        warn_unconverged("nonrigid level 2",
                         {"stop": "maxiter", "maxiter": 200, "max_gradient": 0.01, "gtol": 0.0025})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert warn_unconverged("x", {"stop": "gtol"}) is None
        assert warn_unconverged("x", {"stop": "flat"}) is None


@pytest.mark.parametrize("bad", [{"barrier_weight": -1}, {"barrier_delta": 1.5},
                                 {"flat_window": 0}, {"flat_rtol": "x"}, {"n_p_growth": 0}])
def test_nonrigid_options_validate_the_new_fields(bad):
    from igl_tubecorr.correspondence.options import NonrigidOptions

    with pytest.raises(OptionError, match=list(bad)[0]):
        NonrigidOptions(**bad)


def test_the_gradient_tolerance_scales_with_the_population():
    """Each shape's share of the MDL gradient falls like 1/n_s: the tolerance is the
    paper's up to 30 shapes and tightens above, so that a large population is not
    'converged' at the start (measured before: 100+ beams stopped every level after 2
    evaluations)."""
    from igl_tubecorr.correspondence.optimize import population_gtol

    assert population_gtol(0.01, 30) == pytest.approx(0.01)
    assert population_gtol(0.01, 300) == pytest.approx(0.001)
    assert population_gtol(0.01, 6) == pytest.approx(0.01)  # never looser than the paper's
    # the premise, for a population with a few true modes (as anatomy and phantoms
    # have; a population of random poses has as many modes as shapes and no such law):
    # each shape's MDL gradient falls like 1/n_s
    from igl_tubecorr.model import mdl_gradient

    rng = np.random.default_rng(0)
    base, mode = rng.normal(size=(2, 500, 3))

    def per_shape(n_s):
        c = rng.normal(size=(n_s, 1, 1))
        X = base + c * mode + 1e-3 * rng.normal(size=(n_s, 500, 3))
        _, G = mdl_gradient(X, 1e-4)
        return np.linalg.norm(G, axis=(1, 2)).mean()

    ratio = per_shape(10) / per_shape(40)
    assert 3.0 < ratio < 5.5, ratio
