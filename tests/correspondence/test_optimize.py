"""The landmark chain of the MDL objective: quaternions, states, gradients (FD and Taylor)."""

import numpy as np
import pytest
from support.analytic import WavyTube, _random_state

from igl_tubecorr.correspondence.chain import shape_landmarks
from igl_tubecorr.correspondence.objective import Objective
from igl_tubecorr.correspondence.transforms import (
    ShapeState,
    matrix_to_quat,
    quat_matrix_jacobian,
    quat_to_matrix,
    swap_ends,
)

H = 2 * np.pi


def _params(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0, H, n), rng.uniform(0.2, H - 0.2, n)])


# ---------------------------------------------------------------- quaternions


def test_quat_matrix_is_a_rotation_of_the_normalized_quaternion():
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = rng.normal(size=4)
        R = quat_to_matrix(q)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(quat_to_matrix(3.7 * q), R)
    # 90 degrees about z
    q = [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]
    assert np.allclose(quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0])


def test_matrix_to_quat_round_trip():
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q2 = matrix_to_quat(quat_to_matrix(q))
        assert np.allclose(q2, q * np.sign(q[0]), atol=1e-10)


def test_quat_matrix_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    q = rng.normal(size=4)
    J = quat_matrix_jacobian(q)
    h = 1e-6
    for a in range(4):
        e = np.zeros(4)
        e[a] = h
        fd = (quat_to_matrix(q + e) - quat_to_matrix(q - e)) / (2 * h)
        assert np.allclose(J[a], fd, atol=1e-8)
    # the radial direction does not change the rotation
    assert np.allclose(np.einsum("a,aij->ij", q, J), 0, atol=1e-12)


# -------------------------------------------------------------------- states


def test_swap_is_an_involution_and_reverses_the_ends():
    U = _params(50)
    S = swap_ends(U, H)
    assert np.allclose(swap_ends(S, H), U)
    assert np.allclose(S[:, 1], H - U[:, 1])
    assert np.all((S[:, 0] >= 0) & (S[:, 0] < H))


def test_state_frames_are_inverse_and_param_map_wraps():
    rng = np.random.default_rng(4)
    st = _random_state(rng, swap=True)
    P = rng.normal(size=(20, 3))
    assert np.allclose(st.to_input(st.to_model(P)), P)
    T = st.pose_matrix()
    M = st.to_model(P)
    assert np.allclose((T[:3, :3] @ M.T).T + T[:3, 3], P)
    U = _params(30)
    W = st.param_map(U)
    assert np.all((W[:, 0] >= 0) & (W[:, 0] < H))
    expect = swap_ends(np.column_stack([np.mod(U[:, 0] + st.phi, H), U[:, 1]]), H)
    assert np.allclose(W, expect)


def test_state_dict_round_trip_without_rho():
    rng = np.random.default_rng(5)
    st = _random_state(rng, swap=True)
    d = st.to_dict()
    import json

    st2 = ShapeState.from_dict(json.loads(json.dumps(d)))
    assert st2.swap and np.allclose(st2.q, st.q) and np.allclose(st2.t, st.t)
    assert st2.phi == st.phi and st2.rho is None


def test_swapped_state_samples_the_same_points_as_the_explicitly_swapped_surface():
    # x~(S(u)) computed through the state equals the surface evaluated at S(u)
    rng = np.random.default_rng(6)
    surf = WavyTube()
    st = _random_state(rng, swap=True)
    U = _params(40)
    X = shape_landmarks(surf, st, U)
    W = swap_ends(np.column_stack([np.mod(U[:, 0] + st.phi, H), U[:, 1]]), H)
    assert np.allclose(X, st.to_model(surf.evaluate(W)))


# ------------------------------------------------------- objective gradients


def _objective(free, *, swap_pattern=(False, True, False, True, False), rho=False, seed=7):
    rng = np.random.default_rng(seed)
    surfs = [WavyTube(0.3 + 0.05 * i, 0.1 - 0.02 * i, 0.03 * i) for i in range(len(swap_pattern))]
    states = [_random_state(rng, swap=s, rho=rho) for s in swap_pattern]
    U = _params(120, seed=seed)
    Hm = None
    if rho:
        A = rng.normal(size=(10, 10))
        Hm = A @ A.T / 10
    obj = Objective(
        surfs, states, U, lambda_c=1e-3, scale=1.7, free=free, alpha_tau=10.0,
        alpha_rho=0.2 if rho else 0.0, H=Hm, gauge_weight=3.0 if rho else 0.0,
        fold_check=(lambda r: r.is_one_to_one()) if rho else None,
    )
    return obj, obj.pack()


@pytest.mark.parametrize(
    "free,rho",
    [(("phi",), False), (("q", "t", "phi"), False), (("q", "t", "theta"), True)],
)
def test_objective_gradient_matches_finite_differences(free, rho):
    obj, x0 = _objective(free, rho=rho)
    f0, g = obj(x0)
    assert np.isfinite(f0) and g.shape == x0.shape
    rng = np.random.default_rng(8)
    h = 1e-6
    # every coordinate for the small problems, a random subset otherwise
    idx = np.arange(len(x0)) if len(x0) <= 40 else rng.choice(len(x0), 40, replace=False)
    for j in idx:
        e = np.zeros_like(x0)
        e[j] = h
        fd = (obj(x0 + e)[0] - obj(x0 - e)[0]) / (2 * h)
        if "phi" in free and j % obj.block == obj.block - 1:
            # phi's gradient has its mean over shapes projected out (gauge)
            continue
        assert np.isclose(g[j], fd, rtol=1e-4, atol=1e-6 * (1 + abs(fd))), (j, g[j], fd)


def test_phi_gradient_is_the_mean_free_projection():
    obj, x0 = _objective(("phi",))
    _, g = obj(x0)
    assert abs(g.sum()) < 1e-9
    h = 1e-6
    fd = np.array([(obj(x0 + h * e)[0] - obj(x0 - h * e)[0]) / (2 * h) for e in np.eye(len(x0))])
    assert np.allclose(g, fd - fd.mean(), rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize(
    "free,rho", [(("q", "t", "phi"), False), (("q", "t", "theta"), True)]
)
def test_objective_taylor_remainder_is_second_order(free, rho):
    obj, x0 = _objective(free, rho=rho, seed=11)
    f0, g = obj(x0)
    rng = np.random.default_rng(12)
    d = rng.normal(size=x0.shape)
    if "phi" in free:  # stay in the gauge-free subspace of phi
        j = obj.block - 1
        d.reshape(obj.n_s, obj.block)[:, j] -= d.reshape(obj.n_s, obj.block)[:, j].mean()
    d /= np.linalg.norm(d)
    hs = np.array([1e-2, 5e-3, 2.5e-3, 1.25e-3])
    r = np.array([abs(obj(x0 + h * d)[0] - f0 - h * g @ d) for h in hs])
    rates = np.log(r[:-1] / r[1:]) / np.log(2)
    assert np.all(rates > 1.7), rates


def test_rejected_fold_returns_a_larger_value():
    obj, x0 = _objective(("q", "t", "theta"), rho=True)
    f0, g0 = obj(x0)
    obj.fold_check = lambda r: False
    f1, g1 = obj(x0 + 1e-3)
    assert f1 > f0 and np.allclose(g1, g0)
    assert obj.n_folds == 1


def test_batched_chain_equals_the_per_shape_chain():
    from igl_tubecorr.bspline import (
        BSplineSurface,
        CylinderGrid,
        Reparametrization,
        dirichlet_matrix,
        uniform_parameters,
    )

    rng = np.random.default_rng(21)
    sg = CylinderGrid(8, 7)
    U = uniform_parameters(300)
    surfs = []
    for i in range(4):
        base = WavyTube(0.3 + 0.05 * i, 0.1, 0.02 * i)
        from igl_tubecorr.bspline import fit_surface

        surfs.append(fit_surface(U, base.evaluate(U), sg))
    assert all(isinstance(s, BSplineSurface) for s in surfs)
    rg = CylinderGrid(4, 5)
    n_theta = Reparametrization(rg).n_theta
    states = []
    for i in range(4):
        st = _random_state(rng, swap=bool(i % 2))
        st.rho = Reparametrization(rg, rng.normal(size=n_theta) * 0.02)
        states.append(st)
    Hm = dirichlet_matrix(rg)
    kw = dict(lambda_c=1e-3, scale=1.3, free=("q", "t", "theta"), alpha_tau=50.0,
              alpha_rho=0.2, H=Hm, gauge_weight=2.0,
              fold_check=lambda r: r.is_one_to_one(3, U=U), fold_samples=3)
    a = Objective(surfs, states, U, batch=True, **kw)
    b = Objective(surfs, states, U, batch=False, **kw)
    assert a.chain is not None and b.chain is None
    x = a.pack()
    fa, ga = a(x)
    fb, gb = b(x)
    assert np.isclose(fa, fb, rtol=1e-12)
    assert np.allclose(ga, gb, rtol=1e-9, atol=1e-10)
    # and the batched gradient is right (finite differences on a few entries)
    h = 1e-6
    for j in rng.choice(len(x), 12, replace=False):
        e = np.zeros_like(x)
        e[j] = h
        fd = (a(x + e)[0] - a(x - e)[0]) / (2 * h)
        assert np.isclose(ga[j], fd, rtol=1e-4, atol=1e-6), (j, ga[j], fd)
    # the batched fold guard agrees with rho.min_jacobian_det
    dets = a.chain.min_jacobian_det(np.array([s.rho.theta for s in states]))
    ref = [s.rho.min_jacobian_det(3, U=U) for s in states]
    assert np.allclose(dets, ref)


def test_batched_rigid_chain_equals_the_per_shape_chain():
    from igl_tubecorr.bspline import CylinderGrid, fit_surface, uniform_parameters

    rng = np.random.default_rng(22)
    sg = CylinderGrid(8, 7)
    U = uniform_parameters(200)
    surfs = [fit_surface(U, WavyTube(0.3, 0.1 + 0.03 * i).evaluate(U), sg) for i in range(3)]
    states = [_random_state(rng, swap=bool(i % 2)) for i in range(3)]
    kw = dict(lambda_c=1e-3, scale=1.3, free=("q", "t", "phi"), alpha_tau=1e6)
    a = Objective(surfs, states, U, batch=True, **kw)
    b = Objective(surfs, states, U, batch=False, **kw)
    assert a.chain is not None
    x = a.pack() + 1e-3
    fa, ga = a(x)
    fb, gb = b(x)
    assert np.isclose(fa, fb, rtol=1e-12) and np.allclose(ga, gb, rtol=1e-9, atol=1e-10)
