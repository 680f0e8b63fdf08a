"""Run a MeshLab filter script (.mlx) on meshes: MeshLab's own filters and ours, mixed.

Every MESH is loaded as one layer of a pymeshlab MeshSet (labelled by its file
name), the script's filters are applied in order (our filters, e.g.
compute_texcoord_cylindrical_parametrization_per_vertex or
generate_tube_correspondence, and any MeshLab filter as MeshLab saved it), and
every resulting layer is written to OUT as <label>.ply (the cylinder parameters
as per-vertex u, v — raw u0 in [0, 2pi) and u1 in [0, h], as `tubecorr
parametrize` writes them — or else the texture coordinates; the vertex scalar as
'quality'). Results of get_* filters are
printed, and saved to OUT/results.json. All or nothing: nothing is written if
any filter fails, and all files appear together otherwise.

Layers of MESH files are labelled by the one naming rule of every command: the
file's stem; when two inputs share a stem, every label gets its folder in
front; labels still equal are numbered (_2, _3). OUT follows the rules of
'tubecorr correspond': a non-empty OUT needs --overwrite, which replaces only
files an earlier tubecorr run wrote there (OUT/manifest.json); an input is
never written over (an OUT holding the input meshes is refused); two runs on
one OUT at the same time: the second refuses.

Our filters and their parameters: python -c "import igl_tubecorr.meshlab as m;
print(m.filter_list())"; ready scripts are in the repository's meshlab_filters/.
"""

from __future__ import annotations

import json
from pathlib import Path

HELP = "run a MeshLab .mlx filter script (MeshLab's filters and ours) on meshes"


def add_args(parser):
    parser.add_argument("script", metavar="SCRIPT.mlx", help="the filter script")
    parser.add_argument("meshes", metavar="MESH", nargs="+", help="input meshes, one layer each")
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for the result layers")
    parser.add_argument("--overwrite", action="store_true",
                        help="write into a non-empty OUT, replacing the files an earlier run "
                             "wrote there (never files tubecorr did not write)")


def run(args) -> int:
    import numpy as np
    import pymeshlab

    from igl_tubecorr._io import AtomicBatch, OutputFolder, file_safe, output_names, unique
    from igl_tubecorr.mesh import read_mesh, write_mesh
    from igl_tubecorr.meshlab import FilterScript
    from igl_tubecorr.meshlab.filters import layers, make_mesh

    script = FilterScript.load(args.script)
    out = Path(args.out)
    labels = output_names(args.meshes)
    # the folder is locked and checked before the (possibly long) script runs; the
    # layers' names are known, and checked, once it has run
    with OutputFolder(out, kind="filter", places=["results.json"],
                      inputs=[*args.meshes, args.script], overwrite=args.overwrite) as folder:
        ms = pymeshlab.MeshSet()
        for path, label in zip(args.meshes, labels, strict=True):
            V, F = read_mesh(path)
            ms.add_mesh(make_mesh(V, F), label)
        results = script.run(ms, progress=getattr(args, "progress", False))
        found = layers(ms)
        # a filter may label a layer anything (MeshLab: 'Poisson mesh'): file-safe names
        names = unique([file_safe(label, default="layer") for _, label in found])
        targets = [f"{n}.ply" for n in names]
        folder.add_places(*targets)
        pairs = zip(script.steps, results, strict=True)
        named = [{"filter": step.name, "result": r} for step, r in pairs if r]
        with AtomicBatch() as batch:
            for (i, _), target in zip(found, targets, strict=True):
                m = ms.mesh(i)
                V = np.asarray(m.vertex_matrix(), dtype=np.float64)
                F = np.asarray(m.face_matrix(), dtype=np.int64)
                uv = _raw_uv(m)
                scalars = {"quality": m.vertex_scalar_array()} if m.has_vertex_scalar() else None
                write_mesh(batch.path(out / target), V, F, uv=uv, vertex_scalars=scalars)
            batch.write_json(out / "results.json", named)
            folder.claim(*targets, "results.json")
    for item in named:
        print(f"{item['filter']}: {json.dumps(item['result'], default=str)}")
    print(f"wrote {len(targets)} layers to {out}")
    return 0


def _raw_uv(m):
    """Per-vertex ``(u0, u1)`` as ``tubecorr parametrize`` writes them (raw cylinder
    parameters, u0 in [0, 2 pi), u1 in [0, h]) where a filter stored them, else the
    texture coordinates."""
    import numpy as np
    import pymeshlab

    try:
        return np.column_stack([
            m.vertex_custom_scalar_attribute_array("u0"),
            m.vertex_custom_scalar_attribute_array("u1"),
        ])
    except pymeshlab.PyMeshLabException:  # no such attribute
        return m.vertex_tex_coord_matrix() if m.has_vertex_tex_coord() else None
