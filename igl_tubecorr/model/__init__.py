"""Statistical shape model: PCA from the Gram matrix, Thodberg's MDL and its gradient.

Population data are ``(n_shapes, n_points, 3)`` arrays of corresponding
landmarks. Mode variances are *per landmark* (eigenvalues of the shape
covariance divided by ``n_points``), so that ``lambda_c`` is in squared input
units (mm^2 for CT meshes) and the description length does not jump when the
landmark count grows fourfold between resolution levels.
"""

from igl_tubecorr.model.mdl import (
    DEFAULT_LAMBDA_C_REL,
    default_lambda_c,
    description_length,
    mdl_gradient,
    population_size,
)
from igl_tubecorr.model.pca import ShapeModel, modes_for_fraction, pca

__all__ = [
    "pca",
    "modes_for_fraction",
    "ShapeModel",
    "description_length",
    "mdl_gradient",
    "default_lambda_c",
    "population_size",
    "DEFAULT_LAMBDA_C_REL",
]
