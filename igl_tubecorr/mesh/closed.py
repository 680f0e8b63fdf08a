"""Closed inputs: read once and kept whole, then cut into a tube and two caps.

A closed genus-0 input (a bone, an organ) is corresponded as a tube: it is
punctured at its two ends (:func:`~igl_tubecorr.mesh.puncturing.puncture`
at its own tips, or :func:`~igl_tubecorr.mesh.puncturing.puncture_at` at
given points) and the removed caps are kept, so that the corresponded
surfaces are closed again. The correspondence pipeline reads every input once
(:func:`load_whole`), hands the whole surfaces to the end stage, and cuts the
closed ones where the end stage says (:func:`cut_closed`).

Examples
--------
>>> from igl_tubecorr.mesh._testing import closed_tube
>>> V0, F0, closed = load_whole(closed_tube())
>>> closed
True
>>> V, F, punctured = cut_closed(V0, F0)
>>> len(punctured.caps)
2
"""

from __future__ import annotations

from igl_tubecorr.mesh._topology import Topology, face_components
from igl_tubecorr.mesh.load import load_mesh
from igl_tubecorr.mesh.puncturing import DEFAULT_CAP_FRACTION, puncture, puncture_at

__all__ = ["cut_closed", "is_closed_genus0", "load_whole"]


def is_closed_genus0(V, F):
    """Whether ``(V, F)`` is one closed surface of genus 0 (no boundary, Euler characteristic 2)."""
    topo = Topology(F, len(V))
    return bool(len(topo.boundary_he) == 0 and len(V) - topo.n_edges + len(F) == 2
                and face_components(F, len(V))[0] == 1)


def load_whole(source, *, repair=False, largest_component=False, remesh=None,
               fix_topology=False, max_faces=None):
    """``(V, F, closed_genus0)``: an input read, cleaned and oriented, not punctured.

    :func:`~igl_tubecorr.mesh.load_mesh` with ``require_tube=False`` and the
    same clean-up options, so a closed input's surface is the one that the
    puncture cuts, and an open tube is the tube itself.

    Parameters
    ----------
    source : path or (V, F)
    repair, largest_component, remesh, fix_topology, max_faces
        As for :func:`~igl_tubecorr.mesh.load_mesh` (``max_faces``: a larger input
        is simplified once, when read).

    Returns
    -------
    V : (n, 3) float64
    F : (m, 3) int64
    closed_genus0 : bool
    """
    V0, F0 = load_mesh(source, require_tube=False, repair=repair,
                       largest_component=largest_component, remesh=remesh,
                       fix_topology=fix_topology, max_faces=max_faces)
    return V0, F0, is_closed_genus0(V0, F0)


def cut_closed(V0, F0, *, cut=None, cap_fraction=DEFAULT_CAP_FRACTION):
    """Puncture a closed genus-0 surface into a validated tube, keeping its caps.

    Parameters
    ----------
    V0, F0 : a closed genus-0 surface (as :func:`load_whole` gives it)
    cut : mapping, optional
        ``points`` (two points near the ends) and ``radius``: cut along the
        geodesic circles of that radius about those points
        (:func:`~igl_tubecorr.mesh.puncturing.puncture_at`), the pipeline's
        cuts in correspondence. Default: at the surface's own tips
        (:func:`~igl_tubecorr.mesh.puncturing.puncture` with ``cap_fraction``).
    cap_fraction : float, default=DEFAULT_CAP_FRACTION
        Without ``cut``: the cap radius as a fraction of the tip-to-tip length
        (:func:`~igl_tubecorr.mesh.puncturing.puncture`).

    Returns
    -------
    V, F : the tube, validated and outward oriented
    punctured : igl_tubecorr.mesh.puncturing.Punctured (the caps, the cut)
    """
    if cut is not None:
        p = puncture_at(V0, F0, cut["points"], cut["radius"], keep_caps=True)
    else:
        p = puncture(V0, F0, cap_fraction=cap_fraction, keep_caps=True)
    V, F = load_mesh((p.V, p.F))
    return V, F, p
