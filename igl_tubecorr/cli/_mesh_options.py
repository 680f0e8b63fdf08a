"""The mesh-loading options shared by every subcommand that reads meshes.

``--repair``, ``--largest-component``, ``--puncture`` and ``--cap-fraction``
mean the same in ``check``, ``parametrize``, ``correspond`` and ``fit``: they
are the keyword arguments of :func:`igl_tubecorr.mesh.load_mesh`.
"""

from __future__ import annotations

import math

from igl_tubecorr.errors import OptionError

#: the cap radius fraction used by --puncture when --cap-fraction is not given
DEFAULT_CAP_FRACTION = 0.05


def add_mesh_args(parser):
    """Add ``--repair``, ``--largest-component``, ``--puncture`` and ``--cap-fraction``."""
    parser.add_argument("--repair", action="store_true",
                        help="remove degenerate/duplicate faces and unreferenced vertices, "
                             "re-orient faces")
    parser.add_argument("--largest-component", action="store_true",
                        help="keep only the largest connected component by area (e.g. the "
                             "outer wall of a two-wall colon file)")
    parser.add_argument("--puncture", action="store_true",
                        help="puncture closed genus-0 meshes at the tube's two ends "
                             "(geodesic tips)")
    parser.add_argument("--cap-fraction", type=float, default=None, metavar="F",
                        help="with --puncture: cap radius as a fraction of the geodesic "
                             f"length between the tube's tips (default: {DEFAULT_CAP_FRACTION})")


def load_options(args):
    """The checked ``load_mesh`` keyword arguments of parsed ``args``.

    Raises
    ------
    OptionError
        ``--cap-fraction`` without ``--puncture``, or outside ``(0, 0.5)``.
    """
    cap = args.cap_fraction
    if cap is not None:
        if not args.puncture:
            raise OptionError("--cap-fraction only applies with --puncture (it sets the size "
                              "of the cut caps); add --puncture or leave --cap-fraction out")
        if not (math.isfinite(cap) and 0 < cap < 0.5):
            raise OptionError(f"--cap-fraction must be between 0 and 0.5 (a fraction of the "
                              f"tube's length, e.g. {DEFAULT_CAP_FRACTION}); got {cap}")
    return {
        "repair": bool(args.repair),
        "largest_component": bool(args.largest_component),
        "puncture": bool(args.puncture),
        "cap_fraction": DEFAULT_CAP_FRACTION if cap is None else float(cap),
    }
