"""Writing the statistics: ``stats.json``, VTP files, pictures and the report's section.

Into ``OUT`` (default ``RUN/stats``), all files or none (:class:`igl_tubecorr._io.AtomicBatch`)::

    stats.json                       every figure (what was tested, n per group, modes,
                                     permutations, seed, correction, alpha, p-values,
                                     LDA accuracy, covariate results)
    groups_<a>_vs_<b>.vtp            the mean mesh with point data: difference (3),
                                     difference_norm, normal_difference, t2, p_raw,
                                     p_corrected, significant (0/1); difference = b - a
    lda_minus.vtp, lda_plus.vtp      the LDA shape change (mean -+ 2 sd)
    covariate_<c>.vtp                the mean with slope (3, per unit), slope_norm,
                                     normal_slope, t2, p_raw, p_corrected, significant
    covariate_<c>_low.vtp, _high.vtp the predicted shapes at the covariate's quantiles
    *.png                            the pictures of the report's section
    section.html                     the report's "Statistics" section (self-contained)

Inside a result folder the files are recorded in its ``manifest.json``
(kind ``stats``, so ``correspond --overwrite`` removes them with the result),
the folder is locked while they are written, a file in ``OUT`` that tubecorr
did not write is refused, and an existing ``report.html`` gets the new
section. Elsewhere ``OUT`` is an :class:`igl_tubecorr._io.OutputFolder` of
its own.
"""

from __future__ import annotations

import datetime
import os
from pathlib import Path

from igl_tubecorr import __version__
from igl_tubecorr._io import (
    AtomicBatch,
    FolderLock,
    OutputFolder,
    file_safe,
    read_manifest,
    record_outputs,
    unique,
    write_text,
)
from igl_tubecorr.errors import OptionError, OutputConflictError
from igl_tubecorr.mesh import write_mesh
from igl_tubecorr.stats.report import (
    covariate_png,
    difference_png,
    lda_png,
    section_html,
    splice,
)

__all__ = ["write_stats", "STATS_VERSION"]

STATS_VERSION = 1


def _plan(groups, covariates):
    """``({rel: ("mesh", V, F, fields) | ("png", bytes)}, images, stats)``."""
    files, images = {}, {}
    stats = {"version": STATS_VERSION, "written_by": f"igl_tubecorr {__version__}",
             "created": datetime.datetime.now(datetime.timezone.utc).isoformat(
                 timespec="seconds"), "files": {}}
    if groups is not None:
        s = groups["summary"]
        stats["groups"] = s
        F, mean = groups["faces"], groups["mean"]
        names = unique([f"groups_{file_safe(p['a'])}_vs_{file_safe(p['b'])}"
                        for p in groups["pairs"]])
        for stem, pair in zip(names, groups["pairs"], strict=True):
            files[f"{stem}.vtp"] = ("mesh", mean, F, pair["fields"])
            p1, p2 = difference_png(mean, F, pair["fields"], a=pair["a"], b=pair["b"],
                                    units=s["units"], correction=s["correction"],
                                    alpha=s["alpha"])
            files[f"{stem}.png"], files[f"{stem}_region.png"] = ("png", p1), ("png", p2)
            images[f"pair:{stem}:1"], images[f"pair:{stem}:2"] = p1, p2
            pair["summary"]["file"] = f"{stem}.vtp"
        L = groups["lda"]
        files["lda_minus.vtp"] = ("mesh", L["minus"], F, {})
        files["lda_plus.vtp"] = ("mesh", L["plus"], F, {})
        png = lda_png(mean, F, L, groups["normals"], units=s["units"])
        files["lda.png"] = ("png", png)
        images["lda"] = png
    stats["covariates"] = []
    stems = unique([f"covariate_{file_safe(c['summary']['covariate'])}"
                    for c in covariates or []])
    for stem, c in zip(stems, covariates or [], strict=True):
        s = c["summary"]
        F, mean = c["faces"], c["mean"]
        files[f"{stem}.vtp"] = ("mesh", mean, F, c["fields"])
        files[f"{stem}_low.vtp"] = ("mesh", c["low"], F, {})
        files[f"{stem}_high.vtp"] = ("mesh", c["high"], F, {})
        p1, p2 = covariate_png(mean, F, c, units=s["units"])
        files[f"{stem}_shapes.png"], files[f"{stem}_slope.png"] = ("png", p1), ("png", p2)
        images[f"covariate:{s['covariate']}:1"] = p1
        images[f"covariate:{s['covariate']}:2"] = p2
        s["file"] = f"{stem}.vtp"
        stats["covariates"].append(s)
    stats["files"] = sorted(files) + ["stats.json", "section.html"]
    return files, images, stats


def _write_all(out, files, stats, fragment, claim):
    """Every file through one batch: all of them or none."""
    with AtomicBatch() as batch:
        for rel, spec in files.items():
            target = claim(rel)
            if spec[0] == "png":
                batch.path(target, suffix=".png").write_bytes(spec[1])
            else:
                _, V, F, fields = spec
                write_mesh(batch.path(target, suffix=".vtp"), V, F, point_data=fields)
        batch.write_text(claim("section.html"), fragment + "\n")
        batch.write_json(claim("stats.json"), stats)
    return batch.committed


def _inside(out, run):
    try:
        rel = Path(os.path.abspath(out)).relative_to(os.path.abspath(run))
    except ValueError:
        return None
    return rel.as_posix()


def write_stats(folder, groups=None, covariates=None, *, out=None):
    """Write the results of :func:`group_test` / :func:`covariate_test`; return a dict.

    Parameters
    ----------
    folder : path or None
        The result folder the statistics were computed on (``RUN``); None with
        ``out`` for populations given as arrays.
    groups : dict, optional
        :func:`~igl_tubecorr.stats.group_test`'s result.
    covariates : list of dict, optional
        :func:`~igl_tubecorr.stats.covariate_test`'s result.
    out : path, optional
        Default ``RUN/stats``.

    Returns
    -------
    dict
        ``out`` (Path), ``files`` (paths written), ``stats`` (the JSON),
        ``report`` (the report.html updated, or None).
    """
    if groups is None and not covariates:
        raise OptionError("nothing to write: give groups= or covariates=")
    if folder is None and out is None:
        raise OptionError("give the result folder or out=")
    run = None if folder is None else Path(folder)
    out = Path(out) if out is not None else run / "stats"
    files, images, stats = _plan(groups, covariates)
    fragment = section_html(stats, images)
    prefix = None if run is None else _inside(out, run)
    if prefix is None or prefix.startswith(".."):
        with OutputFolder(out, kind="stats", places=tuple(files) + ("stats.json",
                                                                    "section.html"),
                          overwrite=True) as of:
            written = _write_all(out, files, stats, fragment, of.path)
        return {"out": out, "files": written, "stats": stats, "report": None}
    with FolderLock(run):
        listed = read_manifest(run) or {}
        mine = {rel for rel, kind in listed.items() if kind == "stats"}
        rels = {f"{prefix}/{r}" for r in list(files) + ["stats.json", "section.html"]}
        if out.exists() and not out.is_dir():
            raise OutputConflictError(f"{out} is a file; give another --out folder")
        foreign = sorted(p.relative_to(run).as_posix() for p in out.rglob("*")
                         if p.is_file() and not p.name.startswith(".")
                         and p.relative_to(run).as_posix() not in mine) if out.is_dir() else []
        if foreign:
            shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
            raise OutputConflictError(
                f"{out} holds files that tubecorr stats did not write: {shown}; move them "
                f"out of the folder, or give another --out folder")
        written = _write_all(out, files, stats, fragment, lambda rel: out / rel)
        for rel in sorted(mine - rels):
            if rel.startswith(prefix + "/") and (run / rel).is_file():
                (run / rel).unlink()
        record_outputs(run, sorted(rels), kind="stats")
        report = run / "report.html"
        if prefix == "stats" and report.is_file():
            write_text(report, splice(report.read_text(encoding="utf-8"), fragment))
        else:
            report = None
    return {"out": out, "files": written, "stats": stats, "report": report}
