"""The bone phantoms' variants: allometric (correlated) bones and open bone tubes; the
default population drawn exactly as documented, whatever the variants add."""

import igl
import numpy as np
import pytest

from igl_tubecorr.errors import OptionError
from igl_tubecorr.phantoms import mesh_quality
from igl_tubecorr.phantoms.bones import (
    BONE_DEFAULTS,
    BonePopulation,
    BoneShape,
    bone_parameter_covariance,
    ideal_faces,
    make_bones,
    mesh_bone,
)


def test_default_bones_are_the_documented_independent_draws():
    """Re-drawn here from the documented recipe (seeded generator, seven normals per shape
    in the documented order, then the mesh): the default population is that, exactly."""
    o = BONE_DEFAULTS
    pop = make_bones(3, seed=5, n_vertices=600)
    assert pop.open_tips == 0 and "correlation" not in pop.options
    rng = np.random.default_rng(5)
    for s in pop.shapes:
        z = rng.standard_normal(7)
        size = 1 + o["size_sd"] * z[0]
        assert s.length == size * o["length"] * (1 + o["length_sd"] * z[1])
        assert s.shaft_radius == size * o["shaft_radius"] * (1 + o["shaft_radius_sd"] * z[2])
        assert s.bulb == o["bulb"] * (1 + o["bulb_sd"] * z[3])
        assert s.condyle == o["condyle"] * (1 + 0.1 * z[4])
        assert s.condyle_angle == 0.2 * z[5] and s.taper == o["taper_sd"] * z[6]
    V, F = mesh_bone(pop.shapes[0], 600, rng=rng)
    V0, F0 = pop.meshes[0]
    np.testing.assert_array_equal(F0, F)
    np.testing.assert_allclose((V0 - pop.translations[0]) @ pop.rotations[0], V, atol=1e-9)


@pytest.mark.parametrize("c", [0.5, 0.85])
def test_allometric_bones_are_correlated_as_documented(c):
    pop = make_bones(300, seed=2, n_vertices=60, correlation=c)
    o = BONE_DEFAULTS
    X = np.array([[s.length / o["length"], s.shaft_radius / o["shaft_radius"],
                   s.bulb / o["bulb"], s.condyle / o["condyle"]] for s in pop.shapes]) - 1
    C = bone_parameter_covariance(c)
    r = np.corrcoef(X.T)[np.triu_indices(4, 1)]
    assert np.all(np.abs(r - c) < 0.12)  # 300 shapes: sd of r below 0.05
    np.testing.assert_allclose(X.std(axis=0), np.sqrt(np.diag(C)), rtol=0.15)
    # the default's covariance: only the length and the shaft radius share the size
    C0 = bone_parameter_covariance()
    assert C0[0, 1] == o["size_sd"] ** 2 and np.count_nonzero(C0 - np.diag(np.diag(C0))) == 2
    assert pop.options["correlation"] == c


def test_open_bone_tubes_are_tubes_cut_on_the_planes(tmp_path):
    f = 0.03
    pop = make_bones(2, seed=1, n_vertices=1500, correlation=0.8, open_tips=f)
    for i, (V, F) in enumerate(pop.meshes):
        q = mesh_quality(V, F)
        assert q["n_boundary_loops"] == 2 and q["euler"] == 0 and q["manifold"]
        assert q["consistent"] and q["min_area"] > 0
        rims = np.concatenate(igl.boundary_loop_all(F))
        frac = np.sort(pop.axis_fraction(i, V[rims]))
        np.testing.assert_allclose(frac[: len(frac) // 3], f, atol=1e-9)
        np.testing.assert_allclose(frac[-len(frac) // 3:], 1 - f, atol=1e-9)
        # the ideal points lie on the surface, their faces an open tube facing outwards
        T = pop.ideal_points(i, 24, 30)
        Fi = ideal_faces(24, 30, f)
        assert len(T) == 24 * 30 and len(igl.boundary_loop_all(Fi)) == 2
        assert np.sqrt(igl.point_mesh_squared_distance(T, V, F)[0]).max() < 0.2
        loc = (T - pop.translations[i]) @ pop.rotations[i]
        N = igl.per_vertex_normals(loc, Fi)
        assert np.all(np.einsum("kd,kd->k", N[:, :2], loc[:, :2]) > 0)
    pop.save(tmp_path)
    back = BonePopulation.load(tmp_path)
    assert back.open_tips == f and back.options["correlation"] == 0.8
    np.testing.assert_allclose(back.ideal_points(1, 24, 30), pop.ideal_points(1, 24, 30))


def test_variant_options_are_checked():
    with pytest.raises(OptionError, match="correlation must be in"):
        make_bones(2, correlation=1.0)
    with pytest.raises(OptionError, match="open_tips must be"):
        make_bones(2, open_tips=0.3)
    assert isinstance(make_bones(2, n_vertices=200, correlation=0.0).shapes[0], BoneShape)


def test_phantoms_cli_writes_the_variants(tmp_path, capsys):
    from igl_tubecorr.cli.main import main

    out = tmp_path / "allometric"
    assert main(["phantoms", "bones", "--out", str(out), "--n", "3", "--vertices", "300",
                 "--correlation", "0.8", "--open-tips", "0.03", "--no-progress"]) == 0
    pop = BonePopulation.load(out)
    assert pop.open_tips == 0.03 and pop.options["correlation"] == 0.8
    assert all(mesh_quality(V, F)["n_boundary_loops"] == 2 for V, F in pop.meshes)
    capsys.readouterr()
    assert main(["phantoms", "disks", "--out", str(tmp_path / "d"), "--correlation",
                 "0.5"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["tubecorr phantoms: error: --correlation and --open-tips apply to bones only"]
    assert not (tmp_path / "d").exists()
