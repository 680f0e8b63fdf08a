"""Clean-up of segmentation meshes: --fix-topology (handles, specks) and --remesh (slivers)."""

from __future__ import annotations

import re

import numpy as np
import pytest
from support.shapes import genus, handled_capsule

from igl_tubecorr.cli.main import main
from igl_tubecorr.errors import MeshError, MultipleComponentsError, NotATubeError, OptionError
from igl_tubecorr.mesh import load_mesh, load_mesh_report, write_mesh
from igl_tubecorr.mesh._testing import closed_tube, straight, torus, tube
from igl_tubecorr.mesh.cleanup import equilateral_edge, fix_topology, hausdorff, remesh


@pytest.fixture(scope="module")
def genus2():
    """A bone-like capsule (radius 1, length 8) with 2 arches (genus 2) and a speck."""
    return handled_capsule(2, speck=True, pitch=0.1)


def _angles(V, F):
    X = V[F]
    out = []
    for k in range(3):
        a = X[:, (k + 1) % 3] - X[:, k]
        b = X[:, (k + 2) % 3] - X[:, k]
        cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.concatenate(out)


def test_generated_capsule_has_the_genus_it_should(genus2):
    V, F = genus2
    assert sorted(genus(V, F)) == [0, 2]  # the speck is a sphere


def test_fix_topology_makes_genus_zero_close_to_input(genus2):
    V, F = genus2
    V2, F2, info = fix_topology(V, F)
    assert genus(V2, F2) == [0]
    assert info["genus_before"] == 2 and info["genus_after"] == 0
    assert info["handles_removed"] == 2
    assert len(info["components_dropped"]) == 1
    assert info["components_dropped"][0]["area_fraction"] < 0.05
    # the arches stick out 0.5 + 0.18 = 0.68 from the shaft: that much may go, not more
    assert 0.05 < info["hausdorff"] < 0.85
    assert info["operation"] in ("closing", "opening")
    # the shaft far from the arches is kept within a fraction of a voxel
    far = np.abs(V2[:, 2] - 4.0) > 3.5
    far &= (V2[:, 2] > 0.3) & (V2[:, 2] < 7.7)
    r = np.hypot(V2[far, 0], V2[far, 1])
    assert np.abs(r - 1.0).max() < 0.05


def test_load_with_fix_topology_and_puncture_gives_a_tube(genus2):
    V, F = genus2
    with pytest.raises(MultipleComponentsError):
        load_mesh((V, F), puncture=True)
    V2, F2, report = load_mesh_report((V, F), fix_topology=True, puncture=True)
    assert report.n_boundary_loops == 2
    assert report.repairs["fix_topology"]["handles_removed"] == 2
    assert report.repairs["punctured"]


def test_fix_topology_leaves_genus_zero_alone():
    V, F = closed_tube()
    V2, F2, info = fix_topology(V, F)
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)
    assert info["handles_removed"] == 0 and info["hausdorff"] == 0.0


def test_fix_topology_refuses_a_big_handle():
    V, F = torus(R=2.0, r=0.5)  # the hole is 3 wide: not a segmentation error
    msg = "--fix-topology could not remove the 1 handle of this surface with a closing or opening"
    with pytest.raises(MeshError, match=re.escape(msg)):
        fix_topology(V, F)


def test_two_large_components_are_not_tiny():
    V, F = closed_tube()
    V2 = np.vstack([V, V + [5, 0, 0]])
    F2 = np.vstack([F, F + len(V)])
    with pytest.raises(MultipleComponentsError, match="keep one with --largest-component"):
        fix_topology(V2, F2)


def test_cli_check_reports_the_fix(tmp_path, capsys, genus2):
    p = tmp_path / "bone.ply"
    write_mesh(p, *genus2)
    assert main(["check", str(p), "--puncture"]) == 1
    out = capsys.readouterr().out
    assert out.startswith(f"FAIL {p}:") and len(out.splitlines()) == 1
    assert main(["check", str(p), "--puncture", "--fix-topology"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"OK   {p}:")
    assert re.search(r"fix-topology: removed 2 handles by a (closing|opening) of radius [\d.]+, "
                     r"dropped 1 tiny component \([\d.]+% of the area\); Hausdorff distance "
                     r"[\d.]+ \([\d.]+% of the size\)", out), out


# ------------------------------------------------------------------ remesh
def sliver_capsule():
    """A closed capsule triangulated with long thin faces (aspect ~20), like an MRI mesher's."""
    return closed_tube(n_around=96, n_along=6, curve=straight(8.0))


def test_remesh_removes_slivers():
    V, F = sliver_capsule()
    assert _angles(V, F).min() < 5
    V2, F2, info = remesh(V, F)
    assert genus(V2, F2) == [0]
    assert np.percentile(_angles(V2, F2), 1) > 25
    assert info["max_edge_after"] < 0.5 * info["max_edge_before"]
    assert info["target_edge"] == pytest.approx(equilateral_edge(V, F))
    assert info["hausdorff"] == pytest.approx(hausdorff(V, F, V2, F2))
    # the capsule's pole is a cone tip the remeshing rounds a little (2.5% of its length)
    assert info["hausdorff"] < 0.25


def test_remesh_keeps_an_open_tube_open():
    V, F = tube(n_around=48, n_along=3)
    V2, F2, report = load_mesh_report((V, F), remesh=0.2)
    assert report.n_boundary_loops == 2
    assert report.repairs["remesh"]["target_edge"] == 0.2
    e = np.linalg.norm(V2[F2] - V2[np.roll(F2, -1, axis=1)], axis=2)
    assert 0.1 < np.median(e) < 0.3


def test_remesh_option_errors(tmp_path, capsys):
    V, F = closed_tube()
    with pytest.raises(OptionError, match=re.escape("remesh must be True (edge length from the")):
        load_mesh((V, F), remesh=-1, require_tube=False)
    with pytest.raises(OptionError, match="more than a quarter of the mesh's size"):
        remesh(V, F, 10.0)
    p = tmp_path / "c.ply"
    write_mesh(p, V, F)
    assert main(["check", str(p), "--remesh-edge", "-1"]) == 1
    err = capsys.readouterr().err
    assert "--remesh-edge must be a positive edge length" in err and "Traceback" not in err


def test_cli_check_remesh_line(tmp_path, capsys):
    p = tmp_path / "s.ply"
    V, F = sliver_capsule()
    write_mesh(p, V, F)
    assert main(["check", str(p), "--puncture", "--remesh"]) == 0
    out = capsys.readouterr().out
    pattern = rf"remeshed to edge [\d.]+: {len(F):,} -> [\d,]+ faces, longest edge"
    assert re.search(pattern, out), out
    # the mesh given EDGE
    assert main(["check", str(p), "--puncture", "--remesh-edge", "0.4"]) == 0
    assert "remeshed to edge 0.4:" in capsys.readouterr().out


def test_remesh_does_not_hide_bad_topology():
    V, F = torus()
    with pytest.raises(NotATubeError):
        load_mesh((V, F), remesh=True)
