"""Round-vessel phantoms: valid tubes, exact ideal points, a twist-free frame, the features."""

import re

import igl
import numpy as np
import pytest

from igl_tubecorr.errors import OptionError
from igl_tubecorr.phantoms import PhantomPopulation, make_population
from igl_tubecorr.phantoms.vessels import RoundVessel, rotation_minimizing_frame

TWO_PI = 2 * np.pi


@pytest.fixture(scope="module")
def pop():
    return make_population("vessels", 3, seed=4, n_vertices=900, twins=1)


def test_meshes_are_valid_tubes(pop):
    assert len(pop) == 4
    for i in range(len(pop)):
        q = pop.quality(i)
        assert q["euler"] == 0 and q["n_boundary_loops"] == 2
        assert q["manifold"] and q["consistent"] and q["n_components"] == 1
        assert q["min_area"] > 0 and q["min_angle_deg"] > 10


def test_vertices_are_the_surface_at_their_ideal_parameters(pop):
    for i in range(len(pop)):
        V, _ = pop.meshes[i]
        np.testing.assert_allclose(pop.ideal_points(i, pop.vertex_u(i)), V, atol=1e-9)


def test_ideal_points_lie_on_the_mesh(pop):
    rng = np.random.default_rng(0)
    U = np.column_stack([rng.uniform(0, TWO_PI, 500), rng.uniform(0, TWO_PI, 500)])
    for i in range(len(pop)):
        V, F = pop.meshes[i]
        d2, _, _ = igl.point_mesh_squared_distance(pop.ideal_points(i, U), V, F)
        # only the chord error of the triangulation (largest on the features)
        edge = pop.quality(i)["mean_edge"]
        assert np.median(np.sqrt(d2)) < 0.02 * edge and np.sqrt(d2).max() < 0.2 * edge


def test_frame_is_rotation_minimizing_and_not_frenet():
    shape = RoundVessel(arch_radius=28.0, sweep=np.radians(190), rise=25.0, radius=11.0)
    t = np.linspace(0.0, 1.0, 4001)
    C, T, U, V = shape.centreline(t)
    ds = shape.length * (t[1] - t[0])
    dU = np.gradient(U, ds, axis=0)
    # no rotation about the tangent: U' has no V component (U' = -kappa (N.U) T)
    assert np.abs(np.einsum("ij,ij->i", dU, V))[1:-1].max() < 1e-6
    np.testing.assert_allclose(np.einsum("ij,ij->i", U, T), 0, atol=1e-12)
    # the Frenet binormal turns about the tangent at the torsion tau = p / w^2
    B = np.cross(T, np.gradient(T, ds, axis=0))
    B /= np.linalg.norm(B, axis=1, keepdims=True)
    N = np.cross(B, T)
    frenet_twist = np.einsum("ij,ij->i", np.gradient(N, ds, axis=0), B)[5:-5]
    np.testing.assert_allclose(frenet_twist, shape.tau, rtol=1e-3)
    assert shape.tau > 1e-3
    # the double-reflection method gives the same frame
    U2, V2 = rotation_minimizing_frame(C, T, U[0])
    np.testing.assert_allclose(U2, U, atol=1e-9)
    np.testing.assert_allclose(V2, V, atol=1e-9)


def test_angle_reference_points_at_the_arch_centre():
    for seed in range(3):
        shape = make_population("vessels", 1, seed=seed, n_vertices=300).shapes[0]
        C, T, U, _ = shape.centreline(np.array([0.0, 1e-4]))
        curvature = np.diff(T, axis=0)[0]
        assert U[0] @ (curvature / np.linalg.norm(curvature)) > 1 - 1e-3


@pytest.mark.parametrize("k", [0, 1, 2])
def test_features_sit_at_their_angles(pop, k):
    angle, t_k = RoundVessel.FEATURES[k]
    u0 = np.linspace(0, TWO_PI, 3601, endpoint=False)
    for shape in pop.shapes:
        X = shape._surface(u0, np.full_like(u0, t_k))
        C, *_ = shape.centreline(np.array([t_k]))
        r = np.linalg.norm(X - C, axis=1)
        height = (shape.bump0, shape.bump1, shape.dimple)[k]
        found = u0[np.argmax(r) if height > 0 else np.argmin(r)]
        assert abs(np.angle(np.exp(1j * (found - angle)))) < 2 * (u0[1] - u0[0])
        assert abs(r.max() - r.min()) > 0.1 * shape.radius


def test_feature_sizes_vary_across_the_population(pop):
    sizes = np.array([[s.bump0, s.bump1, s.dimple] for s in pop.shapes[:3]])
    assert np.all(np.ptp(sizes, axis=0) > 1e-3)


def test_derivatives_match_finite_differences(pop):
    shape = pop.shapes[0]
    rng = np.random.default_rng(1)
    u0, t = rng.uniform(0, TWO_PI, 40), rng.uniform(0.01, 0.99, 40)
    D = shape._derivatives(u0, t)
    h = 1e-6
    np.testing.assert_allclose(
        (shape._surface(u0 + h, t) - shape._surface(u0 - h, t)) / (2 * h), D[:, :, 0], atol=1e-6)
    np.testing.assert_allclose(
        (shape._surface(u0, t + h) - shape._surface(u0, t - h)) / (2 * h), D[:, :, 1], atol=1e-5)


def test_seeded_and_prefix_stable():
    a = make_population("vessels", 2, seed=7, n_vertices=400)
    b = make_population("vessels", 3, seed=7, n_vertices=400)
    c = make_population("vessels", 2, seed=8, n_vertices=400)
    for i in range(2):
        assert a.params[i] == b.params[i]
        np.testing.assert_array_equal(a.meshes[i][0], b.meshes[i][0])
        np.testing.assert_array_equal(a.meshes[i][1], b.meshes[i][1])
    assert a.params[0] != c.params[0]


def test_twins_are_the_same_surface_remeshed(pop, tmp_path):
    assert pop.twin_of.tolist() == [-1, -1, -1, 0]
    assert pop.params[3] == pop.params[0]
    V0, _ = pop.meshes[0]
    V3, F3 = pop.meshes[3]
    assert len(V0) != len(V3) or not np.allclose(V0, V3)
    # the twin's unposed vertices lie on shape 0's surface
    X, _ = pop.unposed_mesh(3)
    np.testing.assert_allclose(pop.shapes[0]._surface(*pop.vertex_params[3].T), X, atol=1e-12)
    pop.save(tmp_path)
    back = PhantomPopulation.load(tmp_path)
    assert back.kind == "vessels" and back.twin_of.tolist() == [-1, -1, -1, 0]
    U = [[1.0, 2.0]]
    np.testing.assert_allclose(back.ideal_points(3, U), pop.ideal_points(3, U))


def test_bad_twins_and_tight_arches_are_refused():
    with pytest.raises(OptionError, match=re.escape("twins must be between 0 and n=2; got 3")):
        make_population("vessels", 2, twins=3, n_vertices=300)
    with pytest.raises(OptionError, match="too tight"):
        RoundVessel(arch_radius=10.0, radius=12.0)
