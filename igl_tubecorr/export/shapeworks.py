"""ShapeWorks: particle files and a ``.swproj`` project that ShapeWorks Studio opens.

Writes into ``OUT``::

    meshes/<name>.ply                     the tube-ready input mesh (input pose)
    particles/<name>_local.particles      the corresponded points on that mesh (input pose)
    particles/<name>_world.particles      the same points in the model frame (aligned)
    tubecorr.swproj                       the project (opens on Studio's Analyze tab)

A ``.particles`` file is plain text, one ``x y z`` row per particle, the same
``n_points`` rows in the same order for every shape (row ``k`` is template
vertex ``k``). In ShapeWorks' terms the *local* particles lie on the shape's
own (groomed) mesh, i.e. in the input's world pose, and the *world* particles
are in the common aligned frame, the frame its PCA works in: here the model
frame.

The project is ShapeWorks' current JSON project format (``.swproj``, read by
``Libs/Project/JsonProjectReader.cpp`` and ``ProjectReader.cpp``, written by
``JsonProjectWriter.cpp``, key prefixes from ``ProjectUtils.h``): a ``data``
list with one row per shape, every value a string -- ``name``,
``shape_<domain>`` (the input mesh), ``groomed_<domain>`` (the same mesh: the
shapes need no grooming), ``local_particles_<domain>``,
``world_particles_<domain>``, ``alignment_<domain>`` (the 16 numbers of the
4x4 row-major transform local -> world, i.e. input pose -> model frame) and
``procrustes_<domain>`` (identity: the alignment already is the model's);
then the ``groom``, ``optimize``, ``studio`` (``tool_state: analysis``: Studio
opens on its Analyze tab, as the particles are already optimized),
``project``, ``analysis`` and ``deepssm`` parameter sections (string maps) and
``landmarks`` (definitions; none). Paths are relative to the project file.
ShapeWorks computes the mean from the world particles (no file of it is
written: the project has no place for one).
"""

from __future__ import annotations

import json

import numpy as np

from igl_tubecorr import _io

PROJECT = "tubecorr.swproj"
DOMAIN = "1"


#: where this format writes in ``OUT`` (the output folder's places)
PLACES = ("meshes/", "particles/", PROJECT)

def particles_text(P):
    """``.particles`` text of points ``P`` ``(n, 3)``: one ``x y z`` row each."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    return "".join(f"{x:.10g} {y:.10g} {z:.10g}\n" for x, y, z in P.tolist())


def read_particles(path):
    """Points ``(n, 3)`` of a ``.particles`` file."""
    return np.loadtxt(path, dtype=np.float64, ndmin=2).reshape(-1, 3)


def _matrix_text(M):
    return " ".join(f"{v:.12g}" for v in np.asarray(M, dtype=np.float64).reshape(-1))


def write(data, folder):
    """Write the ShapeWorks files of ``data`` (``ExportData``) into ``folder``
    (an open :class:`igl_tubecorr._io.OutputFolder`); return the paths written."""
    from igl_tubecorr.mesh import write_mesh

    written, rows = [], []
    for i, name in enumerate(data.names):
        V, F = data.input_mesh(i)
        mesh = f"meshes/{name}.ply"
        local = f"particles/{name}_local.particles"
        world = f"particles/{name}_world.particles"
        write_mesh(folder.path(mesh), V, F)
        _io.write_text(folder.path(local), particles_text(data.corresponded(i)))
        _io.write_text(folder.path(world), particles_text(data.aligned[i]))
        to_world = np.linalg.inv(data.poses[i])
        rows.append({
            "name": name,
            f"shape_{DOMAIN}": mesh,
            f"groomed_{DOMAIN}": mesh,
            f"local_particles_{DOMAIN}": local,
            f"world_particles_{DOMAIN}": world,
            f"alignment_{DOMAIN}": _matrix_text(to_world),
            f"procrustes_{DOMAIN}": _matrix_text(np.eye(4)),
        })
        written += [folder.root / mesh, folder.root / local, folder.root / world]
    n_points = str(len(data.template_u))
    project = {
        "data": rows,
        "groom": {DOMAIN: {}},
        "optimize": {"number_of_particles": n_points, "procrustes": "false",
                     "procrustes_scaling": "false"},
        "studio": {"tool_state": "analysis"},
        "project": {},
        "analysis": {},
        "deepssm": {},
        "landmarks": [],
    }
    _io.write_text(folder.path(PROJECT), json.dumps(project, indent=4) + "\n")
    written.append(folder.root / PROJECT)
    return written
