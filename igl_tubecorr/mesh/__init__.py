"""Stage 1: read, validate, repair and puncture tubular meshes.

After :func:`load_mesh` a mesh is a *tube*: one connected, manifold,
consistently oriented surface with Euler characteristic 0 and exactly two
boundary loops, its faces oriented outward (normals away from the axis),
float64 ``(n, 3)`` / int64 ``(m, 3)`` C-contiguous arrays.

- :func:`read_mesh`, :func:`write_mesh`: PLY, OBJ, STL, OFF, legacy VTK, VTP, VTU;
- :func:`check_mesh` -> :class:`MeshReport`, or the specific error
  (see :mod:`igl_tubecorr.mesh.check` for the order of the checks);
- :func:`load_mesh` / :func:`load_mesh_report`: the entry point of the
  pipeline (repair, largest component, puncture, outward orientation);
- :func:`puncture`: closed genus-0 surface -> tube (paper §7.1);
  :func:`puncture_at`: the same, cut along exact geodesic circles about given points;
- :func:`remesh`, :func:`fix_topology`: clean-up of segmentation meshes
  (isotropic remeshing of slivers; specks and small handles removed);
- :func:`boundary_loops`, :func:`signed_volume`, :func:`orient_outward`.

Examples
--------
>>> from igl_tubecorr.mesh import load_mesh, check_mesh
>>> from igl_tubecorr.mesh._testing import closed_tube
>>> V, F = load_mesh(closed_tube(), puncture=True)
>>> check_mesh(V, F).n_boundary_loops
2
"""

from igl_tubecorr.mesh._topology import Topology, face_components
from igl_tubecorr.mesh.check import (
    MeshReport,
    PinchedBoundaryError,
    boundary_loops,
    check_mesh,
    tube_boundary_loops,
)
from igl_tubecorr.mesh.cleanup import fix_topology, remesh
from igl_tubecorr.mesh.io import SUPPORTED_FORMATS, read_mesh, write_mesh
from igl_tubecorr.mesh.load import load_mesh, load_mesh_report
from igl_tubecorr.mesh.orient import orient_outward, signed_volume
from igl_tubecorr.mesh.puncturing import DEFAULT_CAP_FRACTION, puncture, puncture_at
from igl_tubecorr.mesh.repair import repair_mesh

__all__ = [
    "DEFAULT_CAP_FRACTION",
    "MeshReport",
    "PinchedBoundaryError",
    "SUPPORTED_FORMATS",
    "Topology",
    "boundary_loops",
    "check_mesh",
    "face_components",
    "fix_topology",
    "load_mesh",
    "load_mesh_report",
    "orient_outward",
    "puncture",
    "puncture_at",
    "read_mesh",
    "remesh",
    "repair_mesh",
    "signed_volume",
    "tube_boundary_loops",
    "write_mesh",
]
