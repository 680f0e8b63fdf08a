"""The output folder of an export: what it may write, replace and remove.

An export writes every file atomically (:mod:`igl_tubecorr._io`) and, last,
a manifest ``.tubecorr-export.json`` listing the files of each format it
wrote. A folder is accepted when it is new, empty or has that manifest; a
non-empty folder without it (someone else's files) only with
``overwrite=True``, and even then the export replaces only the files of its
own names. Re-exporting a format into the same folder removes the files that
the previous export of *that format* wrote and this one did not (e.g. a shape
no longer in the result); nothing else is ever removed.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from igl_tubecorr import __version__, _io
from igl_tubecorr.errors import OptionError

log = logging.getLogger(__name__)

MANIFEST = ".tubecorr-export.json"


class OutputFolder:
    """Guard of one export into ``out`` (see the module docstring).

    Parameters
    ----------
    out : str or Path
    fmt : str
        The format being exported (the manifest's key).
    overwrite : bool, default=False
    source : str or Path, optional
        The result folder exported; ``out`` may not be that folder.
    """

    def __init__(self, out, fmt, *, overwrite=False, source=None):
        self.out = Path(out)
        self.fmt = str(fmt)
        self.written = []
        if self.out.exists() and not self.out.is_dir():
            raise OptionError(f"--out {self.out} is a file; give a folder for the exported files")
        if source is not None and self.out.exists() and \
                self.out.resolve() == Path(source).resolve():
            raise OptionError(
                f"--out {self.out} is the result folder itself; export into another folder "
                "(e.g. a new sub-folder of it) so that the result stays as it was written")
        self.manifest = self._read_manifest()
        if self.manifest is None and not overwrite and self.out.is_dir() and \
                any(self.out.iterdir()):
            raise OptionError(
                f"--out {self.out} is not empty and was not written by 'tubecorr export' (no "
                f"{MANIFEST}); give a new or empty folder, or --overwrite to write into it "
                "(files of the same names are replaced, no other file is touched)")

    def _read_manifest(self):
        p = self.out / MANIFEST
        if not p.is_file():
            return None
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(data, dict) or not isinstance(data.get("exports"), dict):
            return None
        return data

    def path(self, relative):
        """The path of an output file ``out/relative``, recorded as written by this export."""
        rel = Path(relative)
        if rel.is_absolute() or ".." in rel.parts:
            raise OptionError(f"export file names must stay inside --out; got {relative}")
        self.written.append(rel.as_posix())
        return self.out / rel

    def finish(self, info=None):
        """Remove this format's stale files of the previous export, then write the manifest."""
        exports = dict((self.manifest or {}).get("exports", {}))
        previous = exports.get(self.fmt, {}).get("files", [])
        keep = set(self.written)
        for other, entry in exports.items():
            if other != self.fmt:
                keep |= set(entry.get("files", []))
        for rel in previous:
            p = self.out / rel
            if rel not in keep and ".." not in Path(rel).parts and p.is_file():
                log.info("removing %s (written by the previous export, not by this one)", p)
                p.unlink()
        exports[self.fmt] = {"files": sorted(set(self.written)), **(info or {})}
        _io.write_json(self.out / MANIFEST, {"written_by": f"igl_tubecorr {__version__}",
                                            "exports": exports})
        return self.out
