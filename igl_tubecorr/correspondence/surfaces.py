"""The B-spline surfaces ``x~_i`` every stage starts from, and the population's checks.

The rigid stage's surface grid (§5: ``32 x h/2pi 32`` knots), the fit of a
population's meshes (:func:`fit_surfaces`, through :func:`igl_tubecorr.bspline.fit_mesh`),
the common height of a population and its landmark parameters.
"""

from __future__ import annotations

import logging

import numpy as np

from igl_tubecorr._geometry import TWO_PI
from igl_tubecorr.bspline import CylinderGrid, fit_mesh, uniform_parameters
from igl_tubecorr.errors import OptionError, TubecorrError

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_FIT_SAMPLES",
    "DEFAULT_SURFACE_M0",
    "check_shapes",
    "default_surface_grid",
    "fit_surfaces",
    "landmark_params",
    "surface_grid",
]

#: default number of B-spline control intervals around the rigid-stage surface
#: (§5: "32 x h/2pi 32 gives accurate approximations")
DEFAULT_SURFACE_M0 = 32
#: mesh samples per surface fit (§7.3: m_p = 10,000)
DEFAULT_FIT_SAMPLES = 10000


def check_shapes(shapes):
    """The common cylinder height of a population (at least 2 shapes, one height)."""
    if len(shapes) < 2:
        raise TubecorrError(f"a correspondence needs at least 2 shapes; found {len(shapes)}")
    hs = {float(s.height) for s in shapes}
    if len(hs) != 1:
        raise TubecorrError(
            f"all shapes must share one cylinder height; found heights {sorted(hs)}"
        )
    return hs.pop()


def landmark_params(n, height):
    """``n`` landmark parameters spread evenly over the cylinder, ``(n, 2)`` float64.

    (:func:`igl_tubecorr.bspline.uniform_parameters`.)
    """
    return np.ascontiguousarray(uniform_parameters(int(n), float(height)), dtype=np.float64)


def default_surface_grid(height, m0=DEFAULT_SURFACE_M0):
    """``CylinderGrid(m0, round(m0 h / 2 pi) + 1, h)``: near-isotropic knots (§5)."""
    m1 = max(2, int(round(m0 * height / TWO_PI)) + 1)
    return CylinderGrid(int(m0), m1, float(height))


def surface_grid(grid, height):
    """The fits' surface grid from ``PreprocessOptions.grid``: a
    :class:`~igl_tubecorr.bspline.CylinderGrid` as given, ``(m0, m1)`` on ``[0, height]``,
    or None for :func:`default_surface_grid`."""
    if grid is None:
        return default_surface_grid(height)
    if isinstance(grid, (tuple, list)):
        if len(grid) != 2:
            raise OptionError(f"a surface grid is (m0, m1) or a CylinderGrid; got {grid!r}")
        return CylinderGrid(int(grid[0]), int(grid[1]), float(height))
    return grid


def fit_surfaces(shapes, grid=None, *, n_samples=DEFAULT_FIT_SAMPLES):
    """The B-spline surface ``x~_i`` of every shape (``shape.surface`` when given).

    Shapes that carry no surface are fitted with ``bspline.fit_mesh`` on their
    own (unswapped) mesh parametrization; the end swap is applied at
    evaluation (its Jacobian is ``-I``), so one fit serves both end choices.
    """
    out = []
    for s in shapes:
        if getattr(s, "surface", None) is not None:
            out.append(s.surface)
            continue
        g = surface_grid(grid, s.height)
        if log.isEnabledFor(logging.DEBUG):
            surf, err = fit_mesh(s.V, s.F, s.u, g, n_samples=n_samples)
            log.debug("fitted %s on %s: rms %.3g max %.3g", s.name, g, err["rms"], err["max"])
        else:
            # the fit's error is the QC's (qc.fit_errors, at the vertices): not measured twice
            surf, _ = fit_mesh(s.V, s.F, s.u, g, n_samples=n_samples, n_eval=0)
        out.append(surf)
    return out
