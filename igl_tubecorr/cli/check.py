"""Check that mesh files are valid tubes (one line per file: OK or FAIL and why).

Each file is loaded as the pipeline would load it (read, optional repairs,
validation, outward orientation) and reported on one line:

  OK   path: 9,412 vertices, 18,820 faces, boundary loops 120 + 98, bbox [..]..[..]
       qc: map distortion: area log p95 0.61, angle p95 2.64; B-spline fit rms ..; ends ..
  FAIL path: <what was found, what a tube needs, how to fix it>

A mesh of more than --max-faces faces is simplified first (the note says
to how many faces, and the Hausdorff distance to the input); the
validation, the puncture and the quality figures are those of the
simplified mesh.

The quality line (skipped with --no-qc) comes from the harmonic (or
--method) parametrization and the B-spline fit of the tube; warnings (one
line each on stderr, never a failure) name a branching shape, extreme
distortion, and, across the files given, duplicates and sizes far from the
rest.

The exit code is 1 if any file fails. Nothing is written.
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr.cli._mesh_options import add_mesh_args, load_options
from igl_tubecorr.errors import TubecorrError

HELP = "check that mesh files are valid tubes (OK / FAIL per file)"


def add_args(parser):
    parser.add_argument(
        "meshes", nargs="+", metavar="MESH",
        help="mesh files (PLY, OBJ, STL, OFF, VTK, VTP, VTU)"
    )
    add_mesh_args(parser)
    parser.add_argument("--method", choices=["harmonic", "progressive"], default="harmonic",
                        help="parametrization used for the quality figures (default harmonic)")
    parser.add_argument("--no-qc", action="store_true",
                        help="only validate: skip the quality figures (parametrization, "
                             "B-spline fit, branches) and the population checks")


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
    simp = repairs.get("simplified")
    if simp:
        parts.append(f"simplified {simp['faces_in']:,} -> {simp['faces_out']:,} faces (over "
                     f"--max-faces), Hausdorff distance to the input {simp['hausdorff']:.3g}")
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


def qc_line(q):
    """``     qc: area p95 0.61, angle p95 2.6, fit rms 0.012 max 0.05, ends (..) -> (..)``."""

    def pt(p):
        return "(" + ", ".join(f"{x:.4g}" for x in p) + ")" if p else "?"

    parts = [f"map distortion: area log p95 {q['log_area_p95']:.2f}, angle p95 "
             f"{q['qc_p95']:.2f}"]
    if "fit_rms" in q:
        parts.append(f"B-spline fit rms {q['fit_rms']:.3g} max {q['fit_max']:.3g}")
    parts.append(f"ends {pt(q['ends']['start'])} -> {pt(q['ends']['end'])}")
    if q.get("branch"):
        parts.append(f"third tip {pt(q['branch']['point'])}")
    parts.append(f"size {q['size']:.4g}")
    flags = ",".join(q.get("flags", []))
    return "     qc: " + "; ".join(parts) + (f"  [{flags}]" if flags else "")


def _shape_qc(V, F, name, args):
    """QC of one loaded tube: parametrize, fit x~, measure (warnings logged)."""
    from igl_tubecorr.parametrization import parametrize

    return parametrization_qc(V, F, parametrize(V, F, method=args.method), name)


def parametrization_qc(V, F, par, name):
    """QC of a parametrized tube (``par`` from :func:`~igl_tubecorr.parametrization.parametrize`):
    fit x~, measure; its warnings are logged. The figures of :func:`qc_line`, used by
    ``check`` and ``parametrize`` alike."""
    from igl_tubecorr.correspondence.qc import shape_qc
    from igl_tubecorr.correspondence.surfaces import fit_surfaces
    from igl_tubecorr.correspondence.transforms import ParamShape

    F = par.F if getattr(par, "F", None) is not None else F
    surf = fit_surfaces([ParamShape(V=V, F=F, u=par.u, height=par.height, name=name)])[0]
    return shape_qc(V, F, par.u, height=par.height, surface=surf, name=name)


def descriptor(V, F):
    """Rigid-motion invariants (area, size, principal moments) to spot duplicate files."""
    from igl_tubecorr._geometry import vertex_areas

    a = vertex_areas(V, F)
    c = (a[:, None] * V).sum(0) / a.sum()
    X = V - c
    M = (a[:, None, None] * X[:, :, None] * X[:, None, :]).sum(0) / a.sum()
    return np.concatenate([[a.sum()], np.linalg.eigvalsh(M)])


def population_warnings(done):
    """Duplicates (same invariants) and sizes far from the median, across the files checked."""
    from igl_tubecorr.correspondence.qc import SIZE_RATIO, size_outliers, units_hint

    lines = []
    for i in range(len(done)):
        for j in range(i):
            di, dj = done[i][2], done[j][2]
            if np.all(np.abs(di - dj) <= 1e-6 * np.abs(dj).max()):
                lines.append(f"{done[i][0]}: duplicate: the same shape as {done[j][0]} (area "
                             "and principal moments agree to 1e-6); remove one")
    if len(done) >= 3:
        sizes = [d[1] for d in done]
        med = float(np.median(sizes))
        for i, r in size_outliers(sizes, SIZE_RATIO):
            lines.append(f"{done[i][0]}: its size {sizes[i]:.4g} is {r:.3g} times the median "
                         f"{med:.4g} of the files checked{units_hint(r)}; convert all meshes "
                         "to one unit")
    return lines


def run(args) -> int:
    import logging

    from igl_tubecorr.correspondence.qc import shape_size
    from igl_tubecorr.mesh import load_mesh_report

    log = logging.getLogger("igl_tubecorr.correspondence.qc")
    load = load_options(args)
    failed = 0
    done = []
    for path in args.meshes:
        try:
            V, F, report = load_mesh_report(path, **load)
        except (TubecorrError, OSError) as e:
            failed += 1
            message = " ".join(str(e).split())
            print(f"FAIL {path}: {message}", flush=True)
            continue
        print(f"OK   {path}: {report.summary()}{_repair_note(report.repairs)}", flush=True)
        if args.no_qc:
            continue
        try:
            q = _shape_qc(V, F, str(path), args)
        except TubecorrError as e:
            print(f"     qc: not available: {' '.join(str(e).split())}", flush=True)
        else:
            print(qc_line(q), flush=True)
        done.append((str(path), shape_size(V, F), descriptor(V, F)))
    for line in population_warnings(done):
        log.warning("%s", line)
    return 1 if failed else 0
