"""load_mesh: repair, largest component, puncture, outward orientation, array contract."""

import re

import numpy as np
import pytest

from igl_tubecorr.errors import ClosedSurfaceError, InvalidGeometryError, OrientationError
from igl_tubecorr.mesh import (
    check_mesh,
    load_mesh,
    load_mesh_report,
    orient_outward,
    read_mesh,
    repair_mesh,
    signed_volume,
    write_mesh,
)
from igl_tubecorr.mesh._testing import bent, closed_tube, sphere, tube
from igl_tubecorr.mesh._topology import face_components


def outward_fraction(V, F, axis_points):
    """Fraction of faces whose normal points away from the nearest axis sample."""
    X = V[F]
    n = np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0])
    c = X.mean(axis=1)
    d = np.linalg.norm(c[:, None, :] - axis_points[None], axis=2)
    radial = c - axis_points[np.argmin(d, axis=1)]
    return np.mean(np.einsum("ij,ij->i", n, radial) > 0)


def test_contract_dtypes_and_no_mutation():
    V, F = tube(n_around=10, n_along=5)
    V = np.asfortranarray(V.astype(np.float32))
    F = F.astype(np.int32)
    V0, F0 = V.copy(), F.copy()
    V2, F2 = load_mesh((V, F))
    assert V2.dtype == np.float64 and F2.dtype == np.int64
    assert V2.flags.c_contiguous and F2.flags.c_contiguous
    assert not np.shares_memory(V2, V)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)
    np.testing.assert_allclose(V2, V0)  # vertex order unchanged


@pytest.mark.parametrize("curve", [None, bent(bend=2.5)])
def test_orients_outward(curve):
    V, F = tube(n_around=16, n_along=10, curve=curve)
    t = np.linspace(0, 1, 400)
    axis = (
        bent(bend=2.5) if curve is not None else (lambda t: np.column_stack([0 * t, 0 * t, 4 * t]))
    )(t)
    assert outward_fraction(V, F, axis) == 1.0
    inward = np.ascontiguousarray(F[:, ::-1])
    V2, F2, rep = load_mesh_report((V, inward))
    assert rep.repairs["flipped_outward"] is True
    assert outward_fraction(V2, F2, axis) == 1.0
    assert signed_volume(V2, F2) > 0
    V3, F3, rep = load_mesh_report((V, F))
    assert rep.repairs["flipped_outward"] is False
    np.testing.assert_array_equal(F3, F)


def test_orient_outward_closed_and_signed_volume():
    V, F = sphere(subdivisions=2)
    assert signed_volume(V, F) == pytest.approx(4 / 3 * np.pi, rel=0.05)
    F2, flipped = orient_outward(V, F[:, ::-1])
    assert flipped and signed_volume(V, F2) > 0


def test_repair_counts_and_order():
    V, F = tube(n_around=8, n_along=4)
    extra_v = np.array([[9.0, 9, 9], [8.0, 8, 8]])
    Vb = np.vstack([V[:10], extra_v, V[10:]])  # unreferenced vertices 10, 11
    Fb = np.where(F >= 10, F + 2, F)
    Fb = np.vstack([Fb, [0, 0, 1], Fb[3], Fb[7, ::-1]])  # degenerate + 2 duplicates
    with pytest.raises(InvalidGeometryError):
        load_mesh((Vb, Fb))
    V2, F2, rep = load_mesh_report((Vb, Fb), repair=True)
    assert rep.repairs["degenerate_faces"] == 1
    assert rep.repairs["duplicate_faces"] == 2
    assert rep.repairs["unreferenced_vertices"] == 2
    np.testing.assert_array_equal(V2, V)  # the others keep their relative order
    np.testing.assert_array_equal(F2, F)


def test_repair_mesh_function():
    V, F = tube(n_around=8, n_along=4)
    V2, F2, counts = repair_mesh(V, np.vstack([F, F[0]]))
    assert counts == {
        "degenerate_faces": 0,
        "collapsed_vertices": 0,
        "flipped_edges": 0,
        "duplicate_faces": 1,
        "unreferenced_vertices": 0,
    }
    np.testing.assert_array_equal(F2, F)


def test_repair_reorients():
    V, F = tube(n_around=8, n_along=4)
    Fb = F.copy()
    Fb[[5, 20, 33]] = Fb[[5, 20, 33], ::-1]
    with pytest.raises(OrientationError):
        load_mesh((V, Fb))
    V2, F2, rep = load_mesh_report((V, Fb), repair=True)
    assert rep.repairs["reoriented_faces"] == 3
    check_mesh(V2, F2)
    assert signed_volume(V2, F2) > 0
    np.testing.assert_array_equal(np.sort(F2, axis=1), np.sort(F, axis=1))


def test_largest_component():
    V, F = tube(n_around=8, n_along=4)
    Vs, Fs = tube(n_around=6, n_along=3)
    Vb = np.vstack([Vs + 10, V])
    Fb = np.vstack([Fs, F + len(Vs)])
    V2, F2, rep = load_mesh_report((Vb, Fb), largest_component=True)
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)
    assert rep.repairs["removed_components"] == 1
    assert rep.repairs["removed_component_vertices"] == 18


def _area(V, F):
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1).sum()


def test_largest_component_is_by_area_not_face_count():
    """Two walls: a finely meshed inner wall (more faces) inside a coarse outer wall."""
    Vo, Fo = tube(n_around=8, n_along=4, radius=1.0)
    Vi, Fi = tube(n_around=32, n_along=20, radius=0.5)
    assert len(Fi) > len(Fo) and _area(Vi, Fi) < _area(Vo, Fo)
    for Va, Fa, Vb, Fb in ((Vi, Fi, Vo, Fo), (Vo, Fo, Vi, Fi)):  # either order in the file
        V2, F2, rep = load_mesh_report(
            (np.vstack([Va, Vb]), np.vstack([Fa, Fb + len(Va)])), largest_component=True
        )
        np.testing.assert_array_equal(V2, Vo)
        assert rep.repairs["removed_components"] == 1
        assert rep.repairs["removed_component_vertices"] == len(Vi)


def test_puncture_option():
    V, F = closed_tube()
    with pytest.raises(ClosedSurfaceError):
        load_mesh((V, F))
    V2, F2, rep = load_mesh_report((V, F), puncture=True)
    assert rep.repairs["punctured"] and rep.is_tube
    assert rep.repairs["punctured_vertices"] == len(V) - len(V2) > 0


def test_require_tube_false():
    V, F = sphere(subdivisions=1)
    V2, F2 = load_mesh((V, F[:, ::-1]), require_tube=False)
    assert signed_volume(V2, F2) > 0


def test_load_from_file(tmp_path):
    V, F = tube(n_around=8, n_along=4)
    write_mesh(tmp_path / "t.vtk", V, F[:, ::-1])
    V2, F2 = load_mesh(tmp_path / "t.vtk")
    np.testing.assert_array_equal(V2, V)
    assert signed_volume(V2, F2) > 0
    V3, _ = load_mesh(str(tmp_path / "t.vtk"))
    np.testing.assert_array_equal(V3, V)


def test_bad_source_type():
    with pytest.raises(
        TypeError, match=re.escape("source must be a path or a (V, F) pair; got int")
    ):
        load_mesh(5)


@pytest.mark.parametrize(
    "folder,name",
    [
        ("EdinGCA_3D_00020", "large-intestine-DSJ-SF-.vtk"),
        ("EdinGCA_3D_00060", "large-intestine-DSJ-SF-.vtk"),
        ("EdinGCA_3D_00060", "large-intestine-SF+-HF-.vtk"),
        ("EdinGCA_3D_00060", "large-intestine-HF+-ICVc.vtk"),
    ],
)
def test_real_tube_ready_colon_segments(shared_data, folder, name):
    V, F, rep = load_mesh_report(shared_data / "gca-colon" / folder / name)
    assert rep.is_tube and rep.genus == 0
    assert signed_volume(V, F) > 0


@pytest.mark.parametrize("body", ["HuBMAPVHF_3D_00080", "HuBMAPVHM_3D_00070"])
def test_real_two_wall_files_keep_the_largest_wall(shared_data, body):
    """The outer wall (larger area) in both bodies; in HuBMAPVHM_3D_00070 the inner wall
    has more faces, so keeping the most faces mixed walls across the population."""
    path = shared_data / "gca-colon" / body / "large-intestine-Descending.vtk"
    V, F, rep = load_mesh_report(path, largest_component=True)
    assert rep.is_tube and rep.repairs["removed_components"] == 1
    V0, F0 = read_mesh(path)
    n_c, label = face_components(F0, len(V0))
    areas = [_area(V0, F0[label == c]) for c in range(n_c)]
    assert n_c == 2
    assert _area(V, F) == pytest.approx(max(areas), rel=1e-9)
    # the outer wall encloses the inner one: its bounding box is the larger
    inner = V0[F0[label == int(np.argmin(areas))]].reshape(-1, 3)
    assert np.all(np.ptp(V, axis=0) >= np.ptp(inner, axis=0) - 1e-6)


def split_vertex(V, F, v):
    """Inverse of an edge collapse: vertex ``v`` split into ``v`` and a coincident copy.

    The copy (appended last) takes half of the fan; two zero-area faces fill
    the wedge, joined by the zero-length edge ``v - copy``.
    """
    fan = [np.roll(f, -list(f).index(v)) for f in F if v in f]
    nxt = {int(f[1]): int(f[2]) for f in fan}
    ring = [next(iter(nxt))]
    while len(ring) < len(nxt):
        ring.append(nxt[ring[-1]])
    k, j, w = len(ring), len(ring) // 2, len(V)
    moved = {(v, ring[i], ring[(i + 1) % k]) for i in range(j, k)}
    F2 = []
    for f in F.tolist():
        r = np.roll(f, -f.index(v)).tolist() if v in f else None
        F2.append([w if x == v else x for x in f] if r and tuple(r) in moved else f)
    F2 += [[ring[0], v, w], [v, ring[j], w]]
    return np.vstack([V, V[v]]), np.array(F2, dtype=np.int64)


def test_repair_collapses_zero_length_edges():
    V, F = tube(n_around=8, n_along=4)
    Vs, Fs = split_vertex(V, F, 10)
    with pytest.raises(
        InvalidGeometryError, match=re.escape("found 2 degenerate (zero-area) faces")
    ):
        load_mesh((Vs, Fs))
    V2, F2, rep = load_mesh_report((Vs, Fs), repair=True)
    assert rep.repairs["collapsed_vertices"] == 1 and rep.repairs["degenerate_faces"] == 2
    assert rep.repairs["unreferenced_vertices"] == 0
    np.testing.assert_array_equal(V2, V)  # the split is undone exactly
    np.testing.assert_array_equal(np.sort(F2, axis=1), np.sort(F, axis=1))


def test_repair_flips_needles_without_a_hole():
    V, F = tube(n_around=8, n_along=4)
    # face f = (a, b, c) split at the midpoint m of its edge c -> a, plus the needle (a, m, c)
    f = int(np.flatnonzero(np.all(np.isin(F, [9, 10, 17, 18]), axis=1))[0])
    a, b, c = (int(x) for x in F[f])
    m = len(V)
    V2 = np.vstack([V, 0.5 * (V[a] + V[c])])
    F2 = np.vstack([np.delete(F, f, axis=0), [[a, b, m], [m, b, c], [a, m, c]]])
    with pytest.raises(
        InvalidGeometryError, match=re.escape("found 1 degenerate (zero-area) face")
    ):
        load_mesh((V2, F2))
    V3, F3, rep = load_mesh_report((V2, F2), repair=True)
    assert rep.repairs["flipped_edges"] == 1 and rep.repairs["degenerate_faces"] == 1
    assert rep.is_tube and rep.boundary_loop_lengths == (8, 8)  # no hole left
    assert len(V3) == len(V) + 1 and len(F3) == len(F) + 2
    np.testing.assert_allclose(np.abs(igl_area(V3, F3)).sum(), np.abs(igl_area(V, F)).sum())


def igl_area(V, F):
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)


def test_random_defects_give_a_tube_or_our_error():
    """Rewired, coincident, missing, duplicated, flipped faces: never anything but ours."""
    from igl_tubecorr.errors import TubecorrError

    rng = np.random.default_rng(1)
    n_ok = n_err = 0
    for k in range(120):
        V, F = [tube(n_around=8, n_along=5), closed_tube(n_around=10, n_along=8), sphere(2)][k % 3]
        V, F = V.copy(), F.copy()
        for _ in range(rng.integers(1, 6)):
            op = rng.integers(0, 6)
            if op == 0:
                F[rng.integers(len(F)), rng.integers(3)] = rng.integers(len(V))
            elif op == 1:
                V[rng.integers(len(V))] = V[rng.integers(len(V))]
            elif op == 2:
                F = np.delete(F, rng.integers(len(F)), axis=0)
            elif op == 3:
                F = np.vstack([F, F[rng.integers(len(F))][::-1]])
            elif op == 4:
                i = rng.integers(len(F))
                F[i] = F[i][::-1]
            else:
                a, b = rng.integers(len(V), size=2)
                V[a] = 0.5 * (V[a] + V[b])
        try:
            V2, F2 = load_mesh((V, F), repair=True, puncture=True, largest_component=bool(k % 2))
        except TubecorrError:
            n_err += 1
            continue
        n_ok += 1
        assert check_mesh(V2, F2).is_tube and signed_volume(V2, F2) > 0
    assert n_ok > 10 and n_err > 10
