"""Rigid (§5) and multiresolution nonrigid (§6) MDL correspondence, and the pipeline."""

from igl_tubecorr.correspondence.optimize import (
    ParamShape,
    ShapeState,
    nonrigid_correspondence,
    population_mdl,
    rigid_correspondence,
)
from igl_tubecorr.correspondence.pipeline import CheckpointMismatchError, correspond
from igl_tubecorr.correspondence.result import CorrespondenceResult, invert_param_map
from igl_tubecorr.correspondence.template import cylinder_template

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
]
