"""`tubecorr check`: one line per file, exit 1 on any failure, no traceback, nothing written."""

import numpy as np
import pytest

from igl_tubecorr.cli.main import main
from igl_tubecorr.mesh import write_mesh
from igl_tubecorr.mesh._testing import closed_tube, sphere, torus, tube


def run_check(capsys, *args):
    code = main(["check", *map(str, args)])
    out, err = capsys.readouterr()
    # the OK / FAIL lines (the indented quality lines are tested in test_qc.py)
    return code, [ln for ln in out.splitlines() if not ln.startswith(" ")], err


def snapshot(folder):
    return sorted((p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*"))


def test_ok_line(tmp_path, capsys):
    V, F = tube(n_around=8, n_along=4)
    p = tmp_path / "t.ply"
    write_mesh(p, V, F)
    before = snapshot(tmp_path)
    code, lines, err = run_check(capsys, p)
    assert code == 0 and err == ""
    assert lines == [
        f"OK   {p}: 32 vertices, 48 faces, boundary loops 8 + 8, bbox [-1, -1, 0]..[1, 1, 4]"
    ]
    assert snapshot(tmp_path) == before


def bad_inputs(tmp_path):
    files = {}
    files["sphere.ply"] = sphere()
    files["torus.obj"] = torus()
    V, F = tube(n_around=8, n_along=4)
    quad = np.flatnonzero(np.isin(F, [9, 10, 17, 18]).sum(axis=1) == 3)
    files["hole.vtk"] = (V, np.delete(F, quad, axis=0))
    files["fin.off"] = (np.vstack([V, [5.0, 5, 5]]), np.vstack([F, [8, 9, 32]]))
    files["nan.ply"] = (np.full((3, 3), np.nan), np.array([[0, 1, 2]]))
    for name, (Vx, Fx) in files.items():
        write_mesh(tmp_path / name, Vx, Fx)
    (tmp_path / "empty.stl").write_bytes(b"")
    return {
        "sphere.ply": "found a closed surface (genus 0, no boundary loops); a tube has exactly "
        "two boundary loops; fix: puncture both ends",
        "torus.obj": "found a closed surface of genus 1 (no boundary loops",
        "hole.vtk": "found genus 0 and 3 boundary loops (8 + 8 + 4 edges;",
        "fin.off": "found 1 non-manifold edge (on more than two faces)",
        "nan.ply": "found 3 vertices with NaN or infinite coordinates",
        "empty.stl": "is empty (0 bytes)",
        "missing.vtp": "mesh file not found",
    }


def test_fail_lines(tmp_path, capsys):
    expected = bad_inputs(tmp_path)
    before = snapshot(tmp_path)
    paths = [tmp_path / name for name in expected]
    code, lines, err = run_check(capsys, *paths)
    assert code == 1
    assert err == ""  # no traceback, no log noise
    assert len(lines) == len(expected)
    for line, (name, msg) in zip(lines, expected.items(), strict=True):
        assert line.startswith(f"FAIL {tmp_path / name}: ")
        assert msg in line
    assert snapshot(tmp_path) == before  # nothing written


def test_one_bad_file_fails_the_run(tmp_path, capsys):
    write_mesh(tmp_path / "ok.ply", *tube(n_around=8, n_along=4))
    write_mesh(tmp_path / "closed.ply", *closed_tube())
    code, lines, _ = run_check(capsys, tmp_path / "ok.ply", tmp_path / "closed.ply")
    assert code == 1 and lines[0].startswith("OK ") and lines[1].startswith("FAIL ")
    code, lines, _ = run_check(capsys, "--puncture", tmp_path / "ok.ply", tmp_path / "closed.ply")
    assert code == 0
    assert lines[1].startswith(f"OK   {tmp_path / 'closed.ply'}: ")
    assert "punctured (" in lines[1]


def test_repair_note(tmp_path, capsys):
    V, F = tube(n_around=8, n_along=4)
    F = F.copy()
    F[20] = F[20, ::-1]
    write_mesh(tmp_path / "r.ply", V, np.vstack([F, F[0]]))
    code, lines, _ = run_check(capsys, tmp_path / "r.ply")
    assert code == 1 and "1 duplicate face" in lines[0]
    code, lines, _ = run_check(capsys, "--repair", tmp_path / "r.ply")
    assert code == 0
    assert lines[0].endswith("(removed 1 duplicate face; re-oriented 1 face)")


TUBE_READY = [
    "EdinGCA_3D_00020/large-intestine-DSJ-SF-.vtk",
    "EdinGCA_3D_00060/large-intestine-DSJ-SF-.vtk",
    "EdinGCA_3D_00060/large-intestine-SF+-HF-.vtk",
    "EdinGCA_3D_00060/large-intestine-HF+-ICVc.vtk",
]


def test_real_tube_ready_colons(shared_data, capsys):
    code, lines, err = run_check(capsys, *(shared_data / "gca-colon" / f for f in TUBE_READY))
    assert code == 0 and err == ""
    assert all(line.startswith("OK   ") for line in lines)
    assert "9,421 vertices, 18,644 faces, boundary loops 115 + 83" in lines[0]


def test_real_two_wall_files(shared_data, capsys):
    files = [
        shared_data / "gca-colon" / body / f"large-intestine-{seg}.vtk"
        for body in ("HuBMAPVHF_3D_00080", "HuBMAPVHM_3D_00070")
        for seg in ("Ascending", "Descending", "Transverse")
    ]
    code, lines, _ = run_check(capsys, *files)
    assert code == 1 and all("found 2 connected components" in line for line in lines)
    code, lines, _ = run_check(capsys, "--largest-component", *files)
    assert code == 0 and all(line.startswith("OK   ") for line in lines)


def test_real_bad_files(shared_data, capsys):
    cases = {
        "totalsegmentator-aorta/aorta_mc.ply": "found 3 connected components (23,158, 18 and 6 "
        "vertices; the largest by area is a closed surface of genus 13, not a tube either)",
        "gca-colon/HuBMAPVHF_3D_00080/whole-large-intestine.vtk": "found 195 non-manifold edges",
        "gca-colon/EdinGCA_3D_00090/whole_large_intestine_20k.vtk": "found a closed surface of "
        "genus 1",
        "gca-colon/EdinGCA_3D_00090/large_intestine_SF-HF.vtk": "non-manifold edges",
        "gca-colon/EdinGCA_3D_00090/large_intestine_HF-CCJ.vtk": "non-manifold edges",
        "gca-colon/EdinGCA_3D_00090/large_intestine_HF-HF+.vtk": "non-manifold edges",
        "gca-colon/EdinGCA_3D_00020/large-intestine-SF+-HF-.vtk": "found genus 3 and 2 boundary "
        "loops",
        "gca-colon/EdinGCA_3D_00020/large-intestine-HF+-ICVc.vtk": "pinched boundary vertex",
    }
    code, lines, err = run_check(capsys, *(shared_data / k for k in cases))
    assert code == 1 and err == ""
    for line, msg in zip(lines, cases.values(), strict=True):
        assert line.startswith("FAIL ") and msg in line, line


def test_largest_component_on_aorta_names_the_genus(shared_data, capsys):
    code, lines, _ = run_check(
        capsys, "--largest-component", shared_data / "totalsegmentator-aorta/aorta_mc.ply"
    )
    assert code == 1
    assert "found a closed surface of genus 13" in lines[0]


def test_help_lists_check(capsys):
    with pytest.raises(SystemExit):
        main(["check", "--help"])
    assert "--largest-component" in capsys.readouterr().out


def test_repair_note_for_degenerate_faces(tmp_path, capsys):
    V, F = tube(n_around=8, n_along=4)
    write_mesh(tmp_path / "d.ply", V, np.vstack([F, [3, 3, 4]]))
    code, lines, _ = run_check(capsys, "--repair", tmp_path / "d.ply")
    assert code == 0
    assert lines[0].endswith("(fixed 1 degenerate face)")


def test_empty_file_names_the_file_once(tmp_path, capsys):
    (tmp_path / "empty.ply").write_bytes(b"")
    code, lines, _ = run_check(capsys, tmp_path / "empty.ply")
    assert code == 1
    assert lines[0].count("empty.ply") == 1, lines[0]
    assert "the file is empty (0 bytes)" in lines[0]


def test_hints_name_the_flag_not_one_subcommand(capsys, tmp_path):
    """The same loading errors come from check, parametrize and correspond."""
    write_mesh(tmp_path / "c.ply", *closed_tube())
    code, lines, _ = run_check(capsys, tmp_path / "c.ply")
    assert code == 1
    assert "--puncture (CLI) or puncture=True (Python)" in lines[0]
    assert "tubecorr check" not in lines[0]


def test_mesh_options_default_cap_fraction_is_the_mesh_modules():
    # the CLI keeps its own copy so that `tubecorr --help` does not import libigl
    from igl_tubecorr import mesh
    from igl_tubecorr.cli import _mesh_options

    assert _mesh_options.DEFAULT_CAP_FRACTION == mesh.DEFAULT_CAP_FRACTION
