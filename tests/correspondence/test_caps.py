"""Cap disk maps, capped templates and the template that follows the mean shape."""

import igl
import numpy as np
import pytest

from igl_tubecorr.correspondence.caps import (
    cap_disk_map,
    disk_to_extended,
    extended_to_disk,
    is_cap_point,
    make_cap_maps,
    sample_caps,
)
from igl_tubecorr.correspondence.template import (
    add_caps,
    cylinder_template,
    locate_on_template,
    population_template,
)
from igl_tubecorr.correspondence.transforms import ShapeState
from igl_tubecorr.errors import ClosedSurfaceError
from igl_tubecorr.mesh import boundary_loops, check_mesh, puncture
from igl_tubecorr.mesh._testing import bent, bone_radius, closed_tube
from igl_tubecorr.parametrization import parametrize, sample_surface

H = 2 * np.pi


def _edges(F):
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)


def assert_closed_genus0(X, F):
    """Closed, genus 0, outward (the project's own check says 'closed surface, genus 0')."""
    with pytest.raises(ClosedSurfaceError, match="genus 0, no boundary"):
        check_mesh(X, F)
    e, cnt = _edges(F)
    assert np.all(cnt == 2)
    assert len(X) - len(e) + len(F) == 2
    vol = np.einsum("ij,ij->i", X[F[:, 0]], np.cross(X[F[:, 1]], X[F[:, 2]])).sum() / 6
    assert vol > 0


def signed_areas(D, F):
    a, b, c = D[F[:, 0]], D[F[:, 1]], D[F[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])


@pytest.fixture(scope="module")
def bone():
    """A bent closed tube with end bulbs, punctured with big caps, parametrized."""
    V, F = closed_tube(n_around=32, n_along=40, radius=bone_radius(), curve=bent(bend=1.0))
    p = puncture(V, F, keep_caps=True, cap_fraction=0.15)
    par = parametrize(p.V, p.F)
    return V, F, p, par, make_cap_maps(p, par.u, H)


def test_extended_coordinates_round_trip():
    rng = np.random.default_rng(0)
    for end in (0, 1):
        r = np.sqrt(rng.uniform(0.01, 0.99, 50))
        a = rng.uniform(0, H, 50)
        s = -1 if end == 0 else 1
        D = np.column_stack([r * np.cos(a), s * r * np.sin(a)])
        U = disk_to_extended(D, end, H)
        assert np.all(is_cap_point(U, H))
        np.testing.assert_allclose(U[:, 0], a, atol=1e-12)
        e, D2 = extended_to_disk(U, H)
        assert np.all(e == end)
        np.testing.assert_allclose(D2, D, atol=1e-12)
    assert not is_cap_point(np.array([[1.0, 0.0], [2.0, H]]), H).any()


def test_cap_disk_maps_are_one_to_one_with_the_tube_angles_on_the_circle(bone):
    V, F, p, par, caps = bone
    assert [c.end for c in caps] == [0, 1]
    for c in caps:
        assert len(c.V) > len(c.loop) + 10  # the caps have interior vertices
        np.testing.assert_allclose(np.hypot(*c.D[c.loop].T), 1.0, atol=1e-12)
        assert np.hypot(*c.D.T).max() <= 1 + 1e-12
        assert np.all(signed_areas(c.D, c.F) > 0)
        U = c.extended_u(H)
        # the boundary's angle is the tube's u0 at the same vertices
        d = np.angle(np.exp(1j * (U[c.loop, 0] - par.u[c.tube_loop, 0])))
        np.testing.assert_allclose(d, 0.0, atol=1e-9)
        assert np.all(is_cap_point(np.delete(U, c.loop, axis=0), H))


def test_cap_disk_map_rejects_a_cap_oriented_against_the_tube(bone):
    _, _, p, par, caps = bone
    c = caps[0]
    with pytest.raises(Exception, match="folds"):
        cap_disk_map(c.V, c.F[:, ::-1], c.loop, par.u[c.tube_loop, 0], 0)


def test_add_caps_closes_the_template_without_duplicates():
    U, F = cylinder_template(n_around=24)
    U2, F2 = add_caps(U, F, H)
    np.testing.assert_array_equal(U2[: len(U)], U)
    np.testing.assert_array_equal(F2[: len(F)], F)
    assert is_cap_point(U2[len(U):], H).all()
    # no two vertices at the same place on the capsule x = (r cos, r sin, z)
    e, D = extended_to_disk(U2, H)
    z = np.where(e == 0, -np.sqrt(1 - (D ** 2).sum(1)), np.where(e == 1, H + np.sqrt(
        np.maximum(0, 1 - (D ** 2).sum(1))), U2[:, 1]))
    X = np.column_stack([np.where(e < 0, np.cos(U2[:, 0]), D[:, 0]),
                         np.where(e < 0, np.sin(U2[:, 0]), np.where(e == 0, -D[:, 1], D[:, 1])),
                         z])
    assert_closed_genus0(X, F2)
    dmin = np.linalg.norm(X[:, None] - X[None], axis=2)[np.triu_indices(len(X), 1)].min()
    assert dmin > 0.05


def _sampler(p, par, caps, state):
    def sample(U):
        U = np.asarray(U, dtype=np.float64)
        X = np.zeros((len(U), 3))
        c = is_cap_point(U, H)
        X[~c] = sample_surface(p.V, p.F, par.u, state.param_map(U[~c]), height=H)
        if c.any():
            X[c] = sample_caps(caps, state, U[c], H)
        return X
    return sample


def _rho(seed):
    """A random one-to-one reparametrization (it turns the end rings too)."""
    from igl_tubecorr.bspline import CylinderGrid, Reparametrization

    rho = Reparametrization(CylinderGrid(8, 5, H))
    theta = np.random.default_rng(seed).normal(scale=0.05, size=rho.theta.shape)
    rho = Reparametrization(rho.grid, theta)
    assert rho.is_one_to_one()
    ring = np.column_stack([np.linspace(0, H, 9), np.zeros(9)])
    assert np.abs(np.angle(np.exp(1j * (rho.evaluate(ring)[:, 0] - ring[:, 0])))).max() > 1e-3
    return rho


@pytest.mark.parametrize("swap,phi,rho", [(False, 0.0, None), (True, 0.0, None),
                                          (False, 1.3, 1), (True, -2.0, 2)])
def test_capped_corresponded_mesh_is_closed_and_on_the_input(bone, swap, phi, rho):
    V, F, p, par, caps = bone
    st = ShapeState(swap, np.zeros(3), [1, 0, 0, 0], np.zeros(3), phi,
                    None if rho is None else _rho(rho), H)
    sample = _sampler(p, par, caps, st)
    U, T = add_caps(*cylinder_template(H, n_around=32), H)
    X = sample(U)
    assert_closed_genus0(X, T)
    # every vertex lies on the closed input
    d = np.sqrt(igl.point_mesh_squared_distance(X, V, F)[0])
    assert d.max() < 1e-9
    # rim stitch: cap points just inside the rim are next to the tube's end ring
    rim = np.column_stack([np.linspace(0, H, 40, endpoint=False), np.full(40, -1e-7)])
    on_ring = rim.copy()
    on_ring[:, 1] = 0.0
    np.testing.assert_allclose(sample(rim), sample(on_ring), atol=1e-4)
    # the caps turn with the tube: a cap point keeps its angle relative to the ring point
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    med = np.median(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1))
    sq = igl.point_mesh_squared_distance(V, X, T)[0]
    assert np.percentile(np.sqrt(sq), 95) <= 1.5 * med


def test_population_template_on_a_closed_bone_follows_the_surface(bone):
    V, F, p, par, caps = bone
    st = ShapeState(False, np.zeros(3), [1, 0, 0, 0], np.zeros(3), 0.0, None, H)
    sample = _sampler(p, par, caps, st)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    med = float(np.median(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)))
    U, T, info = population_template(sample, H, closed=True, edge_length=med)
    X = sample(U)
    assert_closed_genus0(X, T)
    ed = np.linalg.norm(X[T[:, [0, 1, 2]]] - X[T[:, [1, 2, 0]]], axis=2).ravel()
    assert 0.7 * med < np.median(ed) < 1.4 * med
    sq = igl.point_mesh_squared_distance(V, X, T)[0]
    assert np.percentile(np.sqrt(sq), 95) <= 1.5 * med
    # the memory bound caps the vertex count
    U2, T2, info2 = population_template(sample, H, closed=True, edge_length=med,
                                        max_vertices=500)
    assert len(U2) < 650 and info2["edge_length"] > med


def test_population_template_spreads_vertices_over_compressed_regions():
    """A tube whose parametrization squeezes half its length into 10 % of u1: the
    template must give that half about half of the vertices (the uniform one gives 10 %)."""
    def u1_to_z(u1):  # z in [0, 2]; u1 < 0.1 h holds z in [0, 1]
        t = u1 / H
        return np.where(t < 0.1, t / 0.1, 1 + (t - 0.1) / 0.9)

    def sample(U):
        return np.column_stack([0.3 * np.cos(U[:, 0]), 0.3 * np.sin(U[:, 0]), u1_to_z(U[:, 1])])

    U, T, _ = population_template(sample, H, closed=False, edge_length=0.05)
    X = sample(U)
    frac = np.mean(X[:, 2] < 1.0)
    assert 0.4 < frac < 0.6
    check_mesh(X, T)  # a tube: two boundary loops
    for lp in boundary_loops(X, T):
        assert np.all(U[lp, 1] == U[lp[0], 1]) and U[lp[0], 1] in (0.0, H)
    Uu, _ = cylinder_template(H)
    assert np.mean(sample(Uu)[:, 2] < 1.0) < 0.15


def test_locate_on_template_gives_back_the_vertices_coordinates():
    U, T = add_caps(*cylinder_template(H, n_around=16), H)
    e, D = extended_to_disk(U, H)
    X = np.column_stack([np.cos(U[:, 0]), np.sin(U[:, 0]), U[:, 1]])
    X[e >= 0] = np.column_stack([D[e >= 0], np.where(e[e >= 0] == 0, -0.5, H + 0.5)])
    X[e >= 0, 1] *= np.where(e[e >= 0] == 0, -1, 1)
    V2, d = locate_on_template(X, X, U, T, H)
    assert d.max() < 1e-12
    tube = ~is_cap_point(U, H)
    np.testing.assert_allclose(np.angle(np.exp(1j * (V2[tube, 0] - U[tube, 0]))), 0, atol=1e-9)
    np.testing.assert_allclose(V2[:, 1], U[:, 1], atol=1e-9)


def test_population_template_falls_back_to_an_arclength_grid(bone, monkeypatch, caplog):
    """If remeshing fails, the template is still closed, with rows at equal arclength."""
    import igl_tubecorr.correspondence.template as tpl

    def broken(*a, **k):
        raise RuntimeError("remeshing broke")

    monkeypatch.setattr(tpl, "_remesh", broken)
    V, F, p, par, caps = bone
    st = ShapeState(False, np.zeros(3), [1, 0, 0, 0], np.zeros(3), 0.0, None, H)
    sample = _sampler(p, par, caps, st)
    with caplog.at_level("WARNING"):
        U, T, info = population_template(sample, H, closed=True, edge_length=0.1)
    assert "remeshing broke" in info["fallback"] and "remeshing the mean" in caplog.text
    assert_closed_genus0(sample(U), T)


def test_a_fold_of_the_disk_map_is_repaired_locally(bone):
    """One folded face (a sliver at the rim, as the cut can leave) is repaired by
    re-solving a few rings around it; the rest of the harmonic map is kept, so the
    cap's correspondence does not switch to a different map (a whole-cap Tutte map
    put a colon's cap points up to 10 mm from its remeshed twin's)."""
    from igl_tubecorr.correspondence.caps import _local_repair

    _, _, p, par, caps = bone
    c = caps[0]
    D = c.D.copy()
    inner = np.setdiff1d(np.arange(len(c.V)), c.loop)
    # fold the faces around one interior vertex: move it across its neighbours
    v = inner[len(inner) // 2]
    nb = np.unique(c.F[(c.F == v).any(axis=1)])
    nb = nb[nb != v]
    D[v] = 2 * D[nb[0]] - D[v]  # reflected across a neighbour
    assert np.any(signed_areas(D, c.F) <= 0)
    R = _local_repair(c.V, c.F, c.loop, D, 2)
    assert np.all(signed_areas(R, c.F) > 0)
    # far from the fold the map is the harmonic one, untouched
    far = np.linalg.norm(c.V - c.V[v], axis=1) > 6 * np.median(
        np.linalg.norm(c.V[c.F[:, 0]] - c.V[c.F[:, 1]], axis=1))
    np.testing.assert_array_equal(R[far], c.D[far])
