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
    #: ends (ARCHITECTURE.md, "Ends"): boundary loops whose vector areas differ by at most
    #: ``end_tie`` (relative) are equally wide; the tie goes to the loop holding the smaller
    #: vertex index
    end_tie: float = 1e-9
    #: the ``u0 = 0`` vertex: start-loop vertices within ``origin_tie`` (relative) of the
    #: largest distance from the area centroid tie; the smallest vertex index wins
    origin_tie: float = 1e-12
    #: fold checks of the parametrizations, in units of the mean unrolled face area
    #: ``2pi h / n_f``: a harmonic map with a face at or below ``fold_margin`` goes to the
    #: fallback (a margin, so the decision does not hinge on rounding) ...
    fold_margin: float = 1e-8
    #: ... and a map (a fallback candidate, a progressive step) is accepted only with every
    #: face above ``fold_accept`` (punctured shapes legitimately have faces far below
    #: ``fold_margin``)
    fold_accept: float = 1e-12
    #: ``u1`` in ``[0, h]``: per-vertex ``u1`` may pass the ends by ``u1_slack * h``
    #: (round-off) before a surface fit rejects it
    u1_slack: float = 1e-6
    #: cylinder heights equal to ``height_match`` (relative, at least absolute) are the same
    height_match: float = 1e-9
    #: the landmark lattice: generators whose shortest vector is within ``lattice_tie``
    #: (relative) of the best tie; the smallest generator wins
    lattice_tie: float = 1e-12
    #: "modes for a fraction of the variance": a cumulative share at most ``mode_fraction``
    #: below the fraction reaches it (round-off in the cumulative sum)
    mode_fraction: float = 1e-12
    #: a mode whose standard deviation is at most ``zero_mode`` times the largest carries
    #: no variance (a rank-deficient population): it gets no direction and is not fitted
    zero_mode: float = 1e-12
    #: correspondence coordinates (``coords/<name>.npz``): Newton on a shape's parameter map
    #: stops at a residual ``|param_map(w) - u| <= param_inverse`` (parameter units) ...
    param_inverse: float = 1e-10
    #: ... and points left above ``param_inverse_warn`` are logged as not converged
    param_inverse_warn: float = 1e-8
    #: turn on expensive internal self-checks
    strict: bool = False


tol = Tolerance()
