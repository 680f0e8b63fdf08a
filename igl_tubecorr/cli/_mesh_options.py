"""The mesh-loading options shared by every subcommand that reads meshes.

``--repair``, ``--largest-component``, ``--fix-topology``, ``--remesh``
(with ``--remesh-edge``), ``--puncture``, ``--cap-fraction`` and ``--max-faces`` mean the same
in ``check``,
``parametrize``, ``correspond`` and ``fit``: they are the keyword arguments
of :func:`igl_tubecorr.mesh.load_mesh`.
"""

from __future__ import annotations

import math

from igl_tubecorr._cap_fraction import DEFAULT_CAP_FRACTION, check_cap_fraction
from igl_tubecorr.errors import OptionError
from igl_tubecorr.mesh.cleanup import DEFAULT_MAX_FACES, check_max_faces


def _remesh_value(edge):
    """``--remesh-edge EDGE``: a positive length in the mesh's units."""
    if not (math.isfinite(edge) and edge > 0):
        raise OptionError(f"--remesh-edge must be a positive edge length in the mesh's units "
                          f"(e.g. --remesh-edge 1.5); got {edge}")
    return float(edge)


def add_mesh_args(parser):
    """Add the loading options (repair, components, topology, remeshing, puncture)."""
    parser.add_argument("--repair", action="store_true",
                        help="remove degenerate/duplicate faces and unreferenced vertices, "
                             "re-orient faces")
    parser.add_argument("--largest-component", action="store_true",
                        help="keep only the largest connected component by area (e.g. the "
                             "outer wall of a two-wall colon file)")
    parser.add_argument("--fix-topology", action="store_true",
                        help="for segmentation surfaces: drop tiny components (under 5%% of "
                             "the area) and remove small handles of a closed surface (voxel "
                             "closing/opening, then remeshing); reports what changed and the "
                             "Hausdorff distance to the input")
    parser.add_argument("--remesh", action="store_true",
                        help="isotropic remeshing (for sliver meshes), to the edge of an "
                             "equilateral mesh with the same area and face count unless "
                             "--remesh-edge is given")
    parser.add_argument("--remesh-edge", type=float, default=None, metavar="EDGE",
                        help="remesh to edges of about EDGE mesh units (implies --remesh)")
    parser.add_argument("--puncture", action="store_true",
                        help="puncture closed genus-0 meshes at the tube's two ends "
                             "(geodesic tips)")
    parser.add_argument("--cap-fraction", type=float, default=None, metavar="F",
                        help="with --puncture: cap radius as a fraction of the geodesic "
                             f"length between the tube's tips (default: {DEFAULT_CAP_FRACTION})")
    parser.add_argument("--max-faces", type=int, default=DEFAULT_MAX_FACES, metavar="N",
                        help="simplify a mesh of more than N faces (a segmentation at CT "
                             "resolution) once, when it is read, to N/2 faces; reports the "
                             "Hausdorff distance to the input; 0: never (default: "
                             f"{DEFAULT_MAX_FACES:,})")


def load_options(args):
    """The checked ``load_mesh`` keyword arguments of parsed ``args``.

    ``remesh`` (True, or the ``--remesh-edge`` length) and ``fix_topology`` are
    only included when given.

    Raises
    ------
    OptionError
        ``--cap-fraction`` without ``--puncture``, or outside ``(0, 0.5)``;
        ``--remesh-edge`` with something other than a positive length; ``--max-faces``
        below 8 (other than 0).
    """
    cap = args.cap_fraction
    if cap is not None:
        if not args.puncture:
            raise OptionError("--cap-fraction only applies with --puncture (it sets the size "
                              "of the cut caps); add --puncture or leave --cap-fraction out")
        cap = check_cap_fraction(cap, name="--cap-fraction")
    budget = check_max_faces(getattr(args, "max_faces", DEFAULT_MAX_FACES), name="--max-faces")
    out = {
        "max_faces": budget,
        "repair": bool(args.repair),
        "largest_component": bool(args.largest_component),
        "puncture": bool(args.puncture),
        "cap_fraction": DEFAULT_CAP_FRACTION if cap is None else cap,
    }
    if getattr(args, "remesh_edge", None) is not None:
        out["remesh"] = _remesh_value(args.remesh_edge)
    elif getattr(args, "remesh", False):
        out["remesh"] = True
    if getattr(args, "fix_topology", False):
        out["fix_topology"] = True
    return out
