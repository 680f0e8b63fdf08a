"""Reading a result folder written by ``correspond`` (layout in ARCHITECTURE.md).

The folder is read through :class:`igl_tubecorr.correspondence.result.ResultFolder`,
the one module that knows its layout and format version. Also the other
correspondences a folder is compared with: the rigid stage's (``rigid.npz``)
and, for phantoms, the ideal one (the phantom's analytic points at the
template parameters, aligned by generalized Procrustes).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from igl_tubecorr.correspondence.result import (
    MODEL_KEYS,
    ResultFolder,
    check_model_arrays,
    read_npz,
)
from igl_tubecorr.errors import ResultFolderError, TubecorrError
from igl_tubecorr.evaluation._geometry import apply, generalized_procrustes, to_model_frame
from igl_tubecorr.mesh import read_mesh

log = logging.getLogger(__name__)

__all__ = ["MODEL_KEYS", "load_model_npz", "load_result", "measure_meshes", "to_model_frame",
           "find_rigid", "as_extra_model", "ideal_points", "ideal_correspondence"]


def load_model_npz(path, *, what="model.npz"):
    """The arrays of a ``model.npz``; checks the keys the evaluation needs."""
    path = Path(path)
    return check_model_arrays(read_npz(path, what=what), path)


def load_result(out_dir):
    """Load a result folder: the model arrays, the input meshes, the run's JSON.

    Returns
    -------
    dict with ``aligned (n_s, n_t, 3)``, ``poses (n_s, 4, 4)`` model -> input,
    ``faces``, ``names`` (list of str), ``template_u`` and ``height`` (if
    stored), ``meshes`` (input meshes, input frame), ``measure_meshes`` (the
    meshes the distance measures are taken to, :func:`measure_meshes`),
    ``info`` (the parsed ``correspondence.json`` or ``{}``), ``dir`` (Path).

    Raises
    ------
    ResultFolderError
        The folder, ``model.npz`` or an input mesh is missing or inconsistent.
    """
    folder = ResultFolder(out_dir).check_exists()
    out = folder.path
    d = folder.model()
    ns = len(d["aligned"])
    if "names" in d:
        names = [str(n) for n in np.asarray(d["names"]).tolist()]
    else:
        names = sorted(p.stem for p in (out / "inputs").glob("*.ply"))
    if len(names) != ns:
        raise ResultFolderError(
            f"{out}: model.npz has {ns} shapes but {len(names)} names; the folder is incomplete"
        )
    meshes = []
    for n in names:
        try:
            meshes.append(folder.input_mesh(n))
        except ResultFolderError:
            raise
        except TubecorrError as e:
            raise ResultFolderError(f"cannot read input mesh {folder.input_path(n)}: {e}") from e
    info = folder.info(required=False)
    res = {
        "dir": out,
        "aligned": d["aligned"],
        "poses": d["poses"],
        "faces": d["faces"],
        "names": names,
        "meshes": meshes,
        "measure_meshes": measure_meshes(names, meshes, info),
        "info": info,
        "height": float(d["height"]) if "height" in d else 2 * np.pi,
    }
    for key in ("template_u", "landmarks_u", "mean", "modes", "variances"):
        if key in d:
            res[key] = d[key]
    return res


def measure_meshes(names, meshes, info):
    """The meshes the distance measures are taken to, input frame, one per shape.

    A large input is simplified once by the pipeline, and the result folder
    stores the simplified mesh; ``correspondence.json["simplified"]`` records
    ``{name: {"source": absolute path, "faces_in", "faces_out", "hausdorff"}}``.
    Reconstruction, generalization and specificity measure distances to the
    input, so a listed shape's full source mesh is read (once) and used in
    its place. A source that is missing or unreadable leaves the stored mesh,
    with a warning naming both.
    """
    out = list(meshes)
    simplified = info.get("simplified") if isinstance(info, dict) else None
    if not isinstance(simplified, dict):
        return out
    for i, name in enumerate(names):
        rec = simplified.get(name)
        if not isinstance(rec, dict) or not rec.get("source"):
            continue
        src = Path(str(rec["source"]))
        stored = f"the simplified mesh in the result folder ({len(meshes[i][1])} faces)"
        if not src.is_file():
            log.warning("%s: its full input %s (recorded in correspondence.json) is missing; "
                        "its distances are measured to %s", name, src, stored)
            continue
        try:
            out[i] = read_mesh(src)
        except TubecorrError as e:
            log.warning("%s: cannot read its full input %s (%s); its distances are measured "
                        "to %s", name, src, e, stored)
            continue
        log.info("%s: distances measured to its full input %s (%d faces)", name, src,
                 len(out[i][1]))
    return out


def find_rigid(out_dir):
    """The rigid stage's correspondence of a result folder: ``(aligned, poses)`` or None.

    Read from the folder's ``rigid.npz``
    (:meth:`~igl_tubecorr.correspondence.result.ResultFolder.rigid`), which
    ``correspond`` writes from format version 2 on; ``aligned (n_s, n_t, 3)``
    and ``poses (n_s, 4, 4)`` (model frame -> input) on the folder's template.
    """
    d = ResultFolder(out_dir).rigid()
    if d is None:
        log.info("%s has no rigid.npz (a folder of format version 1, or assembled by hand): "
                 "no rigid-stage model to compare", out_dir)
        return None
    return d["aligned"], d["poses"]


def as_extra_model(spec, n_shapes, n_points):
    """``(aligned, poses)`` from a tuple, a dict or a path to an npz."""
    if isinstance(spec, (str, Path)):
        d = load_model_npz(spec, what="rigid-stage model")
        spec = (d["aligned"], d["poses"])
    elif isinstance(spec, dict):
        spec = (spec["aligned"], spec["poses"])
    aligned, poses = spec
    aligned = np.ascontiguousarray(aligned, dtype=np.float64)
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    if aligned.shape != (n_shapes, n_points, 3) or poses.shape != (n_shapes, 4, 4):
        raise ResultFolderError(
            f"an extra correspondence must be aligned ({n_shapes}, {n_points}, 3) and poses "
            f"({n_shapes}, 4, 4) on the same template; found {aligned.shape} and {poses.shape}"
        )
    return aligned, poses


def _phantom_points(pop, i, U, height):
    if hasattr(pop, "ideal_points"):
        return np.asarray(pop.ideal_points(i, U, height=height), dtype=np.float64)
    if hasattr(pop, "ideal_landmarks"):
        return np.asarray(pop.ideal_landmarks(U, height=height)[i], dtype=np.float64)
    raise TubecorrError(
        f"{type(pop).__name__} has neither ideal_points(i, U, height=) nor "
        f"ideal_landmarks(U, height=); pass a phantom population"
    )


def ideal_points(ideal, U, height, names=None):
    """The ideal correspondence's points at the template parameters, input frame.

    ``ideal`` is a phantom population (``igl_tubecorr.phantoms``), a folder
    written by ``PhantomPopulation.save``, or an ``(n_s, n_t, 3)`` array
    already in the input frame. When both the population and ``names`` carry
    names, shapes are matched by name; otherwise by order.
    """
    if isinstance(ideal, (str, Path)):
        from igl_tubecorr.phantoms import PhantomPopulation

        ideal = PhantomPopulation.load(ideal)
    if isinstance(ideal, np.ndarray) or isinstance(ideal, (list, tuple)):
        return np.ascontiguousarray(ideal, dtype=np.float64)
    n = len(ideal.meshes)
    order = list(range(n))
    pnames = getattr(ideal, "names", None)
    if names is not None and pnames is not None:
        pnames = [str(p) for p in pnames]
        if set(names) <= set(pnames):
            order = [pnames.index(nm) for nm in names]
    return np.stack([_phantom_points(ideal, i, U, height) for i in order])


def ideal_correspondence(points, meshes, *, reference=None):
    """Align the ideal points by generalized Procrustes; map the meshes along.

    Parameters
    ----------
    points : (n_s, n_t, 3) ideal points in the input frame
    meshes : list of (V, F) input meshes, input frame
    reference : (n_t, 3), optional
        Mean of another correspondence (the result's), to share its frame.

    Returns
    -------
    aligned : (n_s, n_t, 3)
    meshes : list of (V, F) in the aligned frame
    """
    aligned, T = generalized_procrustes(points, reference=reference)
    return aligned, [(apply(T[i], np.asarray(V, dtype=np.float64)), F)
                     for i, (V, F) in enumerate(meshes)]
