import re
import subprocess
import sys

import numpy as np
import pymeshlab
import pytest

from igl_tubecorr import meshlab
from igl_tubecorr.errors import OptionError
from igl_tubecorr.meshlab import FilterScript, FilterScriptError, apply_filter, to_absolute
from igl_tubecorr.meshlab.filters import layers, make_mesh

EXPECTED = {
    "get_tube_validation",
    "meshing_puncture_closed_surface",
    "compute_texcoord_cylindrical_parametrization_per_vertex",
    "compute_scalar_parametrization_distortion_per_vertex",
    "generate_bspline_surface_approximation",
    "generate_tube_correspondence",
    "generate_shape_model_mean_and_modes",
    "get_shape_model_quality_measures",
    "meshing_keep_largest_component",
}


@pytest.fixture(scope="module")
def phantoms():
    from igl_tubecorr.phantoms import make_population

    return make_population("cylinders", n=4, seed=3, n_vertices=800)


def _ms(*meshes):
    ms = pymeshlab.MeshSet()
    for k, (V, F) in enumerate(meshes):
        ms.add_mesh(make_mesh(V, F), f"shape{k}")
    return ms


def _closed_capsule():
    """A closed, elongated genus-0 surface (an ellipsoid 80 x 20 x 20)."""
    import trimesh

    t = trimesh.creation.icosphere(subdivisions=3)
    V = np.asarray(t.vertices, dtype=np.float64) * np.array([40.0, 10.0, 10.0])
    return V, np.asarray(t.faces, dtype=np.int64)


def test_registry_names_follow_pymeshlab_style():
    assert EXPECTED <= set(meshlab.filter_list())
    for name in meshlab.filter_list():
        assert name.split("_")[0] in {"compute", "meshing", "generate", "get", "apply"}
        f = meshlab.REGISTRY[name]
        assert f.description and f.reads and f.writes
        assert "Correspondences for Tubular Surfaces" in f.description


def test_print_filter_parameter_list(capsys):
    meshlab.print_filter_parameter_list("meshing_puncture_closed_surface")
    out = capsys.readouterr().out
    assert "cap_depth : PercentageValue | PureValue | float" in out


def test_percentage_converts_exactly_as_pymeshlab(tmp_path):
    V, F = _closed_capsule()
    ms = _ms((V, F))
    # pymeshlab writes a PercentageValue as an absolute RichAbsPerc in its scripts
    ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PercentageValue(2.0), iterations=1)
    ms.save_filter_script(str(tmp_path / "native.mlx"))
    step = FilterScript.load(tmp_path / "native.mlx").steps[0]
    native = float(step.param_dict()["TargetLen"]["value"])
    ms2 = _ms((V, F))
    ours = to_absolute(pymeshlab.PercentageValue(2.0), ms2)
    assert ours == pytest.approx(native, rel=1e-4)  # MeshLab prints 5-6 digits
    assert to_absolute(pymeshlab.PureValue(1.5), ms2) == 1.5
    assert to_absolute(3, ms2) == 3.0
    with pytest.raises(OptionError, match=re.escape("expected pymeshlab.PercentageValue")):
        to_absolute("5%", ms2)


def test_mlx_round_trip_identical_ours_and_meshlabs(tmp_path):
    s = FilterScript()
    s.add("compute_texcoord_cylindrical_parametrization_per_vertex", method="progressive",
          height=12.5)
    s.add("generate_tube_correspondence", levels=2, noise_sd=0.25, visible_only=False)
    s.save(tmp_path / "a.mlx")
    text = (tmp_path / "a.mlx").read_text()
    assert FilterScript.load(tmp_path / "a.mlx").to_xml() == text
    # a script that MeshLab itself wrote, with escaped tooltips
    ms = _ms(_closed_capsule())
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_isotropic_explicit_remeshing(iterations=1)
    ms.save_filter_script(str(tmp_path / "m.mlx"))
    native = (tmp_path / "m.mlx").read_text()
    assert FilterScript.from_xml(native).to_xml() == native
    assert "&lt;" in native or "RichAbsPerc" in native


def test_bad_scripts_are_refused(tmp_path):
    p = tmp_path / "bad.mlx"
    p.write_text("<NotAScript/>")
    with pytest.raises(FilterScriptError, match=re.escape("root element is <NotAScript>")):
        FilterScript.load(p)
    p.write_text("<FilterScript><filter")
    with pytest.raises(FilterScriptError, match="invalid XML"):
        FilterScript.load(p)
    with pytest.raises(FilterScriptError, match="not found"):
        FilterScript.load(tmp_path / "missing.mlx")
    with pytest.raises(OptionError, match=re.escape("unknown igl_tubecorr filter 'nope'")):
        FilterScript().add("nope")


def test_apply_filter_passes_meshlab_names_through(phantoms):
    ms = _ms(phantoms.meshes[0])
    out = apply_filter(ms, "get_geometric_measures")
    assert out["surface_area"] > 0
    assert apply_filter(ms, "get_tube_validation")["is_tube"] is True


def test_install_is_explicit():
    assert not hasattr(pymeshlab.MeshSet, "get_tube_validation")
    try:
        added = meshlab.install()
        assert "get_tube_validation" in added
        assert hasattr(pymeshlab.MeshSet(), "generate_tube_correspondence")
        # pymeshlab's own methods are never replaced
        assert "apply_filter" not in added
    finally:
        meshlab.uninstall()
    assert not hasattr(pymeshlab.MeshSet, "get_tube_validation")
    # importing the package in a fresh interpreter installs nothing
    code = (
        "import igl_tubecorr.meshlab, pymeshlab;"
        "print(hasattr(pymeshlab.MeshSet, 'get_tube_validation'))"
    )
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip() == "False"


def test_validation_filter_reports_findings():
    ms = _ms(_closed_capsule())
    out = apply_filter(ms, "get_tube_validation")
    assert out["is_tube"] is False and out["error"] == "ClosedSurfaceError"
    assert "puncture" in out["message"]


def test_puncture_filter_and_its_parameter():
    V, F = _closed_capsule()
    results = {}
    for depth in (pymeshlab.PercentageValue(4.0), pymeshlab.PureValue(8.0)):
        ms = _ms((V, F))
        apply_filter(ms, "meshing_puncture_closed_surface", cap_depth=depth)
        assert apply_filter(ms, "get_tube_validation")["is_tube"] is True
        results[type(depth).__name__] = ms.current_mesh().face_number()
    assert results["PercentageValue"] != results["PureValue"]
    with pytest.raises(OptionError, match="cap_depth"):
        apply_filter(_ms((V, F)), "meshing_puncture_closed_surface", cap_depth=1e6)


def test_parametrization_filters_write_what_they_declare(phantoms):
    ms = _ms(phantoms.meshes[0])
    apply_filter(ms, "compute_texcoord_cylindrical_parametrization_per_vertex")
    m = ms.current_mesh()
    assert m.has_vertex_tex_coord()
    uv = m.vertex_tex_coord_matrix()
    assert uv.min() >= 0 and uv.max() <= 1
    u1 = m.vertex_custom_scalar_attribute_array("u1")
    assert u1.max() == pytest.approx(2 * np.pi)
    # the height parameter changes the output
    ms2 = _ms(phantoms.meshes[0])
    apply_filter(ms2, "compute_texcoord_cylindrical_parametrization_per_vertex", height=3.0)
    assert ms2.current_mesh().vertex_custom_scalar_attribute_array("u1").max() == pytest.approx(3.0)
    # the method parameter changes the output
    ms3 = _ms(phantoms.meshes[0])
    apply_filter(ms3, "compute_texcoord_cylindrical_parametrization_per_vertex",
                 method="progressive")
    assert not np.allclose(ms3.current_mesh().vertex_tex_coord_matrix(), uv)

    scal = {}
    for measure in ("area", "angle"):
        ms4 = _ms(phantoms.meshes[0])
        apply_filter(ms4, "compute_scalar_parametrization_distortion_per_vertex", measure=measure)
        assert ms4.current_mesh().has_vertex_scalar()
        scal[measure] = ms4.current_mesh().vertex_scalar_array()
    assert scal["angle"].min() >= 1.0 - 1e-9  # quasi-conformal ratio
    assert not np.allclose(scal["area"], scal["angle"])


def test_bspline_filter_adds_a_layer_and_grid_matters(phantoms):
    errs = []
    for grid in (6, 16):
        ms = _ms(phantoms.meshes[1])
        out = apply_filter(ms, "generate_bspline_surface_approximation", grid_around=grid,
                           grid_along=grid + 1, samples=3000, resolution=32)
        assert ms.mesh_number() == 2 and ms.current_mesh().label() == "shape0_bspline"
        assert ms.current_mesh().vertex_number() == 32 * len(
            np.unique(ms.current_mesh().vertex_tex_coord_matrix()[:, 1]))
        errs.append(out["rms"])
    assert errs[1] < errs[0]


def test_mixed_script_with_native_filter_runs(phantoms, tmp_path):
    s = FilterScript()
    ms0 = _ms(phantoms.meshes[0])
    ms0.meshing_remove_duplicate_vertices()
    ms0.save_filter_script(str(tmp_path / "native.mlx"))
    for step in FilterScript.load(tmp_path / "native.mlx").steps:
        s.steps.append(step)
    s.add("get_tube_validation")
    s.add("compute_texcoord_cylindrical_parametrization_per_vertex", method="harmonic")
    s.save(tmp_path / "mixed.mlx")
    ms = _ms(phantoms.meshes[0])
    results = FilterScript.load(tmp_path / "mixed.mlx").run(ms)
    assert results[1]["is_tube"] is True
    assert ms.current_mesh().has_vertex_tex_coord()


def test_cli_filter_writes_layers(phantoms, tmp_path):
    from igl_tubecorr.cli.main import main
    from igl_tubecorr.mesh import read_mesh, write_mesh

    paths = []
    for k in range(2):
        p = tmp_path / f"in{k}.ply"
        write_mesh(p, *phantoms.meshes[k])
        paths.append(str(p))
    s = FilterScript()
    s.add("compute_texcoord_cylindrical_parametrization_per_vertex")
    s.save(tmp_path / "s.mlx")
    out = tmp_path / "out"
    assert main(["filter", str(tmp_path / "s.mlx"), *paths, "--out", str(out), "--quiet"]) == 0
    V, F = read_mesh(out / "in0.ply")
    assert len(V) == len(phantoms.meshes[0][0])
    # a failing script writes nothing
    bad = tmp_path / "bad.mlx"
    bad.write_text("<FilterScript><filter name='generate_shape_model_mean_and_modes'/>"
                   "</FilterScript>")
    out2 = tmp_path / "out2"
    assert main(["filter", str(bad), *paths, "--out", str(out2), "--quiet"]) == 1
    assert not out2.exists()


def test_correspondence_model_and_quality_filters(phantoms):
    ms = _ms(*phantoms.meshes[:4])
    out = apply_filter(ms, "generate_tube_correspondence", levels=1, resolution=24)
    corr = [lab for _, lab in layers(ms) if lab.startswith("corr_")]
    assert len(corr) == 4 and out["n_shapes"] == 4
    nv = {ms.mesh(i).vertex_number() for i, lab in layers(ms) if lab.startswith("corr_")}
    assert len(nv) == 1
    res = apply_filter(ms, "generate_shape_model_mean_and_modes", modes=2, sd=2.0)
    labels = [lab for _, lab in layers(ms)]
    assert {"model_mean", "model_mode1_plus", "model_mode2_minus"} <= set(labels)
    assert res["modes_shown"] == 2
    q = apply_filter(ms, "get_shape_model_quality_measures", max_modes=2, samples=20)
    assert q


def test_keep_largest_component_and_honest_validation(phantoms):
    V0, F0 = phantoms.meshes[0]
    V1, F1 = phantoms.meshes[1]
    small = (V1 - V1.mean(axis=0)) * 0.3 + V0.mean(axis=0) + 200.0
    V = np.vstack([V0, small])
    F = np.vstack([F0, F1 + len(V0)])
    ms = _ms((V, F))
    out = apply_filter(ms, "get_tube_validation", largest_component=True)
    assert out["n_components"] == 2 and out["is_tube"] is False
    assert out["largest_component_is_tube"] is True
    assert "largest of 2 components only" in out["message"]
    res = apply_filter(ms, "meshing_keep_largest_component")
    assert res["removed_vertices"] == len(V1)
    assert ms.current_mesh().vertex_number() == len(V0)
    assert apply_filter(ms, "get_tube_validation")["is_tube"] is True


def test_unknown_and_pymeshlab_named_filters_in_scripts(phantoms, tmp_path):
    ms = _ms(phantoms.meshes[0])
    bad = FilterScript.from_xml('<FilterScript><filter name="no_such_filter_xyz"/></FilterScript>')
    with pytest.raises(FilterScriptError, match=re.escape("unknown filter 'no_such_filter_xyz'")):
        bad.run(ms)
    good = FilterScript.from_xml(
        '<FilterScript><filter name="meshing_remove_duplicate_vertices"/>'
        '<filter name="get_geometric_measures"/></FilterScript>'
    )
    results = good.run(ms)
    assert results[1]["surface_area"] > 0


def test_cli_filter_writes_raw_parameters(phantoms, tmp_path):
    from igl_tubecorr.cli.main import main
    from igl_tubecorr.mesh import write_mesh

    p = tmp_path / "in.ply"
    write_mesh(p, *phantoms.meshes[0])
    s = FilterScript()
    s.add("compute_texcoord_cylindrical_parametrization_per_vertex", height=4.0)
    s.save(tmp_path / "s.mlx")
    out = tmp_path / "out"
    assert main(["filter", str(tmp_path / "s.mlx"), str(p), "--out", str(out), "--quiet"]) == 0
    import trimesh

    t = trimesh.load(out / "in.ply", process=False)
    v = np.asarray(t.metadata["_ply_raw"]["vertex"]["data"]["v"])
    assert v.max() == pytest.approx(4.0)  # raw u1 in [0, h], not the [0, 1] texture coordinate
