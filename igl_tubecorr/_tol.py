"""The one tolerance object of igl_tubecorr (trimesh's ``tol`` pattern).

``tol.strict`` turns on internal self-checks (the tests set it); the numbers
are relative to the mesh's bounding-box diagonal unless stated otherwise.
"""

from dataclasses import dataclass


@dataclass
class Tolerance:
    #: faces with area below ``zero_area * diag**2`` count as degenerate
    zero_area: float = 1e-14
    #: vertices closer than ``merge * diag`` are merged when welding STL
    merge: float = 1e-8
    #: a signed parameter-space area below this counts as a flipped triangle
    flip_area: float = 0.0
    #: turn on expensive internal self-checks
    strict: bool = False


tol = Tolerance()
