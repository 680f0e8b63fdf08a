"""What the statistics read: the corresponded population and the users' CSV files.

The population comes from a result folder (through
:class:`igl_tubecorr.correspondence.result.ResultFolder`), a
:class:`~igl_tubecorr.correspondence.result.CorrespondenceResult`, or arrays.
Its shapes are ``model.npz``'s ``aligned`` ``(n_s, n_t, 3)``: the
corresponded shapes in the model frame, where the correspondence removed each
shape's pose by a rigid motion (rotation and translation, no scaling) chosen
with the description length, on the whole population and without the groups.
So size is kept: a group that is larger everywhere differs everywhere.

Group and covariate files are CSV with a header: ``name,group`` and
``name,<covariate>[,<covariate>...]``. Each problem with a file is one
:class:`~igl_tubecorr.errors.OptionError` line naming the file, what was
found and what is expected.
"""

from __future__ import annotations

import csv
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from igl_tubecorr.correspondence.result import CorrespondenceResult, ResultFolder
from igl_tubecorr.errors import OptionError, StatisticsWarning
from igl_tubecorr.evaluation.report import units_of

__all__ = ["Population", "population", "load_groups_csv", "load_covariates_csv",
           "match_names", "MIN_PER_GROUP"]

#: the fewest shapes a group may have
MIN_PER_GROUP = 3


@dataclass(frozen=True)
class Population:
    """Corresponded shapes in the model frame and what is known about their alignment.

    ``aligned (n_s, n_t, 3)``, ``faces (n_f, 3)``, ``names`` (n_s), ``units``;
    ``pose`` says how the pose was removed, ``size_kept`` whether size was
    (``scale`` the mean scale factor of the poses, 1 for rigid poses);
    ``folder`` the result folder (or None).
    """

    aligned: np.ndarray
    faces: np.ndarray
    names: list
    units: str = "mesh units"
    pose: str = "rigid (rotation and translation) from the correspondence"
    size_kept: bool = True
    scale: float = 1.0
    folder: Path | None = None
    info: dict = field(default_factory=dict)

    def subset(self, index):
        index = np.asarray(index, dtype=np.int64)
        return Population(self.aligned[index], self.faces, [self.names[i] for i in index],
                          self.units, self.pose, self.size_kept, self.scale, self.folder,
                          self.info)


def _pose_summary(poses):
    """How the poses of a folder removed pose: ``(text, size_kept, scale)``."""
    if poses is None or len(poses) == 0:
        return "unknown (no poses stored)", True, 1.0
    s = np.linalg.svd(np.asarray(poses, dtype=np.float64)[:, :3, :3], compute_uv=False)
    scale = float(s.mean())
    if np.allclose(s, 1.0, atol=1e-6):
        return ("rigid (rotation and translation, chosen with the description length on "
                "the whole population); size is kept", True, 1.0)
    return (f"similarity (rotation, translation and scale; mean scale {scale:.4g}); size "
            f"is removed", False, scale)


def population(source, *, faces=None, names=None, units=None):
    """The :class:`Population` of a result folder, a ``CorrespondenceResult`` or arrays.

    ``source`` a folder path, a ``CorrespondenceResult``, a ``Population``, or
    an ``(n_s, n_t, 3)`` array of corresponded shapes already in one frame
    (then ``faces`` and, optionally, ``names`` are needed).
    """
    if isinstance(source, Population):
        return source
    if isinstance(source, (str, Path)):
        folder = ResultFolder(source).check_exists()
        d = folder.model()
        info = folder.info(required=False)
        n = len(d["aligned"])
        if "names" in d:
            nm = [str(x) for x in d["names"].tolist()]
        else:
            nm = [str(x) for x in info.get("names", [])] or [f"shape_{i:03d}" for i in range(n)]
        text, kept, scale = _pose_summary(d["poses"])
        return Population(d["aligned"], d["faces"], nm, units or units_of(info), text, kept,
                          scale, folder.path, info)
    if isinstance(source, CorrespondenceResult):
        text, kept, scale = _pose_summary(source.poses())
        return Population(source.aligned(), np.asarray(source.template_faces, dtype=np.int64),
                          list(source.names), units or "mesh units", text, kept, scale)
    X = np.ascontiguousarray(source, dtype=np.float64)
    if X.ndim != 3 or X.shape[2] != 3:
        raise OptionError(f"shapes must be an (n_s, n_t, 3) array; found {X.shape}")
    if faces is None:
        raise OptionError("shapes given as an array need faces= (the common triangulation)")
    F = np.ascontiguousarray(faces, dtype=np.int64)
    if F.ndim != 2 or F.shape[1] != 3 or F.min() < 0 or F.max() >= X.shape[1]:
        raise OptionError(f"faces must be an (n_f, 3) triangulation of the {X.shape[1]} points")
    nm = [f"shape_{i:03d}" for i in range(len(X))] if names is None else [str(x) for x in names]
    if len(nm) != len(X):
        raise OptionError(f"got {len(nm)} names for {len(X)} shapes")
    return Population(X, F, nm, units or "mesh units",
                      "given as arrays (the caller removed the pose)", True, 1.0)


def _rows(path, what):
    path = Path(path)
    if not path.is_file():
        state = "is a folder" if path.is_dir() else "not found"
        raise OptionError(f"{what} {path}: {state}; give a CSV file")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise OptionError(f"{what} {path}: cannot be read as UTF-8 text ({e})") from e
    rows = [[c.strip() for c in r] for r in csv.reader(text.splitlines()) if any(
        c.strip() for c in r)]
    if not rows:
        raise OptionError(f"{what} {path} is empty; expected a header line and one line per "
                          f"shape")
    return path, rows


def _names(path, rows, header, what):
    seen = {}
    for k, r in enumerate(rows, start=2):
        if len(r) != len(header):
            raise OptionError(f"{what} {path}, line {k}: {len(r)} values for the "
                              f"{len(header)} columns {','.join(header)}")
        if not r[0]:
            raise OptionError(f"{what} {path}, line {k}: empty name")
        if r[0] in seen:
            raise OptionError(f"{what} {path}: name {r[0]!r} appears twice (lines "
                              f"{seen[r[0]]} and {k}); give each shape once")
        seen[r[0]] = k


def load_groups_csv(path):
    """``{name: group}`` from a CSV with the header ``name,group`` (two or more groups).

    Raises :class:`OptionError` (one line) on a missing or other header, a line
    of the wrong length, an empty name or group, a name given twice, or a
    single group.
    """
    what = "group file"
    path, rows = _rows(path, what)
    header = [c.lower() for c in rows[0]]
    if header != ["name", "group"]:
        found = ",".join(rows[0])
        hint = (" (no header line?)" if "name" not in header else "")
        raise OptionError(f"{what} {path}: the first line is {found!r}{hint}; expected the "
                          f"header 'name,group' and then one line per shape")
    body = rows[1:]
    _names(path, body, header, what)
    for k, r in enumerate(body, start=2):
        if not r[1]:
            raise OptionError(f"{what} {path}, line {k}: shape {r[0]!r} has an empty group")
    groups = {r[0]: r[1] for r in body}
    labels = sorted(set(groups.values()))
    if len(labels) < 2:
        raise OptionError(f"{what} {path} has {len(labels)} group"
                          f"{'' if len(labels) == 1 else 's'}"
                          f"{' (' + labels[0] + ')' if labels else ''}; a group test needs at "
                          f"least two")
    return groups


def load_covariates_csv(path):
    """``{covariate: {name: value}}`` from a CSV with the header ``name,<covariate>,...``.

    Every value must be a finite number, and a covariate must not be constant.
    """
    what = "covariate file"
    path, rows = _rows(path, what)
    header = rows[0]
    if len(header) < 2 or header[0].lower() != "name":
        raise OptionError(f"{what} {path}: the first line is {','.join(header)!r}; expected "
                          f"the header 'name,<covariate>[,<covariate>...]' (e.g. 'name,age')")
    cols = header[1:]
    if any(not c for c in cols) or len(set(cols)) != len(cols):
        raise OptionError(f"{what} {path}: covariate columns must have distinct, non-empty "
                          f"names; found {','.join(cols)!r}")
    body = rows[1:]
    _names(path, body, header, what)
    out = {c: {} for c in cols}
    for k, r in enumerate(body, start=2):
        for c, v in zip(cols, r[1:], strict=True):
            try:
                x = float(v)
            except ValueError:
                x = math.nan
            if not math.isfinite(x):
                raise OptionError(f"{what} {path}, line {k}: {c} of {r[0]!r} is {v!r}; "
                                  f"expected a finite number")
            out[c][r[0]] = x
    for c, vals in out.items():
        if len(set(vals.values())) < 2:
            raise OptionError(f"{what} {path}: covariate {c!r} is constant (or given for "
                              f"fewer than 2 shapes); nothing to test")
    return out


def match_names(names, given, *, what):
    """Indices of the run's ``names`` that ``given`` (a mapping) covers, in run order.

    A shape of the run that ``given`` lacks, and a name of ``given`` that is
    not a shape of the run, are one :class:`StatisticsWarning` line each; the
    test goes on without them.
    """
    names = list(names)
    run = set(names)
    for n in names:
        if n not in given:
            warnings.warn(f"shape {n!r} of the run is not in the {what}; it is left out",
                          StatisticsWarning, stacklevel=3)
    for n in given:
        if n not in run:
            warnings.warn(f"{what} names {n!r}, which is not a shape of the run; ignored",
                          StatisticsWarning, stacklevel=3)
    return np.array([i for i, n in enumerate(names) if n in given], dtype=np.int64)
