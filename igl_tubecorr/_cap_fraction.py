"""``cap_fraction``, the cap size of punctured closed inputs: its meaning, default and check.

A closed genus-0 input is punctured at its two ends into a tube and two caps
(:func:`igl_tubecorr.mesh.puncture`, :func:`igl_tubecorr.mesh.puncture_at`).
``cap_fraction`` is the geodesic radius of each cap as a fraction of the
tube's length between its two tips along the surface. In the
correspondence pipeline with the whole-shape ends that length is the
population's common tip-to-tip length carried into each shape, so that the
cuts correspond; elsewhere it is each shape's own.

This module imports nothing heavy, so that the command line can show the
default without loading the mesh stage (``python -X importtime``: about
1.5 s for :mod:`igl_tubecorr.mesh`).
"""

from __future__ import annotations

import math

from igl_tubecorr.errors import OptionError

__all__ = ["DEFAULT_CAP_FRACTION", "check_cap_fraction"]

#: the default ``cap_fraction`` of every function and command that punctures
DEFAULT_CAP_FRACTION = 0.05


def check_cap_fraction(cap_fraction, *, name="cap_fraction"):
    """``cap_fraction`` as a float in ``(0, 0.5)``, or :class:`OptionError` naming ``name``.

    Examples
    --------
    >>> check_cap_fraction("0.1")
    0.1
    """
    try:
        f = float(cap_fraction)
    except (TypeError, ValueError):
        f = math.nan
    if not 0.0 < f < 0.5:
        raise OptionError(
            f"{name} must be a number in (0, 0.5): the cap radius as a fraction of the "
            f"tube's length between its tips (e.g. {DEFAULT_CAP_FRACTION}); got {cap_fraction!r}"
        )
    return f
