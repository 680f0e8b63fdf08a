"""The MeshLab filters write the names the MeshLab export writes: texture coordinates
(saved to PLY as texture_u, texture_v) for the correspondence coordinates and the
vertex quality for the local variability."""

import numpy as np
import pymeshlab
import pytest

from igl_tubecorr.export import local_variability, texture_coords
from igl_tubecorr.meshlab import apply_filter
from igl_tubecorr.meshlab.filters import layers, make_mesh
from igl_tubecorr.model import ShapeModel


@pytest.fixture(scope="module")
def corresponded():
    from igl_tubecorr.phantoms import make_population

    pop = make_population("disks", 4, seed=0, n_vertices=400)
    ms = pymeshlab.MeshSet()
    for k, (V, F) in enumerate(pop.meshes):
        ms.add_mesh(make_mesh(V, F), f"shape{k}")
    apply_filter(ms, "generate_tube_correspondence", levels=1, resolution=16)
    return ms


def _ply_header(path):
    data = path.read_bytes()
    return data[: data.index(b"end_header")].decode("ascii")


def test_correspondence_layers_carry_texture_and_quality(corresponded, tmp_path):
    ms = corresponded
    corr = [i for i, lab in layers(ms) if lab.startswith("corr_")]
    assert len(corr) == 4
    X = np.stack([ms.mesh(i).vertex_matrix() for i in corr])
    n_t = X.shape[1]
    tex = ms.mesh(corr[0]).vertex_tex_coord_matrix()
    assert tex.shape == (n_t, 2) and tex.min() >= 0 and tex.max() <= 1
    # the template's parameters: 16 angles around, evenly spaced along
    assert len(np.unique(np.round(tex[:, 0] * 16))) == 16
    for i in corr:
        m = ms.mesh(i)
        np.testing.assert_array_equal(m.vertex_tex_coord_matrix(), tex)
        assert m.has_vertex_scalar() and np.all(m.vertex_scalar_array() >= 0)
    ms.set_current_mesh(corr[1])
    path = tmp_path / "corr.ply"
    ms.save_current_mesh(str(path))
    head = _ply_header(path)
    assert "texture_u" in head and "texture_v" in head and "quality" in head
    back = pymeshlab.MeshSet()
    back.load_new_mesh(str(path))
    np.testing.assert_allclose(back.current_mesh().vertex_tex_coord_matrix(), tex, atol=1e-6)


def test_model_layers_carry_texture_and_local_variability(corresponded):
    ms = pymeshlab.MeshSet()
    for i, lab in layers(corresponded):
        if lab.startswith("corr_"):
            m = corresponded.mesh(i)
            ms.add_mesh(make_mesh(m.vertex_matrix(), m.face_matrix(),
                                  uv=m.vertex_tex_coord_matrix(),
                                  scalar=m.vertex_scalar_array()), lab)
    apply_filter(ms, "generate_shape_model_mean_and_modes", modes=1, sd=2.0)
    by_label = {lab: i for i, lab in layers(ms)}
    mean = ms.mesh(by_label["model_mean"])
    assert mean.has_vertex_tex_coord() and mean.has_vertex_scalar()
    corr = [i for lab, i in by_label.items() if lab.startswith("corr_")]
    np.testing.assert_array_equal(mean.vertex_tex_coord_matrix(),
                                  ms.mesh(corr[0]).vertex_tex_coord_matrix())
    from igl_tubecorr.meshlab.filters import _gpa

    X = np.stack([ms.mesh(i).vertex_matrix() for i in corr])
    lv = local_variability(ShapeModel().fit(_gpa(X)[0]))
    np.testing.assert_allclose(mean.vertex_scalar_array(), lv, rtol=1e-5, atol=1e-9)
    assert lv.max() > 0


def test_texture_coords_convention():
    W = np.array([[0.0, 0.0], [np.pi, 1.0], [1.5 * np.pi, 2.0]])
    np.testing.assert_allclose(texture_coords(W, 2.0), [[0, 0], [0.5, 0.5], [0.75, 1.0]])
