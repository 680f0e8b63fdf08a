"""Export a correspondence result to ShapeWorks, statismo/Scalismo, VTK or MeshLab.

Reads RUN (a folder written by 'tubecorr correspond') and writes into --out:

  statismo    model.h5: the PCA model in statismo's HDF5 format 0.9, mean and
              modes in the model frame; pcaVariance is model.npz's per-landmark
              variances x n_points (the eigenvalues of the shape vectors'
              covariance). Open it in Scalismo with
              StatisticalModelIO.readStatisticalTriangleMeshModel3D, in
              Scalismo-UI, or with statismo::IO
  shapeworks  particles/<name>_local.particles (input pose), <name>_world.particles
              (model frame), meshes/<name>.ply and tubecorr.swproj (open it in
              ShapeWorks Studio: it opens on the Analyze tab)
  vtk         input_pose/<name>.vtp (input pose), model_frame/<name>.vtp, mean.vtp
              and modes/*.vtp (all three in the model frame; binary appended)
              with point data: displacement from the mean, its norm, the first
              modes' displacement fields, local variability (ParaView, 3D
              Slicer / SlicerSALT)
  meshlab     corresponded/<name>.ply, inputs/<name>.ply and mean.ply with
              texture_u/texture_v (correspondence coordinates) and quality (local
              variability), which MeshLab and pymeshlab keep

--out must be a new or empty folder; --overwrite writes into a non-empty one,
replacing only files an earlier export wrote (listed in OUT/manifest.json)
and never touching anything else; RUN itself is never written.
"""

from __future__ import annotations

from pathlib import Path

from igl_tubecorr.errors import OptionError, ResultFolderError, TubecorrError

HELP = "write a result for ShapeWorks, statismo/Scalismo, VTK (ParaView, Slicer) or MeshLab"

FORMATS = ("shapeworks", "statismo", "vtk", "meshlab")


def add_args(parser):
    parser.add_argument("run", metavar="RUN", help="result folder of 'tubecorr correspond'")
    parser.add_argument("--to", required=True, choices=FORMATS, metavar="FORMAT",
                        help="one of: " + ", ".join(FORMATS))
    parser.add_argument("--out", required=True, metavar="OUT",
                        help="folder for the exported files")
    parser.add_argument("--overwrite", action="store_true",
                        help="write into a non-empty --out, replacing only files an earlier "
                             "export wrote")
    parser.add_argument("--modes", type=int, default=3, metavar="M",
                        help="vtk: the first M modes' displacement fields and meshes (default 3)")
    parser.add_argument("--noise-variance", type=float, default=0.0, metavar="S2",
                        help="statismo: the PPCA noise variance stored in the model (default 0)")


def run(args) -> int:
    from igl_tubecorr.correspondence import CorrespondenceResult
    from igl_tubecorr.export import export_result

    if args.modes < 0:
        raise OptionError(f"--modes must be >= 0; got {args.modes}")
    if not args.noise_variance >= 0:
        raise OptionError(f"--noise-variance must be >= 0; got {args.noise_variance}")
    run_dir = Path(args.run)
    if not run_dir.exists():
        raise OptionError(f"{run_dir}: result folder not found; give a folder written by "
                          "'tubecorr correspond'")
    if not run_dir.is_dir():
        raise OptionError(f"{run_dir} is a file, not a result folder; give a folder written "
                          "by 'tubecorr correspond'")
    try:
        result = CorrespondenceResult.load(run_dir)
    except TubecorrError:
        raise
    except (KeyError, TypeError, ValueError, OSError) as e:
        raise ResultFolderError(
            f"{run_dir} is not a readable correspondence result ({type(e).__name__}: {e}); "
            "run 'tubecorr correspond' again into a new folder") from e
    written = export_result(result, args.out, to=args.to, overwrite=args.overwrite,
                            n_modes=args.modes, noise_variance=args.noise_variance,
                            source=run_dir)
    print(f"wrote {len(written)} files for {args.to} ({len(result)} shapes) to {args.out}")
    return 0
