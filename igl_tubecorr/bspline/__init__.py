"""Cylindrical cubic B-splines (paper §3.2 and §6): surfaces, the reparametrization ``rho``,
its Dirichlet regularizer, exact two-scale refinement and landmark parameter sets.

Grid convention (see ``ARCHITECTURE.md``): ``CylinderGrid(m0, m1, height)`` has
``m0`` periodic knots around (spacing ``2pi/m0``) and ``m1`` knots along
including both ends (spacing ``h/(m1-1)``), control rows ``j = -1..m1``, so
``m0 * (m1 + 2)`` control points indexed ``i * (m1 + 2) + (j + 1)``.
"""

from igl_tubecorr.bspline.basis import (
    KERNEL_BLOCK,
    BSplineInputError,
    CylinderGrid,
    axis_basis,
    basis_matrix,
    basis_weights,
    basis_weights_multi,
    bspline_kernel,
    cell_weights,
    gram_matrices_1d,
    membrane_matrix,
    refinement_matrix,
    tensor_evaluate,
    wrap_angle,
)
from igl_tubecorr.bspline.landmarks import landmark_count, uniform_parameters
from igl_tubecorr.bspline.plot import plot_reparametrization
from igl_tubecorr.bspline.reparam import Reparametrization, dirichlet_matrix, expansion_matrix
from igl_tubecorr.bspline.surface import BSplineSurface, fit_mesh, fit_surface

__all__ = [
    "KERNEL_BLOCK",
    "BSplineInputError",
    "BSplineSurface",
    "CylinderGrid",
    "Reparametrization",
    "axis_basis",
    "basis_matrix",
    "basis_weights",
    "basis_weights_multi",
    "bspline_kernel",
    "cell_weights",
    "dirichlet_matrix",
    "expansion_matrix",
    "fit_mesh",
    "fit_surface",
    "gram_matrices_1d",
    "landmark_count",
    "membrane_matrix",
    "plot_reparametrization",
    "refinement_matrix",
    "tensor_evaluate",
    "uniform_parameters",
    "wrap_angle",
]
