"""What users of a shape model ask for: meshes along the modes, scores, spectrum.

All meshes are on the common triangulation (vertex ``k`` is the same
anatomical point on every mesh), in the model frame.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from igl_tubecorr._io import write_text
from igl_tubecorr.errors import OptionError
from igl_tubecorr.mesh import write_mesh

DEFAULT_SDS = (-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0)


def sd_label(s):
    """The file-name label of ``s`` standard deviations: ``-3sd``, ``0sd``, ``+1.5sd``."""
    return f"{s:+g}sd".replace("+0sd", "0sd")


def mode_meshes(model, *, modes=3, sds=DEFAULT_SDS):
    """``{(i, sd): (n_t, 3)}`` shapes ``mean + sd sqrt(eigenvalue_i) phi_i`` (``i`` from 1).

    The one home of the mode meshes: ``model/mode<i>_<sd>sd.ply`` here and the
    VTK export's ``modes/`` (:mod:`igl_tubecorr.export.vtk`) are both built from it.
    """
    k = len(model.variances_)
    modes = min(int(modes), k)
    if modes < 0:
        raise OptionError(f"modes must be >= 0; got {modes}")
    out = {}
    for i in range(modes):
        for s in sds:
            b = np.zeros(i + 1)
            b[i] = float(s) * np.sqrt(model.eigenvalues_[i])
            out[(i + 1, float(s))] = model.reconstruct(b)
    return out


def _csv(rows):
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerows(rows)
    return buf.getvalue()


def scores_csv(model, names=None):
    """CSV text: one row per training shape, its coefficient of each mode in
    standard deviations (``b_i / sqrt(eigenvalue_i)``) and raw."""
    k = len(model.variances_)
    S = np.asarray(model.scores_)
    names = names or [f"shape{i}" for i in range(len(S))]
    sd = np.sqrt(np.maximum(model.eigenvalues_, 1e-300))
    head = ["name"] + [f"mode{i + 1}_sd" for i in range(k)] + [f"mode{i + 1}_b" for i in range(k)]
    rows = [head]
    for n, s in zip(names, S, strict=False):
        rows.append([n] + [f"{v:.8g}" for v in s / sd] + [f"{v:.8g}" for v in s])
    return _csv(rows)


def spectrum_csv(model):
    """CSV text of the eigenvalue spectrum: per mode the coefficient variance
    (eigenvalue), the variance per landmark, its share and the cumulative share."""
    lam = np.asarray(model.variances_)
    tot = lam.sum() if lam.sum() > 0 else 1.0
    cum = np.cumsum(lam) / tot
    rows = [["mode", "eigenvalue", "variance_per_landmark", "fraction", "cumulative"]]
    for i, (e, v, c) in enumerate(zip(model.eigenvalues_, lam, cum, strict=False)):
        rows.append([i + 1, f"{e:.10g}", f"{v:.10g}", f"{v / tot:.6f}", f"{c:.6f}"])
    return _csv(rows)


def export_model(out_dir, *, modes=3, sds=DEFAULT_SDS, model=None, faces=None, names=None):
    """Write the mean mesh, meshes along the first modes, scores and spectrum.

    Into ``OUT/model/``: ``mean.ply``, ``mode<i>_<sd>sd.ply`` (e.g.
    ``mode1_-3sd.ply``), ``scores.csv`` (per-shape coefficients, in sd and
    raw), ``eigenvalues.csv``. All meshes use the common triangulation in the
    model frame.

    Parameters
    ----------
    out_dir : result folder (its ``model.npz`` is read unless ``model`` and
        ``faces`` are given)
    modes : int, default=3
    sds : sequence of float, default=(-3, -2, -1, 0, 1, 2, 3)

    Returns
    -------
    list of Path written
    """
    from igl_tubecorr.model import ShapeModel

    out = Path(out_dir)
    if model is None or faces is None:
        from igl_tubecorr.evaluation.folder import load_model_npz

        d = load_model_npz(out / "model.npz")
        faces = d["faces"]
        model = ShapeModel(faces=faces).fit(d["aligned"])
        if names is None and "names" in d:
            names = [str(n) for n in np.asarray(d["names"]).tolist()]
    dst = out / "model"
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    written = [dst / "mean.ply"]
    write_mesh(written[0], model.mean_, faces)
    for (i, s), X in mode_meshes(model, modes=modes, sds=sds).items():
        written.append(dst / f"mode{i}_{sd_label(s)}.ply")
        write_mesh(written[-1], X, faces)
    write_text(dst / "scores.csv", scores_csv(model, names))
    write_text(dst / "eigenvalues.csv", spectrum_csv(model))
    written += [dst / "scores.csv", dst / "eigenvalues.csv"]
    return written
