"""Puncturing closed genus-0 surfaces (paper §7.1) on generated and real closed shapes."""

import re

import numpy as np
import pytest

from igl_tubecorr.errors import NotATubeError, OptionError
from igl_tubecorr.mesh import boundary_loops, check_mesh, load_mesh, puncture, read_mesh
from igl_tubecorr.mesh._testing import bent, bone_radius, closed_tube, s_shape, sphere, torus, tube
from igl_tubecorr.mesh.puncturing import principal_axis, tube_length, tube_tips


def assert_punctured(V, F, V2, F2, *, max_depth=0.2, ends=None):
    """A tube, vertices a subsequence of the input, one hole near each end.

    ``ends`` are the two expected end points (2, 3); by default the poles
    ``V[0]`` and ``V[-1]`` of :func:`closed_tube` (known by construction).
    Each boundary loop must lie within ``max_depth * tube_length`` (in space)
    of one end, and the two loops at different ends.
    """
    r = check_mesh(V2, F2)  # raises unless a tube with two simple loops
    assert r.n_boundary_loops == 2
    # kept vertices are original rows in their original order
    rows = {tuple(v): i for i, v in enumerate(V.tolist())}
    idx = np.array([rows[tuple(v)] for v in V2.tolist()])
    assert np.all(np.diff(idx) > 0)
    # faces are original faces, unchanged orientation
    orig = {tuple(f) for f in F.tolist()}
    assert all(tuple(f) in orig for f in idx[F2].tolist())
    ends = np.asarray([V[0], V[-1]] if ends is None else ends)
    L = tube_length(V, F)
    which = []
    for loop in boundary_loops(V2, F2):
        dist = np.linalg.norm(V2[loop][:, None, :] - ends[None], axis=2).max(axis=0)
        assert dist.min() < max_depth * L, (dist, L)
        which.append(int(np.argmin(dist)))
    assert sorted(which) == [0, 1]


def geodesic_ends(V, F):
    """End points by a plain double sweep of edge-path distances from vertex 0
    (written independently of ``tube_tips``, which starts elsewhere and iterates)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    w = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    G = sp.csr_matrix((w, (e[:, 0], e[:, 1])), shape=(len(V), len(V)))
    a = int(np.argmax(dijkstra(G, directed=False, indices=0)))
    b = int(np.argmax(dijkstra(G, directed=False, indices=a)))
    return V[[a, b]]


@pytest.mark.parametrize(
    "shape",
    [
        dict(),
        dict(curve=bent(bend=2.0)),
        dict(curve=bent(bend=3.0)),
        dict(curve=s_shape()),
        dict(curve=s_shape(amplitude=0.8), n_around=20, n_along=60),
    ],
)
def test_puncture_generated_closed_shapes(shape):
    V, F = closed_tube(**shape)
    V2, F2 = puncture(V, F)
    # fat (radius 1, length 4) bent capsules: the farthest points may sit beside the poles
    assert_punctured(V, F, V2, F2, max_depth=0.35)


def remeshed(V, F, percent):
    """An irregular isotropic remeshing (pymeshlab): no rings left for the cut to follow."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.meshing_isotropic_explicit_remeshing(
        targetlen=pymeshlab.PercentageValue(percent), iterations=5
    )
    m = ms.current_mesh()
    return load_mesh(
        (m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)),
        require_tube=False,
    )


@pytest.mark.parametrize(
    "curve,percent,cap_fraction",
    [(s_shape(), 2.0, 0.05), (bent(bend=1.5), 1.0, 0.02), (None, 3.0, 0.1)],
)
def test_puncture_remeshed_bone_like_shapes(curve, percent, cap_fraction):
    """Clavicle / long-bone-like closed shapes: thin shaft, bulbous ends, irregular mesh."""
    V, F = remeshed(
        *closed_tube(n_around=48, n_along=80, curve=curve, radius=bone_radius()), percent
    )
    V2, F2 = puncture(V, F, cap_fraction=cap_fraction)
    assert_punctured(V, F, V2, F2, ends=geodesic_ends(V, F))


def test_puncture_sphere():
    """No natural ends: any two holes will do, but roughly antipodal ones."""
    V, F = sphere(subdivisions=4)
    V2, F2 = puncture(V, F)
    assert check_mesh(V2, F2).n_boundary_loops == 2
    c = [V2[loop].mean(axis=0) for loop in boundary_loops(V2, F2)]
    assert c[0] @ c[1] / (np.linalg.norm(c[0]) * np.linalg.norm(c[1])) < -0.9


@pytest.mark.parametrize("seed", range(4))
def test_ragged_cut_is_cleaned(seed):
    """Strong axial noise makes the threshold cut ragged (pinches, islands, ears)."""
    V, F = closed_tube(n_around=40, n_along=40, curve=s_shape())
    rng = np.random.default_rng(seed)
    V = V + rng.normal(scale=0.08, size=V.shape)
    V2, F2 = puncture(V, F, cap_fraction=0.08)
    assert_punctured(V, F, V2, F2, max_depth=0.3)


def test_cap_fraction_sets_the_hole_size():
    V, F = closed_tube(n_around=32, n_along=60)
    small = puncture(V, F, cap_fraction=0.03)
    large = puncture(V, F, cap_fraction=0.2)
    assert len(large[0]) < len(small[0]) < len(V)
    # the holes are geodesic discs of radius cap_fraction * tube_length around the poles
    a, b, da, db = tube_tips(V, F)
    assert {a, b} == {0, len(V) - 1}
    L = da[b]
    rows = {tuple(v): i for i, v in enumerate(V.tolist())}
    kept = np.array([rows[tuple(v)] for v in large[0].tolist()])
    h = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).max()  # longest edge
    for d in (da, db):
        assert 0.2 * L <= d[kept].min() <= 0.2 * L + 2 * h


def u_shape(length=6.0, width=1.2):
    """A hairpin: two parallel legs ``width`` apart joined by a half-circle."""

    def curve(t):
        s = length * t
        leg = (length - np.pi * width / 2) / 2
        x, z = np.zeros_like(s), np.zeros_like(s)
        first, last = s <= leg, s >= length - leg
        mid = ~first & ~last
        x[first], z[first] = 0.0, leg - s[first]
        phi = (s[mid] - leg) / (width / 2)
        x[mid], z[mid] = width / 2 * (1 - np.cos(phi)), -width / 2 * np.sin(phi)
        x[last], z[last] = width, s[last] - (length - leg)
        return np.column_stack([x, 0 * s, z])

    return curve


def test_puncture_u_shaped_tube_at_its_ends():
    """The principal-axis extremes of a hairpin are the bend and the leg ends
    together; the holes must be at the two leg ends (the poles)."""
    V, F = closed_tube(n_around=24, n_along=80, radius=0.3, curve=u_shape())
    V2, F2 = puncture(V, F)
    assert_punctured(V, F, V2, F2, max_depth=0.1)
    # the bend is kept whole: the vertex farthest from the leg ends is still there
    bottom = int(np.argmin(V[:, 2]))
    assert any(np.array_equal(V[bottom], v) for v in V2)


def test_puncture_aorta_at_root_and_descending_end(shared_data):
    """TotalSegmentator aorta: the arch top (max z) is kept; the holes are at the
    aortic root (the low end of the ascending limb) and at the descending end
    (min z), not through the arch (where the principal axis put a cap)."""
    V, F = read_mesh(shared_data / "totalsegmentator-aorta/aorta_mc_s1.ply")
    V2, F2 = puncture(V, F)
    top = V[np.argmax(V[:, 2])]
    assert any(np.array_equal(top, v) for v in V2)
    centres = sorted((V2[loop].mean(axis=0) for loop in boundary_loops(V2, F2)),
                     key=lambda c: c[2])
    # descending end: at the bottom of the scan; root: ~10 cm higher, still ~10 cm below the arch
    assert centres[0][2] - V[:, 2].min() < 15.0
    assert 60.0 < top[2] - centres[1][2] < 160.0
    assert centres[1][2] - centres[0][2] > 60.0


def test_puncture_is_deterministic_and_rigid_invariant():
    V, F = closed_tube(curve=s_shape())
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    V2, F2 = puncture(V, F)
    V3, F3 = puncture(V @ Q.T + [10, -3, 2], F)
    np.testing.assert_array_equal(F2, F3)
    np.testing.assert_allclose(V3, V2 @ Q.T + [10, -3, 2], atol=1e-9)


def test_puncture_errors():
    with pytest.raises(
        OptionError,
        match=re.escape(
            "cap_fraction must be a number in (0, 0.5): the cap radius as a fraction of the "
            "tube's length between its tips (e.g. 0.05); got 0.6"
        ),
    ):
        puncture(*closed_tube(), cap_fraction=0.6)
    with pytest.raises(
        NotATubeError,
        match=re.escape(
            "puncture needs a closed surface of genus 0; found genus 0 and 2 boundary loops "
            "(8 + 8 edges); fix: puncture only closed genus-0 meshes (this one is already a tube)"
        ),
    ):
        puncture(*tube(n_around=8, n_along=4))
    with pytest.raises(
        NotATubeError, match=re.escape("puncture needs a closed surface of genus 0; found genus 1")
    ):
        puncture(*torus())


def test_load_mesh_puncture_leaves_tubes_alone():
    V, F = tube(n_around=8, n_along=4)
    V2, F2 = load_mesh((V, F), puncture=True)
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)


REAL_CLOSED = [
    "gca-colon/EdinGCA_3D_00090/large_intestine_DSJ-SF-.vtk",
    "gca-colon/EdinGCA_3D_00090/large_intestine_SF+-HF-.vtk",
    "gca-colon/EdinGCA_3D_00090/large_intestine_CCJ-ICVc.vtk",
    "totalsegmentator-aorta/aorta_mc_s1.ply",
    "sct-spinalcord/t1w_cord.ply",
    "sct-spinalcord/t2_cord.ply",
]


@pytest.mark.parametrize("name", REAL_CLOSED)
def test_puncture_real_closed_meshes(shared_data, name):
    V, F = read_mesh(shared_data / name)
    V2, F2 = puncture(V, F)
    # the holes are at the two tips (the aorta test below checks the tips on anatomy)
    a, b, _, _ = tube_tips(V, F)
    # (max_depth 0.25: the clean-up can grow a ragged colon cap beyond the disc)
    assert_punctured(V, F, V2, F2, ends=V[[a, b]], max_depth=0.25)
    # small caps: most of the surface is kept
    assert len(V2) > 0.8 * len(V)


OTHER_CLOSED = [
    "gca-colon/EdinGCA_3D_00090/large_intestine_A-RSJ.vtk",
    "gca-colon/EdinGCA_3D_00090/large_intestine_AO-AT.vtk",
    "gca-colon/EdinGCA_3D_00090/large_intestine_HF+-CCJ.vtk",
    "gca-colon/EdinGCA_3D_00090/large_intestine_ICVc-AO.vtk",
    "gca-colon/EdinGCA_3D_00090/large_intestine_RSJ-DSJ.vtk",
]


@pytest.mark.slow
@pytest.mark.parametrize("name", OTHER_CLOSED)
@pytest.mark.parametrize("cap_fraction", [0.02, 0.05, 0.1])
def test_puncture_other_closed_colon_segments(shared_data, name, cap_fraction):
    V, F = read_mesh(shared_data / name)
    V2, F2 = puncture(V, F, cap_fraction=cap_fraction)
    if name.endswith("AO-AT.vtk"):
        # 243 vertices, 29 mm tip to tip and about as wide: no clear ends, only a tube
        assert check_mesh(V2, F2).n_boundary_loops == 2
        return
    # short, wide segments: the caps are centred on the end faces, up to ~1/3 L from the tips
    a, b, _, _ = tube_tips(V, F)
    assert_punctured(V, F, V2, F2, max_depth=0.4, ends=V[[a, b]])


def test_principal_axis_ignores_mesh_density():
    """Same bent surface, rings uniform or crowded at one end: the same axis."""
    curve = bent(bend=2.0)
    V1, F1 = tube(n_around=32, n_along=60, curve=curve)
    V2, F2 = tube(n_around=32, n_along=60, curve=lambda t: curve(t**3))
    a1, c1 = principal_axis(V1, F1)
    a2, c2 = principal_axis(V2, F2)
    assert np.degrees(np.arccos(min(1.0, abs(a1 @ a2)))) < 0.5
    np.testing.assert_allclose(c1, c2, atol=0.02)
    # the plain vertex covariance is pulled towards the crowded end
    b1, _ = principal_axis(V1)
    b2, _ = principal_axis(V2)
    assert np.degrees(np.arccos(min(1.0, abs(b1 @ b2)))) > 2.0


def test_puncture_torus_says_no_boundary_loops():
    with pytest.raises(NotATubeError) as e:
        puncture(*torus())
    assert "found genus 1 and no boundary loops;" in str(e.value)
    assert "none edges" not in str(e.value)


def flat_ended_cylinder(radius=1.0, height=6.0, edge=0.15):
    """A closed cylinder with flat end faces (a vessel or cord cut by the field of view)."""
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=height, sections=48)
    V, F = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge=edge)
    return load_mesh((np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)),
                     repair=True, require_tube=False)


def test_puncture_centres_the_holes_on_flat_ends():
    """The double sweep's tips of a flat end lie on its rim; the holes are moved to the
    middle of the end faces (loop centroids on the axis, both faces' rims kept)."""
    V, F = flat_ended_cylinder()
    V2, F2 = puncture(V, F)
    assert check_mesh(V2, F2).n_boundary_loops == 2
    for loop in boundary_loops(V2, F2):
        c = V2[loop].mean(axis=0)
        assert np.hypot(c[0], c[1]) < 0.25, c  # on the axis (radius 1)
        assert abs(abs(c[2]) - 3.0) < 0.05, c  # on an end face
    # the rims (|z| = 3, r = 1) are kept: no hole cuts into the side wall
    rim = (np.abs(np.abs(V[:, 2]) - 3.0) < 1e-9) & (np.abs(np.hypot(V[:, 0], V[:, 1]) - 1) < 1e-9)
    kept = {tuple(v) for v in V2.tolist()}
    assert all(tuple(v) in kept for v in V[rim].tolist())


def _euler(V, F):
    e = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1),
                  axis=0)
    return len(V) - len(e) + len(F)


@pytest.mark.parametrize("shape", [dict(), dict(curve=bent(bend=2.0), radius=bone_radius())])
def test_puncture_keep_caps_partitions_the_input(shape):
    V, F = closed_tube(**shape)
    p = puncture(V, F, keep_caps=True)
    V2, F2 = puncture(V, F)
    np.testing.assert_array_equal(p.V, V2)  # same tube as the plain call
    np.testing.assert_array_equal(p.F, F2)
    np.testing.assert_array_equal(p.V, V[p.vertex_index])
    # tube faces + cap faces are exactly the input faces, each once
    faces = [p.vertex_index[p.F]] + [c.vertex_index[c.F] for c in p.caps]
    allf = np.sort(np.concatenate(faces), axis=1)
    assert len(allf) == len(F)
    np.testing.assert_array_equal(np.unique(allf, axis=0), np.unique(np.sort(F, axis=1), axis=0))
    loops = boundary_loops(p.V, p.F)
    seen = set()
    for k, c in enumerate(p.caps):
        # each cap is a disk (one boundary loop, Euler characteristic 1) ...
        assert _euler(c.V, c.F) == 1
        (cap_loop,) = boundary_loops(c.V, c.F)
        assert set(cap_loop.tolist()) == set(c.loop.tolist())
        # ... whose boundary is a tube loop, vertex for vertex, same positions
        np.testing.assert_array_equal(c.V[c.loop], p.V[c.tube_loop])
        np.testing.assert_array_equal(c.vertex_index[c.loop], p.vertex_index[c.tube_loop])
        assert any(set(lp.tolist()) == set(c.tube_loop.tolist()) for lp in loops)
        assert p.cap_of_loop(c.tube_loop) == k
        assert c.vertex_index.tolist().count(c.centre) == 1
        seen.add(k)
    assert seen == {0, 1}
    # unpacking like the plain call still works
    Va, Fa = p
    assert Va is p.V and Fa is p.F


def test_puncture_at_given_tips():
    V, F = closed_tube(curve=bent(bend=2.0))
    n = len(V)
    # default tips are the poles 0 and n-1; cut instead at two vertices elsewhere
    i, j = 5 * 32 + 3, n - 1 - 6 * 32
    p = puncture(V, F, tips=(i, j), keep_caps=True)
    assert p.tips == (i, j)
    check_mesh(p.V, p.F)
    for c, t in zip(p.caps, (i, j), strict=True):
        assert c.centre == t and t in c.vertex_index.tolist()
        assert t not in p.vertex_index.tolist()
    # the pole of the default cut survives when the cut is elsewhere
    assert 0 in p.vertex_index.tolist()
    with pytest.raises(OptionError, match="tips"):
        puncture(V, F, tips=(1, 1))
    with pytest.raises(OptionError, match="tips"):
        puncture(V, F, tips=(0, n))
    with pytest.raises(OptionError, match="tips"):
        puncture(V, F, tips=(0,))
