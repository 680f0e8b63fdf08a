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

Every file is written atomically, and ``OUT`` must be new, empty or an
earlier export's folder unless ``overwrite=True`` (see :mod:`._output`).

Examples
--------
>>> from igl_tubecorr.correspondence import CorrespondenceResult  # doctest: +SKIP
>>> res = CorrespondenceResult.load("run1")                       # doctest: +SKIP
>>> export_result(res, "run1_statismo", to="statismo")            # doctest: +SKIP
"""

from __future__ import annotations

import logging
from pathlib import Path

from igl_tubecorr.errors import OptionError
from igl_tubecorr.export import meshlab, shapeworks, statismo, vtk
from igl_tubecorr.export._data import ExportData, local_variability, texture_coords
from igl_tubecorr.export._output import MANIFEST, OutputFolder

log = logging.getLogger(__name__)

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
        Write into a non-empty folder that no export wrote (same-named files
        are replaced; nothing else is touched).
    n_modes : int, default=3
        Modes whose displacement fields and meshes the VTK export writes.
    noise_variance : float, default=0.0
        statismo's PPCA noise variance (``model/noiseVariance``).
    source : str or Path, optional
        The result folder ``result`` was read from; ``out`` may not be it.

    Returns
    -------
    list of Path
        The files written (the manifest not included).
    """
    if to not in FORMATS:
        raise OptionError(f"unknown export format {to!r}; choose one of {', '.join(FORMATS)}")
    if not (float(noise_variance) >= 0.0):
        raise OptionError(f"noise_variance must be >= 0; got {noise_variance}")
    folder = OutputFolder(out, to, overwrite=overwrite, source=source)
    data = ExportData(result, n_modes=n_modes)
    if to == "statismo":
        written = statismo.write(data, folder, noise_variance=noise_variance)
    elif to == "shapeworks":
        written = shapeworks.write(data, folder)
    elif to == "vtk":
        written = vtk.write(data, folder)
    else:
        written = meshlab.write(data, folder)
    folder.finish({"shapes": data.names, "n_modes": data.n_modes})
    log.info("exported %d shapes to %s (%s): %d files", len(data), out, to, len(written))
    return [Path(p) for p in written]


__all__ = [
    "FORMATS",
    "MANIFEST",
    "ExportData",
    "OutputFolder",
    "export_result",
    "local_variability",
    "texture_coords",
]
