"""Small analytic meshes for the tests and docstring examples of the mesh stage.

Not part of the public API: open tubes (optionally bent), closed capsules
along a curve (bone-like closed shapes that need puncturing), spheres and
tori. All are outward oriented.
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr.mesh.orient import signed_volume


def _frame(curve, t):
    """Points, and two unit normals of a curve ``t -> (k, 3)`` (parallel-ish frame)."""
    P = curve(t)
    T = np.gradient(P, t, axis=0)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0]) if abs(T[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    N = np.empty_like(T)
    n = ref - T[0] * (ref @ T[0])
    for k in range(len(t)):  # rotation-minimizing frame by projection
        n = n - T[k] * (n @ T[k])
        n /= np.linalg.norm(n)
        N[k] = n
    B = np.cross(T, N)
    return P, N, B


def straight(length=4.0):
    return lambda t: np.column_stack([0 * t, 0 * t, length * t])


def bent(length=4.0, bend=1.0):
    """A planar arc of total turning angle ``bend`` radians."""
    if bend == 0:
        return straight(length)
    R = length / bend
    return lambda t: np.column_stack([R * (1 - np.cos(bend * t)), 0 * t, R * np.sin(bend * t)])


def s_shape(length=4.0, amplitude=0.4):
    """A clavicle-like S curve."""
    return lambda t: np.column_stack(
        [amplitude * np.sin(2 * np.pi * t), 0.3 * amplitude * np.cos(np.pi * t), length * t]
    )


def tube(n_around=32, n_along=20, *, radius=1.0, curve=None):
    """Open tube: ring ``j`` of ``n_around`` vertices at ``curve(j / (n_along - 1))``.

    Vertex ``j * n_around + i``; outward oriented; two boundary loops.
    """
    curve = straight() if curve is None else curve
    t = np.linspace(0.0, 1.0, n_along)
    P, N, B = _frame(curve, t)
    phi = 2 * np.pi * np.arange(n_around) / n_around
    V = (
        P[:, None, :]
        + radius * (np.cos(phi)[None, :, None] * N[:, None, :])
        + radius * (np.sin(phi)[None, :, None] * B[:, None, :])
    ).reshape(-1, 3)
    F = _grid_faces(n_around, n_along)
    return _outward(np.ascontiguousarray(V), F)


def _grid_faces(n_around, n_rings, offset=0):
    i, j = np.meshgrid(np.arange(n_around), np.arange(n_rings - 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    i1 = (i + 1) % n_around
    a, b = j * n_around + i, j * n_around + i1
    c, d = (j + 1) * n_around + i1, (j + 1) * n_around + i
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return (F + offset).astype(np.int64)


def closed_tube(n_around=32, n_along=30, *, radius=1.0, curve=None):
    """Closed genus-0 capsule swept along ``curve`` (rounded ends, a pole at each end).

    ``radius`` is a number or a function of the curve parameter ``t`` in ``[0, 1]``
    (e.g. :func:`bone_radius` for bulbous, bone-like ends).
    """
    curve = straight() if curve is None else curve
    theta = np.linspace(0.0, np.pi, n_along + 2)[1:-1]
    # arc parameter runs over [0, 1]; ends rounded by r = radius * sin(theta)^(1/2)
    t = 0.5 * (1 - np.cos(theta))
    tt = np.concatenate([[0.0], t, [1.0]])
    P, N, B = _frame(curve, tt)
    T = np.gradient(P, tt, axis=0)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    scale = radius(t) if callable(radius) else radius
    r = scale * np.sqrt(np.sin(theta))
    phi = 2 * np.pi * np.arange(n_around) / n_around
    ring = (
        P[1:-1, None, :]
        + r[:, None, None] * np.cos(phi)[None, :, None] * N[1:-1, None, :]
        + r[:, None, None] * np.sin(phi)[None, :, None] * B[1:-1, None, :]
    ).reshape(-1, 3)
    r_end = radius(np.array([0.0, 1.0])) if callable(radius) else np.array([radius, radius])
    south = P[0] - 0.3 * r_end[0] * T[0]
    north = P[-1] + 0.3 * r_end[1] * T[-1]
    V = np.vstack([south, ring, north])
    F = [_grid_faces(n_around, n_along, offset=1)]
    i = np.arange(n_around)
    i1 = (i + 1) % n_around
    F.append(np.column_stack([np.zeros(n_around, int), 1 + i1, 1 + i]))
    top = 1 + (n_along - 1) * n_around
    F.append(np.column_stack([np.full(n_around, len(V) - 1), top + i, top + i1]))
    return _outward(np.ascontiguousarray(V), np.concatenate(F).astype(np.int64))


def bone_radius(shaft=0.5, head=1.2, width=0.12):
    """Radius profile of a long bone: a thin shaft with bulbous heads at both ends."""

    def r(t):
        t = np.asarray(t, dtype=np.float64)
        bumps = np.exp(-((t / width) ** 2)) + 0.8 * np.exp(-(((1 - t) / width) ** 2))
        return shaft + (head - shaft) * bumps

    return r


def sphere(subdivisions=3, radius=1.0):
    import trimesh  # 1+ s to import (-X importtime): only for formats it reads

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def torus(n_major=32, n_minor=16, R=2.0, r=0.5):
    u = 2 * np.pi * np.arange(n_major) / n_major
    v = 2 * np.pi * np.arange(n_minor) / n_minor
    uu, vv = (g.ravel() for g in np.meshgrid(u, v, indexing="ij"))
    V = np.column_stack(
        [(R + r * np.cos(vv)) * np.cos(uu), (R + r * np.cos(vv)) * np.sin(uu), r * np.sin(vv)]
    )
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    i, j = i.ravel(), j.ravel()
    i1, j1 = (i + 1) % n_major, (j + 1) % n_minor
    a, b, c, d = i * n_minor + j, i1 * n_minor + j, i1 * n_minor + j1, i * n_minor + j1
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return _outward(V, F.astype(np.int64))


def _outward(V, F):
    """Flip all faces if the (cap-closed) signed volume is negative."""
    if signed_volume(V, F) < 0:
        F = np.ascontiguousarray(F[:, [0, 2, 1]])
    return V, F
