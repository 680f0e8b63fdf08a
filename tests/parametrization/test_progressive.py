"""Tests of the progressive nonlinear cylindrical parametrization (paper §3.1, ref. [14])."""

import numpy as np
import pytest

from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.errors import NotATubeError, OptionError, ParametrizationError
from igl_tubecorr.parametrization.progressive import (
    _chord_vertices,
    _loop_arclength,
    _Optimizer,
    _periodic_embedding,
    progressive_parametrization,
    tube_loops,
)

TWO_PI = 2 * np.pi


# ----------------------------------------------------------------------------- meshes
def tube(n_around=32, n_along=40, length=6.0, radius=None, bend=0.0, noise=0.0, seed=0):
    """A tube along z (outward faces) with radius profile ``radius(z)``.

    ``noise`` jitters the grid parameters by that fraction of a cell (irregular
    triangles, many obtuse), ``bend`` bends the axis through that angle (radians).
    """
    U, F = cylinder_template(n_around=n_around, n_along=n_along)
    rng = np.random.default_rng(seed)
    a = U[:, 0].copy()
    t = U[:, 1] / TWO_PI
    if noise:
        a += rng.uniform(-noise, noise, len(a)) * TWO_PI / n_around
        inner = (t > 0) & (t < 1)
        t = t + inner * rng.uniform(-noise, noise, len(t)) / (n_along - 1)
    z = t * length
    r = np.ones_like(z) if radius is None else radius(z)
    x, y = r * np.cos(a), r * np.sin(a)
    if bend:
        R = length / bend
        th = z / R
        V = np.column_stack([R - (R - x) * np.cos(th), y, (R - x) * np.sin(th)])
    else:
        V = np.column_stack([x, y, z])
    return V, F


def bulge_tube(**kw):
    """Radius 1 with a Gaussian bulge to radius 3: a bulge 3x the tube's diameter."""
    return tube(radius=lambda z: 1.0 + 2.0 * np.exp(-(((z - 3.0) / 0.8) ** 2)), **kw)


# ----------------------------------------------------------------------------- measures
def unrolled(F, u):
    Fu = u[F].copy()
    d = Fu[:, 1:, 0] - Fu[:, :1, 0]
    Fu[:, 1:, 0] -= TWO_PI * np.round(d / TWO_PI)
    return Fu


def signed_areas(F, u):
    Fu = unrolled(F, u)
    a, b = Fu[:, 1] - Fu[:, 0], Fu[:, 2] - Fu[:, 0]
    return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


def area_spread(V, F, u):
    """Std of log(parameter area share / surface area share) over faces."""
    A2 = signed_areas(F, u)
    A3 = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    return float(np.std(np.log((A2 / A2.sum()) / (A3 / A3.sum()))))


def angle_distortion(V, F, u):
    """Mean quasi-conformal ratio s1/s2 of the per-face 3D -> 2D Jacobians."""
    X = V[F]
    e1, e2 = X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]
    l1 = np.linalg.norm(e1, axis=1)
    ex = e1 / l1[:, None]
    ey = np.cross(np.cross(e1, e2), e1)
    ey /= np.linalg.norm(ey, axis=1)[:, None]
    P = np.stack([np.column_stack([l1, 0 * l1]),
                  np.column_stack([(e2 * ex).sum(1), (e2 * ey).sum(1)])], axis=2)
    Fu = unrolled(F, u)
    Q = np.stack([Fu[:, 1] - Fu[:, 0], Fu[:, 2] - Fu[:, 0]], axis=2)
    s = np.linalg.svd(Q @ np.linalg.inv(P), compute_uv=False)
    return float(np.mean(s[:, 0] / s[:, 1]))


def cotan_harmonic_map(V, F, height=TWO_PI):
    """A plain cotangent harmonic map (periodic, boundary at arc length)."""
    start, end = tube_loops(V, F)
    arc = _loop_arclength(V, start, end, len(V))
    u, _ = _periodic_embedding(V, F, start, end, arc, height, weights="cotan")
    u[:, 0] = np.mod(u[:, 0], TWO_PI)
    return u


def harmonic_map(V, F, height=TWO_PI):
    """The project's harmonic map (``parametrize(method="harmonic")``), else the plain one."""
    try:
        from igl_tubecorr.parametrization import parametrize

        return parametrize(V, F, method="harmonic", height=height).u
    except ImportError:
        return cotan_harmonic_map(V, F, height)


def assert_valid(V, F, u, height=TWO_PI):
    assert u.shape == (len(V), 2) and u.dtype == np.float64
    assert np.all(np.isfinite(u))
    assert np.all((u[:, 0] >= 0) & (u[:, 0] < TWO_PI))
    assert np.all((u[:, 1] >= 0) & (u[:, 1] <= height))
    start, end = tube_loops(V, F)
    assert np.all(u[start, 1] == 0.0) and np.all(u[end, 1] == height)
    A = signed_areas(F, u)
    assert np.count_nonzero(A <= 0) == 0, "flipped faces"
    # the faces tile the cylinder exactly once
    np.testing.assert_allclose(A.sum(), TWO_PI * height, rtol=1e-9)


# ----------------------------------------------------------------------------- tests
def test_bulge_no_flips_and_much_lower_area_distortion_than_harmonic():
    """Bulge of 3x the diameter, 1280 vertices: the std of the log area ratio is
    0.777 for the harmonic map (``parametrize(method="harmonic")``; the plain
    cotangent map gives the same) and 0.273 for the progressive map at the
    default area_weight=0.7: ratio 0.35 (mean quasi-conformal ratio 1.61
    against 1.10), measured when this test was written."""
    V, F = bulge_tube(n_around=32, n_along=40)
    u = progressive_parametrization(V, F)
    assert_valid(V, F, u)
    Fu = unrolled(F, u)
    assert np.any(Fu[:, :, 0] >= TWO_PI) or np.any(Fu[:, :, 0] < 0)  # the seam is crossed
    uh = harmonic_map(V, F)
    sp, sh = area_spread(V, F, u), area_spread(V, F, uh)
    assert sp < 0.5 * sh, (sp, sh)


def test_noisy_irregular_tube_no_flips():
    V, F = tube(n_around=30, n_along=40, noise=0.45, seed=3,
                radius=lambda z: 1.0 + 0.3 * np.sin(2.0 * z))
    u = progressive_parametrization(V, F, base_vertices=60)
    assert_valid(V, F, u)


def test_bent_bulging_tube_no_flips_custom_height():
    V, F = bulge_tube(n_around=28, n_along=40, bend=2.5)
    u = progressive_parametrization(V, F, height=3.0, area_weight=0.9)
    assert_valid(V, F, u, height=3.0)


@pytest.mark.parametrize("kind", ["disks", "beams", "cylinders"])
def test_phantoms_are_bijective(kind):
    from igl_tubecorr.phantoms import make_population

    V, F = make_population(kind, n=1, n_vertices=800, seed=4).meshes[0]
    u = progressive_parametrization(V, F)
    assert_valid(V, F, u)


def test_result_does_not_depend_on_the_base_mesh_size():
    """The multilevel optimization converges to the energy's minimizer, not to an
    artefact of the simplification: base meshes of 40 and 200 vertices give the
    same map (differences ~1e-9 when this test was written)."""
    V, F = bulge_tube(n_around=24, n_along=30, noise=0.3, seed=5)
    u1 = progressive_parametrization(V, F, base_vertices=40)
    u2 = progressive_parametrization(V, F, base_vertices=200)
    d0 = np.abs(np.mod(u2[:, 0] - u1[:, 0] + np.pi, TWO_PI) - np.pi)
    assert d0.max() < 1e-6 and np.abs(u2[:, 1] - u1[:, 1]).max() < 1e-6


def test_invariant_under_rigid_motion_and_scaling():
    V, F = tube(n_around=24, n_along=30, noise=0.3, seed=1,
                radius=lambda z: 1.0 + 0.8 * np.exp(-((z - 2.0) ** 2)))
    u = progressive_parametrization(V, F)
    rng = np.random.default_rng(7)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(Q) < 0:
        Q[:, 0] *= -1
    V2 = 3.7 * V @ Q.T + np.array([10.0, -4.0, 2.5])
    u2 = progressive_parametrization(V2, F)
    d0 = np.abs(np.mod(u2[:, 0] - u[:, 0] + np.pi, TWO_PI) - np.pi)
    assert d0.max() < 1e-6 and np.abs(u2[:, 1] - u[:, 1]).max() < 1e-6


def test_area_weight_trades_angle_against_area_distortion():
    V, F = bulge_tube(n_around=24, n_along=30)
    lo = progressive_parametrization(V, F, area_weight=0.1)
    hi = progressive_parametrization(V, F, area_weight=0.9)
    assert area_spread(V, F, hi) < 0.7 * area_spread(V, F, lo)
    assert angle_distortion(V, F, hi) > 1.1 * angle_distortion(V, F, lo)


def test_exact_cylinder_is_nearly_affine():
    V, F = tube(n_around=24, n_along=25, length=4.0)
    u = progressive_parametrization(V, F, base_vertices=40)
    assert_valid(V, F, u)
    # u1 follows z, u0 follows the angle up to a rotation (the discrete optimum
    # differs from the affine map only by a boundary layer of ~1e-3)
    np.testing.assert_allclose(u[:, 1], V[:, 2] / 4.0 * TWO_PI, atol=0.01)
    ang = np.arctan2(V[:, 1], V[:, 0])
    d = np.mod(u[:, 0] - ang, TWO_PI)
    d = np.mod(d - d[0] + np.pi, TWO_PI) - np.pi
    assert np.abs(d).max() < 0.01
    assert area_spread(V, F, u) < 0.005


def test_base_map_is_flip_free_with_mean_value_weights():
    V, F = bulge_tube(n_around=20, n_along=20, noise=0.3)
    start, end = tube_loops(V, F)
    arc = _loop_arclength(V, start, end, len(V))
    u, k = _periodic_embedding(V, F, start, end, arc, TWO_PI, weights="mean_value")
    P = u[F].copy()
    P[:, :, 0] += TWO_PI * k
    a, b = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    assert np.all(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] > 0)


def test_ear_faces_at_both_ends_free_their_chord_endpoints():
    """An "ear" face (three corners on one loop) at each end, as in real colon meshes:
    the ends of the ear's inner edge may leave the line, everything else stays on it."""
    n_around, n_along = 16, 12
    V, F = tube(n_around=n_around, n_along=n_along, length=4.0)
    a, b = 3 * n_along, 4 * n_along  # consecutive start-loop vertices
    c, d = 8 * n_along + n_along - 1, 7 * n_along + n_along - 1  # end loop, face order c -> d
    e1 = 0.5 * (V[a] + V[b]) - [0, 0, 0.15]
    e2 = 0.5 * (V[c] + V[d]) + [0, 0, 0.15]
    n = len(V)
    V = np.vstack([V, e1, e2])
    F = np.vstack([F, [[b, a, n], [d, c, n + 1]]])
    u = progressive_parametrization(V, F, base_vertices=50)
    A = signed_areas(F, u)
    assert np.all(A > 0)
    # the lifted chord ends leave two small notches of the strip uncovered
    assert 0.99 * TWO_PI**2 < A.sum() < TWO_PI**2
    # each chord has an end off the line (the energy may keep the other on it)
    assert np.all(u[[a, b], 1] >= 0) and 1e-3 < u[[a, b], 1].max() < 0.5
    assert np.all(u[[c, d], 1] <= TWO_PI) and 1e-3 < TWO_PI - u[[c, d], 1].min() < 0.5
    start, end = tube_loops(V, F)
    on_line = np.setdiff1d(start, [a, b])
    assert np.all(u[on_line, 1] == 0.0) and u[n, 1] == 0.0 and u[n + 1, 1] == TWO_PI
    assert np.all(u[np.setdiff1d(end, [c, d]), 1] == TWO_PI)


def test_a_flipped_face_is_caught_by_the_final_check():
    opt = _optimizer_for_star()
    f = 7
    a, b = opt.F[f, 1], opt.F[f, 2]
    opt.F[f, 1], opt.F[f, 2] = b, a  # reverse one face
    kk = opt.k[f].copy()
    opt.k[f, 1], opt.k[f, 2] = kk[2], kk[1]
    with pytest.raises(ParametrizationError, match="1 flipped faces"):
        opt.finish(0)


def test_options_and_topology_errors():
    V, F = tube(n_around=12, n_along=8)
    with pytest.raises(OptionError, match="area_weight"):
        progressive_parametrization(V, F, area_weight=1.0)
    with pytest.raises(OptionError, match="height"):
        progressive_parametrization(V, F, height=-1.0)
    lid = np.zeros(len(V), dtype=bool)
    for loop in tube_loops(V, F):
        lid[loop] = True
    inner = int(np.flatnonzero(~lid[F].any(axis=1))[0])
    with pytest.raises(NotATubeError, match="3 boundary loops"):
        progressive_parametrization(V, np.delete(F, inner, axis=0))
    # a loop with fewer than 3 vertices off its chords cannot be put on a line
    loop_id = np.full(8, -1)
    loop_id[[0, 1, 2, 3]] = 0
    loop_id[[4, 5, 6, 7]] = 1
    F_ears = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 6], [4, 5, 6], [4, 6, 7]])
    with pytest.raises(ParametrizationError, match="loop 0 has 1 vertices not on a chord"):
        _chord_vertices(F_ears, loop_id)


# ----------------------------------------------------------------------------- derivatives
def _optimizer_for_star(w=0.6, seed=0):
    """An optimizer on a noisy bulge tube mapped by the Tutte embedding (all faces positive)."""
    V, F = bulge_tube(n_around=10, n_along=8, noise=0.3, seed=seed)
    start, end = tube_loops(V, F)
    loop_id = np.full(len(V), -1)
    loop_id[start], loop_id[end] = 0, 1
    opt = _Optimizer(V, F, np.ones(len(F), dtype=bool), loop_id, TWO_PI, w)
    opt.base_map(_loop_arclength(V, start, end, len(V)))
    opt._update_area_scale()
    return opt


def test_vertex_energy_gradient_and_hessian_match_finite_differences():
    opt = _optimizer_for_star()
    v = int(np.flatnonzero(~opt.bnd)[5])
    mask = np.zeros(len(opt.u), dtype=bool)
    mask[v] = True
    inc = opt._incidences(mask)

    def parts(p):
        P = np.tile(p, (len(inc["f"]), 1))
        E, _, _, gE, Hxx, Hxy, Hyy = opt._energy_terms(inc, P)
        return E.sum(), gE.sum(axis=0), np.array([[Hxx.sum(), Hxy.sum()], [Hxy.sum(), Hyy.sum()]])

    p0 = opt.u[v].copy()
    E0, g0, H0 = parts(p0)
    h = 1e-6
    gfd = np.array([(parts(p0 + h * e)[0] - parts(p0 - h * e)[0]) / (2 * h) for e in np.eye(2)])
    Hfd = np.array([(parts(p0 + h * e)[1] - parts(p0 - h * e)[1]) / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(g0, gfd, rtol=1e-5, atol=1e-7 * abs(E0))
    np.testing.assert_allclose(H0, Hfd, rtol=1e-5, atol=1e-7 * abs(E0))
    # Taylor: the second-order model's error falls as O(t^3) (at least O(t^2))
    d = np.array([0.3, -0.7]) * 1e-2
    errs = [abs(parts(p0 + t * d)[0] - (E0 + t * g0 @ d + 0.5 * t * t * d @ H0 @ d))
            for t in (1.0, 0.5, 0.25)]
    assert errs[1] < errs[0] / 6 and errs[2] < errs[1] / 6


def test_face_energy_gradient_matches_finite_differences_and_projection_is_psd():
    opt = _optimizer_for_star(w=0.4, seed=2)
    faces = np.arange(len(opt.F))[:20]
    P = opt.u[opt.F[faces]].copy()
    P[:, :, 0] += TWO_PI * opt.k[faces]
    E, A2, g, H, gA = opt.face_terms(faces, P)
    h = 1e-6
    gfd = np.zeros_like(g)
    for i in range(6):
        dP = np.zeros((len(faces), 6))
        dP[:, i] = h
        Ep, _ = opt.face_terms(faces, P + dP.reshape(-1, 3, 2), want_hess=False)
        Em, _ = opt.face_terms(faces, P - dP.reshape(-1, 3, 2), want_hess=False)
        gfd[:, i] = (Ep - Em) / (2 * h)
    np.testing.assert_allclose(g, gfd, rtol=1e-5, atol=1e-8 * np.abs(E).max())
    np.testing.assert_allclose(gA, np.stack([
        [0.5 * (P[f, 1, 1] - P[f, 2, 1]), 0.5 * (P[f, 2, 0] - P[f, 1, 0]),
         0.5 * (P[f, 2, 1] - P[f, 0, 1]), 0.5 * (P[f, 0, 0] - P[f, 2, 0]),
         0.5 * (P[f, 0, 1] - P[f, 1, 1]), 0.5 * (P[f, 1, 0] - P[f, 0, 0])]
        for f in range(len(faces))]), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(H) > -1e-9 * np.abs(H).max())
    # the projected Hessian agrees with the true one along directions where that is convex:
    # the isotropic scaling about the centroid leaves E unchanged to second order only for w=0,
    # so check instead that H is symmetric and translation in u0 is (near) its null space
    t = np.tile([1.0, 0.0], 3)
    assert np.abs(np.einsum("fij,j->fi", H, t)).max() < 1e-6 * np.abs(H).max()


# ----------------------------------------------------------------------------- real meshes
def test_real_spinal_cord_punctured_is_bijective_and_less_area_distorted(shared_data):
    """T2 spinal cord (2,076 vertices after puncturing): log-area std 0.027 against 0.096
    for the harmonic map, measured when this test was written."""
    from igl_tubecorr.mesh import load_mesh

    V, F = load_mesh(shared_data / "sct-spinalcord" / "t2_cord.ply", puncture=True)
    u = progressive_parametrization(V, F)
    assert_valid(V, F, u)
    assert area_spread(V, F, u) < 0.6 * area_spread(V, F, harmonic_map(V, F))


REAL_TUBES = [
    ("EdinGCA_3D_00020/large-intestine-DSJ-SF-.vtk", {}),  # 9.4k vertices, three ear faces
    ("EdinGCA_3D_00060/large-intestine-DSJ-SF-.vtk", {}),  # 18k
    ("EdinGCA_3D_00060/large-intestine-SF+-HF-.vtk", {}),
    ("EdinGCA_3D_00060/large-intestine-HF+-ICVc.vtk", {}),
    ("HuBMAPVHM_3D_00070/large-intestine-Descending.vtk", {"largest_component": True}),
    ("HuBMAPVHF_3D_00080/large-intestine-Transverse.vtk", {"largest_component": True}),
    ("EdinGCA_3D_00090/large_intestine_DSJ-SF-.vtk", {"puncture": True}),
]


@pytest.mark.slow
@pytest.mark.parametrize("name, opts", REAL_TUBES)
def test_real_colons_are_bijective_and_less_area_distorted(shared_data, name, opts):
    """Tube-ready colon segments (and a punctured closed one): log-area std 0.22-0.42
    against 0.50-3.3 for the harmonic map when this test was written."""
    from igl_tubecorr.mesh import load_mesh

    V, F = load_mesh(shared_data / "gca-colon" / name, **opts)
    u = progressive_parametrization(V, F)
    assert np.count_nonzero(signed_areas(F, u) <= 0) == 0
    assert np.all((u[:, 1] >= 0) & (u[:, 1] <= TWO_PI))
    assert area_spread(V, F, u) < 0.7 * area_spread(V, F, harmonic_map(V, F))
