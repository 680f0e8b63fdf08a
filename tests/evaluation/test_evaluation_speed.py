"""Tests of what makes the evaluation fast without changing its results: the fits'
shared setup and warm start over m, and the coarse copy the pictures are drawn with."""

import numpy as np

from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.evaluation._geometry import MeshTarget, to_matrix
from igl_tubecorr.evaluation.fitting import _fit, _FitSetup
from igl_tubecorr.evaluation.plots import DrawingMesh
from igl_tubecorr.model import ShapeModel

H = 2 * np.pi


def _tube(U, a=0.0, c=0.0):
    """An elliptic, bent tube on the template ``U``, widened by ``a``, stretched by ``c``."""
    s = U[:, 1] / H
    return np.column_stack([(1.0 + a) * np.cos(U[:, 0]) + 0.8 * s**2,
                            (0.7 + a) * np.sin(U[:, 0]), (3.0 + c) * s])


def _population():
    U, F = cylinder_template(H, n_around=24, n_along=9)
    rng = np.random.default_rng(4)
    X = np.stack([_tube(U, a, c) for a, c in rng.normal(0, [0.1, 0.4], (7, 2))])
    return U, F, X


def _surface_distance(P, V, F):
    return np.sqrt(MeshTarget(V, F, n_points=10).closest(P)[0])


def test_fit_started_at_previous_state_equals_fit_started_fresh():
    """A fit over m + 1 modes warm-started from the fit over m with its final state
    (``start``) and a shared setup gives bitwise the result of the same fit that
    evaluates its starting surface itself and builds its own setup."""
    U, F, X = _population()
    model = ShapeModel().fit(X[1:])
    target = MeshTarget(_tube(U, 0.05, -0.3), F, n_points=600, rng=0)
    sd = np.sqrt(model.eigenvalues_)
    setup = _FitSetup(F, len(U), target)
    b1, pose1, _, err1, state = _fit(model.mean_, model.modes_[:1], sd[:1], F, target,
                                     setup=setup, with_state=True)
    assert err1 > 0
    fresh = _fit(model.mean_, model.modes_[:2], sd[:2], F, target, pose=pose1, b=b1)
    reused = _fit(model.mean_, model.modes_[:2], sd[:2], F, target, pose=pose1, b=b1,
                  setup=setup, start=state)
    np.testing.assert_array_equal(fresh[0], reused[0])
    np.testing.assert_array_equal(fresh[1], reused[1])
    assert fresh[3] == reused[3]
    # and the second mode helps: the error goes down
    assert fresh[3] < err1


def test_fit_setup_of_another_target_is_not_used():
    """A setup built for another target is rebuilt, not silently reused."""
    U, F, X = _population()
    model = ShapeModel().fit(X)
    t1 = MeshTarget(_tube(U, 0.05), F, n_points=400, rng=0)
    t2 = MeshTarget(_tube(U, -0.05, 0.5), F, n_points=400, rng=1)
    sd = np.sqrt(model.eigenvalues_[:2])
    own = _fit(model.mean_, model.modes_[:2], sd, F, t2)
    other = _fit(model.mean_, model.modes_[:2], sd, F, t2, setup=_FitSetup(F, len(U), t1))
    assert own[3] == other[3]


def test_drawing_mesh_is_coarse_and_on_the_surface():
    U, F = cylinder_template(H, n_around=96, n_along=49)
    X = _tube(U)
    dm = DrawingMesh(X, F, max_faces=1500)
    assert len(dm.faces) <= 1500
    assert len(dm.birth) == len(dm.faces)
    assert dm.birth.min() >= 0 and dm.birth.max() < len(F)
    W = dm.points(X)
    assert dm.faces.max() < len(W)
    # the coarse vertices sit on the surface they were made from
    assert _surface_distance(W, X, F).max() < 1e-9
    # and cover it: every vertex of the fine surface is near a coarse vertex
    d = np.linalg.norm(X[:, None] - W[None], axis=2).min(axis=1)
    assert d.max() < 0.25


def test_drawing_mesh_follows_every_shape_on_the_triangulation():
    """The coarse vertices of another shape are at the same surface coordinates: a rigid
    motion moves them rigidly, a linear field is interpolated exactly."""
    U, F = cylinder_template(H, n_around=64, n_along=33)
    X = _tube(U)
    dm = DrawingMesh(X, F, max_faces=800)
    M = to_matrix(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
                  np.array([1.0, 2.0, 3.0]))
    Y = X @ M[:3, :3].T + M[:3, 3]
    np.testing.assert_allclose(dm.points(Y), dm.points(X) @ M[:3, :3].T + M[:3, 3], atol=1e-12)
    Z = _tube(U, 0.2, 1.0)  # another shape: its coarse vertices lie on its own surface
    assert _surface_distance(dm.points(Z), Z, F).max() < 1e-9
    f = X @ np.array([0.3, -1.0, 2.0])
    np.testing.assert_allclose(dm.vertex_values(f), dm.points(X) @ np.array([0.3, -1.0, 2.0]),
                               atol=1e-12)
    per_face = np.arange(len(F))
    np.testing.assert_array_equal(dm.face_values(per_face), dm.birth)


def test_drawing_mesh_keeps_a_small_triangulation():
    U, F = cylinder_template(H, n_around=12, n_along=5)
    X = _tube(U)
    dm = DrawingMesh(X, F, max_faces=1000)
    np.testing.assert_array_equal(dm.faces, F)
    np.testing.assert_array_equal(dm.points(X), X)
