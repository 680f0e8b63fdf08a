"""A shape and its remeshed twin must get the same correspondence (issue 11).

Three things used to depend on the triangulation, and each is tested here on
two meshes of one analytic bone (:mod:`igl_tubecorr.phantoms.bones`: every
vertex on the surface, another mesh seed and vertex count):

- the puncture's cut, made of whole faces around a vertex, so its rim ran
  through the triangulation's vertices (up to an edge length apart on twins):
  :func:`~igl_tubecorr.mesh.puncturing.puncture_at` cuts along exact
  geodesic circles about points chosen in correspondence;
- the rigid stage's start ``phi``: ``u0 = 0`` was wherever the origin vertex
  was; now it is geometric (``rigid._canonical_phi``);
- the whole-shape alignment, from random samples and face normals: its last
  polish uses the midpoint quadrature and interpolated normals.
"""

import numpy as np
import pytest

from igl_tubecorr._geometry import SampledSurface, icp, rodrigues, stable_frame
from igl_tubecorr.errors import NotATubeError, OptionError
from igl_tubecorr.mesh import check_mesh
from igl_tubecorr.mesh._testing import closed_tube
from igl_tubecorr.mesh.puncturing import puncture, puncture_at, tube_tips
from igl_tubecorr.phantoms.bones import make_bones


def _local(pop, k):
    V, F = pop.meshes[k]
    return (V - pop.translations[k]) @ pop.rotations[k], F


@pytest.fixture(scope="module")
def twin_pair():
    pop = make_bones(1, seed=0, n_vertices=3000, twins=1)
    A, B = _local(pop, 0), _local(pop, 1)
    a, b, da, _ = tube_tips(*A)
    return A, B, A[0][[a, b]], float(da[b])


def _to_polyline(P, Q):
    """Distance of each point of ``P`` to the closed polyline ``Q``."""
    A, B = Q, np.roll(Q, -1, axis=0)
    ab = B - A
    out = []
    for p in P:
        t = np.clip(((p - A) * ab).sum(1) / (ab * ab).sum(1), 0, 1)
        out.append(np.min(np.linalg.norm(A + t[:, None] * ab - p, axis=1)))
    return np.array(out)


def _rims(p):
    return [p.V[c.tube_loop] for c in p.caps]


def _exact_distance(V, F, source_point, targets):
    import igl

    from igl_tubecorr.mesh._isocut import insert_point

    V2, F2, s = insert_point(V, F, source_point)
    d = igl.exact_geodesic(V2, F2, np.array([s]), np.array([], dtype=np.int64),
                           np.arange(len(V2)), np.array([], dtype=np.int64))
    sq, fi, C = igl.point_mesh_squared_distance(np.ascontiguousarray(targets), V2, F2)
    bc = igl.barycentric_coordinates(C, V2[F2[fi, 0]], V2[F2[fi, 1]], V2[F2[fi, 2]])
    return (bc * d[F2[fi]]).sum(axis=1), np.sqrt(sq)


def test_puncture_at_cuts_along_geodesic_circles(twin_pair):
    (V, F), _, C, L = twin_pair
    r = 0.05 * L
    p = puncture_at(V, F, C, r, keep_caps=True)
    assert check_mesh(p.V, p.F).n_boundary_loops == 2
    edge = np.median(np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1))
    for k, rim in enumerate(_rims(p)):
        d, off = _exact_distance(V, F, C[k], rim)
        # on the input surface (vertices only slide along it) and on the circle
        assert off.max() < 0.05 * edge
        assert np.abs(d - r).max() < 0.02 * r, (k, np.abs(d - r).max(), r)
    # tube and caps are the whole input surface
    def area(V, F):
        return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]],
                                              V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()
    total = area(p.V, p.F) + sum(area(c.V, c.F) for c in p.caps)
    assert total == pytest.approx(area(V, F), rel=1e-3)
    Vs, Fs = p.surface
    assert check_mesh(Vs, Fs, require_tube=False).n_boundary_loops == 0


def test_twins_are_cut_along_the_same_curves(twin_pair):
    """The exact cut puts the twins' rims within 0.1 mm (chord error included);
    the vertex cut of puncture() leaves them up to an edge length apart."""
    A, B, C, L = twin_pair
    exact = [_rims(puncture_at(*M, C, 0.05 * L, keep_caps=True)) for M in (A, B)]
    vertex = [_rims(puncture(*M, keep_caps=True)) for M in (A, B)]
    edge = np.median(np.linalg.norm(A[0][A[1][:, 0]] - A[0][A[1][:, 1]], axis=1))

    def gap(rims):
        out = []
        for ra in rims[0]:
            rb = min(rims[1], key=lambda q: np.linalg.norm(q.mean(0) - ra.mean(0)))
            out.append(_to_polyline(ra, rb).max())
        return max(out)

    assert gap(exact) < 0.1
    assert gap(vertex) > 0.3 * edge  # the old cut: what this test guards against


def test_puncture_at_errors():
    V, F = closed_tube()
    a, b, da, _ = tube_tips(V, F)
    C = V[[a, b]]
    with pytest.raises(OptionError, match="two 3D points"):
        puncture_at(V, F, C[0], 0.1)
    with pytest.raises(OptionError, match="positive"):
        puncture_at(V, F, C, -1.0)
    with pytest.raises(NotATubeError, match="overlap"):
        puncture_at(V, F, C, 0.6 * da[b])
    V2, F2 = puncture(V, F)
    with pytest.raises(NotATubeError, match="closed surface of genus 0"):
        puncture_at(V2, F2, C, 0.1)
    # a closed capsule cut at its poles is a tube with rims at the given radius
    V3, F3 = puncture_at(V, F, C, 0.1 * da[b])
    assert check_mesh(V3, F3).n_boundary_loops == 2


def test_quadrature_alignment_of_twins(twin_pair):
    """The polish's ICP (midpoint quadrature, interpolated normals) aligns a twin onto
    its original to a fraction of a degree; random samples with face normals do not."""
    A, B, _, _ = twin_pair
    rng = np.random.default_rng(0)
    SA, SB = SampledSurface(*A, 1000, rng), SampledSurface(*B, 1000, rng)

    def angle(R):
        return np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))

    R, t, sc, _ = icp(SB.quadrature(), SA.quadrature(), np.eye(3), np.zeros(3), 1.0,
                            iters=40, tol=0.0, last=True)
    R0, *_ = icp(SB, SA, np.eye(3), np.zeros(3), 1.0, iters=40, tol=0.0)
    assert angle(R) < 0.25
    assert angle(R) < angle(R0)
    assert np.linalg.norm(t) < 0.01 and abs(sc - 1) < 1e-3


def test_pipeline_twins_coincide():
    from igl_tubecorr.correspondence.pipeline import correspond

    pop = make_bones(5, seed=0, n_vertices=3000, twins=1)
    res = correspond(pop.meshes, names=pop.names, puncture=True, levels=2)
    i = int(np.flatnonzero(pop.twin_of >= 0)[0])
    j = int(pop.twin_of[i])
    loc = [(res.corresponded(k) - pop.translations[k]) @ pop.rotations[k] for k in (i, j)]
    d = np.linalg.norm(loc[0] - loc[1], axis=1)
    # before: median 0.40, p95 0.70, max 1.31 mm
    assert np.median(d) < 0.1 and np.percentile(d, 95) < 0.2
    assert all(e["cut_in_correspondence"] for e in res.info["ends"])


def test_closed_inputs_are_parametrized_once(monkeypatch):
    """Closed inputs are only loaded by the per-shape stage; the end stage cuts them at
    the corresponding points and parametrizes them then: one parametrization each."""
    import igl_tubecorr.correspondence.pipeline as par
    from igl_tubecorr.correspondence.pipeline import correspond

    calls = []
    real = par.parametrize

    def counting(V, F, **kw):
        calls.append(len(V))
        return real(V, F, **kw)

    monkeypatch.setattr(par, "parametrize", counting)
    pop = make_bones(3, seed=1, n_vertices=1500)
    res = correspond(pop.meshes, names=pop.names, puncture=True, levels=0, jobs=1,
                     n_landmarks=300, template=(16, None))
    assert len(calls) == 3
    assert all(e["cut_in_correspondence"] for e in res.info["ends"])
    # the old order (ends chosen by the rigid stage) punctures each at its own tips
    calls.clear()
    res = correspond(pop.meshes, names=pop.names, puncture=True, levels=0, jobs=1,
                     n_landmarks=300, template=(16, None), ends="rigid")
    assert len(calls) == 3


def test_the_angle_about_a_flat_long_axis_comes_from_the_principal_axes():
    """On nearly axisymmetric bones the alignment's angle about the long axis is
    triangulation noise (this seed's twin was 1.75 degrees off its original before);
    the principal axes settle it the same for both."""
    from igl_tubecorr.correspondence import ends

    pop = make_bones(5, seed=3, n_vertices=3000, twins=1)
    i = int(np.flatnonzero(pop.twin_of >= 0)[0])
    j = int(pop.twin_of[i])
    ch = ends.choose_ends(pop.meshes)
    dR = (ch[i].R @ pop.rotations[i]) @ (ch[j].R @ pop.rotations[j]).T
    assert np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 0.3
    # the turn about the axis that brings the second axes together, the nearer of the
    # two signs
    E = np.eye(3)
    for a in (0.3, 0.3 + np.pi):
        Rz = rodrigues(np.array([a, 0.0, 0.0]))
        assert ends._about_axis(E, E, Rz, E[:, 0]) == pytest.approx(-0.3)
    # minor axes that are not defined (an axisymmetric shape) come from the file frame
    # (the same for a copy in the same pose), defined ones are the principal axes
    F0 = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]).T
    np.testing.assert_array_equal(stable_frame(F0, np.array([3.0, 1.0, 0.9])), F0)
    S = stable_frame(F0, np.array([3.0, 1.0, 0.999]))
    np.testing.assert_allclose(S[:, 0], F0[:, 0])
    np.testing.assert_allclose(S[:, 1], [1.0, 0.0, 0.0])
    assert np.linalg.det(S) == pytest.approx(1.0)


def test_an_axisymmetric_shape_and_its_remeshed_copy_keep_one_angle():
    """Disk phantoms (minor extents 0.05 % apart) and a remeshed copy of one in its
    pose: the alignment's angle about the axis was free (166 degrees apart); the file
    frame now decides it alike for both."""
    from igl_tubecorr.correspondence import ends
    from igl_tubecorr.phantoms import make_population

    pop = make_population("disks", 6, seed=0)
    V, F = pop.meshes[0]
    twin = _remesh(V, F)
    ch = ends.choose_ends(list(pop.meshes) + [twin])
    dR = ch[0].R @ ch[-1].R.T
    assert np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 1.0


def _remesh(V, F):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    e = np.median(np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1))
    ms.apply_filter("meshing_isotropic_explicit_remeshing", iterations=5,
                    targetlen=pymeshlab.PureValue(1.1 * e))
    m = ms.current_mesh()
    return np.array(m.vertex_matrix()), np.array(m.face_matrix())


def test_the_polish_survives_the_colons_degenerate_faces(shared_data):
    """Segmentation meshes have zero-area faces, which have no barycentric coordinates:
    their interpolated normals must not put NaN into the polish's least squares (the
    five descending colons stopped with 'SVD did not converge')."""
    from support.data import DESCENDING

    from igl_tubecorr.correspondence import ends
    from igl_tubecorr.mesh import load_mesh

    meshes = [load_mesh(str(shared_data / "gca-colon" / p), largest_component=True,
                        require_tube=False) for p in DESCENDING]
    ch = ends.choose_ends(meshes)
    assert all(np.isfinite(c.R).all() and np.isfinite(c.t).all() for c in ch)


def test_a_closed_input_that_cannot_be_cut_falls_back_or_is_skipped(monkeypatch):
    """A shape whose cut in correspondence fails is punctured at its own tips (and says
    so); one that cannot be punctured at all is skipped with --skip-invalid, as the
    per-shape stage did before closed inputs were cut after it, else the run stops."""
    import igl_tubecorr.mesh.closed as pz
    from igl_tubecorr.correspondence.pipeline import correspond
    from igl_tubecorr.errors import MeshError

    pop = make_bones(4, seed=1, n_vertices=1500)
    bad_n = len(pop.meshes[2][0])
    real_at, real_own = pz.puncture_at, pz.puncture

    def failing_at(V, F, *a, **k):
        if len(V) == bad_n:
            raise NotATubeError("test: no cut here")
        return real_at(V, F, *a, **k)

    monkeypatch.setattr(pz, "puncture_at", failing_at)
    kw = dict(names=pop.names, puncture=True, levels=0, jobs=1, n_landmarks=300,
              template=(16, None))
    res = correspond(pop.meshes, **kw)
    cut = {e["name"]: e["cut_in_correspondence"] for e in res.info["ends"]}
    assert cut == {n: n != pop.names[2] for n in pop.names}

    def failing_own(V, F, *a, **k):
        if len(V) == bad_n:
            raise NotATubeError("test: no puncture either")
        return real_own(V, F, *a, **k)

    monkeypatch.setattr(pz, "puncture", failing_own)
    with pytest.raises(MeshError, match="no puncture either"):
        correspond(pop.meshes, **kw)
    res = correspond(pop.meshes, skip_invalid=True, **kw)
    assert res.names == [n for n in pop.names if n != pop.names[2]]
    assert [s["name"] for s in res.info["skipped"]] == [pop.names[2]]
