"""Closed inputs through the whole pipeline: closed corresponded meshes, caps in the folder."""

import igl
import numpy as np
import pytest
from support.pipeline import FAST, random_rotation

from igl_tubecorr.correspondence import CorrespondenceResult, correspond
from igl_tubecorr.errors import ClosedSurfaceError
from igl_tubecorr.mesh import check_mesh, read_mesh
from igl_tubecorr.mesh._testing import bent, closed_tube

H = 2 * np.pi


def bone(k, rng):
    """A closed bone-like shape: bent shaft, two different end bulbs, random pose."""
    a, b = 1.1 + 0.1 * k, 1.5 - 0.05 * k

    def radius(t):
        return 0.5 + (a - 0.5) * np.exp(-(t / 0.12) ** 2) + (b - 0.5) * np.exp(
            -((1 - t) / 0.12) ** 2)

    V, F = closed_tube(32, 40, radius=radius, curve=bent(bend=0.6 + 0.2 * k))
    return 10.0 * V @ random_rotation(rng).T + rng.normal(scale=3.0, size=3), F


def median_edge(V, F):
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return float(np.median(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)))


@pytest.fixture(scope="module")
def closed_run(tmp_path_factory):
    rng = np.random.default_rng(3)
    meshes = [bone(k, rng) for k in range(3)]
    out = tmp_path_factory.mktemp("caps") / "out"
    res = correspond(meshes, levels=1, out=out, puncture=True, cap_fraction=0.1, **FAST)
    return meshes, out, res


def test_corresponded_meshes_of_closed_inputs_are_closed_and_cover_them(closed_run):
    meshes, out, res = closed_run
    assert res.closed
    assert res.template_info["kind"] == "mean-surface"
    for (V, F), name in zip(meshes, res.names, strict=True):
        X, T = read_mesh(out / "corresponded" / f"{name}.ply")
        with pytest.raises(ClosedSurfaceError, match="genus 0, no boundary"):
            check_mesh(X, T)
        d = np.sqrt(igl.point_mesh_squared_distance(V, X, T)[0])
        assert np.percentile(d, 95) <= 1.5 * median_edge(V, F)
        # inputs/ holds the whole closed input (caps included) with the two cut loops
        # inserted: its vertices are the input's (a few slid along it onto a loop) and
        # new ones on its edges, all on the input surface
        Vi, Fi = read_mesh(out / "inputs" / f"{name}.ply")
        assert len(Vi) >= len(V)
        assert np.sqrt(igl.point_mesh_squared_distance(Vi, V, F)[0]).max() < 1e-9 * np.ptp(V)
        # the corresponded vertices lie on the mesh used, and on the input to a small
        # fraction of an edge: the faces re-made around a vertex slid onto a loop are
        # chords of the input (measured 0.038 edge here, below the input's own chord
        # error h^2 / (8 R), about 0.05 edge)
        assert np.sqrt(igl.point_mesh_squared_distance(X, Vi, Fi)[0]).max() < 1e-6 * np.ptp(V)
        assert np.sqrt(igl.point_mesh_squared_distance(X, V, F)[0]).max() < (
            0.06 * median_edge(V, F))


def test_closed_result_loads_back_with_its_caps_and_template(closed_run):
    meshes, out, res = closed_run
    back = CorrespondenceResult.load(out)
    assert back.closed
    np.testing.assert_array_equal(back.template_u, res.template_u)
    np.testing.assert_array_equal(back.template_faces, res.template_faces)
    for i in range(len(res)):
        np.testing.assert_allclose(back.corresponded(i), res.corresponded(i), atol=1e-9)


def test_coords_of_cap_vertices_map_back_to_them(closed_run):
    """Each input vertex's correspondence coordinates, sampled on its own shape, give the
    vertex back: on the tube and on the caps."""
    meshes, out, res = closed_run
    for i in range(len(res)):
        V, _, u = res.input_surface(i)
        W = res.coords(i)
        cap = (u[:, 1] < 0) | (u[:, 1] > H)
        assert cap.sum() > 20
        X = res.sample(i, W)
        np.testing.assert_allclose(X[cap], V[cap], atol=1e-6 * np.ptp(V))
        np.testing.assert_allclose(X[~cap], V[~cap], atol=1e-6 * np.ptp(V))


def test_resume_keeps_the_caps(closed_run):
    """The caps live in the preprocess checkpoint: a resumed run is closed and the same."""
    meshes, out, res = closed_run
    again = correspond(meshes, levels=1, out=out, puncture=True, cap_fraction=0.1, resume=True,
                       **FAST)
    assert "preprocess" in again.info["resumed"]
    assert again.closed
    np.testing.assert_array_equal(again.template_faces, res.template_faces)
    for i in range(len(res)):
        np.testing.assert_allclose(again.corresponded(i), res.corresponded(i), atol=1e-9)


def test_fit_a_closed_mesh_to_a_closed_model(closed_run, tmp_path, capsys):
    """``tubecorr fit`` on a closed run fits the whole closed mesh (caps included)."""
    import json

    from igl_tubecorr.cli.main import main
    from igl_tubecorr.mesh import write_mesh

    meshes, out, res = closed_run
    V, F = meshes[1]
    p = tmp_path / "again.ply"
    write_mesh(p, V, F)
    capsys.readouterr()
    assert main(["fit", str(out), str(p), "--json", "--out", str(tmp_path / "fit.ply")]) == 0
    d = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert d["mean_distance"] < 0.5 * median_edge(V, F)
    X, T = read_mesh(tmp_path / "fit.ply")
    with pytest.raises(ClosedSurfaceError):
        check_mesh(X, T)
    # the fitted closed model covers the caps of the mesh too
    dist = np.sqrt(igl.point_mesh_squared_distance(V, X, T)[0])
    assert np.percentile(dist, 95) <= 1.5 * median_edge(V, F)
