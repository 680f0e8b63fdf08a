"""Stage 1: read, validate, repair and puncture tubular meshes.

After :func:`load_mesh` a mesh is a *tube*: one connected, manifold,
consistently oriented surface with Euler characteristic 0 and exactly two
boundary loops, its faces oriented outward (normals away from the axis),
float64 ``(n, 3)`` / int64 ``(m, 3)`` C-contiguous arrays.
"""

from igl_tubecorr.mesh.check import MeshReport, PinchedBoundaryError, boundary_loops, check_mesh
from igl_tubecorr.mesh.io import SUPPORTED_FORMATS, read_mesh, write_mesh
from igl_tubecorr.mesh.load import load_mesh, load_mesh_report, repair_mesh
from igl_tubecorr.mesh.orient import orient_outward, signed_volume
from igl_tubecorr.mesh.puncturing import DEFAULT_CAP_FRACTION, puncture

__all__ = [
    "DEFAULT_CAP_FRACTION",
    "MeshReport",
    "PinchedBoundaryError",
    "SUPPORTED_FORMATS",
    "boundary_loops",
    "check_mesh",
    "load_mesh",
    "load_mesh_report",
    "orient_outward",
    "puncture",
    "read_mesh",
    "repair_mesh",
    "signed_volume",
    "write_mesh",
]
