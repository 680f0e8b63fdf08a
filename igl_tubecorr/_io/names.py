"""File names: plain names checked before any path is built; the one naming rule of outputs."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

from igl_tubecorr.errors import ResultFolderError

__all__ = [
    "check_plain_name",
    "check_relative_path",
    "file_safe",
    "unique",
    "output_names",
]


_SEPARATORS = {"/", "\\", "\0"}


def check_plain_name(name, *, what="name", where=None):
    """Return ``name`` if it is a plain file name; raise :class:`ResultFolderError` if not.

    A plain name is a non-empty string without path separators (``/``,
    ``\\``), NUL, ``..`` or a leading ``.``, and is not an absolute path:
    joined to a folder, it names a file *in* that folder. Names read from a
    result folder are checked with this before any file is opened.
    """
    src = f"{where}: " if where else ""
    if not isinstance(name, str):
        raise ResultFolderError(f"{src}{what} {name!r} is not a string; expected a plain "
                                f"file name")
    bad = None
    if not name:
        bad = "is empty"
    elif any(ch in name for ch in _SEPARATORS):
        bad = "contains a path separator"
    elif ".." in name:
        bad = "contains '..'"
    elif os.path.isabs(name) or (len(name) > 1 and name[1] == ":"):
        bad = "is an absolute path"
    elif name.startswith("."):
        bad = "starts with '.'"
    if bad is not None:
        raise ResultFolderError(
            f"{src}{what} {name!r} {bad}; a name must be a plain file name (no folders, "
            f"no '..', not absolute); the folder is damaged or not written by tubecorr")
    return name


def check_relative_path(rel, *, what="path", where=None):
    """``rel`` (a ``/``-separated path) if every part of it is a plain name."""
    if not isinstance(rel, str) or not rel:
        raise ResultFolderError(f"{where + ': ' if where else ''}{what} {rel!r} is not a "
                                f"relative path")
    for part in rel.split("/"):
        check_plain_name(part, what=what, where=where)
    return rel


def file_safe(raw, *, default="shape"):
    """``raw`` with every character other than letters, digits, ``-``, ``_``
    and ``.`` replaced by ``_``, runs of dots made one, and leading/trailing
    dots removed: a plain name (:func:`check_plain_name`)."""
    base = "".join(ch if (ch.isalnum() or ch in "-_.") else "_" for ch in str(raw))
    while ".." in base:
        base = base.replace("..", ".")
    base = base.strip(".")
    return base or default


def unique(names):
    """Equal names numbered in order: ``["a", "a", "b"] -> ["a", "a_2", "b"]``
    (case-insensitively, so that the files differ on every file system)."""
    out, seen = [], set()
    for base in names:
        name, k = base, 2
        while name.casefold() in seen:
            name = f"{base}_{k}"
            k += 1
        seen.add(name.casefold())
        out.append(name)
    return out


def output_names(sources, *, array_name="shape_{i:03d}"):
    """Names of the outputs of ``sources`` (file paths; other items are arrays).

    The one rule for every command that names files after its inputs:

    1. a file's name is its stem (``colon.vtk -> colon``), an array's
       ``shape_000``, ``shape_001``, ... by position;
    2. characters other than letters, digits, ``-``, ``_`` and ``.`` become
       ``_``;
    3. if two files' names are equal (ignoring case), *every* file's name
       gets its folder's name in front (``EdinGCA_3D_00020/colon.vtk ->
       EdinGCA_3D_00020_colon``), so all names of a population are formed
       the same way;
    4. names still equal are numbered in input order: ``x``, ``x_2``, ``x_3``.
    """
    sources = list(sources)
    is_file = [isinstance(s, (str, os.PathLike)) for s in sources]
    names = [file_safe(Path(s).stem) if f else array_name.format(i=i)
             for i, (s, f) in enumerate(zip(sources, is_file, strict=True))]
    count = Counter(n.casefold() for n, f in zip(names, is_file, strict=True) if f)
    if any(c > 1 for c in count.values()):
        for i, (s, f) in enumerate(zip(sources, is_file, strict=True)):
            parent = Path(os.path.abspath(s)).parent.name if f else ""
            if parent:
                names[i] = f"{file_safe(parent)}_{names[i]}"
    return unique(names)
