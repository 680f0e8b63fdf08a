"""The user's choice of the start ends: a start direction or one start point per shape.

:func:`parse_start_direction` reads ``--start-direction`` (``"X,Y,Z"`` or a
3-sequence), :func:`read_start_points` the ``--start-points`` CSV file
(``name,x,y,z`` rows) and :func:`start_points_for` matches the points to the
shapes' names. :class:`~igl_tubecorr.correspondence.options.EndOptions`
checks them once; :func:`~igl_tubecorr.correspondence.ends.choose_ends` uses
them.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from igl_tubecorr.errors import OptionError

__all__ = ["parse_start_direction", "read_start_points", "start_points_for"]


def parse_start_direction(value):
    """``"X,Y,Z"`` or a 3-sequence -> unit vector ``(3,)``; clear error otherwise."""
    if isinstance(value, str):
        parts = [p for p in value.replace(" ", "").split(",") if p != ""]
        try:
            d = np.array([float(p) for p in parts], dtype=np.float64)
        except ValueError:
            d = np.array([])
        if d.shape != (3,):
            raise OptionError(
                f"start direction must be three numbers X,Y,Z (e.g. 0,0,1); got {value!r}")
    else:
        try:
            d = np.asarray(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as e:
            raise OptionError(f"start_direction must be 3 numbers; got {value!r}") from e
        if d.shape != (3,):
            raise OptionError(f"start_direction must be 3 numbers (x, y, z); got {value!r}")
    n = float(np.linalg.norm(d))
    if not np.all(np.isfinite(d)) or n == 0:
        raise OptionError(
            f"start direction must be a finite, nonzero vector (e.g. 0,0,1); got {value!r}")
    return d / n


def read_start_points(path):
    """Read ``name,x,y,z`` rows (a header row ``name,x,y,z`` is allowed) -> ``{name: (3,)}``."""
    p = Path(path)
    if not p.is_file():
        raise OptionError(f"start points file {p} not found; give a CSV file of name,x,y,z rows")
    out = {}
    with open(p, newline="", encoding="utf-8") as fh:
        for k, row in enumerate(csv.reader(fh), start=1):
            cells = [c.strip() for c in row]
            if not cells or all(c == "" for c in cells) or cells[0].startswith("#"):
                continue
            if k == 1 and [c.lower() for c in cells] == ["name", "x", "y", "z"]:
                continue
            if len(cells) != 4:
                raise OptionError(
                    f"{p}, line {k}: expected 4 fields name,x,y,z; found {len(cells)} "
                    f"({','.join(cells)!r})")
            try:
                xyz = np.array([float(c) for c in cells[1:]], dtype=np.float64)
            except ValueError:
                xyz = np.array([np.nan])
            if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
                raise OptionError(
                    f"{p}, line {k}: x,y,z must be finite numbers; found {','.join(cells[1:])!r}")
            if cells[0] in out:
                raise OptionError(f"{p}, line {k}: shape {cells[0]!r} is given twice")
            out[cells[0]] = xyz
    if not out:
        raise OptionError(f"start points file {p} has no name,x,y,z rows")
    return out


def start_points_for(names, start_points):
    """``start_points`` (a path, or a mapping name -> xyz) as one point per shape."""
    if isinstance(start_points, (str, Path)):
        start_points = read_start_points(start_points)
    try:
        pts = {str(k): np.asarray(v, dtype=np.float64).reshape(3) for k, v in
               dict(start_points).items()}
    except (TypeError, ValueError) as e:
        raise OptionError(
            f"start_points must map every shape name to a point (x, y, z); {e}") from e
    unknown = sorted(set(pts) - set(names))
    missing = [n for n in names if n not in pts]
    if unknown or missing:
        parts = []
        if unknown:
            parts.append(f"unknown shape name(s) {unknown[:5]}")
        if missing:
            parts.append(f"no point for {missing[:5]}")
        raise OptionError(
            f"start points: {'; '.join(parts)}; give one name,x,y,z row per shape, named "
            f"as the shapes are (the file stems: {list(names)[:5]}...)")
    return [pts[n] for n in names]
