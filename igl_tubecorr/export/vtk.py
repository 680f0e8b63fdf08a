"""VTK / ParaView / 3D Slicer: PolyData (``.vtp``) with point data.

Writes into ``OUT``, every file XML PolyData with binary appended data (as
``vtkXMLPolyDataWriter`` writes it, through :func:`igl_tubecorr.mesh.write_mesh`)::

    input_pose/<name>.vtp     corresponded shape <name> where its input mesh lies
    model_frame/<name>.vtp    the same shape aligned in the model frame
    mean.vtp                  the mean shape (model frame)
    modes/mode<j>_<s>sd.vtp   mean + s sqrt(eigenvalue_j) phi_j (model frame), s in
                              -3, -2, -1, +1, +2, +3 (the mode meshes of
                              :func:`igl_tubecorr.evaluation.export.mode_meshes`)

all on the common triangulation (point ``k`` the same point on every file).
Point data of each shape: ``displacement`` (from the mean, 3 components; in
the input pose rotated with the shape), ``displacement_norm``,
``mode<j>_displacement`` (one standard deviation of mode ``j``, for the first
modes, in the file's frame), ``local_variability`` (per-point standard
deviation of the model) and ``correspondence_u`` (the common parameters
``(u0, u1)``). The mode meshes carry the same arrays, their ``displacement``
being ``s sqrt(eigenvalue_j) phi_j``. In ParaView, *Warp By Vector* on a
``mode<j>_displacement`` animates the mode on any of the files.
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr.evaluation.export import DEFAULT_SDS, mode_meshes, sd_label
from igl_tubecorr.mesh import write_mesh

#: where this format writes in ``OUT`` (the output folder's places)
PLACES = ("input_pose/", "model_frame/", "mean.vtp", "modes/")


def write(data, folder, *, sds=DEFAULT_SDS):
    """Write the VTP files of ``data`` (``ExportData``)
    into ``folder`` (an open :class:`igl_tubecorr._io.OutputFolder`); return the paths.
    The mean is ``mean.vtp``; ``sds`` of 0 write no mode mesh."""
    written = []

    def put(rel, V, fields):
        p = folder.path(rel)
        write_mesh(p, V, data.faces, point_data=fields)
        written.append(p)

    for i, name in enumerate(data.names):
        put(f"input_pose/{name}.vtp", data.corresponded(i), data.point_fields(i, "input"))
        put(f"model_frame/{name}.vtp", data.aligned[i], data.point_fields(i, "model"))
    mean = data.model.mean_
    put("mean.vtp", mean, data.point_fields(None, "model"))
    sds = [float(s) for s in sds if float(s) != 0.0]
    meshes = mode_meshes(data.model, modes=data.n_modes, sds=sds)
    for (j, s), X in meshes.items():
        d = X - mean
        fields = data.point_fields(None, "model")
        fields["displacement"] = d
        fields["displacement_norm"] = np.linalg.norm(d, axis=1)
        put(f"modes/mode{j}_{sd_label(s)}.vtp", X, fields)
    return written
