"""Stage 2: maps of a tube onto the open cylinder ``C_h`` (paper §3.1, Fig. 2).

``parametrize(V, F, method=...)`` gives per-vertex cylinder coordinates
``u = (u0, u1)``: the angle ``u0`` in ``[0, 2pi)`` and the axial coordinate
``u1`` in ``[0, h]``, extended over the faces linearly, a bijection onto the
cylinder (no flipped face in the unrolled domain, seam included).

Modules: :mod:`~.harmonic` (the linear map, libigl Laplacians, with a
guaranteed-bijective repair), ``progressive`` (the nonlinear map of ref. [14]),
:mod:`~.locate` (seam-aware point location, ``sample_surface``),
:mod:`~.distortion` (quasi-conformal ratio, log area ratio), :mod:`~.plot`
(the Fig. 2 picture), :mod:`~.result` (:class:`CylinderParametrization`).

Conventions (relied on by every later stage)
--------------------------------------------
Ends
    ``u1 = 0`` on the boundary loop whose *vector area* (half the sum of the
    cross products of its vertices about their mean; for a planar loop the
    area it encloses) is larger: the wider opening of the tube. Exact ties
    (relative difference below 1e-9) go to the loop holding the smaller
    vertex index. The rule is invariant under rigid motion and uniform
    scaling; the rigid correspondence stage tries the swapped ends anyway
    (:meth:`CylinderParametrization.swapped`).
Direction of ``u0``
    Every face ``(u(F[:,0]), u(F[:,1]), u(F[:,2]))``, unrolled across the
    seam, has positive signed area in the ``(u0, u1)`` plane. With outward
    faces (``mesh.load_mesh``) ``u0`` turns right-handed about the outward
    normal: on the unit cylinder ``x = (cos u0, sin u0, u1)``.
Origin of ``u0``
    ``u0 = 0`` at the vertex of the start loop farthest from the area-weighted
    centroid of the surface (on a bent tube: the outer side of the bend;
    ties to the smaller index).
Boundary
    ``u1 = 0`` and ``u1 = h`` on the loops' vertices, except at the endpoints
    of *chords* (inner edges joining two vertices of the same loop, e.g. of
    an ear triangle), which are left free so no face is flattened; there the
    parametrized boundary is not exactly straight and point location snaps.
Seam
    ``u0`` is stored wrapped per vertex; :meth:`CylinderParametrization.face_u`
    unrolls each face; point location duplicates the seam faces shifted by
    ``+-2pi`` (:mod:`~igl_tubecorr.parametrization.locate`).
"""

import numpy as np

from igl_tubecorr._geometry import wrap_angle
from igl_tubecorr.errors import OptionError
from igl_tubecorr.parametrization import progressive
from igl_tubecorr.parametrization._common import (
    as_mesh,
    face_u,
    flipped_faces,
    origin_vertex,
    signed_areas,
    tube_loops,
)

# eager, so that the names are the functions and not their submodules
from igl_tubecorr.parametrization.distortion import distortion  # noqa: E402
from igl_tubecorr.parametrization.harmonic import harmonic_parametrization
from igl_tubecorr.parametrization.locate import Locator, locate, sample_surface
from igl_tubecorr.parametrization.plot import plot_parametrization  # noqa: E402
from igl_tubecorr.parametrization.result import CylinderParametrization

__all__ = [
    "CylinderParametrization",
    "Locator",
    "distortion",
    "face_u",
    "flipped_faces",
    "locate",
    "parametrize",
    "plot_parametrization",
    "sample_surface",
    "signed_areas",
]

METHODS = ("harmonic", "progressive")


def parametrize(V, F, *, method="harmonic", height=6.283185307179586, **opts):
    """Map a tube onto the cylinder ``C_h`` (paper §3.1).

    Parameters
    ----------
    V : (n_v, 3) float
    F : (n_f, 3) int
        A tube (one component, two boundary loops), faces oriented outward.
    method : {"harmonic", "progressive"}, default="harmonic"
        ``"harmonic"``: :func:`~igl_tubecorr.parametrization.harmonic.harmonic_parametrization`
        (linear, fast; for tubes of roughly constant width). ``"progressive"``:
        the progressive nonlinear map of Huysmans et al. (paper ref. [14]),
        for tubes whose diameter varies a lot.
    height : float, default=2pi
        Height ``h`` of the cylinder.
    **opts
        Passed to the method's function.

    Returns
    -------
    CylinderParametrization

    Raises
    ------
    ParametrizationError
        When the input is not a tube or no one-to-one map was found.
    OptionError
        For an unknown ``method`` or a bad option value.

    Examples
    --------
    >>> import numpy as np
    >>> from igl_tubecorr.correspondence.template import cylinder_template
    >>> U, F = cylinder_template(n_around=16, n_along=5)
    >>> V = np.column_stack([np.cos(U[:, 0]), np.sin(U[:, 0]), U[:, 1]])
    >>> p = parametrize(V, F)
    >>> p.u.shape, bool(np.allclose(p.u[:, 1], U[:, 1]))
    ((80, 2), True)
    """
    if method == "harmonic":
        return harmonic_parametrization(V, F, height=height, **opts)
    if method == "progressive":
        return _progressive(V, F, height=height, **opts)
    raise OptionError(f"unknown parametrization method {method!r}; expected one of {METHODS}")


def _progressive(V, F, *, height, **opts):
    """Run the progressive method and wrap its ``u`` with this package's conventions.

    The ends come from the same rule as the harmonic map (checked on the
    returned ``u1``); ``u0`` is rotated so the origin rule of this module holds.
    """
    V, F = as_mesh(V, F)
    u = np.array(progressive.progressive_parametrization(V, F, height=height, **opts),
                 dtype=np.float64)
    start, end = tube_loops(V, F)
    if u[start, 1].mean() > u[end, 1].mean():
        start, end = end, start
    u[:, 0] = wrap_angle(u[:, 0] - u[origin_vertex(V, F, start), 0])
    return CylinderParametrization(
        u=u, height=float(height), method="progressive", F=F, start_loop=start, end_loop=end, V=V
    )
