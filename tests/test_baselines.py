"""Smoke tests of the baseline correspondence builders (benchmarks/baselines, issue 8)."""

import sys
from pathlib import Path

import igl
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from baselines import builders  # noqa: E402

from igl_tubecorr.correspondence import cylinder_template  # noqa: E402
from igl_tubecorr.mesh import load_mesh  # noqa: E402
from igl_tubecorr.phantoms import make_population  # noqa: E402


def _rotation(seed):
    q = np.random.default_rng(seed).standard_normal(4)
    a, b, c, d = q / np.linalg.norm(q)
    return np.array([
        [a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
        [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
        [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d],
    ])


@pytest.fixture(scope="module")
def tiny():
    """Three tiny tubes of each phantom kind (bent elliptic ones are asymmetric)."""
    out = {}
    for kind in ("cylinders", "beams", "disks"):
        pop = make_population(kind, 2, seed=3, n_vertices=500, n_relax=2,
                              **({"bend_range_deg": (40, 60)} if kind == "cylinders" else {}))
        out[kind] = [load_mesh(m) for m in pop.meshes]
    return out


def _cone(n_around=24, n_along=21):
    """A bent, tapering tube of elliptic section: no rigid symmetry swaps its ends."""
    U, F = cylinder_template(n_around=n_around, n_along=n_along)
    s = U[:, 1] / U[:, 1].max()
    r = 5.0 + 6.0 * s
    V = np.column_stack([r * np.cos(U[:, 0]) + 12.0 * s**2, 0.7 * r * np.sin(U[:, 0]), 60.0 * s])
    return load_mesh((V, F))


def _size(V):
    return float(np.sqrt(np.mean(np.sum((V - V.mean(axis=0)) ** 2, axis=1))))


@pytest.mark.parametrize("kind", ["cylinders", "beams", "disks"])
def test_parametrization_points_lie_on_the_mesh(tiny, kind):
    V, F = tiny[kind][0]
    U, _ = cylinder_template(n_around=16, n_along=9)
    P = builders.parametrization_points(V, F, U)
    assert P.shape == (len(U), 3) and P.dtype == np.float64
    d2, _, _ = igl.point_mesh_squared_distance(P, V, F)
    assert np.sqrt(d2.max()) < 1e-8 * _size(V)
    # the two template rings at u1 = 0 and u1 = h are far apart (the two ends)
    ends = np.linalg.norm(P[U[:, 1] == 0].mean(0) - P[U[:, 1] == U[:, 1].max()].mean(0))
    assert ends > 2 * _size(V) * 0.5


def test_rigid_init_recovers_a_rigid_motion(tiny):
    V, _ = tiny["cylinders"][0]
    R, t = _rotation(7), np.array([30.0, -12.0, 5.0])
    moved = V @ R.T + t
    Rf, tf = builders.rigid_init(V, moved)
    err = np.linalg.norm(V @ Rf.T + tf - moved, axis=1).max()
    assert err < 1e-3 * _size(V)


@pytest.mark.parametrize("method", ["nricp", "cpd", "gias3"])
def test_template_registration_onto_a_moved_copy(tiny, method):
    """A template registered onto a rigidly moved copy of its own shape must land
    near the moved template, on the surface. CPD matches point densities (the
    template's 144 points against the mesh's 500 vertices), so its points
    slide tangentially by a fraction of the template spacing (7.5 mm along
    here): its bound is looser; onto the template's own points it is exact."""
    if method == "cpd":
        pytest.importorskip("pycpd")
    if method == "gias3":
        pytest.importorskip("gias3.registration")
    if method == "nricp":
        pytest.importorskip("rtree")
    V, F = _cone()
    U, TF = cylinder_template(n_around=16, n_along=9)
    T = builders.parametrization_points(V, F, U)
    R, t = _rotation(11), np.array([-20.0, 8.0, 40.0])
    Vm = V @ R.T + t
    opts = {"cpd": {"max_iterations": 30, "n_target": 500},
            "gias3": {"max_it": 3, "max_knots": 40, "n_target": 500},
            "nricp": {}}[method]
    P, info = builders.register_template(method, T, TF, Vm, F, **opts)
    assert P.shape == T.shape and np.all(np.isfinite(P))
    target = T @ R.T + t
    size = _size(V)
    bound = 0.15 if method == "cpd" else 0.05
    assert np.mean(np.linalg.norm(P - target, axis=1)) < bound * size
    d2, _, _ = igl.point_mesh_squared_distance(P, Vm, F)
    assert np.sqrt(d2.max()) < 1e-8 * size
    # the builder records its run time for the comparison table
    recorded = info.get("seconds_nonrigid")
    assert recorded is not None and np.isfinite(recorded)


def test_cpd_onto_its_own_points_is_exact():
    pytest.importorskip("pycpd")
    V, F = _cone()
    U, _ = cylinder_template(n_around=16, n_along=9)
    T = builders.parametrization_points(V, F, U)
    R, t = _rotation(5), np.array([1.0, 2.0, 3.0])
    target = T @ R.T + t
    Rf, tf = builders.rigid_init(T, target)
    P = builders.cpd(T @ Rf.T + tf, target, max_iterations=50)
    assert np.mean(np.linalg.norm(P - target, axis=1)) < 1e-3 * _size(V)


def test_register_template_rejects_an_unknown_method(tiny):
    V, F = tiny["beams"][0]
    with pytest.raises(ValueError, match="unknown template registration 'rbf'"):
        builders.register_template("rbf", V, F, V, F)
