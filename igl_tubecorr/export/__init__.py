"""Export a correspondence result to the tools shape modellers use.

=============  =====================================================================
``to``         what ``OUT`` receives
=============  =====================================================================
statismo       ``model.h5``: the PCA model in statismo's HDF5 format 0.9 (statismo,
               Scalismo, Scalismo-UI); :mod:`igl_tubecorr.model.statismo`
shapeworks     ``.particles`` per shape (input pose and model frame), the meshes and
               ``tubecorr.swproj`` (ShapeWorks Studio); :mod:`.shapeworks`
vtk            ``.vtp`` per shape (input pose and model frame), mean and mode
               meshes, with displacement, mode and variability point data
               (ParaView, 3D Slicer / SlicerSALT); :mod:`.vtk`
meshlab        PLYs with ``texture_u``/``texture_v`` (correspondence coordinates)
               and ``quality`` (local variability) (MeshLab, pymeshlab);
               :mod:`.meshlab`
=============  =====================================================================

``OUT`` is an :class:`igl_tubecorr._io.OutputFolder`, under the project's
output rules: locked while written, every file atomic and listed in
``OUT/manifest.json`` before it is written; a non-empty ``OUT`` is refused
unless ``overwrite=True``, which replaces only files an earlier export wrote
(and removes those of the same format it no longer writes); files anywhere
else in ``OUT`` are never touched, files that no export wrote where the
export writes are refused, and the result folder is never written.

Examples
--------
>>> from igl_tubecorr.correspondence import CorrespondenceResult  # doctest: +SKIP
>>> res = CorrespondenceResult.load("run1")                       # doctest: +SKIP
>>> export_result(res, "run1_statismo", to="statismo")            # doctest: +SKIP
"""

from __future__ import annotations

import logging
from pathlib import Path

from igl_tubecorr import _io
from igl_tubecorr.errors import OptionError
from igl_tubecorr.export import meshlab, shapeworks, statismo, vtk
from igl_tubecorr.export._data import ExportData, local_variability, texture_coords

log = logging.getLogger(__name__)

#: the writer module of each format (its ``PLACES`` and ``write(data, folder)``)
WRITERS = {"statismo": statismo, "shapeworks": shapeworks, "vtk": vtk, "meshlab": meshlab}

#: the formats of :func:`export_result` and what each writes
FORMATS = {
    "statismo": "model.h5 (statismo 0.9 HDF5; statismo, Scalismo)",
    "shapeworks": "particles and a .swproj project (ShapeWorks Studio)",
    "vtk": "VTP meshes with point data (ParaView, 3D Slicer)",
    "meshlab": "PLYs with texture_u/texture_v and quality (MeshLab, pymeshlab)",
}


def export_result(result, out, *, to, overwrite=False, n_modes=3, noise_variance=0.0,
                  source=None):
    """Write ``result`` (a :class:`~igl_tubecorr.correspondence.CorrespondenceResult`)
    into the folder ``out`` in the format ``to``.

    Parameters
    ----------
    result : CorrespondenceResult
    out : str or Path
    to : {"statismo", "shapeworks", "vtk", "meshlab"}
    overwrite : bool, default=False
        Write into a non-empty folder, replacing only the files an earlier
        export wrote (see the module docstring).
    n_modes : int, default=3
        Modes whose displacement fields and meshes the VTK export writes.
    noise_variance : float, default=0.0
        statismo's PPCA noise variance (``model/noiseVariance``).
    source : str or Path, optional
        The result folder ``result`` was read from: ``out`` may not be it, and
        none of its files is ever written.

    Returns
    -------
    list of Path
        The files written (the manifest not included).

    Raises
    ------
    OptionError
        An unknown format, a negative option, ``out`` the result folder.
    OutputConflictError, FolderLockedError
        ``out`` not empty without ``overwrite``, holding files no export wrote
        where this one writes, or being written by another run.
    """
    if to not in FORMATS:
        raise OptionError(f"unknown export format {to!r}; choose one of {', '.join(FORMATS)}")
    if not (float(noise_variance) >= 0.0):
        raise OptionError(f"noise_variance must be >= 0; got {noise_variance}")
    inputs = []
    if source is not None:
        src = Path(source)
        if Path(out).exists() and Path(out).resolve() == src.resolve():
            raise OptionError(
                f"{_io.option_name('out')} {out} is the result folder itself; export into "
                "another folder (e.g. a new sub-folder of it) so that the result stays as it "
                "was written")
        inputs = [p for p in src.rglob("*") if p.is_file()]
    data = ExportData(result, n_modes=n_modes)
    writer = WRITERS[to]
    with _io.OutputFolder(out, kind=f"export-{to}", places=writer.PLACES, inputs=inputs,
                          overwrite=overwrite) as folder:
        if to == "statismo":
            written = writer.write(data, folder, noise_variance=noise_variance)
        else:
            written = writer.write(data, folder)
    log.info("exported %d shapes to %s (%s): %d files", len(data), out, to, len(written))
    return [Path(p) for p in written]

__all__ = [
    "FORMATS",
    "WRITERS",
    "ExportData",
    "export_result",
    "local_variability",
    "texture_coords",
]
