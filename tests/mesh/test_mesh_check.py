"""Validation of tubes: every error path of check_mesh with its exact message."""

import re

import numpy as np
import pytest

from igl_tubecorr.errors import (
    ClosedSurfaceError,
    InvalidGeometryError,
    MultipleComponentsError,
    NonManifoldError,
    NotATubeError,
    OrientationError,
)
from igl_tubecorr.mesh import MeshReport, PinchedBoundaryError, boundary_loops, check_mesh
from igl_tubecorr.mesh._testing import closed_tube, sphere, torus, tube

REPAIR = "--repair (CLI) or repair=True (Python)"


def small_tube():
    return tube(n_around=8, n_along=4)  # 32 vertices, 48 faces, vertex j * 8 + i


def raises(cls, msg):
    return pytest.raises(cls, match=re.escape(msg))


def test_tube_report():
    V, F = small_tube()
    r = check_mesh(V, F)
    assert isinstance(r, MeshReport)
    assert (r.n_vertices, r.n_faces, r.n_edges) == (32, 48, 80)
    assert r.euler_characteristic == 0 and r.genus == 0 and r.n_components == 1
    assert r.boundary_loop_lengths == (8, 8) and r.is_tube
    np.testing.assert_allclose(r.bbox_min, V.min(axis=0))
    np.testing.assert_allclose(r.bbox_max, V.max(axis=0))
    assert r.summary().startswith("32 vertices, 48 faces, boundary loops 8 + 8, bbox [")


def test_check_does_not_mutate_and_accepts_lists():
    V, F = small_tube()
    V0, F0 = V.copy(), F.copy()
    check_mesh(V.tolist(), F.tolist())
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)


def test_rigid_motion_invariance():
    V, F = tube(n_around=12, n_along=6)
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    r1, r2 = check_mesh(V, F), check_mesh(V @ Q.T * 1000 + 5, F)
    assert r1.boundary_loop_lengths == r2.boundary_loop_lengths
    assert r1.euler_characteristic == r2.euler_characteristic


def test_boundary_loops_order_and_direction():
    V, F = tube(n_around=8, n_along=4)
    # make the loops of different length: remove one face to enlarge nothing; use 2 tubes
    loops = boundary_loops(V, F)
    assert [lp.dtype for lp in loops] == [np.int64, np.int64]
    assert sorted(int(lp[0]) for lp in loops) == [0, 24]  # each starts at its smallest vertex
    assert set(loops[0].tolist()) == set(range(8))
    directed = {tuple(e) for f in F.tolist() for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    for lp in loops:  # loop[i] -> loop[i+1] runs along a face
        assert all((int(a), int(b)) in directed for a, b in zip(lp, np.roll(lp, -1), strict=True))


def test_empty_mesh():
    with raises(
        InvalidGeometryError,
        "the mesh is empty (0 vertices, 0 faces); a tube needs triangles; "
        "check the file or the arrays",
    ):
        check_mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int))


def test_wrong_shapes():
    V, F = small_tube()
    with raises(
        InvalidGeometryError,
        "vertices must be an (n, 3) array of x, y, z coordinates; got shape (32, 2)",
    ):
        check_mesh(V[:, :2], F)
    with raises(
        InvalidGeometryError, "faces must be an (m, 3) array of vertex indices; got shape (48, 4)"
    ):
        check_mesh(V, np.column_stack([F, F[:, 0]]))
    with raises(InvalidGeometryError, "face indices must be integers; got non-integer values"):
        check_mesh(V, F + 0.5)


def test_nan_coordinates():
    V, F = small_tube()
    V[3] = np.nan
    V[7, 1] = np.inf
    with raises(
        InvalidGeometryError,
        "found 2 vertices with NaN or infinite coordinates (the first is vertex 3); a tube "
        "mesh needs finite coordinates; fix the export or remove those vertices",
    ):
        check_mesh(V, F)


def test_index_out_of_range():
    V, F = small_tube()
    F[0, 0] = 99
    with raises(
        InvalidGeometryError,
        "found 1 face index out of range (they span 0..99, but there are 32 vertices, so "
        "0..31 is valid); faces must index the mesh's own vertices (0-based); check that "
        "faces and vertices come from the same mesh",
    ):
        check_mesh(V, F)
    F[0, 0] = -1
    with raises(InvalidGeometryError, "found 1 face index out of range (they span -1..31"):
        check_mesh(V, F)


def test_degenerate_duplicate_unreferenced_counts():
    V, F = small_tube()
    fix = f"a tube mesh has none; fix: {REPAIR} removes them"
    with raises(InvalidGeometryError, f"found 1 degenerate (zero-area) face; {fix}"):
        check_mesh(V, np.vstack([F, [0, 0, 1]]))
    # zero area with three distinct (collinear) vertices
    V2 = np.vstack([V, 0.5 * (V[0] + V[1])])
    with raises(InvalidGeometryError, f"found 1 degenerate (zero-area) face; {fix}"):
        check_mesh(V2, np.vstack([F, [0, 1, 32]]))
    with raises(InvalidGeometryError, f"found 1 duplicate face; {fix}"):
        check_mesh(V, np.vstack([F, F[5, ::-1]]))
    with raises(InvalidGeometryError, f"found 1 unreferenced vertex; {fix}"):
        check_mesh(np.vstack([V, [9.0, 9, 9]]), F)
    with raises(
        InvalidGeometryError,
        "found 1 degenerate (zero-area) face, 2 duplicate faces and 3 unreferenced "
        f"vertices; {fix}",
    ):
        check_mesh(np.vstack([V, np.ones((3, 3))]), np.vstack([F, [0, 1, 1], F[3], F[4]]))


def test_non_manifold_edge():
    V, F = small_tube()
    # a fin: a third face on the interior edge (8, 9)
    V2 = np.vstack([V, [5.0, 5.0, 5.0]])
    F2 = np.vstack([F, [8, 9, 32]])
    with raises(
        NonManifoldError,
        "found 1 non-manifold edge (on more than two faces); a tube is a manifold surface "
        "(every edge on one or two faces, every vertex with one fan of faces); fix: delete "
        "the faces there and close the holes (e.g. MeshLab: Select Non Manifold Edges / "
        "Vertices, Delete, Close Holes)",
    ):
        check_mesh(V2, F2)


def test_non_manifold_vertex():
    V, F = small_tube()
    # a second tube glued at one interior vertex: vertex 8 + 32 becomes vertex 9
    V2 = np.vstack([V, V + [5.0, 0, 0]])
    F2 = np.vstack([F, F + 32])
    F2[F2 == 40] = 9
    V2, F2 = V2[np.r_[0:40, 41:64]], np.where(F2 > 40, F2 - 1, F2)
    with raises(
        NonManifoldError,
        "found 1 non-manifold vertex (where separate sheets of faces meet); a tube is a "
        "manifold surface",
    ):
        check_mesh(V2, F2)


def test_several_components():
    V, F = small_tube()
    V2, F2 = tube(n_around=6, n_along=3)
    with raises(
        MultipleComponentsError,
        "found 2 connected components (32 and 18 vertices; the largest by area is a tube with "
        "boundary loops of 8 + 8 edges); a tube is one connected surface; fix: keep the "
        "largest by area with --largest-component (CLI) or largest_component=True (Python)",
    ):
        check_mesh(np.vstack([V2 + 10, V]), np.vstack([F2, F + 18]))


def test_components_name_the_genus_of_the_largest():
    Vt, Ft = torus()
    Vs, Fs = sphere(subdivisions=1)
    with raises(
        MultipleComponentsError,
        f"found 2 connected components ({len(Vt)} and {len(Vs)} vertices; the largest by area "
        "is a closed surface of genus 1, not a tube either); a tube is one connected surface; "
        "fix: keep the largest by area with --largest-component (CLI) or "
        "largest_component=True (Python), then fix it as well",
    ):
        check_mesh(np.vstack([Vt, Vs + 10]), np.vstack([Ft, Fs + len(Vt)]))


def test_inconsistent_orientation():
    V, F = small_tube()
    F[20] = F[20, ::-1]  # an interior face: its 3 edges become inconsistent
    with raises(
        OrientationError,
        "found 3 edges where neighbouring faces are oriented oppositely (inconsistent "
        f"orientation); a tube's faces are consistently oriented; fix: {REPAIR} re-orients them",
    ):
        check_mesh(V, F)


def test_non_orientable():
    n = 12  # a Moebius strip
    t = 2 * np.pi * np.arange(n) / n
    V = np.concatenate(
        [
            np.column_stack(
                [
                    (1 + s * np.cos(t / 2)) * np.cos(t),
                    (1 + s * np.cos(t / 2)) * np.sin(t),
                    s * np.sin(t / 2),
                ]
            )
            for s in (-0.3, 0.3)
        ]
    )
    F = []
    for i in range(n):
        a, b = i, n + i
        if i < n - 1:
            c, d = i + 1, n + i + 1
        else:
            c, d = n, 0  # the half twist
        F += [[a, c, b], [b, c, d]]
    with raises(OrientationError, "found a non-orientable surface (like a Moebius strip:"):
        check_mesh(V, np.array(F))


def test_closed_sphere():
    with raises(
        ClosedSurfaceError,
        "found a closed surface (genus 0, no boundary loops); a tube has exactly two boundary "
        "loops; fix: puncture both ends with --puncture (CLI) or puncture=True (Python)",
    ):
        check_mesh(*sphere())


def test_closed_tube_is_closed_surface_error():
    with pytest.raises(ClosedSurfaceError):
        check_mesh(*closed_tube())


def test_torus():
    with raises(
        NotATubeError,
        "found a closed surface of genus 1 (no boundary loops, Euler characteristic 0); a tube "
        "has genus 0 and exactly two boundary loops; fix: add --fix-topology --puncture "
        "(CLI; fix_topology=True, puncture=True in Python), which removes small handles by a "
        "voxel closing and punctures the genus-0 surface, or "
        "remove the handle (e.g. where walls touch) in the segmentation or a mesh editor, "
        "then puncture the genus-0 surface",
    ):
        check_mesh(*torus())


def test_tube_with_extra_hole():
    V, F = small_tube()
    # faces 2*? : remove the two triangles of one interior quad -> a hole of 4 edges
    quad = np.flatnonzero(np.isin(F, [9, 10, 17, 18]).sum(axis=1) == 3)
    assert len(quad) == 2
    with raises(
        NotATubeError,
        "found genus 0 and 3 boundary loops (8 + 8 + 4 edges; Euler characteristic -1); a tube "
        "has genus 0 and exactly two boundary loops (Euler characteristic 0); fix: close the "
        "extra holes and keep the two end openings (e.g. MeshLab: Close Holes with a maximum "
        "size below the ends)",
    ):
        check_mesh(V, np.delete(F, quad, axis=0))


def test_one_boundary_loop():
    V, F = small_tube()
    # close the top ring (vertices 24..31) with a fan to a new apex
    i = np.arange(8)
    cap = np.column_stack([24 + i, 24 + (i + 1) % 8, np.full(8, 32)])
    V2 = np.vstack([V, V[24:].mean(axis=0) + [0, 0, 0.5]])
    with raises(
        NotATubeError,
        "found genus 0 and 1 boundary loop (8 edges; Euler characteristic 1); a tube has genus "
        "0 and exactly two boundary loops (Euler characteristic 0); fix: the surface has one "
        "opening only: cut the other end open",
    ):
        check_mesh(V2, np.vstack([F, cap]))


def test_genus_one_with_two_loops():
    V, F = torus()
    with raises(
        NotATubeError,
        "found genus 1 and 2 boundary loops (3 + 3 edges; Euler characteristic -2); a tube has "
        "genus 0 and exactly two boundary loops (Euler characteristic 0); fix: remove the "
        "handle (e.g. where the walls touch) in the segmentation or a mesh editor",
    ):
        check_mesh(V, np.delete(F, [0, 200], axis=0))


def test_pinched_boundary():
    V, F = small_tube()
    # the bottom loop touches itself: vertex 4 merged into vertex 0
    F2 = np.where(F == 4, 0, F)
    F2 = np.where(F2 > 4, F2 - 1, F2)
    V2 = np.delete(V, 4, axis=0)
    msg = (
        "found 1 pinched boundary vertex (where two boundary loops touch or a loop touches "
        "itself), genus 0 and 2 boundary loops (8 + 8 edges); a tube has exactly two boundary "
        "loops, each a simple closed curve, that do not touch; fix: delete the faces around "
        "the pinched vertices or re-cut the segment"
    )
    with raises(PinchedBoundaryError, msg):
        check_mesh(V2, F2)
    # it is both a topology and a manifoldness problem
    with pytest.raises(NotATubeError):
        check_mesh(V2, F2)
    with pytest.raises(NonManifoldError):
        check_mesh(V2, F2)


def test_two_loops_touching():
    V, F = small_tube()
    # bottom vertex 0 and top vertex 28 merged: the two loops touch
    V2 = np.delete(V, 28, axis=0)
    F2 = np.where(F == 28, 0, F)
    F2 = np.where(F2 > 28, F2 - 1, F2)
    with raises(PinchedBoundaryError, "found 1 pinched boundary vertex"):
        check_mesh(V2, F2)


def test_require_tube_false_accepts_closed_and_components():
    r = check_mesh(*sphere(), require_tube=False)
    assert r.boundary_loop_lengths == () and r.euler_characteristic == 2 and r.genus == 0
    V, F = small_tube()
    r = check_mesh(np.vstack([V, V + 5]), np.vstack([F, F + 32]), require_tube=False)
    assert r.n_components == 2
    with pytest.raises(OrientationError):  # still needs a clean oriented manifold
        F[20] = F[20, ::-1]
        check_mesh(V, F, require_tube=False)


def test_validation_of_a_100k_vertex_tube():
    # vectorized validation: correct counts at the size of real CT meshes
    V, F = tube(n_around=400, n_along=250)
    r = check_mesh(V, F)
    assert r.n_vertices == 100_000 and r.boundary_loop_lengths == (400, 400)


def test_boundary_loops_sorted_by_length():
    V, F = small_tube()
    quad = np.flatnonzero(np.isin(F, [9, 10, 17, 18]).sum(axis=1) == 3)
    loops = boundary_loops(V, np.delete(F, quad, axis=0))
    assert [len(lp) for lp in loops] == [8, 8, 4]
    assert [int(lp[0]) for lp in loops] == [0, 24, 9]
    assert set(loops[2].tolist()) == {9, 10, 17, 18}


def test_components_hint_at_welding_a_triangle_soup():
    V, F = small_tube()
    soup_V = V[F].reshape(-1, 3)  # every face with its own three corners
    soup_F = np.arange(len(soup_V)).reshape(-1, 3)
    with raises(
        MultipleComponentsError,
        "found 48 connected components (3, 3, 3, 3, 3 vertices and 43 smaller components; the "
        "largest by area is of genus 0 with 1 boundary loop (3 edges), not a tube either); a "
        "tube is one connected surface; fix: keep the largest by area with --largest-component "
        "(CLI) or largest_component=True (Python), then fix it as well; or, as 112 vertices "
        "coincide exactly with others, the pieces may be meant to "
        "be joined: weld them by position (e.g. MeshLab: Merge Close Vertices)",
    ):
        check_mesh(soup_V, soup_F)
