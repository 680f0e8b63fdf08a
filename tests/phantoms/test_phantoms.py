"""Phantom populations: valid irregular tubes, determinism, the ideal map, poses, files, CLI."""

import json
import re

import igl
import numpy as np
import pytest

from igl_tubecorr.errors import OptionError, ResultFolderError
from igl_tubecorr.phantoms import (
    KINDS,
    PhantomPopulation,
    make_population,
    mesh_quality,
    random_rotation,
)

TWO_PI = 2 * np.pi
N_SMALL = 4
NV_SMALL = 1500


@pytest.fixture(scope="module", params=KINDS)
def population(request):
    return make_population(request.param, N_SMALL, seed=7, n_vertices=NV_SMALL)


def _random_u(m, seed, height=TWO_PI):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0, TWO_PI, m), rng.uniform(0, height, m)])


def _face_u_unrolled(T, F):
    """Per-face corner parameters (n_f, 3, 2), u0 unrolled to within pi of corner 0."""
    Q = T[F].copy()
    d = Q[:, :, 0] - Q[:, :1, 0]
    Q[:, :, 0] -= TWO_PI * np.round(d / TWO_PI)
    return Q


def test_meshes_are_valid_tubes(population):
    for i, (V, F) in enumerate(population.meshes):
        assert V.dtype == np.float64 and F.dtype == np.int64
        assert V.flags.c_contiguous and F.flags.c_contiguous
        q = mesh_quality(V, F)
        assert q["euler"] == 0 and q["n_boundary_loops"] == 2, q
        assert q["manifold"] and q["consistent"] and q["n_components"] == 1, q
        assert q["min_area"] > 1e-3 * q["mean_edge"] ** 2, q
        assert q["min_angle_deg"] > 10.0, q  # no slivers in 3D
        assert abs(q["n_vertices"] - NV_SMALL) < 0.05 * NV_SMALL
        # no unreferenced vertices, no duplicate faces
        assert np.all(np.bincount(F.ravel(), minlength=len(V)) > 0)
        assert len(np.unique(np.sort(F, axis=1), axis=0)) == len(F)
        # the two boundary loops are exactly the vertices with t = 0 and t = 1
        T = population.vertex_params[i]
        loops = igl.boundary_loop_all(F)
        ends = sorted(tuple(np.unique(T[np.asarray(lp), 1])) for lp in loops)
        assert ends == [(0.0,), (1.0,)]
        assert sum(len(lp) for lp in loops) == np.sum((T[:, 1] == 0) | (T[:, 1] == 1))


def test_faces_follow_the_orientation_convention(population):
    """Counter-clockwise in (u0, u1) (seam-aware), and outward in 3D (posed)."""
    for i, (V, F) in enumerate(population.meshes):
        Q = _face_u_unrolled(population.vertex_params[i], F)
        area2 = (Q[:, 1, 0] - Q[:, 0, 0]) * (Q[:, 2, 1] - Q[:, 0, 1]) - (
            Q[:, 2, 0] - Q[:, 0, 0]
        ) * (Q[:, 1, 1] - Q[:, 0, 1])
        assert np.all(area2 > 0)
        n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        Uc = Q.mean(axis=1) * [1.0, TWO_PI]
        Uc[:, 0] = np.mod(Uc[:, 0], TWO_PI)
        N = population.shapes[i].normals(Uc) @ population.poses[i][:3, :3].T
        dots = np.sum(n * N, axis=1)
        assert dots.min() > 0.5, dots.min()


def test_mesh_module_accepts_the_phantoms_unchanged(population):
    mesh = pytest.importorskip("igl_tubecorr.mesh")
    if not hasattr(mesh, "load_mesh"):
        pytest.skip("igl_tubecorr.mesh.load_mesh not available yet")
    V, F = population.meshes[0]
    mesh.check_mesh(V, F)
    V2, F2 = mesh.load_mesh((V, F))
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)  # already outward: nothing re-oriented


def test_ideal_map_lies_on_the_mesh(population):
    U = _random_u(3000, 11)
    for i, (V, F) in enumerate(population.meshes):
        X = population.ideal_points(i, U)
        d = np.sqrt(igl.point_mesh_squared_distance(X, V, F)[0])
        edge = mesh_quality(V, F)["mean_edge"]
        assert d.max() < 0.4 * edge, (population.kind, i, d.max(), edge)
        assert np.sqrt(np.mean(d**2)) < 0.06 * edge


def test_vertices_are_exact_ideal_points(population):
    for i, (V, _) in enumerate(population.meshes):
        for h in (TWO_PI, 4 * np.pi):
            np.testing.assert_allclose(
                population.ideal_points(i, population.vertex_u(i, height=h), height=h),
                V,
                atol=1e-9,
            )


def test_pose_is_a_rigid_motion_that_is_really_applied(population):
    for i, (V, F) in enumerate(population.meshes):
        P = population.poses[i]
        R, t = P[:3, :3], P[:3, 3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_array_equal(P[3], [0, 0, 0, 1])
        V0, F0 = population.unposed_mesh(i)
        np.testing.assert_array_equal(F0, F)
        assert np.abs(V - V0).max() > 5.0  # the pose is not the identity
        # Kabsch recovers exactly the stored rigid motion from the two vertex sets
        c0, c1 = V0.mean(axis=0), V.mean(axis=0)
        Uk, _, Wt = np.linalg.svd((V - c1).T @ (V0 - c0))
        Rk = Uk @ np.diag([1, 1, np.linalg.det(Uk @ Wt)]) @ Wt
        np.testing.assert_allclose(Rk, R, atol=1e-9)
        np.testing.assert_allclose(c1 - Rk @ c0, t, atol=1e-7)
        # analytic points move by the same motion
        U = _random_u(50, i)
        np.testing.assert_allclose(
            population.ideal_points(i, U), population.surface(i, U) @ R.T + t, atol=1e-12
        )


def test_ideal_landmarks_stack_every_shape(population):
    U = _random_u(40, 3, height=3.0)
    L = population.ideal_landmarks(U, height=3.0)
    assert L.shape == (N_SMALL, 40, 3) and L.dtype == np.float64
    for i in range(N_SMALL):
        np.testing.assert_allclose(L[i], population.ideal_points(i, U, height=3.0))


def test_same_seed_same_population_and_different_seed_differs():
    a = make_population("cylinders", 3, seed=5, n_vertices=600)
    b = make_population("cylinders", 3, seed=5, n_vertices=600)
    c = make_population("cylinders", 3, seed=6, n_vertices=600)
    for (Va, Fa), (Vb, Fb), (Vc, _) in zip(a.meshes, b.meshes, c.meshes, strict=True):
        np.testing.assert_array_equal(Va, Vb)
        np.testing.assert_array_equal(Fa, Fb)
        assert Va.shape != Vc.shape or np.abs(Va - Vc).max() > 1.0
    np.testing.assert_array_equal(a.poses, b.poses)
    assert a.params == b.params and a.params != c.params
    assert not np.allclose(a.poses, c.poses)
    # shape i does not depend on n
    d = make_population("cylinders", 1, seed=5, n_vertices=600)
    np.testing.assert_array_equal(d.meshes[0][0], a.meshes[0][0])
    # the same seed of another kind is another stream
    e = make_population("beams", 1, seed=5, n_vertices=600)
    assert not np.allclose(e.poses[0], a.poses[0])


def test_meshes_are_irregular():
    """No grid left: vertex valences vary and vertices do not share parameter rows."""
    pop = make_population("beams", 1, seed=0, n_vertices=2000)
    V, F = pop.meshes[0]
    T = pop.vertex_params[0]
    val = np.bincount(F.ravel(), minlength=len(V))
    interior = (T[:, 1] > 0) & (T[:, 1] < 1)
    assert len(np.unique(val[interior])) >= 4
    assert len(np.unique(np.round(T[interior, 1], 6))) > 0.99 * interior.sum()
    assert len(np.unique(np.round(T[interior, 0], 6))) > 0.99 * interior.sum()


def test_parameters_vary_across_the_population():
    n = 30
    disks = make_population("disks", n, seed=0, n_vertices=300, n_relax=2)
    pos = np.array([p["position"] for p in disks.params])
    assert pos.min() >= 20.0 and pos.max() <= 80.0
    assert pos.max() - pos.min() > 40.0 and pos.std() > 8.0
    # the rim's ideal landmark (analytic frame) sits at the disk's position
    U = np.array([[1.0, np.mean(disks.shapes[0].piece_ranges["rim"]) * TWO_PI]])
    z = np.array([disks.surface(i, U)[0, 2] for i in range(n)])
    np.testing.assert_allclose(z, pos, atol=1e-9)

    beams = make_population("beams", n, seed=0, n_vertices=300, n_relax=2)
    for key in ("width", "depth"):
        v = np.array([p[key] for p in beams.params])
        assert v.min() >= 10.0 and v.max() <= 20.0 and v.max() - v.min() > 6.0
    wd = np.array([[p["width"], p["depth"]] for p in beams.params])
    assert abs(np.corrcoef(wd.T)[0, 1]) < 0.6  # drawn independently

    cyl = make_population("cylinders", n, seed=0, n_vertices=300, n_relax=2)
    bend = np.degrees([p["bend"] for p in cyl.params])
    assert bend.min() >= 0 and bend.max() <= 90 and bend.max() - bend.min() > 50
    for key in ("width", "height"):
        v = np.array([p[key] for p in cyl.params])
        assert v.max() - v.min() > 6.0


def test_population_sizes_are_comparable():
    from igl_tubecorr.model import population_size

    U = _random_u(500, 1)
    sizes = [
        population_size(make_population(k, 3, n_vertices=300, n_relax=1).ideal_landmarks(U))
        for k in KINDS
    ]
    assert max(sizes) / min(sizes) < 1.3, sizes


def test_random_rotations_are_uniform():
    rng = np.random.default_rng(0)
    R = np.stack([random_rotation(rng) for _ in range(4000)])
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    # E[R] = 0 and E[R_ij^2] = 1/3 for the Haar measure on SO(3)
    assert np.abs(R.mean(axis=0)).max() < 0.05
    np.testing.assert_allclose((R**2).mean(axis=0), 1 / 3, atol=0.03)


def test_save_load_round_trip(tmp_path):
    pop = make_population("disks", 3, seed=2, n_vertices=800)
    paths = pop.save(tmp_path / "out")
    assert [p.name for p in paths] == ["disks_000.ply", "disks_001.ply", "disks_002.ply"]
    index = json.loads((tmp_path / "out" / "phantoms.json").read_text())
    assert index["kind"] == "disks" and index["seed"] == 2 and index["n"] == 3
    assert index["shapes"][1]["params"] == pop.params[1]
    back = PhantomPopulation.load(tmp_path / "out")
    assert back.kind == "disks" and back.names == pop.names and back.params == pop.params
    np.testing.assert_array_equal(back.poses, pop.poses)
    U = _random_u(200, 9)
    np.testing.assert_array_equal(back.ideal_landmarks(U), pop.ideal_landmarks(U))
    for (V, F), (V2, F2) in zip(pop.meshes, back.meshes, strict=True):
        np.testing.assert_allclose(V2, V, atol=1e-6)
        np.testing.assert_array_equal(F2, F)
    for i in range(3):
        np.testing.assert_array_equal(back.vertex_params[i], pop.vertex_params[i])


def test_load_of_a_folder_without_index_says_so(tmp_path):
    msg = f"{tmp_path} is not a phantom folder: phantoms.json not found"
    with pytest.raises(ResultFolderError, match=re.escape(msg)):
        PhantomPopulation.load(tmp_path)


def test_bad_options_raise_clear_errors():
    msg = "unknown phantom kind 'tori'; expected one of disks, beams, cylinders"
    with pytest.raises(OptionError, match=re.escape(msg)):
        make_population("tori")
    with pytest.raises(OptionError, match=re.escape("unknown option(s) width_range for disks")):
        make_population("disks", 2, width_range=(1, 2))
    with pytest.raises(OptionError, match=re.escape("needs n >= 1 shapes; got 0")):
        make_population("beams", 0)
    with pytest.raises(OptionError, match=re.escape("n_vertices must be at least 100")):
        make_population("beams", 1, n_vertices=50)


def test_shape_options_are_used():
    pop = make_population(
        "cylinders", 5, n_vertices=300, n_relax=1, bend_range_deg=(0, 0), length=60.0
    )
    assert all(p["bend"] == 0.0 and p["length"] == 60.0 for p in pop.params)
    V0, _ = pop.unposed_mesh(0)
    assert V0[:, 2].max() == pytest.approx(60.0)


def test_cli_writes_the_folder(tmp_path, capsys):
    from igl_tubecorr.cli.main import main

    out = tmp_path / "beams"
    rc = main(
        [
            "phantoms",
            "beams",
            "--out",
            str(out),
            "--n",
            "3",
            "--seed",
            "4",
            "--vertices",
            "500",
            "--no-progress",
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert "beams_002.ply" in printed and "width" in printed
    assert sorted(p.name for p in out.glob("*.ply")) == [f"beams_00{i}.ply" for i in range(3)]
    back = PhantomPopulation.load(out)
    ref = make_population("beams", 3, seed=4, n_vertices=500)
    assert back.params == ref.params
    np.testing.assert_array_equal(back.poses, ref.poses)


def test_cli_bad_input_is_one_line_error(tmp_path, capsys):
    from igl_tubecorr.cli.main import main

    rc = main(["phantoms", "disks", "--out", str(tmp_path / "x"), "--n", "0"])
    assert rc == 1
    err = capsys.readouterr().err.strip()
    assert err == "tubecorr phantoms: error: a phantom population needs n >= 1 shapes; got 0"
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n_vertices", [100, 400])
def test_coarse_meshes_are_valid_tubes_too(kind, n_vertices):
    pop = make_population(kind, 3, seed=1, n_vertices=n_vertices)
    for V, F in pop.meshes:
        q = mesh_quality(V, F)
        assert q["euler"] == 0 and q["n_boundary_loops"] == 2 and q["manifold"], q
        assert q["consistent"] and q["n_components"] == 1 and q["min_angle_deg"] > 10.0, q
        assert q["n_vertices"] == n_vertices


def test_ideal_correspondence_of_disks_is_one_mode_and_beams_two():
    """In the analytic frame the ideal landmarks are affine in the shape parameters
    (disks: the position; beams: width and depth, up to the corner arcs), so PCA
    finds exactly one (disks) and essentially two (beams) modes: what Table 1's
    ideal MDL relies on."""
    U = _random_u(1000, 5)
    fractions = {}
    for kind in ("disks", "beams"):
        pop = make_population(kind, 30, seed=0, n_vertices=150, n_relax=0)
        X = np.stack([pop.surface(i, U) for i in range(30)]).reshape(30, -1)
        s = np.linalg.svd(X - X.mean(axis=0), compute_uv=False) ** 2
        fractions[kind] = s / s.sum()
    assert fractions["disks"][1] < 1e-12
    assert fractions["beams"][1] > 0.05 and fractions["beams"][2] < 1e-4


def test_load_rejects_inconsistent_folders(tmp_path):
    pop = make_population("beams", 2, seed=0, n_vertices=300, n_relax=1)
    pop.save(tmp_path)
    (tmp_path / "beams_001.ply").unlink()
    with pytest.raises(ResultFolderError, match=re.escape("beams_001.ply listed in")):
        PhantomPopulation.load(tmp_path)
    index = json.loads((tmp_path / "phantoms.json").read_text())
    del index["shapes"][0]["pose"]
    (tmp_path / "phantoms.json").write_text(json.dumps(index))
    with pytest.raises(ResultFolderError, match=re.escape("is incomplete or malformed (KeyError")):
        PhantomPopulation.load(tmp_path)
    index["version"] = 99
    (tmp_path / "phantoms.json").write_text(json.dumps(index))
    with pytest.raises(ResultFolderError, match="not a phantom index of version 1"):
        PhantomPopulation.load(tmp_path)


def test_ideal_landmarks_in_the_analytic_frame():
    pop = make_population("disks", 2, seed=0, n_vertices=300, n_relax=1)
    U = _random_u(30, 2)
    A = pop.ideal_landmarks(U, posed=False)
    np.testing.assert_allclose(A[1], pop.surface(1, U))
    P = pop.ideal_landmarks(U)
    np.testing.assert_allclose(P[1], A[1] @ pop.poses[1][:3, :3].T + pop.poses[1][:3, 3])
