"""The pipeline reads every input file once, and the end options are one object."""

import re

import pytest

from igl_tubecorr.correspondence.options import EndMode, EndOptions
from igl_tubecorr.errors import OptionError
from igl_tubecorr.mesh import write_mesh
from igl_tubecorr.phantoms.bones import make_bones


def test_every_input_file_is_read_once(tmp_path, monkeypatch):
    import igl_tubecorr.mesh.load as load
    from igl_tubecorr.correspondence.pipeline import correspond

    pop = make_bones(3, seed=1, n_vertices=1500)
    files = []
    for name, (V, F) in zip(pop.names, pop.meshes, strict=True):
        files.append(tmp_path / f"{name}.ply")
        write_mesh(files[-1], V, F)
    reads = []
    real = load.read_mesh

    def counting(path, *a, **k):
        reads.append(str(path))
        return real(path, *a, **k)

    monkeypatch.setattr(load, "read_mesh", counting)
    res = correspond(files, puncture=True, levels=0, jobs=1, n_landmarks=300,
                     template=(16, None))
    assert sorted(reads) == sorted(str(f) for f in files)
    assert all(e["cut_in_correspondence"] for e in res.info["ends"])


def test_end_options_take_the_enum_or_its_value():
    assert EndOptions().mode is EndMode.WHOLE_SHAPE and EndOptions().whole_shape
    o = EndOptions(mode="rigid")
    assert o.mode is EndMode.RIGID and not o.whole_shape
    assert o.record()["mode"] == "rigid"
    with pytest.raises(OptionError, match=re.escape(
            "ends must be one of ['whole-shape', 'rigid']; got 'both'")):
        EndOptions(mode="both")
    with pytest.raises(OptionError, match="needs ends='whole-shape'"):
        EndOptions(mode=EndMode.RIGID, start_direction="0,0,1")


def test_the_cli_names_its_flags(tmp_path, capsys):
    from igl_tubecorr.cli.main import main

    pop = make_bones(2, seed=1, n_vertices=800)
    files = []
    for name, (V, F) in zip(pop.names, pop.meshes, strict=True):
        files.append(str(tmp_path / f"{name}.ply"))
        write_mesh(files[-1], V, F)
    out = tmp_path / "run"
    assert main(["correspond", *files, "--out", str(out), "--ends", "sideways"]) == 1
    err = capsys.readouterr().err
    assert "--ends must be one of ['whole-shape', 'rigid']" in err and not out.exists()
    assert main(["correspond", *files, "--out", str(out), "--lambda-c", "-1"]) == 1
    assert "--lambda-c must be a positive number" in capsys.readouterr().err
