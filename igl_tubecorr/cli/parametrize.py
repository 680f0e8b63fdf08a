"""Map tube meshes onto the cylinder and write them with their coordinates.

For every MESH (loaded as the pipeline loads it: validated, oriented
outward; optionally repaired, reduced to its largest component or
punctured), the cylinder coordinates u = (u0, u1) are computed and written
to DIR:

  <name>.ply   the mesh with per-vertex properties u (angle u0 in [0, 2pi))
               and v (axial u1 in [0, H])
  <name>.obj   the mesh with texture coordinates vt = (u0 / 2pi, u1 / H),
               i.e. scaled to [0, 1] for viewers
  <name>.png   the mesh with iso-u0 (blue) and iso-u1 (red) lines (Fig. 2)
  parametrization.json   per mesh: method, ends, distortion summary, timings

One line per mesh is printed with the distortion summary: the quasi-conformal
ratio (angle distortion, 1 is conformal) and the spread of the log area
ratio (area distortion, 0 is area preserving); then the quality line and the
warnings of 'tubecorr check' (extreme distortion, branches; across the meshes
given, duplicates and sizes far from the rest), from the same functions.

All or nothing: every mesh is tried, and if any fails (a FAIL line each),
nothing is written and the exit code is 1; otherwise all files appear
together. <name> is the file's stem; when two inputs share a stem, every
name gets its folder in front (EdinGCA_3D_00020_colon), and names still
equal are numbered (_2, _3).

An existing non-empty DIR is refused unless --overwrite is given. Then only
files an earlier tubecorr run wrote (those DIR/manifest.json lists) are
replaced, or removed when this run does not write them again; a file of the
same name that tubecorr did not write, or an input lying in DIR, is refused.
Two runs on one DIR at the same time: the second refuses.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from pathlib import Path

from igl_tubecorr.cli._mesh_options import add_mesh_args, load_options
from igl_tubecorr.cli.check import descriptor, parametrization_qc, population_warnings, qc_line
from igl_tubecorr.errors import TubecorrError

HELP = "map tube meshes onto the cylinder; write PLY/OBJ with coordinates and a PNG"


def add_args(parser):
    parser.add_argument("meshes", nargs="+", metavar="MESH",
                        help="mesh files (PLY, OBJ, STL, OFF, VTK, VTP, VTU)")
    parser.add_argument("--method", choices=["harmonic", "progressive"], default="harmonic",
                        help="harmonic (fast, for tubes of near-constant width) or progressive "
                             "(nonlinear, less area distortion on bulges); default: harmonic")
    parser.add_argument("--height", type=float, default=2 * math.pi, metavar="H",
                        help="height of the cylinder, u1 in [0, H] (default: 2pi)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_mesh_args(parser)
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="an option of the method, e.g. area_weight=0.9 (progressive) or "
                             "laplacian=cotan (harmonic); repeatable")
    parser.add_argument("--no-png", action="store_true", help="do not draw the PNG")
    parser.add_argument("--overwrite", action="store_true",
                        help="write into a non-empty DIR, replacing the files an earlier run "
                             "wrote there (never files tubecorr did not write)")



def check_out_dir(out, *, overwrite, option="--out"):
    """Refuse an ``out`` that is a file, or a non-empty folder unless ``overwrite``."""
    from igl_tubecorr.errors import OptionError

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OptionError(f"{option} {out} exists and is not a folder; give a folder path")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise OptionError(f"{option} {out} already exists and is not empty; add --overwrite "
                          f"to write into it, or choose another folder")


def _names(paths):
    """Output names of ``paths``: the one rule of :func:`igl_tubecorr._io.output_names`."""
    from igl_tubecorr._io import output_names

    return output_names(paths)


def parse_options(items):
    """``["a=1", "b=x"]`` -> ``{"a": 1, "b": "x"}`` (values read as JSON when they parse)."""
    import json

    from igl_tubecorr.errors import OptionError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise OptionError(f"--option expects KEY=VALUE; got {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except ValueError:
            out[key.strip()] = value
    return out


def run(args) -> int:
    import numpy as np

    from igl_tubecorr._io import AtomicBatch, OutputFolder
    from igl_tubecorr.correspondence.qc import shape_size
    from igl_tubecorr.errors import OptionError
    from igl_tubecorr.mesh import load_mesh, write_mesh
    from igl_tubecorr.parametrization import parametrize
    from igl_tubecorr.parametrization.distortion import distortion, format_summary, summary
    from igl_tubecorr.parametrization.plot import plot_parametrization

    if not (math.isfinite(args.height) and args.height > 0):
        raise OptionError(f"--height must be a positive number; got {args.height}")
    load = load_options(args)
    opts = parse_options(args.option)
    out = Path(args.out)
    names = _names(args.meshes)
    exts = ("ply", "obj") if args.no_png else ("ply", "obj", "png")
    targets = [f"{n}.{e}" for n in names for e in exts] + ["parametrization.json"]
    progress = getattr(args, "progress", sys.stderr.isatty())  # cli.main's rule
    records = {}
    failed = []
    done = []  # (path, size, descriptor) for the population warnings, as check
    with OutputFolder(out, kind="parametrize", places=targets, inputs=args.meshes,
                      overwrite=args.overwrite) as folder:
        batch = AtomicBatch()  # all files appear together, or none
        try:
            for path, name in zip(args.meshes, names, strict=True):
                try:
                    V, F = load_mesh(path, **load)
                    t0 = time.perf_counter()
                    try:
                        p = parametrize(V, F, method=args.method, height=args.height,
                                        progress=progress, **opts)
                    except TypeError as e:  # an option the method does not have
                        raise OptionError(f"bad --option for {args.method}: {e}") from e
                    seconds = time.perf_counter() - t0
                    d = distortion(V, F, p.u)
                    write_mesh(batch.path(out / f"{name}.ply"), V, F, uv=p.u)
                    vt = np.column_stack([p.u[:, 0] / (2 * math.pi), p.u[:, 1] / args.height])
                    write_mesh(batch.path(out / f"{name}.obj"), V, F, uv=vt)
                    if not args.no_png:
                        plot_parametrization(V, F, p.u, batch.path(out / f"{name}.png"),
                                             height=args.height,
                                             title=f"{name} ({args.method})")
                except (TubecorrError, OSError) as e:
                    failed.append(path)
                    print(f"FAIL {path}: {' '.join(str(e).split())}", flush=True)
                    continue
                records[name] = {
                    "input": str(path), "method": args.method, "height": args.height,
                    "n_vertices": len(V), "n_faces": len(F), "seconds": seconds,
                    "start_loop_size": len(p.start_loop), "end_loop_size": len(p.end_loop),
                    "distortion": summary(d),
                    "info": {k: v for k, v in p.info.items() if np.isscalar(v) or v is None},
                }
                print(f"OK   {name}: {args.method}, {len(V):,} vertices, {seconds:.2f} s | "
                      f"{format_summary(d)}", flush=True)
                try:
                    q = parametrization_qc(V, F, p, name)
                except TubecorrError as e:
                    print(f"     qc: not available: {' '.join(str(e).split())}", flush=True)
                else:
                    print(qc_line(q), flush=True)
                    records[name]["qc"] = {k: v for k, v in q.items()
                                           if isinstance(v, (int, float, str, list))}
                done.append((str(path), shape_size(V, F), descriptor(V, F)))
            for line in population_warnings(done):
                logging.getLogger("igl_tubecorr.correspondence.qc").warning("%s", line)
            if failed:
                raise TubecorrError(
                    f"nothing written to {out}: {len(failed)} of {len(args.meshes)} meshes "
                    f"failed ({', '.join(map(str, failed[:3]))}{', ...' if len(failed) > 3 else ''}"
                    f"); fix or leave them out and run again")
            batch.write_json(out / "parametrization.json", records)
            folder.claim(*targets)
            batch.commit()
        except BaseException:
            batch.discard()
            raise
    print(f"wrote {len(records)} parametrized meshes and parametrization.json to {out}")
    return 0
