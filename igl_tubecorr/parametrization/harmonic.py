"""Harmonic cylindrical parametrization (paper §3.1, the linear method of Fig. 2).

The axial coordinate ``u1`` is harmonic with ``u1 = 0`` on the start loop and
``u1 = h`` on the end loop; the angle ``u0`` is ``2pi`` times the harmonic
*angle function*: the potential of the harmonic 1-form with period 1 around
the tube and natural (Neumann) boundary conditions, i.e. the discrete
harmonic conjugate of ``u1`` up to scale. Both use libigl's intrinsic
Delaunay cotangent Laplacian (``igl.intrinsic_delaunay_cotmatrix``), whose
interior weights are non-negative even on obtuse meshes.

The angle function is computed with a *cut*: a dual path of faces from the
start loop to the end loop; the integer 1-form ``omega`` that is 1 on the
edges the path crosses (and on its two boundary edges) is closed, with
period 1 around the tube, and ``theta`` minimizes
``sum_ij w_ij (theta_j - theta_i - omega_ij)^2`` (a Poisson solve
``L theta = div_w omega``); then ``u0 = 2pi theta mod 2pi``. The cut is
taken in the intrinsic Delaunay triangulation itself (the triangulation
``L`` is built on); if that has multi-edges, the input mesh is cut instead and
the 1-form carried to the intrinsic edges by rounding the differences of a
first (plain cotangent) solution, ``round(theta_j - theta_i)``. Both solves
are sparse Cholesky factorizations (``igl.min_quad_with_fixed``).

Near-degenerate faces. The harmonic map can put three vertices on a line
(e.g. a vertex left with two intrinsic neighbours); faces with unrolled area
below ``tol.fold_margin`` of the mean also trigger the fallback, so the
decision does not hinge on rounding.

Bijectivity. The free-boundary harmonic map is usually one-to-one but not
guaranteed to be. The result is checked (seam-aware signed areas); if any
face is flipped, it is first *repaired locally*: the vertices within 2 (then
5) edge rings of the bad faces are re-solved as convex combinations of their
neighbours (clamped cotangent weights), everything else keeping its harmonic
value. If that does not give a one-to-one map, a global fallback is used:
the boundary ``u0`` of the first solution is made strictly monotone along
each loop and the interior of both coordinates is solved as a convex
combination of its neighbours with positive weights on the input mesh's own
edges. Such a map of the periodic
strip with monotone straight boundaries is an embedding of the strip's
universal cover (Tutte, Floater; Gortler, Gotsman & Thurston 2006 for the
periodic case). Weights are tried in the order clamped cotangent (closest to
harmonic), Floater's mean-value, uniform, and the first result without a
flipped face is kept: a face can still *look* flipped when a badly shaped
mesh makes the map shear an edge over more than half a turn, which the
per-vertex wrapped ``u0`` cannot represent (on very skinny test meshes
mean-value weights did that, uniform weights did not).

Boundary chords. An edge that is not a boundary edge but joins two vertices
of the same loop (e.g. the inner edge of an "ear" triangle whose three
corners are all on the loop) would put a face, or a region, flat onto the
line ``u1 = 0``. The endpoints of such chords are therefore left free
(Neumann) instead of fixed at ``u1 = 0`` / ``h``; the parametrized boundary is
then not exactly straight there (point location snaps, see
:mod:`~igl_tubecorr.parametrization.locate`).

See :mod:`igl_tubecorr.parametrization` for the conventions (ends, direction
and origin of ``u0``).
"""

from __future__ import annotations

import logging
import time

import igl
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order
from scipy.sparse.linalg import splu

from igl_tubecorr._geometry import TWO_PI, angle_diff, wrap_angle
from igl_tubecorr._tol import tol
from igl_tubecorr.errors import MeshError, OptionError, ParametrizationError
from igl_tubecorr.mesh import check_mesh
from igl_tubecorr.parametrization._common import (
    as_mesh,
    edges_of,
    face_u,
    flipped_faces,
    origin_vertex,
    signed_areas,
    tube_loops,
)
from igl_tubecorr.parametrization.result import CylinderParametrization

logger = logging.getLogger(__name__)

LAPLACIANS = ("intrinsic", "cotan")


def harmonic_parametrization(V, F, *, height=TWO_PI, laplacian="intrinsic", fallback="auto",
                             check=True, progress=False):
    """Harmonic map of a tube onto the cylinder ``C_h`` (paper §3.1).

    Parameters
    ----------
    V : (n_v, 3) float
    F : (n_f, 3) int
        A tube, faces consistently oriented (outward, as ``mesh.load_mesh``
        gives them).
    height : float, default=2pi
        Height ``h``: ``u1`` runs from 0 (start loop) to ``h`` (end loop).
    laplacian : {"intrinsic", "cotan"}, default="intrinsic"
        ``"intrinsic"``: libigl's intrinsic Delaunay cotangent Laplacian
        (non-negative weights); ``"cotan"``: the plain cotangent Laplacian.
    fallback : {"auto", "always", "never"}, default="auto"
        When to repair: only if the harmonic map flips a face (``"auto"``:
        local repairs first, then global convex-combination maps), always
        (a global convex-combination map with monotone fixed boundaries), or
        never (then a flipped result raises).
    check : bool, default=True
        Validate the tube (``mesh.check_mesh`` when available).
    progress : bool, default=False
        Unused (the solve is a few sparse factorizations); accepted for a
        uniform interface.

    Returns
    -------
    CylinderParametrization
        ``info`` holds ``"fallback"`` (``None``, ``"local2"``/``"local5"`` for a
        local repair, or the weights of the global fallback), ``"harmonic_flips"`` (flipped
        faces of the free harmonic map), ``"free_boundary_vertices"`` (chord
        endpoints left free) and ``"seconds"``.

    Raises
    ------
    ParametrizationError
        When the input is not a tube, or no one-to-one map was found.

    Examples
    --------
    >>> import numpy as np
    >>> from igl_tubecorr.correspondence.template import cylinder_template
    >>> U, F = cylinder_template(n_around=16, n_along=5)
    >>> V = np.column_stack([np.cos(U[:, 0]), np.sin(U[:, 0]), U[:, 1]])
    >>> p = harmonic_parametrization(V, F)
    >>> bool(p.flipped().any())
    False
    """
    del progress
    t0 = time.perf_counter()
    if laplacian not in LAPLACIANS:
        raise OptionError(f"laplacian={laplacian!r}; expected one of {LAPLACIANS}")
    if fallback not in ("auto", "always", "never"):
        raise OptionError(f"fallback={fallback!r}; expected 'auto', 'always' or 'never'")
    height = float(height)
    if not np.isfinite(height) or height <= 0:
        raise OptionError(f"height must be a positive number; got {height}")
    V, F = as_mesh(V, F)
    if check:
        check_tube(V, F)
    start, end = tube_loops(V, F)
    Vn = _normalized(V, F)
    n = len(V)

    fixed_start, fixed_end, free_bnd = _dirichlet_sets(F, start, end)
    fixed = np.concatenate([fixed_start, fixed_end])
    values = np.concatenate([np.zeros(len(fixed_start)), np.full(len(fixed_end), height)])

    if laplacian == "intrinsic":
        L, _, F_int = igl.intrinsic_delaunay_cotmatrix(Vn, F)
        L = sp.csc_matrix(L)
    else:
        L, F_int = sp.csc_matrix(igl.cotmatrix(Vn, F)), F

    u1 = _dirichlet_solve(L, fixed, values, n)

    # angle function: a dual cut on the triangulation L lives on (intrinsic edges); if that
    # triangulation has multi-edges, cut the input mesh and carry the 1-form over
    if _is_simple(F_int):
        theta = _neumann_solve(L, _cut_form(F_int, start, end, n))
    else:
        theta = _neumann_solve(sp.csc_matrix(igl.cotmatrix(Vn, F)), _cut_form(F, start, end, n))
        omega = _rounded_form(L, theta)
        if _is_closed(F_int, omega):
            theta = _neumann_solve(L, omega)
        else:  # an intrinsic edge too long to carry the cut: keep the input mesh's u0
            logger.warning("intrinsic triangulation too coarse to carry the cut; using cotan u0")
    u = _assemble(F, theta, u1, start, V)
    harmonic_flips = int(flipped_faces(F, u).sum())
    # near-degenerate faces also trigger the fallback, with a margin, so that
    # the decision does not depend on rounding (rigid-motion invariance)
    harmonic_bad = _n_bad(F, u, height)
    info = {"laplacian": laplacian, "harmonic_flips": harmonic_flips, "fallback": None,
            "free_boundary_vertices": int(len(free_bnd))}

    if fallback == "always" or (fallback == "auto" and harmonic_bad > 0):
        if harmonic_flips:
            logger.info("harmonic map flips %d faces; using the convex-combination fallback",
                        harmonic_flips)
        # first local repairs around the bad faces (keep the harmonic map elsewhere), then
        # global convex-combination maps; the first candidate without faces below
        # tol.fold_accept of the mean area wins, else the first without flipped faces, else
        # the harmonic map stays (and the check below raises)
        bad_faces = np.flatnonzero(_bad_faces(F, u, height))
        plans = [] if fallback == "always" else [("local", r) for r in LOCAL_RINGS]
        plans += [(kind, None) for kind in FALLBACK_WEIGHTS]
        candidates = []
        for kind, rings in plans:
            if rings is None:
                u_fb = _convex_fallback(Vn, F, u, fixed_start, fixed_end, height, start, V, kind)
            else:
                region = _grow(F, bad_faces, rings)
                u_fb = _convex_fallback(Vn, F, u, fixed_start, fixed_end, height, start, V,
                                        "clamped_cotan", region=region)
                kind = f"local{rings}"
            n_bad = _n_bad(F, u_fb, height, tol.fold_accept)
            n_flip = int(flipped_faces(F, u_fb).sum())
            logger.debug("fallback %s: %d flipped, %d degenerate faces", kind, n_flip, n_bad)
            candidates.append((kind, u_fb, n_bad, n_flip))
            if n_bad == 0:
                break
        good = [c for c in candidates if c[2] == 0] or [c for c in candidates if c[3] == 0]
        if good or fallback == "always":
            kind, u = (good or candidates)[0][:2]
            info["fallback"] = kind
    flips = int(flipped_faces(F, u).sum())
    info["flips"] = flips
    info["seconds"] = time.perf_counter() - t0
    if flips:
        raise ParametrizationError(
            f"the parametrization flips {flips} of {len(F)} faces (harmonic map: "
            f"{harmonic_flips}, also with every fallback); expected a one-to-one map. The "
            "mesh may have degenerate or badly shaped faces: try load_mesh(..., repair=True) "
            "or remeshing"
        )
    u[:, 1] = np.clip(u[:, 1], 0.0, height)
    return CylinderParametrization(u=u, height=height, method="harmonic", F=F,
                                   start_loop=start, end_loop=end, V=V, info=info)


# -- validation and conventions ------------------------------------------------------------


#: rings of neighbours re-solved around bad faces by the local repairs, in order
LOCAL_RINGS = (2, 5)


def _bad_faces(F, u, height, fraction=None):
    """Faces flipped or nearly degenerate (area at most ``fraction`` of the mean,
    default ``tol.fold_margin``)."""
    if fraction is None:
        fraction = tol.fold_margin
    return signed_areas(face_u(F, u)) <= fraction * TWO_PI * height / len(F)


def _n_bad(F, u, height, fraction=None):
    return int(_bad_faces(F, u, height, fraction).sum())


def check_tube(V, F):
    """Raise :class:`ParametrizationError` unless ``(V, F)`` is a tube.

    Runs :func:`igl_tubecorr.mesh.check_mesh`; its specific error is chained.
    """
    try:
        check_mesh(V, F)
    except MeshError as e:
        raise ParametrizationError(f"cannot parametrize: {e}") from e


def _normalized(V, F):
    """``V`` centered on its area centroid and scaled to unit RMS radius (for invariance)."""
    A = igl.doublearea(V, F)
    c = (A[:, None] * V[F].mean(axis=1)).sum(axis=0) / A.sum()
    X = V - c
    s = np.sqrt((X**2).sum(axis=1).mean())
    return np.ascontiguousarray(X / (s if s > 0 else 1.0))


def _dirichlet_sets(F, start, end):
    """Fixed vertices of each loop and the chord endpoints left free."""
    n = int(F.max()) + 1
    loop_id = np.full(n, -1)
    loop_id[start] = 0
    loop_id[end] = 1
    H = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.minimum(H[:, 0], H[:, 1]) * n + np.maximum(H[:, 0], H[:, 1])
    ukey, counts = np.unique(key, return_counts=True)
    ukey = ukey[counts == 2]
    interior = np.column_stack([ukey // n, ukey % n])
    same = (loop_id[interior[:, 0]] >= 0) & (loop_id[interior[:, 0]] == loop_id[interior[:, 1]])
    free = np.unique(interior[same].ravel())
    is_free = np.zeros(n, bool)
    is_free[free] = True
    fs, fe = start[~is_free[start]], end[~is_free[end]]
    if len(fs) < 2 or len(fe) < 2:
        raise ParametrizationError(
            "a boundary loop has fewer than 2 vertices not on a chord of the loop; the tube's "
            "ends are too coarsely meshed to parametrize (refine the mesh)")
    return fs, fe, free


# -- linear solves ------------------------------------------------------------------------------


def _factor(A):
    """Sparse LU of a (non-symmetric) M-matrix."""
    return splu(sp.csc_matrix(A), permc_spec="COLAMD")


def _dirichlet_solve(L, fixed, values, n):
    """Harmonic function with ``x[fixed] = values``, Neumann elsewhere on the boundary.

    Minimizes the Dirichlet energy ``-x^T L x / 2`` (libigl ``min_quad_with_fixed``,
    a sparse Cholesky).
    """
    Z = igl.min_quad_with_fixed(sp.csc_matrix(-L), np.zeros((n, 1)), fixed.astype(np.int64),
                                np.asarray(values, dtype=np.float64).reshape(-1, 1))
    return np.asarray(Z).ravel()


def _neumann_solve(L, omega):
    """Minimize ``sum_ij w_ij (theta_j - theta_i - omega_ij)^2`` with ``theta[0] = 0``.

    ``omega`` is an antisymmetric sparse ``(n, n)`` integer 1-form on ``L``'s
    edges; the normal equations are ``L theta = b``, ``b_i = sum_j w_ij omega_ij``.
    """
    W = L - sp.diags(L.diagonal())
    b = np.asarray(W.multiply(omega).sum(axis=1)).ravel()
    Z = igl.min_quad_with_fixed(sp.csc_matrix(-L), b.reshape(-1, 1), np.array([0], np.int64),
                                np.zeros((1, 1)))
    return np.asarray(Z).ravel()


def _is_simple(F):
    """Whether every edge of ``F`` is used at most once per direction and by at most 2 faces."""
    n = int(F.max()) + 1
    H = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    if np.any(H[:, 0] == H[:, 1]):
        return False
    directed = H[:, 0] * n + H[:, 1]
    if len(np.unique(directed)) != len(directed):
        return False
    und = np.minimum(H[:, 0], H[:, 1]) * n + np.maximum(H[:, 0], H[:, 1])
    return bool(np.unique(und, return_counts=True)[1].max() <= 2)


def _cut_form(F, start, end, n):
    """Integer closed 1-form (antisymmetric ``(n, n)``) of a dual cut from ``start`` to ``end``.

    The cut is a shortest dual path (BFS over face adjacency) from a face with
    a boundary edge on ``start`` to a face with one on ``end``; every edge it
    crosses (including those two boundary edges) gets +1 in the direction
    the leaving face traverses it.
    """
    TT, _ = igl.triangle_triangle_adjacency(F)
    TT = np.asarray(TT)
    nf = len(F)
    on_start = np.zeros(n, bool)
    on_start[start] = True
    on_end = np.zeros(n, bool)
    on_end[end] = True
    a, b = F, np.roll(F, -1, axis=1)  # edge k of face f: F[f,k] -> F[f,k+1]
    bnd = TT < 0
    src_edge = bnd & on_start[a] & on_start[b]
    dst_edge = bnd & on_end[a] & on_end[b]
    src_faces = np.flatnonzero(src_edge.any(axis=1))
    f_idx, k_idx = np.nonzero(~bnd)
    rows = np.concatenate([f_idx, np.full(len(src_faces), nf)])
    cols = np.concatenate([TT[f_idx, k_idx], src_faces])
    G = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(nf + 1, nf + 1))
    order, pred = breadth_first_order(G, nf, directed=True, return_predecessors=True)
    is_dst = dst_edge.any(axis=1)
    target = next(int(f) for f in order if f < nf and is_dst[f])
    path = [target]
    while pred[path[-1]] != nf:
        path.append(int(pred[path[-1]]))
    path = path[::-1]
    I, J = [], []
    # entering the first face across its start boundary edge: +1 against that face's direction
    k = int(np.flatnonzero(src_edge[path[0]])[0])
    I.append(b[path[0], k])
    J.append(a[path[0], k])
    for fa, fb in zip(path[:-1], path[1:], strict=True):
        k = int(np.flatnonzero(TT[fa] == fb)[0])
        I.append(a[fa, k])
        J.append(b[fa, k])
    k = int(np.flatnonzero(dst_edge[path[-1]])[0])
    I.append(a[path[-1], k])
    J.append(b[path[-1], k])
    I, J = np.array(I), np.array(J)
    data = np.concatenate([np.ones(len(I)), -np.ones(len(I))])
    return sp.csr_matrix((data, (np.concatenate([I, J]), np.concatenate([J, I]))), shape=(n, n))


def _rounded_form(L, theta):
    """Integer 1-form ``round(theta_j - theta_i)`` on the edges of ``L``."""
    C = sp.coo_matrix(L)
    off = C.row != C.col
    i, j = C.row[off], C.col[off]
    return sp.csr_matrix((np.round(theta[j] - theta[i]), (i, j)), shape=L.shape)


def _is_closed(F, omega):
    """Whether the 1-form sums to zero around every face of ``F``."""
    s = np.zeros(len(F))
    for k in range(3):
        i, j = F[:, k], F[:, (k + 1) % 3]
        s += np.asarray(omega[i, j]).ravel()
    return bool(np.all(s == 0))


def _assemble(F, theta, u1, start, V):
    """``u`` from the angle function (turns) and ``u1``: orientation and origin conventions."""
    u = np.column_stack([TWO_PI * theta, u1])
    u[:, 0] = wrap_angle(u[:, 0])
    if signed_areas(face_u(F, u)).sum() < 0:
        u[:, 0] = wrap_angle(-u[:, 0])
    s = origin_vertex(V, F, start)
    u[:, 0] = wrap_angle(u[:, 0] - u[s, 0])
    return u


# -- the convex-combination fallback ---------------------------------------------------------


FALLBACK_WEIGHTS = ("clamped_cotan", "mean_value", "uniform")


def positive_weights(V, F, kind):
    """Positive edge weights ``(n, n)`` CSR on the mesh's own edges.

    ``"clamped_cotan"``: cotangent weights raised to at least 1e-2 times their
    median (harmonic wherever the cotangents are fine); ``"mean_value"``:
    :func:`mean_value_weights`; ``"uniform"``: 1 per edge (Tutte's barycentric map).
    """
    if kind == "mean_value":
        return mean_value_weights(V, F)
    n = len(V)
    E = edges_of(F)
    if kind == "uniform":
        w = np.ones(len(E))
    elif kind == "clamped_cotan":
        C = sp.csr_matrix(igl.cotmatrix(V, F))
        w = np.asarray(C[E[:, 0], E[:, 1]]).ravel()
        pos = w[w > 0]
        floor = 1e-2 * (np.median(pos) if len(pos) else 1.0)
        w = np.maximum(w, floor)
    else:
        raise OptionError(f"unknown weights {kind!r}; expected one of {FALLBACK_WEIGHTS}")
    return sp.csr_matrix((np.concatenate([w, w]), (np.concatenate([E[:, 0], E[:, 1]]),
                                                   np.concatenate([E[:, 1], E[:, 0]]))),
                         shape=(n, n))


def mean_value_weights(V, F):
    """Floater's mean-value weights ``(n, n)`` CSR (row ``i``: weights of ``i``'s neighbours).

    ``w_ij = (tan(a_ij / 2) + tan(b_ij / 2)) / |x_j - x_i|`` with ``a_ij, b_ij`` the
    angles at ``i`` of the two faces sharing the edge; positive for every edge.
    """
    n = len(V)
    rows, cols, data = [], [], []
    for k in range(3):
        i, j, m = F[:, k], F[:, (k + 1) % 3], F[:, (k + 2) % 3]
        e1 = V[j] - V[i]
        e2 = V[m] - V[i]
        l1 = np.linalg.norm(e1, axis=1)
        l2 = np.linalg.norm(e2, axis=1)
        c = np.einsum("ij,ij->i", e1, e2) / np.maximum(l1 * l2, 1e-300)
        half = 0.5 * np.arccos(np.clip(c, -1.0, 1.0))
        t = np.tan(np.minimum(half, 0.5 * np.pi - 1e-6))
        rows += [i, i]
        cols += [j, m]
        data += [t / np.maximum(l1, 1e-300), t / np.maximum(l2, 1e-300)]
    W = sp.csr_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n, n))
    return W


def _monotone_boundary(u0, increasing):
    """Strictly monotone unwrapped ``u0`` along a loop (total change ``+-2pi``), minimally changed.

    Parameters
    ----------
    u0 : (k,) float
        Angles of the loop's vertices, in loop order.
    increasing : bool
        Direction required by the orientation convention.

    Returns
    -------
    (k,) float
        Starts at ``u0[0]``. The steps between consecutive vertices (wrapped to
        ``(-pi, pi]``) are raised to at least ``1e-3 * 2pi / k`` and rescaled to
        sum to ``2pi``, so the harmonic map's spacing along the loop is kept
        wherever it was already monotone. If the loop does not wind exactly
        once, uniform spacing is used.
    """
    k = len(u0)
    sgn = 1.0 if increasing else -1.0
    d = angle_diff(np.diff(np.concatenate([u0, u0[:1]])))
    d *= sgn
    if abs(d.sum() - TWO_PI) > 1e-6:
        d = np.full(k, TWO_PI / k)
    d = np.maximum(d, 1e-3 * TWO_PI / k)
    d *= TWO_PI / d.sum()
    s = np.concatenate([[0.0], np.cumsum(d)[:-1]])
    return u0[0] + sgn * s


def _convex_fallback(Vn, F, u, fixed_start, fixed_end, height, start, V, kind, region=None):
    """Convex-combination map with the boundary ``u0`` of ``u`` made monotone.

    With positive weights (:func:`positive_weights`) and ``region=None`` it is
    an embedding of the periodic strip (in its universal cover); it is
    representable with the seam convention when no face spans more than
    ``pi``, which the caller checks.

    ``region`` (bool ``(n,)``) restricts the re-solve to those vertices (a
    *local repair*: every other vertex keeps its value in ``u``, loop vertices
    their monotone boundary values); not guaranteed, so also checked by the
    caller.
    """
    n = len(Vn)
    W = positive_weights(Vn, F, kind)
    on_loop = np.zeros(n, bool)
    on_loop[fixed_start] = True
    on_loop[fixed_end] = True
    movable = ~on_loop if region is None else (region & ~on_loop)
    free = np.flatnonzero(movable)
    fixed = np.flatnonzero(~movable)
    phi = u[:, 0] / TWO_PI  # turns, any lift
    for loop, inc in ((fixed_start, True), (fixed_end, False)):
        mono = _monotone_boundary(u[loop, 0], inc) / TWO_PI
        # a local repair changes the loop only inside its region
        inside = slice(None) if region is None else region[loop]
        phi[loop[inside]] = mono[inside]
    u1_all = u[:, 1].copy()
    u1_all[fixed_start] = 0.0
    u1_all[fixed_end] = height
    # the integer 1-form that makes phi's differences small on every edge
    E = edges_of(F)
    r = np.round(phi[E[:, 1]] - phi[E[:, 0]])
    omega = sp.csr_matrix((np.concatenate([r, -r]), (np.concatenate([E[:, 0], E[:, 1]]),
                                                     np.concatenate([E[:, 1], E[:, 0]]))),
                          shape=(n, n))
    theta = phi.copy()
    if len(free):
        deg = np.asarray(W.sum(axis=1)).ravel()
        Wf = W[free]
        A = sp.diags(deg[free]) - Wf[:, free]
        div = np.asarray(Wf.multiply(omega[free]).sum(axis=1)).ravel()  # sum_j w_ij omega_ij
        b0 = Wf[:, fixed] @ phi[fixed] - div
        b1 = Wf[:, fixed] @ u1_all[fixed]
        x = _factor(A).solve(np.column_stack([b0, b1]))
        theta[free] = x[:, 0]
        u1_all[free] = x[:, 1]
    return _assemble(F, theta, u1_all, start, V)


def _grow(F, seed_faces, rings):
    """Vertices within ``rings`` edge-rings of the corners of ``seed_faces``, bool ``(n,)``."""
    n = int(F.max()) + 1
    E = edges_of(F)
    A = sp.csr_matrix((np.ones(2 * len(E)), (np.concatenate([E[:, 0], E[:, 1]]),
                                             np.concatenate([E[:, 1], E[:, 0]]))), shape=(n, n))
    x = np.zeros(n, bool)
    x[F[seed_faces].ravel()] = True
    for _ in range(rings):
        x = x | (A @ x.astype(np.float64) > 0)
    return x
