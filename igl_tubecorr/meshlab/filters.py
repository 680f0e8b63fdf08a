"""igl_tubecorr's filters, acting on a :class:`pymeshlab.MeshSet`.

Each filter calls the library's own stage (imported when the filter runs), so
a filter gives exactly what the Python API gives. Layers made by a filter
are labelled ``<source label>_<what>``; the correspondence filter labels its
layers ``corr_<source label>`` and the model filters use those layers.

pymeshlab cannot add per-vertex texture coordinates or scalars to an existing
layer, so ``compute_*`` filters *replace* the current layer by a copy that
carries them (same label, same vertices and faces, moved to the end of the
layer list and made current).
"""

from __future__ import annotations

import igl
import numpy as np
import pymeshlab

from igl_tubecorr._geometry import TWO_PI, kabsch
from igl_tubecorr.bspline import CylinderGrid, fit_mesh
from igl_tubecorr.errors import OptionError, TubecorrError
from igl_tubecorr.mesh import boundary_loops, check_mesh, load_mesh, puncture
from igl_tubecorr.mesh.puncturing import tube_length
from igl_tubecorr.meshlab._registry import Param, register
from igl_tubecorr.parametrization import distortion, parametrize

CORR_PREFIX = "corr_"
PAPER = "Huysmans et al., 'Automatic Construction of Correspondences for Tubular Surfaces'"


# ----------------------------------------------------------------- helpers
def current_arrays(ms):
    """``(V, F)`` of the current layer, float64 / int64."""
    m = ms.current_mesh()
    V = np.ascontiguousarray(m.vertex_matrix(), dtype=np.float64)
    F = np.ascontiguousarray(m.face_matrix(), dtype=np.int64)
    return V, F


def layer_arrays(ms, mesh_id):
    m = ms.mesh(mesh_id)
    return (
        np.ascontiguousarray(m.vertex_matrix(), dtype=np.float64),
        np.ascontiguousarray(m.face_matrix(), dtype=np.int64),
    )


def layers(ms):
    """``[(id, label), ...]`` of every layer, in id order."""
    out = []
    i, found = 0, 0
    while found < ms.mesh_number():
        if ms.mesh_id_exists(i):
            out.append((i, ms.mesh(i).label()))
            found += 1
        i += 1
    return out


def make_mesh(V, F, *, uv=None, scalar=None):
    kw = {}
    if uv is not None:
        kw["v_tex_coords_matrix"] = np.ascontiguousarray(uv, dtype=np.float64)
    if scalar is not None:
        kw["v_scalar_array"] = np.ascontiguousarray(scalar, dtype=np.float64)
    return pymeshlab.Mesh(
        vertex_matrix=np.ascontiguousarray(V, dtype=np.float64),
        face_matrix=np.ascontiguousarray(F, dtype=np.int32),
        **kw,
    )


def replace_current(ms, V, F, *, uv=None, scalar=None, attributes=None):
    """Replace the current layer by ``(V, F)`` with the given per-vertex data.

    Texture coordinates and the vertex scalar that the layer already had are
    kept unless given anew (when the vertex count is unchanged), so filters
    that write different attributes can be chained.
    """
    m = ms.current_mesh()
    label = m.label()
    if m.vertex_number() == len(V):
        if uv is None and m.has_vertex_tex_coord():
            uv = m.vertex_tex_coord_matrix()
        if scalar is None and m.has_vertex_scalar():
            scalar = m.vertex_scalar_array()
    ms.delete_current_mesh()
    add_layer(ms, V, F, label, uv=uv, scalar=scalar, attributes=attributes)


def add_layer(ms, V, F, label, *, uv=None, scalar=None, attributes=None):
    """Add ``(V, F)`` as a new current layer called ``label``."""
    m = make_mesh(V, F, uv=uv, scalar=scalar)
    for name, values in (attributes or {}).items():
        m.add_vertex_custom_scalar_attribute(np.ascontiguousarray(values, dtype=np.float64), name)
    ms.add_mesh(m, label)
    return ms.current_mesh_id()


def _tube_length(ms):
    """Geodesic length between the tube's tips, the length :func:`igl_tubecorr.mesh.puncture`'s
    ``cap_fraction`` multiplies."""
    return float(tube_length(*current_arrays(ms)))


def _load_tube(ms, *, repair=False, largest_component=False):
    return load_mesh(current_arrays(ms), repair=repair, largest_component=largest_component)


def _parametrization(V, F, method, height, area_weight=None):
    opts = {}
    if method == "progressive" and area_weight is not None:
        opts["area_weight"] = area_weight
    return parametrize(V, F, method=method, height=height, **opts)


def _corr_layers(ms):
    """The layers made by the correspondence filter, with their source labels."""
    out = [(i, lab) for i, lab in layers(ms) if lab.startswith(CORR_PREFIX)]
    if len(out) < 2:
        raise OptionError(
            f"found {len(out)} corresponded layers (labelled '{CORR_PREFIX}*'); a shape model "
            "needs at least 2: run 'generate_tube_correspondence' on the MeshSet first"
        )
    return out


def _corr_population(ms):
    ids = _corr_layers(ms)
    arrays = [layer_arrays(ms, i) for i, _ in ids]
    F0 = arrays[0][1]
    for (_, lab), (_, F) in zip(ids, arrays, strict=True):
        if F.shape != F0.shape or not np.array_equal(F, F0):
            raise OptionError(
                f"layer {lab!r} does not share the common connectivity of the corresponded "
                "layers; re-run 'generate_tube_correspondence'"
            )
    return ids, np.stack([V for V, _ in arrays]), F0


def _gpa(X, iterations=20):
    """Generalized Procrustes (rigid) alignment of corresponded shapes ``(n, p, 3)``.

    Returns the aligned shapes and, per shape, ``(c, R)`` with
    ``aligned[i] = (X[i] - c_i) @ R_i``, so the same motion can move its mesh.
    """
    c = X.mean(axis=1)
    Y = X - c[:, None]
    R = np.repeat(np.eye(3)[None], len(X), axis=0)
    ref = Y[0]
    for _ in range(iterations):
        Rk, _ = kabsch(Y, np.broadcast_to(ref, Y.shape))  # Rk Y_i^T ~ ref^T
        R = Rk.transpose(0, 2, 1)
        aligned = np.einsum("npk,nkl->npl", Y, R)
        new_ref = aligned.mean(axis=0)
        if np.allclose(new_ref, ref, atol=1e-12 * (1 + np.abs(ref).max())):
            break
        ref = new_ref
    return aligned, c, R


# ----------------------------------------------------------------- filters
#: the parameters that several filters share
METHOD = Param("method", "enum", "harmonic", "Cylindrical parametrization: harmonic (linear, "
               "fast) or progressive (nonlinear, for tubes whose diameter varies a lot).",
               choices=("harmonic", "progressive"))
HEIGHT = Param("height", "float", TWO_PI, "Height h of the parameter cylinder C_h.")

@register(
    "get_tube_validation",
    params=(
        Param("repair", "bool", False, "Remove degenerate/duplicate faces and unreferenced "
              "vertices and re-orient faces before validating."),
        Param("largest_component", "bool", False, "Validate only the largest connected component."),
    ),
    description="Check that the current mesh is a tube: one component, Euler characteristic 0 "
    f"and exactly two boundary loops ({PAPER}, §3.1). Returns the findings; never raises for a "
    "bad mesh.",
    reads="current mesh: vertices, faces",
    writes="nothing (returns a dict)",
)
def _get_tube_validation(ms, *, repair, largest_component):
    V, F = current_arrays(ms)
    n_comp = int(igl.facet_components(F)[0]) if len(F) else 0
    out = {"n_vertices": int(len(V)), "n_faces": int(len(F)), "n_components": n_comp}
    try:
        if repair or largest_component:
            V, F = load_mesh((V, F), repair=repair, largest_component=largest_component)
        check_mesh(V, F)
    except TubecorrError as e:
        out.update(is_tube=False, message=str(e), error=type(e).__name__)
        return out
    loops = boundary_loops(V, F)
    message = "OK"
    if largest_component and n_comp > 1:
        message = (
            f"OK for the largest of {n_comp} components only; the layer itself is not a tube "
            "until the others are removed (meshing_keep_largest_component)"
        )
    out.update(
        is_tube=n_comp == 1 or not largest_component,
        message=message,
        boundary_loop_lengths=[int(len(lp)) for lp in loops],
    )
    if largest_component:
        out["largest_component_is_tube"] = True
    return out


@register(
    "meshing_keep_largest_component",
    params=(
        Param("repair", "bool", False, "Also remove degenerate/duplicate faces and unreferenced "
              "vertices and re-orient faces."),
    ),
    description="Keep only the largest connected component (by area, as load_mesh does: for "
    f"two-wall segmentations the outer wall) ({PAPER}, §3.1: a tube is one component).",
    reads="current mesh",
    writes="replaces the current mesh by its largest component",
)
def _meshing_keep_largest(ms, *, repair):
    V, F = current_arrays(ms)
    V2, F2 = load_mesh((V, F), largest_component=True, repair=repair, require_tube=False)
    replace_current(ms, V2, F2)
    return {"n_vertices": int(len(V2)), "n_faces": int(len(F2)), "removed_vertices":
            int(len(V) - len(V2))}


@register(
    "meshing_puncture_closed_surface",
    params=(
        Param("cap_depth", "distance", lambda ms: 0.05 * _tube_length(ms),
              "Geodesic radius of the cap removed at each end of the tube (absolute, or "
              "PercentageValue of the bounding-box diagonal). Default: 5% of the geodesic "
              "length between the tube's two tips."),
    ),
    description=f"Make a closed genus-0 mesh a tube by removing a small cap at each of its two "
    f"ends, the tips found by geodesic distance on the surface ({PAPER}, §7.1, the clavicles).",
    reads="current mesh",
    writes="replaces the current mesh by the punctured tube",
)
def _meshing_puncture(ms, *, cap_depth):
    length = _tube_length(ms)
    if not 0 < cap_depth < 0.5 * length:
        raise OptionError(
            f"cap_depth {cap_depth:g} must be positive and below half the geodesic length "
            f"between the tube's tips ({0.5 * length:g})"
        )
    V, F = current_arrays(ms)
    V2, F2 = puncture(V, F, cap_fraction=cap_depth / length)
    replace_current(ms, V2, F2)
    return {"n_vertices": int(len(V2)), "n_faces": int(len(F2)), "cap_fraction": cap_depth / length}


@register(
    "compute_texcoord_cylindrical_parametrization_per_vertex",
    params=(
        METHOD,
        HEIGHT,
    ),
    description=f"Cylindrical parametrization of a tube ({PAPER}, §3.1, Fig. 2). Texture "
    "coordinates are (u0 / 2pi, u1 / h) in [0, 1]^2; the raw coordinates are also stored as "
    "the per-vertex custom scalar attributes 'u0' and 'u1'.",
    reads="current mesh (a tube)",
    writes="per-vertex texture coordinates, custom attributes u0, u1",
)
def _compute_param(ms, *, method, height):
    if height <= 0:
        raise OptionError(f"height must be positive; got {height:g}")
    V, F = _load_tube(ms)
    p = _parametrization(V, F, method, height)
    uv = np.column_stack([p.u[:, 0] / TWO_PI, p.u[:, 1] / height])
    replace_current(ms, V, F, uv=uv, attributes={"u0": p.u[:, 0], "u1": p.u[:, 1]})
    return {"method": method, "height": height}


@register(
    "compute_scalar_parametrization_distortion_per_vertex",
    params=(
        Param("measure", "enum", "area", "area: log of the area ratio (3D vs parameter, "
              "normalized by the totals); angle: quasi-conformal ratio sigma1/sigma2.",
              choices=("area", "angle")),
        METHOD,
        HEIGHT,
    ),
    description=f"Per-vertex distortion of the cylindrical parametrization ({PAPER}, §3.1): the "
    "per-face measure averaged onto the vertices (area-weighted).",
    reads="current mesh (a tube)",
    writes="per-vertex scalar (the distortion), texture coordinates",
)
def _compute_distortion(ms, *, measure, method, height):
    V, F = _load_tube(ms)
    p = _parametrization(V, F, method, height)
    d = distortion(V, F, p.u)
    key = "log_area_ratio" if measure == "area" else "qc_ratio"
    per_face = np.asarray(d[key], dtype=np.float64)
    area = igl.doublearea(V, F)
    acc = np.zeros(len(V))
    w = np.zeros(len(V))
    for k in range(3):
        np.add.at(acc, F[:, k], area * per_face)
        np.add.at(w, F[:, k], area)
    scalar = acc / np.maximum(w, 1e-300)
    uv = np.column_stack([p.u[:, 0] / TWO_PI, p.u[:, 1] / height])
    replace_current(ms, V, F, uv=uv, scalar=scalar)
    return {"measure": measure, "min": float(scalar.min()), "max": float(scalar.max())}


@register(
    "generate_bspline_surface_approximation",
    params=(
        Param("grid_around", "int", 16, "Control points around (m_u0, eq. 4)."),
        Param("grid_along", "int", 17, "Knots along, both ends included (m_u1)."),
        Param("samples", "int", 10000, "Parameter locations m_p of the least-squares fit (eq. 6)."),
        METHOD,
        HEIGHT,
        Param("resolution", "int", 64, "Vertices around the output layer's triangulation."),
    ),
    description=f"Periodic cubic B-spline approximation of the parametrized tube ({PAPER}, §3.2, "
    "eqs. 3-6, Fig. 3), as a new layer on a regular triangulation of the cylinder.",
    reads="current mesh (a tube)",
    writes="new layer '<label>_bspline'; returns the RMS and maximum fit error",
)
def _generate_bspline(ms, *, grid_around, grid_along, samples, method, height, resolution):
    # the layers above cost 1 s to import (-X importtime): only for this filter
    from igl_tubecorr.correspondence.template import cylinder_template

    if grid_around < 3 or grid_along < 2 or samples < 1 or resolution < 3:
        raise OptionError("need grid_around >= 3, grid_along >= 2, samples >= 1, resolution >= 3")
    label = ms.current_mesh().label()
    V, F = _load_tube(ms)
    p = _parametrization(V, F, method, height)
    surface, err = fit_mesh(V, F, p.u, CylinderGrid(grid_around, grid_along, height),
                            n_samples=samples)
    U, T = cylinder_template(height, n_around=resolution)
    add_layer(ms, surface.evaluate(U), T, f"{label}_bspline",
              uv=np.column_stack([U[:, 0] / TWO_PI, U[:, 1] / height]))
    return {"rms": float(err["rms"]), "max": float(err["max"])}


@register(
    "generate_tube_correspondence",
    params=(
        Param("levels", "int", 3, "Resolution levels of the nonrigid optimization (§6)."),
        HEIGHT,
        Param("noise_sd", "distance", None, "Expected noise standard deviation; lambda_c = "
              "noise_sd^2 (eq. 15). Absolute or PercentageValue of the current mesh's "
              "bounding-box diagonal. Default: 1% of the population's RMS radius."),
        Param("alpha_rho", "float", 0.2, "Regularization factor of the reparametrizations "
              "(eq. 29)."),
        METHOD,
        Param("resolution", "int", 64, "Vertices around the common triangulation."),
        Param("visible_only", "bool", True, "Use only the visible layers."),
        Param("puncture", "bool", False, "Puncture closed genus-0 layers into tubes first."),
        Param("largest_component", "bool", False, "Keep each layer's largest component."),
    ),
    description=f"MDL correspondence of all tubes in the MeshSet ({PAPER}, §5-6): rigid "
    "alignment then multiresolution B-spline reparametrization minimizing Thodberg's "
    "description length. Adds one layer per shape, all on one common triangulation (vertex k "
    "is the same point on every shape), in each input's own pose. Each layer carries the "
    "correspondence coordinates as texture coordinates (u0 / 2pi, u1 / h), saved to PLY as "
    "texture_u, texture_v, and the model's local variability (per-point standard deviation) "
    "as vertex quality, the names 'tubecorr export --to meshlab' writes.",
    reads="every (visible) layer that is not already a corresponded layer",
    writes="new layers 'corr_<label>' with texture coordinates (texture_u, texture_v: "
    "correspondence coordinates) and vertex quality (local variability); returns the MDL per "
    "stage",
)
def _generate_correspondence(ms, *, levels, height, noise_sd, alpha_rho, method, resolution,
                             visible_only, puncture, largest_component):
    from igl_tubecorr.correspondence import correspond  # 1 s (-X importtime), only for this filter

    src = [(i, lab) for i, lab in layers(ms) if not lab.startswith(CORR_PREFIX)]
    if visible_only:
        src = [(i, lab) for i, lab in src if ms.mesh(i).is_visible()]
    if len(src) < 2:
        raise OptionError(f"found {len(src)} input layers; a correspondence needs at least 2 tubes")
    meshes = [layer_arrays(ms, i) for i, _ in src]
    names = [lab for _, lab in src]
    lambda_c = None if noise_sd is None else noise_sd**2
    result = correspond(meshes, names=names, height=height, levels=levels, lambda_c=lambda_c,
                        alpha_rho=alpha_rho, method=method, template=(resolution, None),
                        puncture=puncture, largest_component=largest_component)
    from igl_tubecorr.export import local_variability, texture_coords  # only for this filter

    faces = result.faces if hasattr(result, "faces") else result.template_faces
    uv = texture_coords(result.template_u, result.height)
    quality = local_variability(result.model())
    for k, lab in enumerate(result.names):
        add_layer(ms, result.corresponded(k), faces, f"{CORR_PREFIX}{lab}", uv=uv,
                  scalar=quality)
    return {"mdl": result.info.get("mdl", {}), "n_shapes": len(names)}


@register(
    "generate_shape_model_mean_and_modes",
    params=(
        Param("modes", "int", 3, "Number of modes to show."),
        Param("sd", "float", 3.0, "Standard deviations along each mode (mean +- sd sqrt(lambda))."),
    ),
    description=f"The point distribution model of the corresponded layers ({PAPER}, §4.1, "
    "eqs. 7-14, Fig. 6): the mean shape and the shapes at mean +- sd sqrt(lambda_i) for the "
    "first modes, as new layers (aligned by generalized Procrustes), with the corresponded "
    "layers' texture coordinates (texture_u, texture_v) and the local variability "
    "(per-point standard deviation) as vertex quality.",
    reads="the layers 'corr_*' (common connectivity)",
    writes="new layers 'model_mean', 'model_mode<i>_minus', 'model_mode<i>_plus' with texture "
    "coordinates and vertex quality (local variability)",
)
def _generate_model(ms, *, modes, sd):
    from igl_tubecorr.model import ShapeModel  # a layer above: only for this filter

    if modes < 1:
        raise OptionError(f"modes must be at least 1; got {modes}")
    from igl_tubecorr.export import local_variability  # a layer above: only for this filter

    ids, X, F = _corr_population(ms)
    model = ShapeModel(faces=F).fit(_gpa(X)[0])
    first = ms.mesh(ids[0][0])
    uv = first.vertex_tex_coord_matrix() if first.has_vertex_tex_coord() else None
    quality = local_variability(model)
    add_layer(ms, model.mean_, F, "model_mean", uv=uv, scalar=quality)
    shown = min(modes, model.n_modes_)
    for i in range(shown):
        b = np.zeros(i + 1)
        for sign, tag in ((-1, "minus"), (1, "plus")):
            b[i] = sign * sd * np.sqrt(model.eigenvalues_[i])
            add_layer(ms, model.reconstruct(b), F, f"model_mode{i + 1}_{tag}", uv=uv,
                      scalar=quality)
    return {
        "variances": model.variances_.tolist(),
        "modes_for_99": model.n_modes_for(0.99),
        "modes_shown": shown,
    }


@register(
    "get_shape_model_quality_measures",
    params=(
        Param("max_modes", "int", 5, "Largest number of modes m evaluated."),
        Param("samples", "int", 200, "Random model samples for the specificity (eq. 40)."),
        Param("seed", "int", 0, "Seed of the random samples."),
    ),
    description=f"Compactness, reconstruction, generalization and specificity of the model of "
    f"the corresponded layers ({PAPER}, §7.2, eqs. 37-40), distances always to the input "
    "layers (never to landmarks).",
    reads="the layers 'corr_<label>' and their input layers '<label>'",
    writes="nothing (returns a dict)",
)
def _get_quality(ms, *, max_modes, samples, seed):
    from igl_tubecorr.evaluation import evaluate_correspondence  # only for this filter

    ids, X, F = _corr_population(ms)
    by_label = {lab: i for i, lab in layers(ms)}
    meshes = []
    for _, lab in ids:
        src = lab[len(CORR_PREFIX):]
        if src not in by_label:
            raise OptionError(f"input layer {src!r} of {lab!r} is missing from the MeshSet")
        meshes.append(layer_arrays(ms, by_label[src]))
    # corresponded layers are in each input's own pose, like the input layers: align the
    # corresponded shapes and move each input mesh by its shape's motion
    aligned, c, R = _gpa(X)
    meshes = [((V - c[k]) @ R[k], Fk) for k, (V, Fk) in enumerate(meshes)]
    return evaluate_correspondence(aligned, F, meshes, max_modes=max_modes, n_samples=samples,
                                   rng=seed)
