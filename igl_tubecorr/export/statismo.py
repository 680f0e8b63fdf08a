"""statismo / Scalismo: the shape model as one HDF5 file (statismo format 0.9).

Writes ``OUT/model.h5`` through :func:`igl_tubecorr.model.statismo.write_statismo`
(layout and sources in that module): the representer is the mean mesh on the
common triangulation, in the model frame (so are the mean and the modes);
``pcaVariance`` the eigenvalues of the sample covariance of the stacked aligned
shape vectors, i.e. ``model.npz``'s per-landmark ``variances`` times
``n_points``; ``modelinfo`` the
build time, the training shapes' scores and names, and the correspondence's
options as builder parameters.

Scalismo: ``StatisticalModelIO.readStatisticalTriangleMeshModel3D(new
File("model.h5"))``; statismo: ``statismo::IO<vtkPolyData>::LoadStatisticalModel``.
"""

from __future__ import annotations

import json

FILE = "model.h5"


#: where this format writes in ``OUT`` (the output folder's places)
PLACES = ("model.h5",)

def _parameters(data, noise_variance):
    info = data.result.info
    params = {
        "method": "MDL correspondence of tubular surfaces (Huysmans et al.) + PCA",
        "height": data.height,
        "template": json.dumps(list(data.result.template)),
        "noise_variance": noise_variance,
    }
    for key, value in sorted((info.get("options") or {}).items()):
        params[f"option.{key}"] = value if isinstance(value, str) else json.dumps(value)
    for key in ("lambda_c", "n_landmarks_final"):
        if key in info:
            params[key] = info[key]
    return params


def write(data, folder, *, noise_variance=0.0):
    """Write ``model.h5`` of :class:`~igl_tubecorr.export._data.ExportData` ``data``
    into the open :class:`igl_tubecorr._io.OutputFolder` ``folder``."""
    path = folder.path(FILE)
    data.model.export(path, faces=data.faces, noise_variance=float(noise_variance),
                      names=data.names, parameters=_parameters(data, noise_variance))
    return [path]
