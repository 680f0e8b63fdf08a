"""Reading a result folder written by ``correspond`` (layout in ARCHITECTURE.md).

Also the other correspondences a folder is compared with: the rigid stage's
and, for phantoms, the ideal one (the phantom's analytic points at the
template parameters, aligned by generalized Procrustes).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from igl_tubecorr.errors import ResultFolderError, TubecorrError
from igl_tubecorr.evaluation._geometry import apply, generalized_procrustes, invert

log = logging.getLogger(__name__)

MODEL_KEYS = ("aligned", "poses", "faces")


def read_mesh_file(path):
    """``(V, F)`` of a mesh file (``igl_tubecorr.mesh.read_mesh`` when available)."""
    try:
        from igl_tubecorr.mesh import read_mesh
    except ImportError:
        read_mesh = None
    if read_mesh is not None:
        return read_mesh(path)
    import trimesh

    m = trimesh.load(str(path), process=False, force="mesh")
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _npz(path):
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise ResultFolderError(f"cannot read {path}: {e}") from e


def load_model_npz(path, *, what="model.npz"):
    """The arrays of a ``model.npz``; checks the keys the evaluation needs."""
    path = Path(path)
    if not path.is_file():
        raise ResultFolderError(
            f"{path} not found; expected the {what} written by 'tubecorr correspond'"
        )
    d = _npz(path)
    missing = [k for k in MODEL_KEYS if k not in d]
    if missing:
        raise ResultFolderError(
            f"{path} lacks {', '.join(missing)}; expected arrays {', '.join(MODEL_KEYS)} "
            f"(re-run 'tubecorr correspond' with this version)"
        )
    X = np.ascontiguousarray(d["aligned"], dtype=np.float64)
    if X.ndim != 3 or X.shape[2] != 3 or len(X) < 3:
        raise ResultFolderError(
            f"{path}: 'aligned' must be (n_s >= 3, n_t, 3); found {X.shape}"
        )
    d["aligned"] = X
    d["poses"] = np.ascontiguousarray(d["poses"], dtype=np.float64)
    if d["poses"].shape != (len(X), 4, 4):
        raise ResultFolderError(
            f"{path}: 'poses' must be ({len(X)}, 4, 4); found {d['poses'].shape}"
        )
    d["faces"] = np.ascontiguousarray(d["faces"], dtype=np.int64)
    return d


def load_result(out_dir):
    """Load a result folder: the model arrays, the input meshes, the run's JSON.

    Returns
    -------
    dict with ``aligned (n_s, n_t, 3)``, ``poses (n_s, 4, 4)`` model -> input,
    ``faces``, ``names`` (list of str), ``template_u`` and ``height`` (if
    stored), ``meshes`` (input meshes, input frame), ``info`` (the parsed
    ``correspondence.json`` or ``{}``), ``dir`` (Path).

    Raises
    ------
    ResultFolderError
        The folder, ``model.npz`` or an input mesh is missing or inconsistent.
    """
    out = Path(out_dir)
    if not out.is_dir():
        raise ResultFolderError(
            f"result folder {out} not found; give the --out folder of 'tubecorr correspond'"
        )
    d = load_model_npz(out / "model.npz")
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
        p = out / "inputs" / f"{n}.ply"
        if not p.is_file():
            raise ResultFolderError(
                f"{p} not found; the evaluation measures distances to the input meshes, "
                f"expected inputs/<name>.ply for every shape"
            )
        try:
            meshes.append(read_mesh_file(p))
        except TubecorrError as e:
            raise ResultFolderError(f"cannot read input mesh {p}: {e}") from e
    info = {}
    js = out / "correspondence.json"
    if js.is_file():
        try:
            info = json.loads(js.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise ResultFolderError(f"cannot parse {js}: {e}") from e
    res = {
        "dir": out,
        "aligned": d["aligned"],
        "poses": d["poses"],
        "faces": d["faces"],
        "names": names,
        "meshes": meshes,
        "info": info,
        "height": float(d["height"]) if "height" in d else 2 * np.pi,
    }
    for key in ("template_u", "landmarks_u", "mean", "modes", "variances"):
        if key in d:
            res[key] = d[key]
    return res


def to_model_frame(meshes, poses):
    """Input meshes mapped into the model frame (``poses`` model frame -> input)."""
    return [(apply(invert(P), np.asarray(V, dtype=np.float64)), F)
            for (V, F), P in zip(meshes, poses, strict=False)]


def find_rigid(out_dir):
    """The rigid stage's correspondence stored in a result folder, if any.

    Looks for ``rigid/model.npz``, ``rigid.npz``, ``checkpoints/rigid*.npz``
    or ``checkpoints/*rigid*/model.npz`` holding ``aligned (n_s, n_t, 3)`` and
    ``poses (n_s, 4, 4)`` (model frame -> input) on the same common
    triangulation, then the pipeline's ``checkpoints/rigid.json``
    (:func:`rigid_from_checkpoint`); returns ``(aligned, poses)`` or ``None``.
    """
    out = Path(out_dir)
    cands = [out / "rigid" / "model.npz", out / "rigid.npz"]
    cp = out / "checkpoints"
    if cp.is_dir():
        cands += sorted(cp.glob("*rigid*.npz")) + sorted(cp.glob("*rigid*/model.npz"))
    for p in cands:
        if not p.is_file():
            continue
        try:
            d = _npz(p)
        except ResultFolderError:
            continue
        if "aligned" in d and "poses" in d:
            log.info("rigid-stage correspondence found in %s", p)
            return (np.asarray(d["aligned"], dtype=np.float64),
                    np.asarray(d["poses"], dtype=np.float64))
    if (cp / "rigid.json").is_file() and (out / "correspondence.json").is_file():
        return rigid_from_checkpoint(out)
    return None


def rigid_from_checkpoint(out_dir):
    """``(aligned, poses)`` of the rigid stage, rebuilt from ``checkpoints/rigid.json``.

    The pipeline checkpoints every stage's per-shape states; the rigid states
    applied to the folder's shapes (``CorrespondenceResult.load``) on the same
    template give the rigid correspondence. Returns ``None`` if that fails.
    """
    out = Path(out_dir)
    try:
        from igl_tubecorr.correspondence import CorrespondenceResult, ShapeState

        d = json.loads((out / "checkpoints" / "rigid.json").read_text(encoding="utf-8"))
        res = CorrespondenceResult.load(out)
        states = [ShapeState.from_dict(s) for s in d["states"]]
        rr = CorrespondenceResult(res.names, res.shapes, states, res.info,
                                  template=res.template)
        aligned, poses = rr.aligned(), rr.poses()
    except (ImportError, OSError, KeyError, TypeError, ValueError) as e:
        log.warning("cannot rebuild the rigid stage from %s: %s", out / "checkpoints", e)
        return None
    log.info("rigid-stage correspondence rebuilt from %s", out / "checkpoints" / "rigid.json")
    return np.asarray(aligned, dtype=np.float64), np.asarray(poses, dtype=np.float64)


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
        try:
            from igl_tubecorr.phantoms import PhantomPopulation
        except ImportError as e:
            raise TubecorrError(
                "igl_tubecorr.phantoms is not available to load the ideal correspondence"
            ) from e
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
