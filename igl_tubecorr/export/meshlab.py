"""MeshLab / pymeshlab: PLYs whose per-vertex data MeshLab keeps.

MeshLab's PLY importer (and so pymeshlab) reads the vertex properties
``texture_u``, ``texture_v`` as per-vertex texture coordinates and ``quality``
as the per-vertex quality (scalar); other properties, such as the ``u``, ``v``
of the result folder's PLYs, are dropped. Writes into ``OUT``::

    corresponded/<name>.ply   the common triangulation on shape <name> (input pose)
    inputs/<name>.ply         the tube-ready input mesh (input pose)
    mean.ply                  the model's mean shape (model frame)

with ``texture_u, texture_v = (w0 / 2 pi, w1 / h)`` in ``[0, 1]``, ``w`` the
common (correspondence) coordinates of each vertex (vertices with equal
texture coordinates on two meshes correspond; MeshLab's filters of
:mod:`igl_tubecorr.meshlab` use the same convention), and ``quality`` the
model's local variability (per-point standard deviation, input units; on the
input meshes interpolated at each vertex's correspondence coordinates).
"""

from __future__ import annotations

from igl_tubecorr.export._data import texture_coords

#: where this format writes in ``OUT`` (the output folder's places)
PLACES = ("corresponded/", "inputs/", "mean.ply")

def ply_data(W, height, quality):
    """The ``vertex_scalars`` of a MeshLab PLY: ``texture_u``, ``texture_v``, ``quality``."""
    t = texture_coords(W, height)
    return {"texture_u": t[:, 0], "texture_v": t[:, 1], "quality": quality}


def write(data, folder):
    """Write the MeshLab PLYs of ``data`` (``ExportData``)
    into ``folder`` (an open :class:`igl_tubecorr._io.OutputFolder`); return the paths."""
    from igl_tubecorr.mesh import write_mesh

    written = []
    template = ply_data(data.template_u, data.height, data.variability)
    for i, name in enumerate(data.names):
        p = folder.path(f"corresponded/{name}.ply")
        write_mesh(p, data.corresponded(i), data.faces, vertex_scalars=template)
        written.append(p)
        V, F = data.input_mesh(i)
        p = folder.path(f"inputs/{name}.ply")
        write_mesh(p, V, F, vertex_scalars=ply_data(data.coords(i), data.height,
                                                    data.input_variability(i)))
        written.append(p)
    p = folder.path("mean.ply")
    write_mesh(p, data.model.mean_, data.faces, vertex_scalars=template)
    written.append(p)
    return written
