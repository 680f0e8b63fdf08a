"""Angle and area distortion of a cylinder parametrization.

Per face, the parametrization is an affine map from the 3D triangle to the
unrolled parameter triangle; its Jacobian ``J`` (2 x 2, in an orthonormal
frame of the triangle's plane) has singular values ``s1 >= s2``:

- the *quasi-conformal ratio* ``s1 / s2`` (1 for an angle-preserving map)
  measures angle distortion;
- the *log area ratio* ``log((A_u / sum A_u) / (A_x / sum A_x))`` (0 for an
  area-preserving map, up to a global scale) measures area distortion; its
  spread is what crowds or starves regions of landmarks (paper §3.1).

Summaries are weighted by the 3D face areas, so they do not depend on the
mesh's resolution.
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr.parametrization._common import as_mesh, as_u, face_u


def face_jacobians(V, F, u):
    """Per-face Jacobians of the map from the surface to the unrolled ``(u0, u1)`` plane.

    Parameters
    ----------
    V : (n_v, 3) float
    F : (n_f, 3) int
    u : (n_v, 2) float

    Returns
    -------
    J : (n_f, 2, 2) float64
        ``du = J @ dx`` with ``dx`` in the orthonormal frame ``(e1, e2)`` of
        each face (``e1`` along its first edge, ``e2`` completing it
        counter-clockwise about the face normal).
    area3 : (n_f,) float64
        Face areas in 3D.
    """
    X = V[F]
    a = X[:, 1] - X[:, 0]
    b = X[:, 2] - X[:, 0]
    n = np.cross(a, b)
    area2 = np.linalg.norm(n, axis=1)
    la = np.linalg.norm(a, axis=1)
    e1 = a / np.maximum(la, 1e-300)[:, None]
    e2 = np.cross(n / np.maximum(area2, 1e-300)[:, None], e1)
    Q = np.zeros((len(F), 2, 2))  # columns: local coordinates of edges a, b
    Q[:, 0, 0] = la
    Q[:, 0, 1] = np.einsum("ij,ij->i", b, e1)
    Q[:, 1, 1] = np.einsum("ij,ij->i", b, e2)
    Fu = face_u(F, u)
    P = np.stack([Fu[:, 1] - Fu[:, 0], Fu[:, 2] - Fu[:, 0]], axis=2)  # (n_f, 2, 2)
    det = Q[:, 0, 0] * Q[:, 1, 1]
    safe = np.where(det != 0, det, 1.0)
    Qinv = np.zeros_like(Q)
    Qinv[:, 0, 0] = Q[:, 1, 1] / safe
    Qinv[:, 0, 1] = -Q[:, 0, 1] / safe
    Qinv[:, 1, 1] = Q[:, 0, 0] / safe
    return P @ Qinv, 0.5 * area2


def _weighted_quantile(x, w, q):
    order = np.argsort(x)
    x, w = x[order], w[order]
    c = np.cumsum(w)
    if c[-1] <= 0:
        return float("nan")
    return float(np.interp(q * c[-1], c, x))


def distortion(V, F, u):
    """Angle and area distortion of ``u`` on the mesh ``(V, F)``.

    Parameters
    ----------
    V : (n_v, 3) float
    F : (n_f, 3) int
    u : (n_v, 2) float
        Cylinder parameters (``u0`` wrapped; faces are unrolled seam-aware).

    Returns
    -------
    dict
        Per face: ``"qc_ratio"`` ``(n_f,)`` (``s1/s2 >= 1``; ``inf`` for a
        degenerate image), ``"log_area_ratio"`` ``(n_f,)`` (NaN where the image
        is flipped or degenerate), ``"flipped"`` ``(n_f,)`` bool (non-positive
        signed area). Summary floats (3D-area weighted, over the faces that are
        not flipped): ``"qc_mean"``, ``"qc_p95"``, ``"qc_max"``,
        ``"log_area_std"``, ``"log_area_p95"`` (95th percentile of
        ``|log area ratio|``), and ``"n_flipped"`` (int), ``"n_faces"``.

    Examples
    --------
    >>> import numpy as np
    >>> from igl_tubecorr.correspondence.template import cylinder_template
    >>> U, F = cylinder_template(n_around=16, n_along=5)
    >>> V = np.column_stack([np.cos(U[:, 0]), np.sin(U[:, 0]), U[:, 1]])
    >>> d = distortion(V, F, U)
    >>> bool(d["qc_mean"] < 1.01), d["n_flipped"]
    (True, 0)
    """
    V, F = as_mesh(V, F)
    u = as_u(u, len(V))
    J, area3 = face_jacobians(V, F, u)
    s = np.linalg.svd(J, compute_uv=False)  # (n_f, 2), descending
    det = np.linalg.det(J)
    flipped = ~(det > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        qc = np.where(s[:, 1] > 0, s[:, 0] / s[:, 1], np.inf)
        area_u = np.abs(det) * area3
        ok = ~flipped & (area3 > 0)
        rel_u = area_u / area_u[ok].sum() if ok.any() else area_u
        rel_x = area3 / area3[ok].sum() if ok.any() else area3
        log_area = np.where(ok, np.log(rel_u / rel_x), np.nan)
    w = np.where(ok, area3, 0.0)
    if ok.any():
        qm = float((qc[ok] * w[ok]).sum() / w[ok].sum())
        la = log_area[ok]
        mean_la = (la * w[ok]).sum() / w[ok].sum()
        std_la = float(np.sqrt(((la - mean_la) ** 2 * w[ok]).sum() / w[ok].sum()))
        summary = {
            "qc_mean": qm,
            "qc_p95": _weighted_quantile(qc[ok], w[ok], 0.95),
            "qc_max": float(qc[ok].max()),
            "log_area_std": std_la,
            "log_area_p95": _weighted_quantile(np.abs(la), w[ok], 0.95),
        }
    else:
        summary = dict.fromkeys(("qc_mean", "qc_p95", "qc_max", "log_area_std",
                                 "log_area_p95"), float("nan"))
    return {
        "qc_ratio": qc,
        "log_area_ratio": log_area,
        "flipped": flipped,
        **summary,
        "n_flipped": int(flipped.sum()),
        "n_faces": int(len(F)),
    }


SUMMARY_KEYS = ("qc_mean", "qc_p95", "qc_max", "log_area_std", "log_area_p95", "n_flipped")


def summary(d):
    """The scalar entries of a :func:`distortion` result (for JSON or a table)."""
    return {k: d[k] for k in (*SUMMARY_KEYS, "n_faces")}


def format_summary(d):
    """One line: ``QC mean 1.05, p95 1.20 | log-area std 0.12, p95 |.| 0.25 | flipped 0``."""
    return (f"QC mean {d['qc_mean']:.3f}, p95 {d['qc_p95']:.3f}, max {d['qc_max']:.2f} | "
            f"log-area std {d['log_area_std']:.3f}, p95 |.| {d['log_area_p95']:.3f} | "
            f"flipped {d['n_flipped']} of {d['n_faces']}")
