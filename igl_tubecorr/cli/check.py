"""Check that mesh files are valid tubes (one line per file: OK or FAIL and why).

Each file is loaded as the pipeline would load it (read, optional repairs,
validation, outward orientation) and reported on one line:

  OK   path: 9,412 vertices, 18,820 faces, boundary loops 120 + 98, bbox [..]..[..]
  FAIL path: <what was found, what a tube needs, how to fix it>

The exit code is 1 if any file fails. Nothing is written.
"""

from __future__ import annotations

from igl_tubecorr.cli._mesh_options import add_mesh_args, load_options
from igl_tubecorr.errors import TubecorrError

HELP = "check that mesh files are valid tubes (OK / FAIL per file)"


def add_args(parser):
    parser.add_argument(
        "meshes", nargs="+", metavar="MESH", help="mesh files (PLY, OBJ, STL, OFF, VTK, VTP)"
    )
    add_mesh_args(parser)


def _repair_note(repairs):
    """What the repairs changed, e.g. ``" (removed 2 duplicate faces; re-oriented 3 faces)"``."""
    parts = []
    for key, label in (
        ("degenerate_faces", "fixed {} degenerate face{}"),
        ("collapsed_vertices", "merged {} coincident vert{}"),
        ("flipped_edges", "flipped {} edge{}"),
        ("duplicate_faces", "removed {} duplicate face{}"),
        ("unreferenced_vertices", "removed {} unreferenced vert{}"),
        ("reoriented_faces", "re-oriented {} face{}"),
        ("removed_components", "dropped {} smaller component{}"),
    ):
        k = repairs.get(key, 0)
        if k:
            plural = ("ex", "ices") if "vert" in label else ("", "s")
            parts.append(label.format(f"{k:,}", plural[k != 1]))
    topo = repairs.get("fix_topology")
    if topo:
        bits = []
        if topo["handles_removed"]:
            bits.append(f"removed {_count(topo['handles_removed'], 'handle')} by a "
                        f"{topo['operation']} of radius {topo['radius']:.3g}")
        if topo["components_dropped"]:
            share = sum(c["area_fraction"] for c in topo["components_dropped"])
            bits.append(f"dropped {_count(len(topo['components_dropped']), 'tiny component')} "
                        f"({100 * share:.1f}% of the area)")
        if bits:
            parts.append("fix-topology: " + ", ".join(bits) + f"; Hausdorff distance "
                         f"{topo['hausdorff']:.3g} ({100 * topo['hausdorff_fraction']:.1f}% of "
                         "the size)")
    rem = repairs.get("remesh")
    if rem:
        parts.append(f"remeshed to edge {rem['target_edge']:.3g}: {rem['faces_before']:,} -> "
                     f"{rem['faces_after']:,} faces, longest edge {rem['max_edge_before']:.3g} "
                     f"-> {rem['max_edge_after']:.3g}, Hausdorff {rem['hausdorff']:.3g}")
    if repairs.get("punctured"):
        parts.append(f"punctured ({repairs['punctured_vertices']:,} vertices removed)")
    return f" ({'; '.join(parts)})" if parts else ""


def _count(k, word):
    return f"{k:,} {word}{'s' if k != 1 else ''}"


def run(args) -> int:
    from igl_tubecorr.mesh import load_mesh_report

    load = load_options(args)
    failed = 0
    for path in args.meshes:
        try:
            _, _, report = load_mesh_report(path, **load)
        except (TubecorrError, OSError) as e:
            failed += 1
            message = " ".join(str(e).split())
            print(f"FAIL {path}: {message}", flush=True)
            continue
        print(f"OK   {path}: {report.summary()}{_repair_note(report.repairs)}", flush=True)
    return 1 if failed else 0
