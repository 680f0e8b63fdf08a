"""Fit a shape model to a new mesh: rigid pose and mode coefficients.

MODEL_DIR is a result folder of 'tubecorr correspond' (its model.npz); MESH
any mesh file. The model (on the common triangulation) is fitted by
alternating least squares on pose and coefficients, as for the
reconstruction measure (paper eq. 38). Prints the coefficients in standard
deviations and the mean distance from the mesh to the fitted surface;
--out writes the fitted surface (in the mesh's frame) as PLY.
"""

from __future__ import annotations

import json

HELP = "fit the shape model to a new mesh (pose and mode coefficients)"


def add_args(parser):
    parser.add_argument("model_dir", metavar="MODEL_DIR", help="result folder with model.npz")
    parser.add_argument("mesh", metavar="MESH", help="mesh file to fit")
    parser.add_argument("--modes", type=int, default=None, metavar="M",
                        help="number of modes (default all)")
    parser.add_argument("--bound", type=float, default=None, metavar="SD",
                        help="bound the coefficients to +-SD standard deviations (e.g. 3)")
    parser.add_argument("--out", default=None, metavar="FILE.ply",
                        help="write the fitted model surface (mesh frame)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args) -> int:
    from pathlib import Path

    import numpy as np

    from igl_tubecorr.errors import OptionError
    from igl_tubecorr.evaluation import fit_mesh_to_model
    from igl_tubecorr.evaluation.export import write_ply
    from igl_tubecorr.evaluation.folder import load_model_npz
    from igl_tubecorr.mesh import load_mesh
    from igl_tubecorr.model import ShapeModel

    d = load_model_npz(Path(args.model_dir) / "model.npz")
    model = ShapeModel(faces=d["faces"]).fit(d["aligned"])
    k = len(model.variances_)
    if args.modes is not None and not 0 <= args.modes <= k:
        raise OptionError(f"--modes must be in [0, {k}] (the model's modes); got {args.modes}")
    # validated and cleaned like any input; it need not be a tube (e.g. a closed shape)
    V, F = load_mesh(args.mesh, require_tube=False)
    b, pose, X, err = fit_mesh_to_model(model, d["faces"], V, F, n_modes=args.modes,
                                        bound=args.bound)
    z = b / np.sqrt(model.eigenvalues_[: len(b)])
    if args.out:
        write_ply(args.out, X, d["faces"])
    if args.json:
        print(json.dumps({"coefficients_sd": z.tolist(), "coefficients": b.tolist(),
                          "pose": pose.tolist(), "mean_distance": err}))
    else:
        print(f"mean distance mesh -> fitted model: {err:.6g}")
        print("coefficients (sd): " + " ".join(f"{v:+.3f}" for v in z))
        if args.out:
            print(f"wrote {args.out}")
    return 0
