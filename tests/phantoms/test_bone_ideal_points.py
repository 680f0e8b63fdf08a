"""The bone phantoms' ideal correspondence: points, faces and the axis fraction."""

import igl
import numpy as np
import trimesh

from igl_tubecorr.phantoms.bones import ideal_faces, make_bones


def test_ideal_points_lie_on_the_bone_and_close_outward():
    pop = make_bones(2, seed=4, n_vertices=4000)
    F = ideal_faces(16, 20)
    for i in range(len(pop)):
        P = pop.ideal_points(i, 16, 20)
        assert P.shape == (2 + 16 * 20, 3)
        tm = trimesh.Trimesh(P, F, process=False)
        assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0
        # on the analytic surface: as close to the fine phantom mesh as its faceting
        V, Fm = pop.meshes[i]
        d = np.sqrt(igl.point_mesh_squared_distance(P, V, Fm)[0])
        assert d.max() < 0.01 * pop.shapes[i].length
        z = pop.axis_fraction(i, P)
        assert abs(z[0]) < 1e-9 and abs(z[-1] - 1) < 1e-9  # foot pole, head pole
        np.testing.assert_allclose(P[-1], pop.heads[i], atol=1e-9)
