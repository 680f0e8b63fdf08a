"""A small bone-phantom shape model from the ideal correspondence, and crops (issue 26).

Shared by the partial-fit tests of the library and of the CLI.
"""

import functools

import numpy as np
import trimesh

from igl_tubecorr.evaluation._geometry import generalized_procrustes
from igl_tubecorr.model import ShapeModel
from igl_tubecorr.phantoms.bones import _meridian, make_bones


def closed_grid(n_around, n_rings):
    """Faces of ``n_rings`` rings of ``n_around`` vertices (ring-major, from vertex 1)
    closed by a pole at each end (vertex 0 the foot, the last the head), outward."""
    F = []
    ring = lambda r: 1 + r * n_around + np.arange(n_around)  # noqa: E731
    a0 = ring(0)
    F += [[0, a0[(k + 1) % n_around], a0[k]] for k in range(n_around)]
    for r in range(n_rings - 1):
        a, b = ring(r), ring(r + 1)
        for k in range(n_around):
            k1 = (k + 1) % n_around
            F += [[a[k], a[k1], b[k1]], [a[k], b[k1], b[k]]]
    top = 1 + n_rings * n_around
    a = ring(n_rings - 1)
    F += [[top, a[k], a[(k + 1) % n_around]] for k in range(n_around)]
    return np.asarray(F, dtype=np.int64)


def ideal_bone_points(shape, n_around, n_rings):
    """Points of a bone at equal fractions of its meridian's arc length and equal angles
    (the ideal correspondence), in its local frame (axis z, head at +z)."""
    z_tab, _, S = _meridian(shape)
    s = np.linspace(0, S[-1], n_rings + 2)[1:-1]
    z = np.interp(s, S, z_tab)
    th = 2 * np.pi * np.arange(n_around) / n_around
    ring = shape.evaluate(np.repeat(z, n_around), np.tile(th, n_rings))
    return np.concatenate([[[0, 0, -shape.half]], ring, [[0, 0, shape.half]]])


def local_z(pop, i, V):
    """Axis coordinate of ``V`` (file frame of shape ``i``) as a fraction of the length,
    0 at the foot tip, 1 at the head tip."""
    loc = (V - pop.translations[i]) @ pop.rotations[i]
    return loc[:, 2] / pop.shapes[i].length + 0.5


def crop(V, F, keep):
    """The faces whose three vertices are kept, re-indexed: ``(V', F')``."""
    fk = keep[F].all(axis=1)
    used = np.unique(F[fk])
    remap = -np.ones(len(V), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return V[used], remap[F[fk]]


@functools.cache
def bone_model(n_around=20, n_rings=24):
    """(population, faces, posed truth points (n, n_t, 3), model of all but the last)."""
    pop = make_bones(7, seed=3, n_vertices=1500)
    faces = closed_grid(n_around, n_rings)
    truth = np.stack([ideal_bone_points(s, n_around, n_rings) @ R.T + t
                      for s, R, t in zip(pop.shapes, pop.rotations, pop.translations,
                                         strict=True)])
    aligned, _ = generalized_procrustes(truth[:-1])
    model = ShapeModel(faces=faces).fit(aligned)
    return pop, faces, truth, model


def held_out_surface(pop, faces, truth, i=-1):
    """The held-out shape's true surface, finer than the model's triangulation (two
    midpoint subdivisions of its ideal points) and its axis fraction per vertex."""
    tm = trimesh.Trimesh(truth[i], faces, process=False).subdivide().subdivide()
    V, F = np.asarray(tm.vertices), np.asarray(tm.faces, dtype=np.int64)
    return V, F, local_z(pop, len(pop) + i if i < 0 else i, V)
