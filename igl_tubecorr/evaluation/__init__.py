"""Model quality (paper §7.2, eqs. 37–40), pictures, exports and the HTML report.

- :func:`evaluate_correspondence`: compactness, reconstruction, generalization
  and specificity against the number of modes, with standard errors, from
  corresponded shapes and the original input meshes.
- :func:`evaluate_folder` / :func:`write_report`: the same for a result
  folder, with the ideal (phantoms) and rigid correspondences side by side;
  writes ``metrics.json``, PNGs and one offline ``report.html``.
- :func:`fit_mesh_to_model`: rigid pose and mode coefficients of a new mesh.
- :func:`export_model`: the mean and meshes along the modes (PLY), scores and
  eigenvalues (CSV).
"""

from igl_tubecorr.evaluation.export import export_model, mode_meshes, scores_csv, spectrum_csv
from igl_tubecorr.evaluation.fitting import fit_mesh_to_model
from igl_tubecorr.evaluation.folder import (
    ideal_correspondence,
    ideal_points,
    load_result,
    to_model_frame,
)
from igl_tubecorr.evaluation.measures import (
    MEASURES,
    compactness,
    evaluate_correspondence,
    generalization,
    mode_counts,
    reconstruction,
    specificity,
)
from igl_tubecorr.evaluation.plots import (
    covariance_norm,
    plot_measures,
    plot_modes,
    plot_spectrum,
    point_sd,
)
from igl_tubecorr.evaluation.report import evaluate_folder, mdl_per_stage, write_report

__all__ = [
    "MEASURES",
    "compactness",
    "covariance_norm",
    "evaluate_correspondence",
    "evaluate_folder",
    "export_model",
    "fit_mesh_to_model",
    "generalization",
    "ideal_correspondence",
    "ideal_points",
    "load_result",
    "mdl_per_stage",
    "mode_counts",
    "mode_meshes",
    "plot_measures",
    "plot_modes",
    "plot_spectrum",
    "point_sd",
    "reconstruction",
    "scores_csv",
    "specificity",
    "spectrum_csv",
    "to_model_frame",
    "write_report",
]
