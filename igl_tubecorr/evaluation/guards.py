"""Checks of an evaluated result that the user must hear about (issue 15).

The nonrigid stage lowers the description length, which is what it
optimizes; that does not guarantee a model that generalizes better (the MDL
compresses variable regions of the parameter domain, and a coarse common
triangulation then undersamples them). :func:`nonrigid_vs_rigid` compares the
two models where it matters to a user, at the number of modes that hold 95 %
of the nonrigid model's variance.
"""

from __future__ import annotations

import math
import warnings

from igl_tubecorr.errors import GeneralizationWarning
from igl_tubecorr.model import modes_for_fraction

__all__ = ["nonrigid_vs_rigid", "GeneralizationWarning"]


def nonrigid_vs_rigid(models, *, fraction=0.95, warn=True, units=""):
    """Compare the generalization of the nonrigid and rigid models at ``m95`` modes.

    Parameters
    ----------
    models : dict
        ``metrics["models"]`` of :func:`~igl_tubecorr.evaluation.evaluate_folder`
        (each with ``m``, ``variances`` and ``generalization`` value/se lists).
    fraction : float, default=0.95
        ``m95`` is the fewest modes holding this fraction of the nonrigid
        model's variance (capped at the largest ``m`` evaluated).
    warn : bool, default=True
        Issue a :class:`GeneralizationWarning` when the nonrigid G(m95)
        exceeds the rigid one by more than their combined standard error
        ``sqrt(se_n^2 + se_r^2)``.

    Returns
    -------
    dict or None
        ``m``, ``nonrigid`` and ``rigid`` G(m) with their ``se``, ``difference``,
        ``combined_se`` and ``worse`` (bool); None without both models.
    """
    n, r = models.get("nonrigid"), models.get("rigid")
    if not n or not r or "generalization" not in n or "generalization" not in r:
        return None
    m95 = int(modes_for_fraction(n["variances"], fraction))
    ms = [int(m) for m in n["m"] if int(m) <= len(n["variances"])]
    ms_r = [int(m) for m in r["m"]]
    common = [m for m in ms if m in ms_r]
    if not common:
        return None
    m = max([k for k in common if k <= m95] or [min(common)])
    i, j = [int(x) for x in n["m"]].index(m), ms_r.index(m)
    gn, gr = n["generalization"]["value"][i], r["generalization"]["value"][j]
    sn, sr = n["generalization"]["se"][i], r["generalization"]["se"][j]
    comb = math.hypot(sn, sr)
    out = {"m": m, "m95": m95, "nonrigid": gn, "nonrigid_se": sn, "rigid": gr, "rigid_se": sr,
           "difference": gn - gr, "combined_se": comb, "worse": bool(gn - gr > comb)}
    if warn and out["worse"]:
        u = f" {units}" if units else ""
        warnings.warn(
            f"the nonrigid model generalizes worse than the rigid one at {m} modes "
            f"({fraction:.0%} of its variance): G({m}) = {gn:.4g}{u} against {gr:.4g}{u} "
            f"(difference {gn - gr:.3g}{u}, combined standard error {comb:.3g}{u}); the MDL "
            f"may have compressed variable regions: compare both models in the report, try a "
            f"finer common mesh (--template) or a larger --alpha-rho",
            GeneralizationWarning, stacklevel=2)
    return out
