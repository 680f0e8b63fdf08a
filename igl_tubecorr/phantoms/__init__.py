"""Phantom populations with a known ideal correspondence (paper §7.1).

Three kinds of the paper, 30 shapes each by default (Table 1, Fig. 5a,
Fig. 7): ``disks`` (a tube with a flange whose position varies), ``beams``
(rectangular cross-section, varying width and depth) and ``cylinders`` (bent
tubes of elliptic cross-section, varying width, height and bend). Each shape
is an analytic map from the cylinder ``(u0, u1)`` in which equal parameters
are the ideal correspondence; the meshes are irregular remeshings in random
rigid poses. A fourth, ``vessels`` (:mod:`igl_tubecorr.phantoms.vessels`):
round tubes on a helical arch whose angle only sparse features fix, in a
rotation-minimizing frame. Besides, ``bones`` (:mod:`igl_tubecorr.phantoms.bones`): closed,
nearly end-symmetric long bones with a known head, some stored upside down,
and remeshed twins.

>>> from igl_tubecorr.phantoms import make_population
>>> pop = make_population("beams", 2, n_vertices=400)
>>> pop.names
['beams_000', 'beams_001']
"""

from igl_tubecorr.phantoms.bones import BonePopulation, BoneShape, make_bones
from igl_tubecorr.phantoms.mesher import mesh_quality, remesh
from igl_tubecorr.phantoms.population import (
    DEFAULTS,
    KINDS,
    SHAPES,
    PhantomPopulation,
    make_population,
    random_rotation,
)
from igl_tubecorr.phantoms.shapes import (
    AnalyticTube,
    BentEllipticTube,
    DiskTube,
    RectangularBeam,
)
from igl_tubecorr.phantoms.vessels import RoundVessel, rotation_minimizing_frame

__all__ = [
    "AnalyticTube",
    "BonePopulation",
    "BoneShape",
    "BentEllipticTube",
    "DEFAULTS",
    "DiskTube",
    "KINDS",
    "PhantomPopulation",
    "RectangularBeam",
    "RoundVessel",
    "SHAPES",
    "make_bones",
    "make_population",
    "mesh_quality",
    "random_rotation",
    "remesh",
    "rotation_minimizing_frame",
]
