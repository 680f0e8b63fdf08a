"""Write a phantom population (paper §7.1) with its ideal correspondence.

Kinds: 'disks' (a tube carrying a thin flange whose position along the tube
varies), 'beams' (rectangular cross-section, varying width and depth) and
'cylinders' (bent tubes of elliptic cross-section, varying width, height and
bend) and 'vessels' (round tubes on a helical, aortic-arch-like centreline
whose angle is fixed only by two side bumps and a dimple at known angles of a
rotation-minimizing frame). Every shape is remeshed to an irregular triangulation in a random
rigid pose and written as DIR/<kind>_000.ply, ...; DIR/phantoms.json keeps the
shape parameters and poses (the ideal correspondence: equal cylinder
parameters on every shape) and DIR/phantoms_vertex_params.npz each vertex's
exact ideal parameter; --twins K appends remeshed twins of the first K
shapes. Read it back with
igl_tubecorr.phantoms.PhantomPopulation.load(DIR).

Kind 'bones': closed, nearly end-symmetric long bones (a shaft with slightly
different end bulbs and a condyle-like lobe at the foot), to be corresponded
with --puncture; some are stored upside down (--upside-down), in random or
scanner-like poses (--poses), optionally with remeshed twins (--twins K: the
first K shapes again, same surface, another triangulation). DIR/bones.json
keeps the truth: every shape's head and foot tips (see
igl_tubecorr.phantoms.bones). --correlation C draws the allometric variant
(length, shaft radius, bulb and lobe pairwise correlated by C, as in real
long bones); --open-tips F writes open bone tubes (F of the length cut off
each tip).

Examples:
  tubecorr phantoms disks --out phantoms/disks --n 30 --seed 0
  tubecorr phantoms vessels --out phantoms/vessels --n 30 --vertices 2400 --twins 2
  tubecorr phantoms bones --out phantoms/bones --n 8 --poses scanner --twins 1
  tubecorr phantoms bones --out phantoms/allometric --n 20 --correlation 0.85
"""

from __future__ import annotations

import numpy as np

HELP = ("write a phantom population (disks, beams, cylinders, vessels; bones) with its ideal "
        "correspondence or known ends")


def add_args(parser):
    from igl_tubecorr.phantoms import KINDS

    parser.add_argument("kind", choices=(*KINDS, "bones"), help="which population")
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
    parser.add_argument("--poses", choices=["random", "scanner"], default="random",
                        help="bones: random rotations, or a shared head-foot axis +z tilted "
                             "by up to 20 degrees (default random)")
    parser.add_argument("--upside-down", type=int, default=None, metavar="K",
                        help="bones: how many shapes are stored head down (default n // 2)")
    parser.add_argument("--correlation", type=float, default=None, metavar="C",
                        help="bones: the allometric variant, length, shaft radius, bulb and "
                             "condyle lobe pairwise correlated by C (0.7-0.9 is typical of "
                             "long bones; default: the independent default population)")
    parser.add_argument("--open-tips", type=float, default=0.0, metavar="F",
                        help="bones: open tubes, F of the length cut off each tip (e.g. 0.03)")
    parser.add_argument("--twins", type=int, default=0, metavar="K",
                        help="add remeshed twins of the first K shapes (default 0)")
    parser.add_argument("--overwrite", action="store_true",
                        help="write into a non-empty DIR (replacing its phantoms)")


def _describe(kind, params):
    if kind == "disks":
        return f"disk at z={params['position']:6.2f} mm"
    if kind == "beams":
        return f"width {params['width']:5.2f} mm, depth {params['depth']:5.2f} mm"
    if kind == "vessels":
        return (
            f"arch radius {params['arch_radius']:5.2f} mm, sweep "
            f"{np.degrees(params['sweep']):5.1f} deg, rise {params['rise']:5.2f} mm, "
            f"radius {params['radius']:5.2f} mm"
        )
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
    if args.kind != "bones" and (args.correlation is not None or args.open_tips):
        raise OptionError("--correlation and --open-tips apply to bones only")
    check_out_dir(args.out, overwrite=args.overwrite)
    if args.kind == "bones":
        return _run_bones(args)

    pop = make_population(
        args.kind,
        args.n,
        seed=args.seed,
        n_vertices=args.vertices,
        progress=getattr(args, "progress", False),
        twins=args.twins,
    )
    pop.save(args.out)
    print(f"{'name':<14} {'vertices':>8} {'faces':>6} {'min angle':>9}  parameters")
    for i, name in enumerate(pop.names):
        q = pop.quality(i)
        twin = f"  (twin of {pop.names[pop.twin_of[i]]})" if pop.twin_of[i] >= 0 else ""
        print(
            f"{name + '.ply':<14} {q['n_vertices']:>8} {q['n_faces']:>6} "
            f"{q['min_angle_deg']:>9.1f}  {_describe(pop.kind, pop.params[i])}{twin}"
        )
    print(f"wrote {len(pop)} {pop.kind} phantoms (seed {pop.seed}) and phantoms.json to {args.out}")
    return 0


def _run_bones(args) -> int:
    from igl_tubecorr.errors import OptionError
    from igl_tubecorr.phantoms.bones import make_bones

    if args.n < 2:
        raise OptionError(f"--n must be at least 2 bones; got {args.n}")
    pop = make_bones(args.n, seed=args.seed, n_vertices=args.vertices,
                     upside_down=args.upside_down, poses=args.poses, twins=args.twins,
                     correlation=args.correlation, open_tips=args.open_tips,
                     progress=not args.no_progress)
    pop.save(args.out)
    print(f"{'name':<14} {'vertices':>8} {'length':>7}  head down  twin of")
    for i, name in enumerate(pop.names):
        V, _ = pop.meshes[i]
        tw = pop.names[pop.twin_of[i]] if pop.twin_of[i] >= 0 else "-"
        print(f"{name + '.ply':<14} {len(V):>8} {pop.shapes[i].length:>7.1f}  "
              f"{'yes' if pop.upside_down[i] else 'no':>9}  {tw}")
    print(f"wrote {len(pop)} bones (seed {pop.seed}) and bones.json to {args.out}")
    return 0
