"""Harmonic cylindrical parametrization and its conventions (issue 3 §1, §3, §6)."""

import numpy as np
import pytest
from scipy.spatial import Delaunay

from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.errors import OptionError, ParametrizationError
from igl_tubecorr.parametrization import (
    CylinderParametrization,
    face_u,
    flipped_faces,
    parametrize,
    signed_areas,
)

TWO_PI = 2 * np.pi


# -- test tubes -----------------------------------------------------------------------------


def periodic_strip(n_inner=1500, n_bnd=50, *, height=TWO_PI, seed=0, aspect=1.0):
    """An irregular triangulation of the strip: periodic Delaunay of random points.

    ``aspect`` stretches u1 before the Delaunay step, so on the unit cylinder
    the faces are far from Delaunay (obtuse, many negative cotangent weights).
    Faces are counter-clockwise in ``(u0, u1)``: outward on ``(cos, sin, u1)``.
    """
    rng = np.random.default_rng(seed)
    P = np.column_stack([rng.uniform(0, TWO_PI, n_inner),
                         rng.uniform(0.02 * height, 0.98 * height, n_inner)])
    b0 = np.column_stack([np.sort(rng.uniform(0, TWO_PI, n_bnd)), np.zeros(n_bnd)])
    b1 = np.column_stack([np.sort(rng.uniform(0, TWO_PI, n_bnd + 7)), np.full(n_bnd + 7, height)])
    U = np.concatenate([b0, b1, P])
    n = len(U)
    S = np.array([1.0, aspect])
    X = np.concatenate([U - [TWO_PI, 0], U, U + [TWO_PI, 0]]) * S
    T = Delaunay(X).simplices
    c = X[T].mean(axis=1)[:, 0]
    F = (T[(c >= 0) & (c < TWO_PI)] % n).astype(np.int64)
    a = signed_areas(face_u(F, U))
    F[a < 0] = F[a < 0][:, ::-1]
    F = F[np.abs(a) > 1e-12]
    return U, F


def on_cylinder(U, radius=1.0):
    return np.column_stack([radius * np.cos(U[:, 0]), radius * np.sin(U[:, 0]), U[:, 1]])


def bent_tube(U, *, bend_radius=3.0, arc=2.0, wobble=0.0, height=TWO_PI):
    """Tube around a circular arc; ``wobble`` modulates the radius along it.

    Oriented so that faces counter-clockwise in ``U`` face outward.
    """
    t = U[:, 1] / height * arc
    r = 1.0 + wobble * np.sin(3 * U[:, 1])
    w = bend_radius + r * np.cos(U[:, 0])
    return np.column_stack([w * np.cos(t), w * np.sin(t), -r * np.sin(U[:, 0])])


def noisy(V, scale, seed):
    return V + np.random.default_rng(seed).normal(0, scale, V.shape)


def regular_cylinder(n_around=32, n_along=9):
    U, F = cylinder_template(TWO_PI, n_around=n_around, n_along=n_along)
    return on_cylinder(U), F, U


def random_rigid(seed, scale=1.0):
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(Q) < 0:
        Q[:, 0] *= -1
    return lambda V: scale * V @ Q.T + rng.normal(size=3) * 10


def angle_diff(a, b):
    return np.mod(a - b + np.pi, TWO_PI) - np.pi


def affine_residual(y, angle, z):
    A = np.column_stack([angle, z, np.ones_like(z)])
    coef = np.linalg.lstsq(A, y, rcond=None)[0]
    return np.abs(A @ coef - y).max(), coef


# -- the exact cylinder ---------------------------------------------------------------------


def test_regular_cylinder_is_mapped_exactly():
    V, F, U = regular_cylinder()
    p = parametrize(V, F, height=TWO_PI)
    assert isinstance(p, CylinderParametrization) and p.method == "harmonic"
    assert p.u.shape == (len(V), 2) and p.u.dtype == np.float64
    # equal loops: the tie rule gives u1 = 0 to the loop holding vertex 0 (z = 0)
    assert 0 in p.start_loop
    np.testing.assert_allclose(p.u[:, 1], U[:, 1], atol=1e-10)
    # u0 = angle (right-handed about the outward normal), origin at a loop vertex
    d = angle_diff(p.u[:, 0], U[:, 0])
    assert np.abs(angle_diff(d, d[0])).max() < 1e-10
    assert not p.flipped().any()


def test_height_scales_u1():
    V, F, U = regular_cylinder()
    p = parametrize(V, F, height=3.0)
    np.testing.assert_allclose(p.u[:, 1], 3.0 * U[:, 1] / TWO_PI, atol=1e-10)
    assert p.height == 3.0


def _affine_errors(n):
    """RMS and max deviation of (u1, u0) from affine functions of (z, angle)."""
    U, F = periodic_strip(n, int(1.3 * np.sqrt(n)), seed=1)
    V = on_cylinder(U)
    p = parametrize(V, F)
    assert not p.flipped().any()
    angle, z = U[:, 0], U[:, 1]
    r1, c1 = affine_residual(p.u[:, 1], angle * 0, z)
    assert abs(abs(c1[1]) - 1.0) < 1e-2
    sign = 1.0 if z[p.start_loop].mean() < 1 else -1.0  # u0 runs backwards from the top
    d = angle_diff(p.u[:, 0], sign * angle)
    d = angle_diff(d, d[0])
    r0, _ = affine_residual(d, angle * 0, z)
    A = np.column_stack([z, np.ones_like(z)])
    e = np.concatenate([p.u[:, 1] - A @ np.linalg.lstsq(A, p.u[:, 1], rcond=None)[0],
                        d - A @ np.linalg.lstsq(A, d, rcond=None)[0]])
    return np.sqrt((e**2).mean()), max(r0, r1)


def test_irregular_cylinder_is_affine_in_angle_and_z():
    """On irregular meshes of the exact cylinder u converges to an affine map of (angle, z).

    The discrete map is not exactly affine (flat faces are chords of the cylinder,
    so z is not exactly discrete-harmonic). Measured: RMS 1.8e-3, max 2.7e-2 at
    1,600 vertices; RMS 4.8e-5, max 3.7e-4 at 6,200 (1e-13 on the regular mesh).
    """
    rms_coarse, _ = _affine_errors(1500)
    rms_fine, max_fine = _affine_errors(6000)
    assert rms_fine < 2e-4 and max_fine < 2e-3
    assert rms_coarse > 4 * rms_fine  # at least second order in the edge length


# -- bijectivity ----------------------------------------------------------------------------


@pytest.mark.parametrize("aspect", [0.1, 1.0, 10.0])
@pytest.mark.parametrize("wobble", [0.0, 0.5])
def test_noisy_obtuse_bent_tubes_are_mapped_one_to_one(aspect, wobble):
    U, F = periodic_strip(1500, 40, seed=2, aspect=aspect)
    V = noisy(bent_tube(U, wobble=wobble), 0.03, seed=3)
    p = parametrize(V, F)
    assert not flipped_faces(F, p.u).any()
    assert p.u[:, 0].min() >= 0 and p.u[:, 0].max() < TWO_PI
    assert p.u[:, 1].min() >= 0 and p.u[:, 1].max() <= TWO_PI
    np.testing.assert_allclose(p.u[p.start_loop, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(p.u[p.end_loop, 1], TWO_PI, atol=1e-12)
    # the unrolled faces tile the strip exactly once: total area 2pi * h
    assert abs(signed_areas(p.face_u()).sum() - TWO_PI * TWO_PI) < 1e-8


def test_fallback_is_needed_and_always_embeds():
    """The free harmonic map flips faces on this very noisy tube; the fallback does not."""
    U, F = periodic_strip(1500, 40, seed=2, aspect=1.0)
    V = noisy(bent_tube(U), 0.03, seed=3)
    with pytest.raises(ParametrizationError, match="flips"):
        parametrize(V, F, fallback="never")
    p = parametrize(V, F)
    assert p.info["harmonic_flips"] > 0 and p.info["fallback"] is not None
    assert p.info["flips"] == 0
    # a few flips: repaired locally, the harmonic map is kept elsewhere
    W = noisy(bent_tube(U, wobble=0.5), 0.03, seed=3)
    r = parametrize(W, F)
    assert r.info["fallback"].startswith("local") and r.info["flips"] == 0
    h = harmonic_unchecked(W, F)
    d0 = angle_diff(r.u[:, 0], h[:, 0])
    d0 = angle_diff(d0, np.median(d0))  # the origin vertex may have moved: u0 shifts
    changed = np.abs(d0) + np.abs(r.u[:, 1] - h[:, 1]) > 1e-9
    import igl_tubecorr.parametrization.harmonic as harmonic

    rings = int(r.info["fallback"][len("local"):])
    region = harmonic._grow(F, np.flatnonzero(harmonic._bad_faces(F, h, TWO_PI)), rings)
    assert changed.any() and not changed[~region].any() and region.sum() < 0.25 * len(W)
    q = parametrize(*regular_cylinder()[:2], fallback="always")
    assert q.info["fallback"] == "clamped_cotan" and not q.flipped().any()


def harmonic_unchecked(V, F):
    """The free harmonic map, flips and all (by capturing the first assembled ``u``)."""
    import igl_tubecorr.parametrization.harmonic as harmonic

    seen = []
    orig = harmonic._assemble

    def spy(*args):
        seen.append(orig(*args))
        return seen[-1]

    harmonic._assemble = spy
    try:
        parametrize(V, F)
    finally:
        harmonic._assemble = orig
    return seen[0]


def test_plain_cotan_option():
    U, F = periodic_strip(800, 30, seed=5, aspect=0.2)
    V = on_cylinder(U)
    p = parametrize(V, F, laplacian="cotan")
    assert p.info["laplacian"] == "cotan" and not p.flipped().any()


def test_boundary_ear_is_not_flattened():
    """A face with its three corners on one loop: the chord endpoints are left free."""
    V, F, U = regular_cylinder(16, 6)
    a, b = 0 * 6, 1 * 6  # consecutive vertices of the z = 0 ring
    t = len(V)
    mid = 0.5 * (U[a, 0] + U[b, 0])
    V = np.vstack([V, [np.cos(mid), np.sin(mid), -0.2]])
    F = np.vstack([F, [b, a, t]])  # edge a->b is used by its face: the ear runs b->a
    p = parametrize(V, F)
    assert p.info["free_boundary_vertices"] == 2
    assert not p.flipped().any()
    assert p.u[a, 1] > 0 and p.u[b, 1] > 0 and p.u[t, 1] == 0


def test_colon_segments_are_mapped_one_to_one(shared_data):
    from igl_tubecorr.mesh import read_mesh

    for case in ("EdinGCA_3D_00020", "EdinGCA_3D_00060"):
        V, F = read_mesh(shared_data / "gca-colon" / case / "large-intestine-DSJ-SF-.vtk")
        p = parametrize(V, F)
        assert p.info["flips"] == 0 and not flipped_faces(F, p.u).any()
        # the faces tile the strip once (a little less where chord ends are left free)
        area = signed_areas(p.face_u()).sum()
        assert 0.99 * TWO_PI**2 < area < TWO_PI**2 + 1e-9


# -- conventions ----------------------------------------------------------------------------


def test_u0_is_right_handed_about_the_outward_normal():
    """x_u0 x x_u1 points along each face's (outward) normal."""
    U, F = periodic_strip(800, 30, seed=7)
    V = bent_tube(U)
    p = parametrize(V, F)
    Fu = p.face_u()
    X = V[F]
    # per-face Jacobian dx/du from the two edge vectors
    dU = np.stack([Fu[:, 1] - Fu[:, 0], Fu[:, 2] - Fu[:, 0]], axis=2)  # (n,2,2)
    dX = np.stack([X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]], axis=2)  # (n,3,2)
    J = dX @ np.linalg.inv(dU)
    n_face = np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0])
    assert np.all(np.einsum("ij,ij->i", np.cross(J[:, :, 0], J[:, :, 1]), n_face) > 0)
    # and the faces of the bent tube are outward: the normal points away from the arc
    c = X.mean(axis=1)
    foot = c.copy()
    foot[:, 2] = 0
    foot[:, :2] *= 3.0 / np.linalg.norm(c[:, :2], axis=1, keepdims=True)
    assert np.mean(np.einsum("ij,ij->i", n_face, c - foot) > 0) == 1.0


def test_reversed_faces_mirror_u0():
    V, F, U = regular_cylinder()
    p = parametrize(V, F[:, ::-1].copy())
    assert not p.flipped().any()
    d = angle_diff(p.u[:, 0], -U[:, 0])  # left-handed about the true normal
    assert np.abs(angle_diff(d, d[0])).max() < 1e-10


def test_wider_end_gets_u1_zero():
    V, F, U = regular_cylinder()
    for grow in (0.5, -0.4):
        r = 1.0 + grow * U[:, 1] / TWO_PI
        W = V * np.column_stack([r, r, np.ones_like(r)])
        p = parametrize(W, F)
        z0 = W[p.start_loop, 2].mean()
        assert (z0 > 1.0) == (grow > 0)


def test_invariant_under_rigid_motion_and_scaling():
    U, F = periodic_strip(1000, 30, seed=8)
    V = noisy(bent_tube(U, wobble=0.3), 0.01, seed=9)
    p = parametrize(V, F)
    for seed, scale in ((0, 1.0), (1, 37.5), (2, 1e-3)):
        q = parametrize(random_rigid(seed, scale)(V), F)
        np.testing.assert_array_equal(q.start_loop, p.start_loop)
        assert np.abs(angle_diff(q.u[:, 0], p.u[:, 0])).max() < 1e-8
        assert np.abs(q.u[:, 1] - p.u[:, 1]).max() < 1e-8


def test_swapped_ends_keep_orientation():
    U, F = periodic_strip(600, 25, seed=10)
    p = parametrize(bent_tube(U), F)
    s = p.swapped()
    assert not s.flipped().any()
    np.testing.assert_allclose(s.u[s.start_loop, 1], 0.0, atol=1e-12)
    np.testing.assert_array_equal(s.start_loop, p.end_loop)
    # loops in face order: the start loop runs with increasing u0, the end loop with
    # decreasing u0 (the surface on their left), before and after the swap
    for q in (p, s):
        assert np.all(np.diff(np.unwrap(q.u[q.start_loop, 0])) > 0)
        assert np.all(np.diff(np.unwrap(q.u[q.end_loop, 0])) < 0)


def test_parametrization_samples_its_own_vertices():
    U, F = periodic_strip(600, 25, seed=11)
    V = bent_tube(U)
    p = parametrize(V, F)
    assert np.abs(p.sample(p.u) - V).max() < 1e-9


# -- errors ---------------------------------------------------------------------------------


def test_not_a_tube_raises():
    V, F, U = regular_cylinder()
    disk_F = F[U[F].mean(axis=1)[:, 1] < 3.0]  # still a tube: cut at mid height
    used = np.unique(disk_F)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    p = parametrize(V[used], remap[disk_F])
    assert not p.flipped().any()
    # a flat disk (one boundary loop)
    ang = np.linspace(0, TWO_PI, 12, endpoint=False)
    D = np.vstack([[0, 0, 0], np.column_stack([np.cos(ang), np.sin(ang), 0 * ang])])
    DF = np.array([[0, 1 + i, 1 + (i + 1) % 12] for i in range(12)])
    with pytest.raises(ParametrizationError, match="boundary loop"):
        parametrize(D, DF)
    with pytest.raises(ParametrizationError, match="V must be"):
        parametrize(V[:, :2], F)


def test_bad_options_raise():
    V, F, _ = regular_cylinder()
    with pytest.raises(OptionError, match="unknown parametrization method"):
        parametrize(V, F, method="conformal")
    with pytest.raises(OptionError, match="laplacian"):
        parametrize(V, F, laplacian="uniform")
    with pytest.raises(OptionError, match="height"):
        parametrize(V, F, height=-1.0)


def test_cut_on_the_input_mesh_gives_the_same_angle(monkeypatch):
    """Both ways of building the period-1 form (cut in the intrinsic triangulation, or cut
    in the input mesh and carried over) give the same harmonic angle: it is unique."""
    import igl_tubecorr.parametrization.harmonic as harmonic

    U, F = periodic_strip(800, 30, seed=12, aspect=0.3)
    V = bent_tube(U, wobble=0.3)
    p = parametrize(V, F, fallback="never")
    monkeypatch.setattr(harmonic, "_is_simple", lambda F: False)
    q = parametrize(V, F, fallback="never")
    assert np.abs(angle_diff(q.u[:, 0], p.u[:, 0])).max() < 1e-8
    np.testing.assert_allclose(q.u[:, 1], p.u[:, 1], atol=1e-12)


@pytest.mark.parametrize("kind", ["disks", "beams", "cylinders"])
def test_phantoms_are_mapped_one_to_one(kind):
    from igl_tubecorr.phantoms import make_population

    pop = make_population(kind, n=2, seed=0, n_vertices=1500)
    for V, F in pop.meshes:
        p = parametrize(V, F)
        assert p.info["flips"] == 0 and not flipped_faces(F, p.u).any()
        assert abs(signed_areas(p.face_u()).sum() - TWO_PI**2) < 1e-6 * TWO_PI**2


@pytest.mark.slow
def test_every_real_tube_is_mapped_one_to_one(shared_data):
    """Every shared mesh that loads as a tube (punctured / largest component / repaired
    when needed): zero flipped faces. Measured: 35 meshes, 10 needed a repair (8 local)."""
    from igl_tubecorr.errors import TubecorrError
    from igl_tubecorr.mesh import load_mesh

    files = sorted(shared_data.glob("gca-colon/*/*.vtk")) + sorted(shared_data.glob("*/*.ply"))
    done = 0
    for path in files:
        for opts in ({}, {"largest_component": True, "puncture": True, "repair": True}):
            try:
                V, F = load_mesh(path, **opts)
            except TubecorrError:
                continue
            p = parametrize(V, F)
            assert p.info["flips"] == 0 and not flipped_faces(F, p.u).any(), path
            done += 1
            break
    assert done >= 20
