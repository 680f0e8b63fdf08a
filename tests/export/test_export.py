"""Exports to statismo/Scalismo, ShapeWorks, VTK and MeshLab: round trips through the
tools' own readers (h5py, the particle text, VTK, pymeshlab), the output-folder
rules and the CLI."""

import json
import re

import numpy as np
import pytest

from igl_tubecorr._io import MANIFEST_NAME as MANIFEST
from igl_tubecorr.cli.main import main
from igl_tubecorr.correspondence import CorrespondenceResult, correspond
from igl_tubecorr.errors import OptionError, OutputConflictError, TubecorrError
from igl_tubecorr.export import export_result, local_variability, texture_coords
from igl_tubecorr.model import ShapeModel, population_size
from igl_tubecorr.model.statismo import read_statismo, write_statismo
from igl_tubecorr.phantoms import make_population

TWO_PI = 2 * np.pi


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny result: 4 disk phantoms, 1 nonrigid level, a 16-around template."""
    pop = make_population("disks", 4, seed=0, n_vertices=400)
    out = tmp_path_factory.mktemp("export") / "run"
    correspond(pop.meshes, names=pop.names, levels=1, n_landmarks=200, template=(16, None),
               out=out)
    res = CorrespondenceResult.load(out)
    return res, out


def _sample_cov_eigenvalues(aligned):
    """Eigenvalues of the sample covariance (1/(n-1)) of the stacked shape vectors,
    computed directly in the 3 n_p dimensional space (not from the Gram matrix)."""
    A = aligned.reshape(len(aligned), -1)
    C = np.cov(A, rowvar=False, ddof=1)
    return np.sort(np.linalg.eigvalsh(C))[::-1]


# ------------------------------------------------------------------ statismo
def test_statismo_round_trip_with_h5py(run, tmp_path):
    import h5py

    res, _ = run
    written = export_result(res, tmp_path / "st", to="statismo")
    assert [p.name for p in written] == ["model.h5"]
    aligned = res.aligned()
    n_s, n_t, _ = aligned.shape
    size = population_size(aligned)
    with h5py.File(tmp_path / "st" / "model.h5", "r") as f:
        assert int(f["version/majorVersion"][()]) == 0
        assert int(f["version/minorVersion"][()]) == 9
        rep = f["representer"]
        attrs = {k: (v.decode() if isinstance(v, bytes) else str(v)) for k, v in rep.attrs.items()}
        assert attrs["datasetType"] == "POLYGON_MESH"
        assert attrs["name"] == "itkStandardMeshRepresenter"
        assert rep["points"].shape == (3, n_t)
        np.testing.assert_array_equal(np.asarray(rep["cells"]).T, res.template_faces)
        assert f["model/mean"].dtype == np.float32  # statismo's and Scalismo's type
        points = np.asarray(rep["points"], dtype=np.float64).T
        mean = np.asarray(f["model/mean"], dtype=np.float64)
        basis = np.asarray(f["model/pcaBasis"], dtype=np.float64)
        var = np.asarray(f["model/pcaVariance"], dtype=np.float64)
        noise = float(np.asarray(f["model/noiseVariance"]))
        scores = np.asarray(f["modelinfo/scores"], dtype=np.float64)
        assert f["modelinfo/build-time"][()]
        params = f["modelinfo/modelBuilder-0/parameters"]
        assert "option.levels" in params and "lambda_c" in params
        names = {v[()].decode() for v in f["modelinfo/modelBuilder-0/dataInfo"].values()}
    assert names == set(res.names)
    assert mean.shape == (3 * n_t,) and noise == 0.0
    np.testing.assert_array_equal(points, mean.reshape(-1, 3))  # the reference is the mean
    k = basis.shape[1]
    assert basis.shape == (3 * n_t, k) and k == n_s - 1
    np.testing.assert_allclose(basis.T @ basis, np.eye(k), atol=1e-5)
    # pcaVariance: the sample covariance's eigenvalues, not the per-landmark variances
    lam = _sample_cov_eigenvalues(aligned)[:k]
    np.testing.assert_allclose(var, lam, rtol=1e-5)
    assert not np.allclose(var, res.model().variances_[:k], rtol=0.5)
    # every training shape from mean + basis + its coefficients (statismo's latent scores)
    assert scores.shape == (k, n_s)
    X = mean[None] + (basis @ (np.sqrt(var)[:, None] * scores)).T
    err = np.abs(X.reshape(n_s, n_t, 3) - aligned).max()
    assert err <= 1e-6 * size, (err, size)
    # ... and from coefficients projected on the basis
    b = (aligned.reshape(n_s, -1) - mean) @ basis
    err = np.abs((mean + b @ basis.T).reshape(n_s, n_t, 3) - aligned).max()
    assert err <= 1e-6 * size


def test_statismo_representer_is_the_mean_mesh(run, tmp_path):
    res, _ = run
    export_result(res, tmp_path / "st", to="statismo", noise_variance=0.25)
    d = read_statismo(tmp_path / "st" / "model.h5")
    m = res.model()
    np.testing.assert_allclose(d["points"], m.mean_, atol=1e-5 * population_size(res.aligned()))
    np.testing.assert_allclose(d["mean"], d["points"])
    np.testing.assert_array_equal(d["faces"], res.template_faces)
    assert d["noise_variance"] == pytest.approx(0.25)
    assert d["version"] == (0, 9)
    assert d["parameters"]["noise_variance"] == "0.25"


def test_shape_model_export_needs_faces(tmp_path):
    rng = np.random.default_rng(0)
    X = rng.standard_normal((5, 6, 3))
    with pytest.raises(TubecorrError, match="a statismo file stores a mesh"):
        ShapeModel().fit(X).export(tmp_path / "m.h5")
    F = np.array([[0, 1, 2], [2, 3, 4], [3, 4, 5]])
    ShapeModel(faces=F).fit(X).export(tmp_path / "m.h5", names=list("abcde"))
    d = read_statismo(tmp_path / "m.h5")
    assert d["basis"].shape == (18, 4)
    assert sorted(d["data_info"].values()) == list("abcde")
    np.testing.assert_allclose(d["variance"], _sample_cov_eigenvalues(X)[:4], rtol=1e-5)


def test_write_statismo_rejects_a_basis_that_is_not_orthonormal(tmp_path):
    mean = np.zeros((3, 3))
    F = np.array([[0, 1, 2]])
    B = np.ones((9, 1))
    with pytest.raises(TubecorrError, match=re.escape("columns are not orthonormal")):
        write_statismo(tmp_path / "m.h5", mean, B, [1.0], F)
    with pytest.raises(TubecorrError, match="non-negative"):
        write_statismo(tmp_path / "m.h5", mean, B / 3, [-1.0], F)
    assert not (tmp_path / "m.h5").exists()


# ---------------------------------------------------------------- shapeworks
def test_shapeworks_particles_and_project(run, tmp_path):
    from igl_tubecorr.export.shapeworks import read_particles
    from igl_tubecorr.mesh import read_mesh

    res, _ = run
    out = tmp_path / "sw"
    export_result(res, out, to="shapeworks")
    aligned = res.aligned()
    n_t = len(res.template_u)
    size = population_size(aligned)
    project = json.loads((out / "tubecorr.swproj").read_text())
    assert [row["name"] for row in project["data"]] == res.names
    for key in ("groom", "optimize", "studio", "project", "analysis", "deepssm"):
        assert isinstance(project[key], dict)
    assert project["landmarks"] == []
    for i, row in enumerate(project["data"]):
        # ShapeWorks reads every row as a string map
        assert all(isinstance(v, str) for v in row.values())
        local = read_particles(out / row["local_particles_1"])
        world = read_particles(out / row["world_particles_1"])
        assert local.shape == world.shape == (n_t, 3)
        np.testing.assert_allclose(local, res.corresponded(i), atol=1e-8 * size)
        np.testing.assert_allclose(world, aligned[i], atol=1e-8 * size)
        # the local points lie on the shape's mesh, in its input pose
        V, _ = read_mesh(out / row["shape_1"])
        np.testing.assert_allclose(V, res.shapes[i].V, atol=1e-12 * size)
        assert row["groomed_1"] == row["shape_1"]
        # alignment: 4x4 row-major, local -> world
        T = np.array([float(v) for v in row["alignment_1"].split()]).reshape(4, 4)
        moved = local @ T[:3, :3].T + T[:3, 3]
        np.testing.assert_allclose(moved, world, atol=1e-7 * size)
        P = np.array([float(v) for v in row["procrustes_1"].split()]).reshape(4, 4)
        np.testing.assert_array_equal(P, np.eye(4))
    assert project["optimize"]["number_of_particles"] == str(n_t)
    # Studio opens the project on Analyze; no file is written that the project does
    # not refer to
    assert project["studio"] == {"tool_state": "analysis"}
    referenced = {v for row in project["data"] for k, v in row.items() if k != "name"
                  and "/" in v}
    written = {p.relative_to(out).as_posix() for p in out.rglob("*")
               if p.is_file() and p.name not in ("manifest.json", "tubecorr.swproj")}
    assert written <= referenced, written - referenced


# ----------------------------------------------------------------------- vtk
def _read_vtp(path):
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(str(path))
    r.Update()
    poly = r.GetOutput()
    P = vtk_to_numpy(poly.GetPoints().GetData()).astype(np.float64)
    cells = vtk_to_numpy(poly.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    pd = poly.GetPointData()
    arrays = {pd.GetArrayName(k): vtk_to_numpy(pd.GetArray(k)).astype(np.float64)
              for k in range(pd.GetNumberOfArrays())}
    return P, cells, arrays


def test_vtk_files_read_back_with_their_arrays(run, tmp_path):
    res, _ = run
    out = tmp_path / "vtk"
    export_result(res, out, to="vtk", n_modes=2)
    m = res.model()
    aligned = res.aligned()
    size = population_size(aligned)
    poses = res.poses()
    n_t = len(res.template_u)
    mode_fields = np.sqrt(m.eigenvalues_[:2])[:, None, None] * m.modes_[:2]
    lv = local_variability(m)
    for i, name in enumerate(res.names):
        for frame, X in (("model_frame", aligned[i]), ("input_pose", res.corresponded(i))):
            path = out / frame / f"{name}.vtp"
            head = path.read_bytes()[:4000]
            assert b'format="appended"' in head and b"<AppendedData" in path.read_bytes()
            P, cells, a = _read_vtp(path)
            np.testing.assert_allclose(P, X, atol=1e-9 * size)
            np.testing.assert_array_equal(cells, res.template_faces)
            assert set(a) >= {"displacement", "displacement_norm", "mode1_displacement",
                              "mode2_displacement", "local_variability", "correspondence_u"}
            assert "mode3_displacement" not in a
            assert a["displacement"].shape == (n_t, 3)
            if frame == "model_frame":
                d = aligned[i] - m.mean_
                np.testing.assert_allclose(a["mode2_displacement"], mode_fields[1], atol=1e-9)
            else:  # the shape minus the mean moved to the shape's input pose
                d = X - (m.mean_ @ poses[i][:3, :3].T + poses[i][:3, 3])
                np.testing.assert_allclose(np.linalg.norm(a["mode1_displacement"], axis=1),
                                           np.linalg.norm(mode_fields[0], axis=1), atol=1e-9)
            np.testing.assert_allclose(a["displacement"], d, atol=1e-9 * size)
            np.testing.assert_allclose(a["displacement_norm"], np.linalg.norm(d, axis=1),
                                       atol=1e-9 * size)
            np.testing.assert_allclose(a["local_variability"], lv, rtol=1e-12)
            np.testing.assert_allclose(a["correspondence_u"], res.template_u)
    P, _, a = _read_vtp(out / "mean.vtp")
    np.testing.assert_allclose(P, aligned.mean(axis=0), atol=1e-9 * size)
    assert np.all(a["displacement_norm"] == 0)
    modes = sorted(p.name for p in (out / "modes").iterdir())
    assert len(modes) == 2 * 6 and "mode1_+3sd.vtp" in modes and "mode2_-1sd.vtp" in modes
    P, _, a = _read_vtp(out / "modes" / "mode1_+3sd.vtp")
    np.testing.assert_allclose(P, m.mean_ + 3 * mode_fields[0], atol=1e-9 * size)
    np.testing.assert_allclose(a["displacement"], 3 * mode_fields[0], atol=1e-9 * size)


# ------------------------------------------------------------------- meshlab
def test_meshlab_plys_keep_texture_and_quality_in_pymeshlab(run, tmp_path):
    import pymeshlab

    res, _ = run
    out = tmp_path / "ml"
    export_result(res, out, to="meshlab")
    aligned = res.aligned()
    # local variability: RMS distance of the training points from their mean (1/(n-1))
    lv = np.sqrt(np.sum((aligned - aligned.mean(axis=0)) ** 2, axis=(0, 2)) / (len(aligned) - 1))
    np.testing.assert_allclose(local_variability(res.model()), lv, rtol=1e-8, atol=1e-12)
    tex = texture_coords(res.template_u, res.height)
    assert tex.min() >= 0 and tex.max() <= 1
    for i, name in enumerate(res.names):
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(out / "corresponded" / f"{name}.ply"))
        m = ms.current_mesh()
        assert m.has_vertex_tex_coord() and m.has_vertex_scalar()
        np.testing.assert_allclose(m.vertex_matrix(), res.corresponded(i), atol=1e-6)
        np.testing.assert_allclose(m.vertex_tex_coord_matrix(), tex, atol=1e-6)
        np.testing.assert_allclose(m.vertex_scalar_array(), lv, rtol=1e-6, atol=1e-7)
        ms.load_new_mesh(str(out / "inputs" / f"{name}.ply"))
        m = ms.current_mesh()
        assert m.has_vertex_tex_coord() and m.has_vertex_scalar()
        assert m.vertex_number() == len(res.shapes[i].V)
        np.testing.assert_allclose(m.vertex_tex_coord_matrix(),
                                   texture_coords(res.coords(i), res.height), atol=1e-6)
        q = m.vertex_scalar_array()
        assert q.min() >= lv.min() - 1e-6 and q.max() <= lv.max() + 1e-6
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(out / "mean.ply"))
    np.testing.assert_allclose(ms.current_mesh().vertex_matrix(), aligned.mean(axis=0),
                               atol=1e-6)


# ------------------------------------------------------------- output folder
def test_export_refuses_a_foreign_non_empty_folder(run, tmp_path):
    res, src = run
    out = tmp_path / "theirs"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputConflictError, match=re.escape("already exists and is not empty")):
        export_result(res, out, to="shapeworks")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    # with overwrite it writes beside, and never touches, the foreign file
    export_result(res, out, to="shapeworks", overwrite=True)
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "tubecorr.swproj").is_file()
    export_result(res, out, to="statismo", overwrite=True)
    kinds = set(json.loads((out / MANIFEST).read_text())["files"].values())
    assert kinds == {"export-shapeworks", "export-statismo"}
    assert (out / "tubecorr.swproj").is_file() and (out / "notes.txt").is_file()
    # a file no export wrote, where the export writes, is refused even with overwrite
    (out / "particles" / "user.particles").write_text("1 1 1\n")
    with pytest.raises(OutputConflictError, match=re.escape("particles/user.particles")):
        export_result(res, out, to="shapeworks", overwrite=True)
    assert (out / "particles" / "user.particles").read_text() == "1 1 1\n"
    with pytest.raises(OptionError, match=re.escape("is the result folder itself")):
        export_result(res, src, to="statismo", overwrite=True, source=src)
    with pytest.raises(OptionError, match="unknown export format 'ply'"):
        export_result(res, tmp_path / "x", to="ply")
    assert not (tmp_path / "x").exists()


def test_export_never_writes_the_result_folder(run, tmp_path):
    """Exporting into a sub-folder of the run is fine; the run's files stay as they were."""
    res, src = run
    before = {p: p.stat().st_mtime_ns for p in src.rglob("*") if p.is_file()}
    export_result(res, src / "meshlab_export", to="meshlab", source=src)
    assert (src / "meshlab_export" / "mean.ply").is_file()
    after = {p: p.stat().st_mtime_ns for p in src.rglob("*") if p.is_file()
             if "meshlab_export" not in p.parts}
    assert after == before
    import shutil

    shutil.rmtree(src / "meshlab_export")


def test_reexport_removes_only_its_own_stale_files(run, tmp_path):
    res, _ = run
    out = tmp_path / "sw"
    export_result(res, out, to="shapeworks")
    export_result(res, out, to="statismo", overwrite=True)
    manifest = json.loads((out / MANIFEST).read_text())
    stale = "particles/gone_local.particles"
    (out / stale).write_text("0 0 0\n")
    manifest["files"][stale] = "export-shapeworks"
    (out / MANIFEST).write_text(json.dumps(manifest))
    export_result(res, out, to="shapeworks", overwrite=True)
    assert not (out / stale).exists()
    assert (out / "model.h5").is_file()  # another format's file is not stale
    assert stale not in json.loads((out / MANIFEST).read_text())["files"]
    assert not [p for p in out.rglob(".*")]  # no temporary or lock files left


# ---------------------------------------------------------------------- CLI
def test_cli_export(run, tmp_path, capsys):
    _, src = run
    out = tmp_path / "cli"
    assert main(["export", str(src), "--to", "shapeworks", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    assert (out / "tubecorr.swproj").is_file()


@pytest.mark.parametrize("make", ["missing", "empty", "file", "broken"])
def test_cli_export_bad_run_folder(tmp_path, capsys, make):
    bad = tmp_path / "run"
    if make == "empty":
        bad.mkdir()
    elif make == "file":
        bad.write_text("x")
    elif make == "broken":
        bad.mkdir()
        (bad / "correspondence.json").write_text('{"format": 1}')
    out = tmp_path / "out"
    assert main(["export", str(bad), "--to", "statismo", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("tubecorr export: error: ") and err.count("\n") == 1
    assert "Traceback" not in err and str(bad) in err
    assert not out.exists()


def test_cli_export_refuses_foreign_out(run, tmp_path, capsys):
    _, src = run
    out = tmp_path / "o"
    out.mkdir()
    (out / "a.txt").write_text("a")
    assert main(["export", str(src), "--to", "meshlab", "--out", str(out)]) == 1
    assert "--overwrite" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["a.txt"]


def test_statismo_drops_the_zero_modes_of_a_degenerate_population(tmp_path):
    """Three shapes on a line: one real mode; the zero-variance one is not exported."""
    rng = np.random.default_rng(1)
    base, step = rng.standard_normal((5, 3)), rng.standard_normal((5, 3))
    X = np.stack([base, base + step, base - step])
    F = np.array([[0, 1, 2], [2, 3, 4]])
    model = ShapeModel(faces=F).fit(X)
    assert model.n_modes_ == 2
    model.export(tmp_path / "m.h5")
    d = read_statismo(tmp_path / "m.h5")
    assert d["basis"].shape == (15, 1) and d["scores"].shape == (1, 3)
    np.testing.assert_allclose(d["variance"], [np.sum(step**2)], rtol=1e-6)
