"""Tests of the model quality measures (eqs. 37-40) and model fitting.

The synthetic population is built directly on the common triangulation, so
its correspondence is exact and its mode variances are known in closed form:
shape ``i`` is ``x0 + a_i d1 + c_i d2`` with orthogonal displacement fields
``d1`` (radial) and ``d2`` (axial stretch) and an orthogonal, zero-mean
coefficient design (``sum a_i c_i = 0``), so the sample covariance has exactly
the eigenvalues ``var(a) |d1|^2`` and ``var(c) |d2|^2``.
"""

import numpy as np
import pytest
from support.pipeline import random_rotation

from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.errors import TubecorrError
from igl_tubecorr.evaluation import (
    compactness,
    covariance_norm,
    evaluate_correspondence,
    fit_mesh_to_model,
    mode_counts,
    to_model_frame,
)
from igl_tubecorr.evaluation._geometry import (
    apply,
    generalized_procrustes,
    invert,
    kabsch,
    sample_surface_uniform,
    to_matrix,
)
from igl_tubecorr.model import ShapeModel

H = 2 * np.pi


def _fields(U):
    """Base shape (elliptic, bent: no symmetry) and two orthogonal displacement fields."""
    s = U[:, 1] / H
    x0 = np.column_stack([1.0 * np.cos(U[:, 0]) + 0.8 * s**2, 0.7 * np.sin(U[:, 0]), 3.0 * s])
    d1 = np.column_stack([np.cos(U[:, 0]), np.sin(U[:, 0]), np.zeros(len(U))])
    d2 = np.column_stack([np.zeros(len(U)), np.zeros(len(U)), s - 0.5])
    return x0, d1, d2


def known_population(n_around=24, n_along=9):
    """8 shapes with exactly known per-landmark mode variances."""
    U, F = cylinder_template(H, n_around=n_around, n_along=n_along)
    x0, d1, d2 = _fields(U)
    h1 = np.array([1, -1, 1, -1, 1, -1, 1, -1], dtype=float)
    h2 = np.array([1, 1, -1, -1, 1, 1, -1, -1], dtype=float)
    a, c = 0.15 * h1, 0.9 * h2
    X = x0[None] + a[:, None, None] * d1[None] + c[:, None, None] * d2[None]
    n_p = len(U)
    ns = len(a)
    known = np.sort([np.sum(a**2) / (ns - 1) * np.sum(d1**2) / n_p,
                     np.sum(c**2) / (ns - 1) * np.sum(d2**2) / n_p])[::-1]
    return X, F, known


def test_compactness_equals_known_variances():
    X, F, known = known_population()
    model = ShapeModel().fit(X)
    C, se = compactness(model.variances_, len(X), [1, 2])
    np.testing.assert_allclose(C, np.cumsum(known), rtol=1e-10)
    np.testing.assert_allclose(se, np.sqrt(2 / len(X)) * np.cumsum(known), rtol=1e-10)
    # only two modes carry variance: the 99 % count and the evaluated m
    assert mode_counts(model.variances_) == [1, 2]
    assert mode_counts(model.variances_, max_modes=1) == [1, 2]


@pytest.fixture(scope="module")
def known_metrics():
    X, F, known = known_population()
    meshes = [(x, F) for x in X]
    return evaluate_correspondence(X, F, meshes, n_samples=40, n_points=600, rng=1), known


def test_metrics_keys_and_shapes(known_metrics):
    r, _ = known_metrics
    assert r["m"] == [1, 2]
    for k in ("compactness", "reconstruction", "generalization", "specificity"):
        assert len(r[k]["value"]) == len(r[k]["se"]) == 2
        assert np.all(np.isfinite(r[k]["value"])) and np.all(np.asarray(r[k]["se"]) >= 0)
    assert np.asarray(r["per_shape"]["reconstruction"]).shape == (2, 8)
    assert np.asarray(r["per_shape"]["specificity"]).shape == (2, 40)
    assert r["modes_99"] == 2 and r["n_shapes"] == 8


def test_compactness_in_evaluation(known_metrics):
    r, known = known_metrics
    np.testing.assert_allclose(r["compactness"]["value"], np.cumsum(known), rtol=1e-10)


def test_reconstruction_all_modes_near_zero(known_metrics):
    r, _ = known_metrics
    size = 1.0  # the tubes have radius ~1
    R = r["reconstruction"]["value"]
    assert R[-1] < 1e-3 * size
    assert R[0] > 20 * R[-1]  # one mode cannot reconstruct the other factor


def test_generalization_falls_with_modes(known_metrics):
    r, _ = known_metrics
    G = r["generalization"]["value"]
    assert G[0] > G[1]
    # leaving one shape out of the orthogonal design keeps both directions spanned
    assert G[1] < 1e-3


def test_specificity_positive_and_small_for_exact_model(known_metrics):
    r, _ = known_metrics
    S = np.asarray(r["per_shape"]["specificity"])
    assert np.all(S >= 0)
    # samples move at most a few sd from the training shapes; distances stay below the
    # largest displacement of the population (0.9 axial, 0.15 radial)
    assert np.all(S < 0.9)


def test_distances_use_meshes_not_landmarks():
    """Coarser landmarks, exact meshes: R(all) is the chordal error of the model surface,
    which a landmark distance (zero) would not see."""
    X, F, _ = known_population(n_around=12, n_along=5)
    U_f, F_f = cylinder_template(H, n_around=96, n_along=33)
    x0, d1, d2 = _fields(U_f)
    h1 = np.array([1, -1, 1, -1, 1, -1, 1, -1], dtype=float)
    h2 = np.array([1, 1, -1, -1, 1, 1, -1, -1], dtype=float)
    meshes = [(x0 + 0.15 * a * d1 + 0.9 * c * d2, F_f) for a, c in zip(h1, h2, strict=True)]
    r = evaluate_correspondence(X, F, meshes, measures=("reconstruction",), n_points=800)
    R_all = r["reconstruction"]["value"][-1]
    # a 12-gon of radius ~1 is off the ellipse by up to ~0.03: clearly nonzero, still small
    assert 1e-3 < R_all < 0.05


def test_rigid_motion_of_inputs_leaves_measures_unchanged(known_metrics):
    r0, _ = known_metrics
    X, F, _ = known_population()
    rng = np.random.default_rng(3)
    poses = np.stack([to_matrix(random_rotation(rng), rng.normal(0, 5, 3)) for _ in X])
    posed = [(apply(P, x), F) for P, x in zip(poses, X, strict=True)]
    back = to_model_frame(posed, poses)
    r = evaluate_correspondence(X, F, back, n_samples=40, n_points=600, rng=1)
    for k in ("reconstruction", "generalization", "specificity"):
        # atol: at all modes the fits reach a residual of ~1e-4 where the iterations stop
        # at a point set by round-off (the posed-and-back meshes differ by ~1e-15)
        np.testing.assert_allclose(r[k]["value"], r0[k]["value"], rtol=2e-3, atol=1e-5)


def test_fit_recovers_known_coefficients_and_pose():
    X, F, _ = known_population()
    model = ShapeModel().fit(X)
    sd = np.sqrt(model.eigenvalues_[:2])
    z_true = np.array([1.3, -0.7])
    shape = model.reconstruct(z_true * sd)
    rng = np.random.default_rng(7)
    pose_true = to_matrix(random_rotation(rng), np.array([10.0, -4.0, 2.0]))
    V = apply(pose_true, shape)
    b, pose, fitted, err = fit_mesh_to_model(model, F, V, F, n_modes=2, n_points=1500)
    np.testing.assert_allclose(b / sd, z_true, atol=2e-3)
    np.testing.assert_allclose(pose, pose_true, atol=1e-3)
    np.testing.assert_allclose(fitted, V, atol=1e-3)
    assert err < 1e-4


def test_fit_bound_limits_coefficients():
    X, F, _ = known_population()
    model = ShapeModel().fit(X)
    sd = np.sqrt(model.eigenvalues_[:2])
    shape = model.reconstruct(np.array([3.5, 0.0]) * sd)
    b, _, _, err_b = fit_mesh_to_model(model, F, shape, F, n_modes=2, bound=3.0,
                                       pose=np.eye(4))
    assert np.all(np.abs(b / sd) <= 3.0 + 1e-9)
    _, _, _, err_free = fit_mesh_to_model(model, F, shape, F, n_modes=2, pose=np.eye(4))
    assert err_free < err_b


def test_fit_rejects_bad_input():
    X, F, _ = known_population()
    model = ShapeModel().fit(X)
    with pytest.raises(TubecorrError, match="n_modes must be in"):
        fit_mesh_to_model(model, F, X[0], F, n_modes=99)
    with pytest.raises(TubecorrError, match="face indices"):
        fit_mesh_to_model(model, F, X[0][:10], F)


def test_evaluate_rejects_mismatched_meshes():
    X, F, _ = known_population()
    with pytest.raises(TubecorrError, match="got 3 meshes for 8"):
        evaluate_correspondence(X, F, [(x, F) for x in X[:3]])


def test_kabsch_recovers_rotation_and_no_reflection():
    rng = np.random.default_rng(0)
    S = rng.standard_normal((50, 3))
    R0 = random_rotation(rng)
    t0 = rng.standard_normal(3)
    R, t = kabsch(S, S @ R0.T + t0)
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(t, t0, atol=1e-12)
    # a mirrored target still gives a proper rotation
    R, _ = kabsch(S, S * np.array([1, 1, -1]))
    assert np.linalg.det(R) > 0


def test_generalized_procrustes_removes_poses():
    X, _, _ = known_population()
    rng = np.random.default_rng(5)
    T = [to_matrix(random_rotation(rng), rng.normal(0, 3, 3)) for _ in X]
    posed = np.stack([apply(P, x) for P, x in zip(T, X, strict=True)])
    aligned, M = generalized_procrustes(posed, reference=X.mean(axis=0))
    # invariant to the input poses: the same as aligning the unposed shapes
    aligned0, _ = generalized_procrustes(X, reference=X.mean(axis=0))
    np.testing.assert_allclose(aligned, aligned0, atol=1e-8)
    # Procrustes can only lower the total variance, and M maps posed -> aligned
    assert ShapeModel().fit(aligned).variances_.sum() <= ShapeModel().fit(X).variances_.sum()
    np.testing.assert_allclose(apply(M[2], posed[2]), aligned[2], atol=1e-10)
    np.testing.assert_allclose(apply(invert(M[2]), aligned[2]), posed[2], atol=1e-10)


def test_uniform_sampling_is_area_uniform():
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [3, 0, 0], [3, 1, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])  # areas 0.5, 0.5, 1, 1
    P = sample_surface_uniform(V, F, 20000, 0)
    frac_right = np.mean(P[:, 0] > 1)
    assert abs(frac_right - 2 / 3) < 0.015
    assert np.all((P[:, 1] >= 0) & (P[:, 1] <= 1))


def test_covariance_norm_matches_sample_covariance():
    X, _, _ = known_population()
    model = ShapeModel().fit(X)
    total = covariance_norm(model.modes_, model.eigenvalues_)
    Xc = X - X.mean(axis=0)
    cov = np.einsum("ska,skb->kab", Xc, Xc) / (len(X) - 1)
    np.testing.assert_allclose(total, np.linalg.norm(cov, axis=(1, 2)), rtol=1e-8, atol=1e-12)


def test_modes_beyond_the_rank_are_harmless():
    """m larger than the population's rank (modes with ~zero variance) neither fails nor
    changes the fit."""
    from igl_tubecorr.evaluation.measures import _prepare, reconstruction

    X, F, _ = known_population()
    X, F, targets = _prepare(X, F, [(x, F) for x in X[:3]] + [(x, F) for x in X[3:]], 400, 0)
    E = reconstruction(X, F, targets[:2] + targets[2:], [2, 5, 7]).mean(axis=1)
    assert np.all(np.isfinite(E)) and np.all(E < 1e-3)


def test_single_threaded_blas_limits_and_restores_the_pool():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from igl_tubecorr.evaluation._geometry import single_threaded_blas

    def blas_threads():
        return [p["num_threads"] for p in threadpoolctl.threadpool_info()
                if p["user_api"] == "blas"]

    np.ones((4, 4)) @ np.ones((4, 4))  # load BLAS
    before = blas_threads()
    inside = single_threaded_blas(blas_threads)()
    assert inside and all(n == 1 for n in inside)
    assert blas_threads() == before
