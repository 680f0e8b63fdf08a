"""Generated meshes of the inputs users bring: bones with handles, Y tubes, slivers.

Built from implicit solids with libigl's marching cubes, so each has a known
topology: ``handled_capsule`` is a closed capsule with ``n_handles`` small
arches (genus = n_handles) and an optional speck; ``y_tube`` a closed
Y-shaped tube (genus 0, three tips).
"""

from __future__ import annotations

import igl
import numpy as np

from igl_tubecorr.mesh._topology import face_components, remove_unreferenced
from igl_tubecorr.mesh.repair import repair_mesh


def _segment_sdf(P, a, b, r):
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    t = np.clip((P - a) @ ab / (ab @ ab), 0, 1)
    return np.linalg.norm(P - (a + t[:, None] * ab), axis=1) - r


def _ring_sdf(P, center, R, r):
    """Torus in the xz plane (axis y) around ``center``."""
    q = P - np.asarray(center, float)
    rho = np.hypot(q[:, 0], q[:, 2]) - R
    return np.hypot(rho, q[:, 1]) - r


def implicit_mesh(sdf, lo, hi, pitch):
    """Largest-or-all components of the zero level set of ``sdf`` on a grid."""
    # a grid offset by irrational fractions of the pitch: no grid point on the analytic
    # surface, so marching cubes makes no near-coincident vertices
    lo = np.asarray(lo, float) - pitch * np.array([0.3183, 0.2718, 0.1414])
    hi = np.asarray(hi, float)
    n = np.ceil((hi - lo) / pitch).astype(int) + 1
    axes = [lo[k] + pitch * np.arange(n[k]) for k in range(3)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    GV = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    S = sdf(GV)
    S[np.abs(S) < 1e-9 * pitch] = 1e-9 * pitch  # exact zeros make MC drop faces
    V, F, _ = igl.marching_cubes(S, GV, int(n[0]), int(n[1]), int(n[2]), 0.0)
    V, F = np.asarray(V, float), np.asarray(F, np.int64)
    V, F, _ = repair_mesh(V, F)  # the rare zero-area face, without leaving a hole
    from igl_tubecorr.mesh.orient import signed_volume

    if signed_volume(V, F) < 0:
        F = F[:, [0, 2, 1]]
    return np.ascontiguousarray(V), np.ascontiguousarray(F)


def handled_capsule(n_handles=2, *, speck=True, length=8.0, radius=1.0, pitch=0.1):
    """A closed straight capsule along z with ``n_handles`` arches on its side (genus n)."""
    zs = np.linspace(0.3 * length, 0.7 * length, n_handles) if n_handles else []

    def sdf(P):
        d = _segment_sdf(P, (0, 0, 0), (0, 0, length), radius)
        for k, z0 in enumerate(zs):
            ang = 2 * np.pi * k / max(n_handles, 1)
            c = (radius * np.cos(ang), radius * np.sin(ang), z0)
            Q = P.copy()
            # rotate so the ring's plane contains the radial direction of angle ang
            Q[:, 0] = P[:, 0] * np.cos(ang) + P[:, 1] * np.sin(ang)
            Q[:, 1] = -P[:, 0] * np.sin(ang) + P[:, 1] * np.cos(ang)
            d = np.minimum(d, _ring_sdf(Q, (radius, 0, z0), 0.5 * radius, 0.18 * radius))
            del c
        if speck:
            d = np.minimum(d, np.linalg.norm(P - [2.5 * radius, 0, 0.5 * length], axis=1)
                           - 0.25 * radius)
        return d

    pad = 0.5 * radius + 2 * pitch
    lo = [-2 * radius - pad, -2 * radius - pad, -radius - pad]
    hi = [3 * radius + pad, 2 * radius + pad, length + radius + pad]
    return implicit_mesh(sdf, lo, hi, pitch)


def y_tube(*, arm=4.0, radius=0.5, angle=35.0, pitch=0.1):
    """A closed Y-shaped tube: a trunk along -z and two arms (an aortic bifurcation)."""
    a = np.radians(angle)
    tips = [(0, 0, -arm), (arm * np.sin(a), 0, arm * np.cos(a)),
            (-arm * np.sin(a), 0, arm * np.cos(a))]

    def sdf(P):
        return np.min([_segment_sdf(P, (0, 0, 0), t, radius) for t in tips], axis=0)

    pad = radius + 2 * pitch
    lo = [-arm * np.sin(a) - pad, -pad, -arm - pad]
    hi = [arm * np.sin(a) + pad, pad, arm * np.cos(a) + pad]
    return implicit_mesh(sdf, lo, hi, pitch)


def genus(V, F):
    """Genus of each component of a closed mesh (list)."""
    n_c, label = face_components(F, len(V))
    out = []
    for c in range(n_c):
        Fc = F[label == c]
        Vc, Fc, _ = remove_unreferenced(V, Fc)
        E = np.unique(np.sort(np.concatenate([Fc[:, [0, 1]], Fc[:, [1, 2]], Fc[:, [2, 0]]]), 1),
                      axis=0)
        chi = len(Vc) - len(E) + len(Fc)
        out.append((2 - chi) // 2)
    return out
