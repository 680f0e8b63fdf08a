"""Write a phantom population (paper §7.1) with its ideal correspondence.

Kinds: 'disks' (a tube carrying a thin flange whose position along the tube
varies), 'beams' (rectangular cross-section, varying width and depth) and
'cylinders' (bent tubes of elliptic cross-section, varying width, height and
bend). Every shape is remeshed to an irregular triangulation in a random
rigid pose and written as DIR/<kind>_000.ply, ...; DIR/phantoms.json keeps the
shape parameters and poses (the ideal correspondence: equal cylinder
parameters on every shape) and DIR/phantoms_vertex_params.npz each vertex's
exact ideal parameter. Read it back with
igl_tubecorr.phantoms.PhantomPopulation.load(DIR).

Example:
  tubecorr phantoms disks --out phantoms/disks --n 30 --seed 0
"""

from __future__ import annotations

import numpy as np

HELP = "write a phantom population (disks, beams, cylinders) with its ideal correspondence"


def add_args(parser):
    from igl_tubecorr.phantoms import KINDS

    parser.add_argument("kind", choices=KINDS, help="which population")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--n", type=int, default=30, help="number of shapes (default: 30)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument(
        "--vertices",
        type=int,
        default=3000,
        metavar="N",
        help="approximate vertices per mesh (default: 3000)",
    )
    parser.add_argument("--overwrite", action="store_true",
                        help="write into a non-empty DIR (replacing its phantoms)")


def _describe(kind, params):
    if kind == "disks":
        return f"disk at z={params['position']:6.2f} mm"
    if kind == "beams":
        return f"width {params['width']:5.2f} mm, depth {params['depth']:5.2f} mm"
    return (
        f"width {params['width']:5.2f} mm, height {params['height']:5.2f} mm, "
        f"bend {np.degrees(params['bend']):5.1f} deg"
    )


def run(args) -> int:
    from igl_tubecorr.cli.parametrize import check_out_dir
    from igl_tubecorr.errors import OptionError
    from igl_tubecorr.phantoms import make_population

    if args.seed < 0:
        raise OptionError(f"--seed must be a non-negative integer; got {args.seed}")
    if args.vertices < 100:
        raise OptionError(f"--vertices must be at least 100 (e.g. 3000); got {args.vertices}")
    check_out_dir(args.out, overwrite=args.overwrite)

    pop = make_population(
        args.kind,
        args.n,
        seed=args.seed,
        n_vertices=args.vertices,
        progress=getattr(args, "progress", False),
    )
    pop.save(args.out)
    print(f"{'name':<14} {'vertices':>8} {'faces':>6} {'min angle':>9}  parameters")
    for i, name in enumerate(pop.names):
        q = pop.quality(i)
        print(
            f"{name + '.ply':<14} {q['n_vertices']:>8} {q['n_faces']:>6} "
            f"{q['min_angle_deg']:>9.1f}  {_describe(pop.kind, pop.params[i])}"
        )
    print(f"wrote {len(pop)} {pop.kind} phantoms (seed {pop.seed}) and phantoms.json to {args.out}")
    return 0
