"""Rigid (§5) and multiresolution nonrigid (§6) MDL correspondence, and the pipeline.

Modules, in the order of the flow (ARCHITECTURE.md):
``transforms`` (one shape's map and its inverse), ``caps`` and ``template``
(the caps of closed inputs, the common triangulation), ``optimize`` (the MDL
objective and its landmark chain), ``options`` (the stages' frozen option
objects), ``rigid`` and ``nonrigid`` (the two stages), ``qc`` (per-shape
quality control), ``result`` (the result object and its folder) and
``pipeline`` (:func:`correspond`, which calls the stages in turn).
"""

import importlib

from igl_tubecorr.correspondence.objective import population_mdl
from igl_tubecorr.correspondence.pipeline import CheckpointMismatchError, correspond
from igl_tubecorr.correspondence.result import CorrespondenceResult
from igl_tubecorr.correspondence.template import cylinder_template
from igl_tubecorr.correspondence.transforms import ParamShape, ShapeState, invert_param_map

#: names exported from the stage modules, imported on first use (PEP 562) so
#: that importing the package does not pay for the stages' option dataclasses
_LAZY = {
    "rigid_correspondence": "rigid",
    "nonrigid_correspondence": "nonrigid",
    "CorrespondOptions": "options",
    "LoadOptions": "options",
    "PreprocessOptions": "options",
    "RigidOptions": "options",
    "NonrigidOptions": "options",
}


def __getattr__(name):
    if name in _LAZY:
        module = importlib.import_module(f"igl_tubecorr.correspondence.{_LAZY[name]}")
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "cylinder_template",
    "correspond",
    "CorrespondenceResult",
    "CheckpointMismatchError",
    "invert_param_map",
    "ParamShape",
    "ShapeState",
    "rigid_correspondence",
    "nonrigid_correspondence",
    "population_mdl",
    "CorrespondOptions",
    "LoadOptions",
    "PreprocessOptions",
    "RigidOptions",
    "NonrigidOptions",
]
