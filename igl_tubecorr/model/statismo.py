"""statismo / Scalismo HDF5 files of a point distribution model (array level).

The layout is statismo's file format **version 0.9** (the one statismo 0.9+
``statismo::IO::SaveStatisticalModel`` and Scalismo's
``StatismoIO.writeStatismoPDM`` write, and both read), for a triangle mesh
(``representer`` datasetType ``POLYGON_MESH``)::

    /version/majorVersion        int32 scalar, 0
    /version/minorVersion        int32 scalar, 9
    /representer                 group; string attributes name="itkStandardMeshRepresenter",
                                 version="0.1", datasetType="POLYGON_MESH"
    /representer/points          float32 (3, n_p): the reference mesh (here the mean), column k
                                 the point k
    /representer/cells           int32 (3, n_f): the triangles, column j the face j
    /model/mean                  float32 (3 n_p,): x0 y0 z0 x1 y1 z1 ...
    /model/pcaBasis              float32 (3 n_p, k): orthonormal columns (version 0.9; 0.8
                                 stored them scaled by the standard deviations)
    /model/pcaVariance           float32 (k,): eigenvalues of the sample covariance (1/(n-1))
                                 of the stacked shape vectors, descending
    /model/noiseVariance         float32 scalar: the PPCA noise variance sigma^2
    /modelinfo/build-time        string
    /modelinfo/scores            float32 (k, n_s): the training shapes' latent coefficients,
                                 statismo's convention x_i = mean + pcaBasis diag(sqrt(
                                 pcaVariance)) scores[:, i]
    /modelinfo/modelBuilder-0/   builderName, buildTime (strings), parameters/ and dataInfo/
                                 (groups of string datasets)

Sources followed: statismo ``modules/core/include/statismo/core/IO.h``
(``SaveStatisticalModel``, ``LoadStatisticalModel``), ``ModelInfo.cxx``
(``modelinfo``, ``modelBuilder-<i>``) and Scalismo
``scalismo/io/statisticalmodel/StatismoIO.scala`` (``writeStatismoPDM``,
``readStatismoPDM``: the representer ``points`` and ``cells`` are stored
``(3, n)``, floats as float32, cells as int32). Strings are fixed-length
ASCII, as statismo's ``HDF5Utils`` writes them.

h5py is imported when a file is read or written.
"""

from __future__ import annotations

import datetime
import logging

import numpy as np

from igl_tubecorr import _io
from igl_tubecorr.errors import TubecorrError

log = logging.getLogger(__name__)

#: the statismo file-format version written (major, minor)
STATISMO_VERSION = (0, 9)

#: the representer name Scalismo writes for a triangle mesh model
REPRESENTER_NAME = "itkStandardMeshRepresenter"


def _h5py():
    try:
        import h5py  # 0.15 s to import (-X importtime): only for HDF5 files
    except ImportError as e:  # pragma: no cover - h5py is a dependency
        raise TubecorrError(
            "writing or reading a statismo file needs h5py; install it with "
            "'pip install h5py'") from e
    return h5py


def _string(group, name, text):
    group.create_dataset(name, data=np.bytes_(str(text).encode("ascii", "replace")))


def _attr(obj, name, text):
    obj.attrs[name] = np.bytes_(str(text).encode("ascii", "replace"))


def _decode(value):
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, bytes | np.bytes_):
        return value.decode("ascii", "replace").rstrip("\x00")
    return str(value)


def write_statismo(path, mean, basis, variance, faces, *, noise_variance=0.0, scores=None,
                   parameters=None, data_info=None, builder_name="igl_tubecorr",
                   build_time=None):
    """Write a shape model as a statismo (version 0.9) HDF5 file, atomically.

    Parameters
    ----------
    path : str or Path
        Usually ``*.h5``.
    mean : (n_p, 3) array_like
        The mean shape; also the representer's reference mesh.
    basis : (3 n_p, k) array_like
        Orthonormal columns (checked to 1e-6), rows ordered ``x0 y0 z0 x1 ...``.
    variance : (k,) array_like
        Eigenvalues of the sample covariance (``1/(n_s - 1)``) of the stacked
        shape vectors; non-negative.
    faces : (n_f, 3) array_like of int
        The triangles of the mean mesh.
    noise_variance : float, default=0.0
        statismo's PPCA noise variance.
    scores : (k, n_s) array_like, optional
        Latent coefficients of the training shapes in statismo's convention
        (``x_i = mean + basis @ (sqrt(variance) * scores[:, i])``).
    parameters : dict of str -> object, optional
        Written as strings under ``modelinfo/modelBuilder-0/parameters``.
    data_info : dict of str -> object, optional
        Written as strings under ``modelinfo/modelBuilder-0/dataInfo`` (e.g.
        the training shapes' names).
    builder_name : str, default="igl_tubecorr"
    build_time : str, optional
        Default: now, UTC, ISO 8601.

    Raises
    ------
    TubecorrError
        Arrays of inconsistent shapes, a basis that is not orthonormal, negative
        variances, faces out of range.
    """
    h5py = _h5py()
    mean = np.ascontiguousarray(mean, dtype=np.float64)
    if mean.ndim != 2 or mean.shape[1] != 3:
        raise TubecorrError(f"the mean must be an (n_points, 3) array; found shape {mean.shape}")
    n = mean.shape[0]
    basis = np.ascontiguousarray(basis, dtype=np.float64)
    if basis.ndim != 2 or basis.shape[0] != 3 * n:
        raise TubecorrError(
            f"the PCA basis must be a (3 n_points, k) = ({3 * n}, k) array; found shape "
            f"{basis.shape}")
    k = basis.shape[1]
    variance = np.ascontiguousarray(variance, dtype=np.float64).reshape(-1)
    if len(variance) != k:
        raise TubecorrError(f"{len(variance)} variances for {k} basis vectors")
    if np.any(variance < 0) or not np.all(np.isfinite(variance)):
        raise TubecorrError("the PCA variances must be finite and non-negative")
    gram = basis.T @ basis
    err = float(np.abs(gram - np.eye(k)).max()) if k else 0.0
    if err > 1e-6:
        raise TubecorrError(
            f"the PCA basis columns are not orthonormal (|B^T B - I| = {err:.3g}); statismo "
            "0.9 stores orthonormal columns")
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise TubecorrError(f"faces must be an (n_faces, 3) array; found shape {faces.shape}")
    if len(faces) and (faces.min() < 0 or faces.max() >= n):
        raise TubecorrError(f"face indices must be in [0, {n}); found {faces.min()}..{faces.max()}")
    if scores is not None:
        scores = np.ascontiguousarray(scores, dtype=np.float64)
        if scores.ndim != 2 or scores.shape[0] != k:
            raise TubecorrError(f"scores must be a ({k}, n_shapes) array; found {scores.shape}")
    when = build_time or datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")

    with _io.atomic_path(path, suffix=".h5") as tmp, h5py.File(tmp, "w") as f:
        ver = f.create_group("version")
        ver.create_dataset("majorVersion", data=np.int32(STATISMO_VERSION[0]))
        ver.create_dataset("minorVersion", data=np.int32(STATISMO_VERSION[1]))
        rep = f.create_group("representer")
        _attr(rep, "name", REPRESENTER_NAME)
        _attr(rep, "version", "0.1")
        _attr(rep, "datasetType", "POLYGON_MESH")
        rep.create_dataset("points", data=np.ascontiguousarray(mean.T, dtype=np.float32))
        rep.create_dataset("cells", data=np.ascontiguousarray(faces.T, dtype=np.int32))
        mod = f.create_group("model")
        mod.create_dataset("mean", data=mean.reshape(-1).astype(np.float32))
        mod.create_dataset("pcaBasis", data=basis.astype(np.float32))
        mod.create_dataset("pcaVariance", data=variance.astype(np.float32))
        mod.create_dataset("noiseVariance", data=np.float32(noise_variance))
        info = f.create_group("modelinfo")
        _string(info, "build-time", when)
        info.create_dataset(
            "scores", data=(scores if scores is not None and scores.size
                            else np.zeros((1, 1))).astype(np.float32))
        b = info.create_group("modelBuilder-0")
        _string(b, "builderName", builder_name)
        _string(b, "buildTime", when)
        params = b.create_group("parameters")
        for key, value in (parameters or {}).items():
            _string(params, str(key), value)
        data = b.create_group("dataInfo")
        for key, value in (data_info or {}).items():
            _string(data, str(key), value)
    log.info("wrote the statismo model %s (%d points, %d modes)", path, n, k)
    return path


def read_statismo(path):
    """Read a statismo (0.9) file written by :func:`write_statismo` (or statismo /
    Scalismo) into numpy arrays.

    Returns
    -------
    dict with ``mean (n_p, 3)``, ``basis (3 n_p, k)``, ``variance (k,)``,
    ``noise_variance`` (float), ``points (n_p, 3)`` and ``faces (n_f, 3)`` of the
    representer, ``scores (k, n_s)`` or None, ``version (major, minor)``,
    ``representer`` (its attributes), ``parameters`` and ``data_info`` (dicts of
    strings), ``build_time``; float64 / int64.
    """
    h5py = _h5py()
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise TubecorrError(f"cannot read {path} as an HDF5 file: {e}") from e
    with f:
        try:
            version = (int(f["version/majorVersion"][()]), int(f["version/minorVersion"][()]))
            rep = f["representer"]
            out = {
                "version": version,
                "representer": {k: _decode(v) for k, v in rep.attrs.items()},
                "points": np.asarray(rep["points"], dtype=np.float64).T.copy(),
                "faces": (np.asarray(rep["cells"], dtype=np.int64).T.copy()
                          if "cells" in rep else np.zeros((0, 3), dtype=np.int64)),
                "mean": np.asarray(f["model/mean"], dtype=np.float64).reshape(-1, 3),
                "basis": np.asarray(f["model/pcaBasis"], dtype=np.float64),
                "variance": np.asarray(f["model/pcaVariance"], dtype=np.float64).reshape(-1),
                "noise_variance": float(np.asarray(f["model/noiseVariance"]).reshape(-1)[0]),
            }
        except KeyError as e:
            raise TubecorrError(f"{path} is not a statismo model file: {e}") from e
        info = f.get("modelinfo")
        out["scores"] = None
        out["parameters"], out["data_info"], out["build_time"] = {}, {}, None
        if info is not None:
            if "scores" in info:
                s = np.asarray(info["scores"], dtype=np.float64)
                out["scores"] = None if s.shape == (1, 1) and s[0, 0] == 0 else s
            if "build-time" in info:
                out["build_time"] = _decode(info["build-time"][()])
            b = info.get("modelBuilder-0")
            if b is not None:
                for key, name in (("parameters", "parameters"), ("data_info", "dataInfo")):
                    if name in b:
                        out[key] = {k: _decode(v[()]) for k, v in b[name].items()}
    return out


def statismo_arrays(mean, modes, eigenvalues, scores):
    """The statismo arrays of a PCA model: ``(mean, basis, variance, scores)``.

    Modes that :func:`~igl_tubecorr.model.pca` left as zero vectors (the
    zero-variance directions of a degenerate population, ``tol.zero_mode``) or
    with a zero eigenvalue are dropped, since statismo's basis is orthonormal.
    ``basis`` is ``(3 n_p, k)``, ``scores`` the latent coefficients
    ``b / sqrt(eigenvalue)`` as ``(k, n_s)``.
    """
    mean = np.asarray(mean, dtype=np.float64)
    modes = np.asarray(modes, dtype=np.float64)
    modes = modes.reshape(len(modes), -1)
    lam = np.asarray(eigenvalues, dtype=np.float64).reshape(-1)
    keep = (np.linalg.norm(modes, axis=1) > 0.5) & (lam > 0)
    basis = modes[keep].T
    lam = lam[keep]
    S = np.asarray(scores, dtype=np.float64)[:, keep] / np.sqrt(lam)[None, :]
    return mean, np.ascontiguousarray(basis), lam, np.ascontiguousarray(S.T)
