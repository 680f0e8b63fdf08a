"""Large inputs: simplified once to the face budget (``max_faces``), small ones untouched.

"Large" is simulated on small meshes by a low ``max_faces``.
"""

import json
import re

import igl
import numpy as np
import pytest

from igl_tubecorr.cli.main import main
from igl_tubecorr.correspondence.options import LoadOptions, PreprocessOptions
from igl_tubecorr.errors import OptionError
from igl_tubecorr.mesh import check_mesh, load_mesh, write_mesh
from igl_tubecorr.mesh._testing import bone_radius, closed_tube, tube
from igl_tubecorr.mesh._topology import Topology
from igl_tubecorr.mesh.cleanup import simplify
from igl_tubecorr.mesh.load import load_mesh_report, recording_simplifications
from igl_tubecorr.mesh.puncturing import puncture_at, tube_tips


def fine_bone():
    """A closed bone-like capsule (wide ends, narrow shaft), Loop-subdivided once: ~7.7k faces."""
    V, F = closed_tube(n_around=32, n_along=30, radius=bone_radius())
    return igl.loop(V, F)


def genus_and_loops(V, F):
    topo = Topology(F, len(V))
    chi = len(V) - topo.n_edges + len(F)
    loops = len(topo.boundary_cycles()) if len(topo.boundary_he) else 0
    return (2 - chi - loops) // 2, loops


def sampled_distance(V, V2, F2, k=12):
    """``(d, spacing)``: the largest distance of the points V to dense samples of the
    triangles (V2, F2) (a barycentric grid of ``k`` steps per edge), and the samples'
    spacing: the true point-to-surface distance lies in ``[d - spacing, d]``."""
    from scipy.spatial import cKDTree

    i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
    keep = i + j <= k
    bc = np.column_stack([i[keep], j[keep], k - i[keep] - j[keep]]) / k
    X = np.einsum("sk,fkd->fsd", bc, V2[F2]).reshape(-1, 3)
    d, _ = cKDTree(X).query(V)
    edge = np.linalg.norm(V2[F2] - V2[F2][:, [1, 2, 0]], axis=2).max()
    return float(d.max()), float(edge / k)


@pytest.mark.parametrize("make", [fine_bone, lambda: igl.loop(*tube(n_around=24, n_along=20))])
def test_simplify_keeps_topology_and_reports_the_distance(make):
    V, F = make()
    V2, F2, info = simplify(V, F, len(F) // 4)
    assert len(F2) <= len(F) // 4 and info["faces_out"] == len(F2)
    assert info["faces_in"] == len(F) and info["vertices_out"] == len(V2)
    assert genus_and_loops(V2, F2) == genus_and_loops(V, F)
    topo = Topology(F2, len(V2))
    pinched, other = topo.nonmanifold_vertices()
    assert not pinched.any() and not other.any() and topo.n_inconsistent_edges() == 0
    # the reported Hausdorff distance is the input's vertices' largest distance
    d, spacing = sampled_distance(V, V2, F2)
    assert d - spacing <= info["hausdorff"] <= d + 1e-12
    # and it is small: a fraction of the new edge length
    assert info["hausdorff"] < 0.3 * float(igl.avg_edge_length(V2, F2))


def test_simplify_keeps_open_rims():
    V, F = igl.loop(*tube(n_around=24, n_along=20))
    V2, F2, _ = simplify(V, F, len(F) // 4)
    rim = np.unique(Topology(F, len(V)).he[Topology(F, len(V)).boundary_he])
    rim2 = np.unique(Topology(F2, len(V2)).he[Topology(F2, len(V2)).boundary_he])
    assert np.array_equal(np.sort(V[rim], axis=0), np.sort(V2[rim2], axis=0))


def test_inputs_within_the_budget_are_untouched():
    V, F = fine_bone()
    ref = load_mesh((V, F), puncture=True)
    for budget in (None, 0, len(F), 10 * len(F)):
        V2, F2, report = load_mesh_report((V, F), puncture=True, max_faces=budget)
        assert np.array_equal(V2, ref[0]) and np.array_equal(F2, ref[1])
        assert "simplified" not in report.repairs


def test_large_input_simplified_once_to_half_the_budget():
    V, F = fine_bone()
    budget = len(F) // 3
    with recording_simplifications() as records:
        V2, F2, report = load_mesh_report((V, F), max_faces=budget, require_tube=False)
        # loading the result again with the same budget leaves it alone
        V3, F3, report3 = load_mesh_report((V2, F2), max_faces=budget, require_tube=False)
    info = report.repairs["simplified"]
    assert info["faces_out"] == len(F2) <= budget // 2
    assert records == [info]
    assert "simplified" not in report3.repairs
    assert np.array_equal(V2, V3) and np.array_equal(F2, F3)


def test_max_faces_is_checked_once():
    with pytest.raises(OptionError, match=re.escape("max_faces must be a whole number")):
        LoadOptions(max_faces=-5)
    with pytest.raises(OptionError, match=re.escape("max_faces must be a whole number")):
        load_mesh(closed_tube(), max_faces=2.5)
    assert LoadOptions().max_faces == 100_000
    assert LoadOptions(max_faces=None).max_faces == 0


def test_tips_on_the_coarse_copy_agree_with_the_full_mesh():
    V, F = fine_bone()
    V2, F2, _ = simplify(V, F, len(F) // 4)
    a, b, _, _ = tube_tips(V, F)
    a2, b2, _, _ = tube_tips(V2, F2)
    full = V[[a, b]]
    coarse = V2[[a2, b2]]
    if np.linalg.norm(full[0] - coarse[0]) > np.linalg.norm(full[0] - coarse[1]):
        coarse = coarse[::-1]
    h = float(igl.avg_edge_length(V2, F2))
    assert np.linalg.norm(full - coarse, axis=1).max() <= 2 * h


def test_closed_bone_punctured_through_the_coarse_path_is_a_tube():
    V, F = fine_bone()
    V2, F2, report = load_mesh_report((V, F), puncture=True, max_faces=len(F) // 3)
    assert report.repairs["punctured"] and "simplified" in report.repairs
    assert check_mesh(V2, F2).n_boundary_loops == 2
    # cutting the simplified surface at given points: exact circles, a valid tube
    Vs, Fs = load_mesh((V, F), max_faces=len(F) // 3, require_tube=False)
    ends = np.array([Vs[np.argmin(Vs[:, 2])], Vs[np.argmax(Vs[:, 2])]])
    p = puncture_at(Vs, Fs, ends, 0.4, keep_caps=True)
    assert check_mesh(p.V, p.F).n_boundary_loops == 2
    for cap in p.caps:
        assert genus_and_loops(cap.V, cap.F) == (0, 1)


def test_pipeline_records_each_simplified_input_once(tmp_path, monkeypatch):
    from igl_tubecorr.correspondence import pipeline
    from igl_tubecorr.mesh import cleanup

    calls = []
    real = cleanup._simplify

    def counting(*args):
        calls.append(1)
        return real(*args)

    monkeypatch.setattr("igl_tubecorr.mesh.load._simplify", counting)
    V, F = fine_bone()
    paths = []
    for k in range(2):
        paths.append(tmp_path / f"b{k}.ply")
        write_mesh(paths[-1], V * (1 + 0.1 * k), F)
    opts = PreprocessOptions(load=LoadOptions(puncture=True, max_faces=len(F) // 3))
    loaded = pipeline._preprocess(paths, ["b0", "b1"], opts, jobs=1, progress=False,
                                  keep_whole=True)
    prepared = [p for p, _ in loaded]
    assert len(calls) == 2
    # the second load of a closed input (its cut in correspondence) is not simplified again
    again = pipeline._preprocess(paths[:1], ["b0"], opts, jobs=1, progress=False,
                                 keep_whole=True)
    assert len(calls) == 2 and np.array_equal(again[0][0][0], prepared[0][0])
    rec = pipeline._simplified_records(paths, ["b0", "b1"], prepared)
    assert sorted(rec) == ["b0", "b1"]
    for k, name in enumerate(("b0", "b1")):
        assert rec[name]["source"] == str(paths[k].resolve())
        assert rec[name]["faces_in"] == len(F)
        assert rec[name]["faces_out"] == len(prepared[k][1]) <= len(F) // 6
        assert 0 < rec[name]["hausdorff"] < 0.1


def test_check_reports_the_simplification(tmp_path, capsys):
    V, F = fine_bone()
    p = tmp_path / "bone.ply"
    write_mesh(p, V, F)
    code = main(["check", "--puncture", "--no-qc", "--max-faces", str(len(F) // 3), str(p)])
    out, err = capsys.readouterr()
    assert code == 0
    m = re.search(r"simplified ([\d,]+) -> ([\d,]+) faces \(over --max-faces\), Hausdorff "
                  r"distance to the input ([\d.e-]+)", out)
    assert m and int(m.group(1).replace(",", "")) == len(F)
    assert int(m.group(2).replace(",", "")) <= len(F) // 6
    code = main(["check", "--max-faces", "3", str(p)])
    out, err = capsys.readouterr()
    assert code == 1 and "--max-faces must be a whole number of faces (at least 8)" in err
    assert "Traceback" not in err


def test_correspond_summary_names_the_simplified_inputs():
    from igl_tubecorr.cli.correspond import summary

    class Result:
        info = {"mdl": {}, "timings": {"total": 1.0}, "mdl_landmarks": 10, "lambda_c": 1.0,
                "model": {"n_modes_99": 1},
                "simplified": {"a": {"source": "/x/a.ply", "faces_in": 10, "faces_out": 4,
                                     "hausdorff": 0.02},
                               "b": {"source": "/x/b.ply", "faces_in": 12, "faces_out": 5,
                                     "hausdorff": 0.05}}}

        def __len__(self):
            return 2

    lines = summary(Result(), None)
    assert ("  simplified: 2 inputs over --max-faces, Hausdorff distance to the input up to "
            "0.05 (per shape in correspondence.json)") in lines


def test_resume_keeps_the_record_of_the_simplified_inputs(tmp_path):
    from igl_tubecorr.correspondence.pipeline import correspond
    from igl_tubecorr.phantoms.bones import make_bones

    pop = make_bones(3, seed=1, n_vertices=1500)
    files = []
    for name, (V, F) in zip(pop.names, pop.meshes, strict=True):
        files.append(tmp_path / f"{name}.ply")
        write_mesh(files[-1], V, F)
    budget = len(pop.meshes[0][1]) // 2
    out = tmp_path / "run"

    def stop(stage, states, info):
        if stage == "rigid":
            raise KeyboardInterrupt

    kw = dict(puncture=True, levels=1, n_landmarks=300, template=(16, None),
              max_faces=budget, out=out)
    with pytest.raises(KeyboardInterrupt):
        correspond(files, callback=stop, **kw)
    res = correspond(files, resume=True, **kw)
    assert "preprocess" in res.info["resumed"]
    rec = res.info["simplified"]
    assert sorted(rec) == sorted(pop.names)
    for f, (name, (_, F)) in zip(files, zip(pop.names, pop.meshes, strict=True), strict=True):
        assert rec[name]["faces_in"] == len(F) and rec[name]["faces_out"] <= budget // 2
        assert rec[name]["source"] == str(f.resolve()) and rec[name]["hausdorff"] > 0
    assert json.loads((out / "correspondence.json").read_text())["simplified"] == rec
