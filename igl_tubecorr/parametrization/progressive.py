"""Progressive nonlinear cylindrical parametrization (paper §3.1, Fig. 2; ref. [14]).

Huysmans et al.'s progressive cylindrical map, built like Praun & Hoppe's
progressive spherical one and Sander et al.'s texture mapping of progressive
meshes:

1. **Simplify** the tube by half-edge collapses ``v -> w`` that keep its
   topology, down to a small base mesh. The collapses are done in *rounds*; in
   one round no two removed vertices are closer than three edges, so their
   stars never overlap and the round can be undone as one vectorized batch.
   A collapse is refused when it breaks the link condition, when it would
   create an interior edge whose two ends are boundary vertices (this also
   forbids collapsing an edge joining the two loops or a chord of a loop),
   when a boundary vertex would leave its loop or a loop would drop below
   ``min_loop`` vertices, when a face would fold over in 3D (its normal
   turning by more than 90 degrees) or become degenerate, or when ``w`` would
   get more than ``max_valence`` neighbours.
2. **Map the base mesh** onto the cylinder by a periodic Tutte embedding with
   mean-value weights (boundary loops on the lines ``u1 = 0`` and ``u1 = h``
   at arc-length spacing, ``u0`` jumping by ``2 pi`` across a cut). A
   convex-combination map of an annulus onto the flat cylinder with monotone
   boundary values is an embedding, so the base map has no flipped face
   whatever the geometry; it is then optimized (step 4).
3. **Re-insert** the removed vertices in reverse order, a round at a time. A
   re-inserted vertex ``v`` starts at the position of ``w`` (where its star is
   degenerate but not flipped) and is moved along a ray into the *kernel* of
   its 1-ring polygon -- the bisector of the sector its faces occupied around
   ``w`` -- to the best of a few feasible points of that ray, then optimized.
4. **Optimize**, locally and globally. Locally, each free vertex minimizes
   the stretch energy of its star with its 1-ring fixed, by damped Newton
   steps with a backtracking line search that rejects any step making a star
   face's signed area non-positive; the vertices re-inserted in one round, or
   those of one colour of a greedy graph colouring, share no face, so they are
   optimized simultaneously (vectorized numpy, Jacobi style). Globally, a
   projected Newton method moves all vertices at once (per-face 6x6 Hessians
   projected to positive semi-definite, one sparse solve, the step limited so
   that no face area reaches zero, Armijo backtracking; once full steps are
   accepted the true Hessian is used, which converges quadratically): it
   removes the
   smooth, mesh-wide errors (twist between the loops, axial redistribution of
   area) that vertex passes fix only slowly. After the base map and every
   time the number of vertices has doubled, all vertices get ``sweeps`` local
   passes and ``newton_steps`` global iterations; the full mesh gets more.
   Boundary vertices stay on their line and slide in ``u0`` only (their
   cyclic order is kept by the positivity of the faces on the boundary
   edges); endpoints of chords of a loop (see :func:`_chord_vertices`) move
   freely within ``0 <= u1 <= h``.

The energy (per face, with ``s1 >= s2`` the singular values of the linear
map from the 3D triangle to its image in the unrolled ``(u0, u1)`` plane, the
3D mesh scaled so that its area equals the cylinder's ``2 pi h``) is

    E = sum_f A3_f [ (1 - w) (s1/s2 + s2/s1) + w (s1 s2 + 1 / (s1 s2)) ],

the MIPS (angle) energy blended with a symmetric area energy by the
``area_weight`` ``w`` in ``[0, 1)``: ``w = 0`` is the most conformal map the
boundary conditions allow, ``w -> 1`` the most area-preserving one. Both terms
are >= 2, minimal for isometric faces, and both blow up as a face degenerates,
so the energy is a barrier against flips; for one free vertex it is convex
(a sum of quadratic-over-linear terms), so Newton converges fast. In closed
form, with the cotangent Dirichlet term ``D_f = A3_f |J_f|^2`` and the image
area ``A2_f``: ``E_f = A3_f ((1 - w) D_f + w A3_f) / A2_f + w A2_f``; the last
term sums to the constant ``w 2 pi h`` and is dropped.

The result is never folded: every move keeps all signed areas positive, and
the finished map is checked seam-aware (both with the exact per-face
unrolling kept during the computation and with the ``face_u`` convention of
``ARCHITECTURE.md``); a fold raises :class:`ParametrizationError`.
"""

from __future__ import annotations

import logging
import math
import sys
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from tqdm import tqdm

from igl_tubecorr._geometry import TWO_PI, wrap_angle
from igl_tubecorr._tol import tol
from igl_tubecorr.errors import OptionError, ParametrizationError
from igl_tubecorr.mesh import boundary_loops, check_mesh
from igl_tubecorr.parametrization._common import (
    as_mesh,
    face_u,
    flipped_faces,
    origin_vertex,
    signed_areas,
    tube_loops,
)

logger = logging.getLogger(__name__)

__all__ = ["progressive_parametrization"]


# ----------------------------------------------------------------------------
# public entry point
# ----------------------------------------------------------------------------
def progressive_parametrization(
    V,
    F,
    *,
    height=TWO_PI,
    area_weight=0.7,
    base_vertices=100,
    sweeps=2,
    newton_steps=2,
    final_sweeps=2,
    min_loop=4,
    max_valence=16,
    progress=False,
):
    """Progressive nonlinear map of a tube onto the cylinder ``C_h`` (§3.1, ref. [14]).

    Parameters
    ----------
    V : (n_v, 3) array_like of float
        Vertex positions of a tube: one component, two boundary loops, faces
        consistently oriented (outward, as :func:`igl_tubecorr.mesh.load_mesh`
        returns them).
    F : (n_f, 3) array_like of int
    height : float, default=2*pi
        Height ``h`` of the cylinder.
    area_weight : float in [0, 1), default=0.7
        Trade-off ``w`` between angle (``w = 0``) and area (``w -> 1``)
        distortion; see the module docstring for the energy. On tubes with a
        bulge of 3x their diameter, ``0.7`` gives a std of the log area
        ratio of 0.26-0.27 against 0.78-0.88 for the harmonic map, at a mean
        quasi-conformal ratio of 1.6-1.9 (harmonic: 1.1-1.7); ``0.9`` gives
        0.10 at 2.2, ``0`` (MIPS) 0.70 at 1.46 (benchmarks/results/progressive.md).
    base_vertices : int, default=100
        Vertex count at which simplification stops (it may stop earlier, above
        it, when no collapse is legal any more; never below
        ``2 * min_loop``).
    sweeps : int, default=2
        Local passes over all vertices (graph colouring) every time the vertex
        count has doubled; ``4 * sweeps + 2`` on the base mesh.
    newton_steps : int, default=2
        Global projected-Newton iterations (sparse solve over all vertices,
        per-face Hessians projected to positive semi-definite, step limited so
        no face area reaches zero) at every doubling; ``5 * newton_steps + 5``
        on the base mesh and ``2 * newton_steps`` on the full mesh. They remove
        the smooth, mesh-wide errors (twist between the loops, axial
        redistribution of area) that vertex passes fix only slowly.
    final_sweeps : int, default=2
        Vertex passes on the full mesh (before the final Newton iterations;
        one more pass follows them).
    min_loop : int, default=4
        Fewest vertices a boundary loop keeps in the base mesh (loops with
        fewer vertices are kept whole).
    max_valence : int, default=16
        Largest valence a collapse may create.
    progress : bool, default=False
        Show a tqdm bar on stderr.

    Returns
    -------
    u : (n_v, 2) float64
        ``u[:, 0]`` the angle in ``[0, 2pi)``, ``u[:, 1]`` in ``[0, h]``
        (exactly ``0`` on the start loop and ``h`` on the end loop, except at
        endpoints of chords of a loop, which may lie inside). Every face,
        unrolled across the seam, has positive signed area.

    Raises
    ------
    MeshError
        From :func:`igl_tubecorr.mesh.check_mesh` when ``(V, F)`` is not a
        clean, manifold, consistently oriented tube (e.g. ``NotATubeError``
        when it does not have exactly two boundary loops).
    OptionError
        For an option outside its range.
    ParametrizationError
        When a loop has fewer than 3 vertices off its chords, when the chord
        endpoints cannot be moved off the line without folding (chords
        bounding more than ear faces), when the mesh is so coarse that a face
        spans half the circumference (the per-vertex wrapped ``u0`` cannot
        represent it), or, as an internal self-check, if a flipped face ever
        appears.

    Notes
    -----
    Which loop gets ``u1 = 0`` and where ``u0 = 0`` lies follow
    ``parametrization._common.tube_loops`` and ``origin_vertex`` (the
    harmonic map's rules). The result depends on the mesh only through edge lengths, angles
    and areas (collapse priorities are quantized relative lengths, ties
    broken by vertex index), so a rigid motion or a uniform scaling of ``V``
    leaves ``u`` unchanged up to round-off.

    The multilevel scheme is a way to reach the energy's minimizer without
    folds; the final Newton iterations converge to it, so the result does not
    depend on ``base_vertices`` or the iteration counts (differences ~1e-9
    in the tests): similar surfaces get similar maps. Cost: about 3 s CPU for
    5k vertices and 11 s for 20k on this machine (benchmarks/bench_progressive.py).

    Examples
    --------
    >>> import numpy as np
    >>> from igl_tubecorr.correspondence.template import cylinder_template
    >>> U, F = cylinder_template(n_around=16, n_along=9)
    >>> V = np.column_stack([np.cos(U[:, 0]), np.sin(U[:, 0]), U[:, 1]])
    >>> u = progressive_parametrization(V, F, base_vertices=40)
    >>> u.shape, bool(u[:, 1].min() == 0.0)
    ((144, 2), True)
    """
    t_start = time.perf_counter()
    V, F = _as_mesh(V, F)
    height = float(height)
    if not np.isfinite(height) or height <= 0:
        raise OptionError(f"height must be a positive number; got {height}")
    w = float(area_weight)
    if not (0.0 <= w < 1.0):
        raise OptionError(
            f"area_weight must be in [0, 1) (0 = conformal-like, towards 1 = area-preserving);"
            f" got {area_weight}"
        )
    for name, val, lo in (("base_vertices", base_vertices, 1), ("sweeps", sweeps, 0),
                          ("newton_steps", newton_steps, 0), ("final_sweeps", final_sweeps, 0),
                          ("min_loop", min_loop, 3),
                          ("max_valence", max_valence, 6)):
        if int(val) != val or val < lo:
            raise OptionError(f"{name} must be an integer >= {lo}; got {val}")

    n_v = len(V)
    start, end = tube_loops(V, F)
    loop_id = np.full(n_v, -1, dtype=np.int64)
    loop_id[start] = 0
    loop_id[end] = 1
    free_bnd, frozen = _chord_vertices(F, loop_id)
    if free_bnd.any():
        logger.info("%d chord endpoints on the boundary loops are left free",
                    np.count_nonzero(free_bnd))

    # scale-free geometry: total area 2 pi h, centred (translation/scale invariance)
    area3 = 0.5 * np.linalg.norm(_face_normals(V, F), axis=1).sum()
    Vn = (V - V.mean(axis=0)) * math.sqrt(TWO_PI * height / area3)
    arc = _loop_arclength(Vn, start, end, n_v)

    rounds, Fcur, alive = _simplify(
        Vn, F, loop_id, frozen, free_bnd, n_target=int(base_vertices), min_loop=int(min_loop),
        max_valence=int(max_valence),
    )
    t_simp = time.perf_counter()
    n_active = n_v - sum(len(r[0]) for r in rounds)
    logger.info("simplified %d -> %d vertices in %d rounds (%.2fs)", n_v, n_active,
                len(rounds), t_simp - t_start)

    opt = _Optimizer(Vn, Fcur, alive, loop_id, height, w, free_bnd)
    opt.base_map(arc)
    active = np.zeros(n_v, dtype=bool)
    active[np.unique(Fcur[alive])] = True
    opt.sweep(active, 4 * int(sweeps) + 2)
    opt.global_newton(active, 5 * int(newton_steps) + 5)
    last_sweep_count = n_active

    bar = _progress_bar(len(rounds), progress)
    for rec in reversed(rounds):
        opt.insert(rec)
        if tol.strict:
            opt.check_positive("after re-inserting a round")
        active[rec[0]] = True
        n_active += len(rec[0])
        if n_active >= 2 * last_sweep_count and n_active < n_v:
            opt.sweep(active, int(sweeps))
            opt.global_newton(active, int(newton_steps))
            last_sweep_count = n_active
        bar.update(1)
    bar.close()
    opt.sweep(active, int(final_sweeps))
    opt.global_newton(active, 2 * int(newton_steps))
    opt.sweep(active, 1)
    t_ins = time.perf_counter()

    u = opt.finish(origin_vertex(V, F, start))
    logger.info(
        "progressive parametrization of %d vertices: simplify %.2fs, map %.2fs",
        n_v, t_simp - t_start, t_ins - t_simp,
    )
    return u


# ----------------------------------------------------------------------------
# small mesh helpers
# ----------------------------------------------------------------------------
def _as_mesh(V, F):
    """Coerce and validate: :func:`igl_tubecorr.mesh.check_mesh` (its specific
    :class:`~igl_tubecorr.errors.MeshError` propagates) plus the checks used here."""
    V, F = as_mesh(V, F)
    check_mesh(V, F)
    if not np.all(np.isfinite(V)):
        raise ParametrizationError("V contains NaN or infinite coordinates; repair the mesh")
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    if not used.all():
        raise ParametrizationError(
            f"{np.count_nonzero(~used)} vertices are not used by any face; remove them "
            "(igl_tubecorr.mesh.load_mesh(..., repair=True))"
        )
    return V, F


def _face_normals(V, F):
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def _chord_vertices(F, loop_id):
    """Boundary vertices that cannot stay on their loop's line.

    A *chord* is an interior edge joining two vertices of the same loop (e.g.
    the inner edge of an "ear" face with its three corners on the loop). With
    both its ends on the line ``u1 = 0`` the faces beyond it would be flat, so,
    as in the harmonic map, the chord's endpoints are left free (they move
    slightly into the cylinder, ``0 < u1 < h``); the other loop vertices stay
    on the line.

    Returns
    -------
    free : (n_v,) bool
        Chord endpoints.
    frozen : (n_v,) bool
        Vertices never removed by simplification: the chord endpoints and
        every vertex of a face with three corners on one loop.
    """
    n_v = len(loop_id)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    E.sort(axis=1)
    E, cnt = np.unique(E, axis=0, return_counts=True)
    le = loop_id[E]
    chord = (cnt == 2) & (le[:, 0] >= 0) & (le[:, 0] == le[:, 1])
    free = np.zeros(n_v, dtype=bool)
    free[E[chord].ravel()] = True
    lf = loop_id[F]
    same = (lf[:, 0] >= 0) & (lf[:, 0] == lf[:, 1]) & (lf[:, 1] == lf[:, 2])
    frozen = free.copy()
    frozen[F[same].ravel()] = True
    for k in (0, 1):
        n_fixed = np.count_nonzero((loop_id == k) & ~free)
        if n_fixed < 3:
            raise ParametrizationError(
                f"boundary loop {k} has {n_fixed} vertices not on a chord of the loop (need 3);"
                " the tube's end is too coarsely meshed to parametrize (refine the mesh)"
            )
    return free, frozen


def _loop_arclength(V, start, end, n_v):
    """Per-vertex fraction (in [0, 1)) of arc length along its loop, from the
    loop's first vertex in face order (NaN for interior vertices)."""
    arc = np.full(n_v, np.nan)
    for loop in (start, end):
        P = V[loop]
        seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
        c = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
        arc[loop] = c / seg.sum()
    return arc


def _progress_bar(total, progress):
    if not progress:
        class _Null:
            def update(self, n=1):
                pass

            def close(self):
                pass
        return _Null()

    return tqdm(total=total, file=sys.stderr, desc="progressive map", unit="round")


# ----------------------------------------------------------------------------
# 1. simplification
# ----------------------------------------------------------------------------
def _simplify(V, F, loop_id, frozen, free_bnd, *, n_target, min_loop, max_valence):
    """Half-edge collapses in rounds of vertices at least three edges apart.

    Returns
    -------
    rounds : list of (verts, targets, rep_face, rep_corner, rep_slot, del_face, del_slot)
        Int64 arrays per round: removed vertices and their targets ``w``; the
        faces in which ``v`` was replaced by ``w`` (face, corner, index of the
        vertex in ``verts``); the faces deleted (face, index in ``verts``).
    Fcur : (n_f, 3) int64
        Faces of the base mesh (entries of deleted faces are their state at
        deletion).
    alive : (n_f,) bool
    """
    n_v = len(V)
    Fl = F.tolist()
    alive = [True] * len(F)
    vf = [set() for _ in range(n_v)]
    nbrs = [set() for _ in range(n_v)]
    for f, (a, b, c) in enumerate(Fl):
        vf[a].add(f)
        vf[b].add(f)
        vf[c].add(f)
        nbrs[a].update((b, c))
        nbrs[b].update((a, c))
        nbrs[c].update((a, b))
    lid = loop_id.tolist()
    free_l = free_bnd.tolist()
    loop_count = [int(np.count_nonzero(loop_id == 0)), int(np.count_nonzero(loop_id == 1))]
    n_target = max(n_target, min(loop_count[0], min_loop) + min(loop_count[1], min_loop))
    Vl = V.tolist()
    is_alive_v = np.ones(n_v, dtype=bool)
    n_alive = n_v

    Farr = F.copy()
    scale = None
    rounds = []
    while n_alive > n_target:
        # priorities: shortest incident edge, quantized so rigid motions do not reorder ties
        Fa = Farr[np.asarray(alive)]
        E = np.concatenate([Fa[:, [0, 1]], Fa[:, [1, 2]], Fa[:, [2, 0]]])
        L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
        if scale is None:
            scale = L.mean()
        cost = np.full(n_v, np.inf)
        np.minimum.at(cost, E[:, 0], L)
        np.minimum.at(cost, E[:, 1], L)
        q = np.round(cost / scale * 1e6)
        cand = np.flatnonzero(is_alive_v & ~frozen)
        cand = cand[np.lexsort((cand, q[cand]))]
        dirty = bytearray(n_v)
        rv, rw, rf, rc, rs, df, ds = [], [], [], [], [], [], []
        for v in cand.tolist():
            if n_alive <= n_target:
                break
            if dirty[v] or any(dirty[x] for x in nbrs[v]):
                continue
            w = _find_target(v, Vl, Fl, vf, nbrs, lid, free_l, loop_count, min_loop,
                             max_valence, scale)
            if w < 0:
                continue
            dirty[v] = 1
            for x in nbrs[v]:
                dirty[x] = 1
            slot = len(rv)
            rv.append(v)
            rw.append(w)
            shared = vf[v] & vf[w]
            for f in shared:
                alive[f] = False
                for x in Fl[f]:
                    if x != v:
                        vf[x].discard(f)
                df.append(f)
                ds.append(slot)
            for f in vf[v] - shared:
                c = Fl[f].index(v)
                Fl[f][c] = w
                Farr[f, c] = w
                vf[w].add(f)
                rf.append(f)
                rc.append(c)
                rs.append(slot)
            vf[v] = set()
            for x in nbrs[v]:
                nbrs[x].discard(v)
                if x != w:
                    nbrs[x].add(w)
                    nbrs[w].add(x)
            nbrs[v] = set()
            if lid[v] >= 0:
                loop_count[lid[v]] -= 1
            is_alive_v[v] = False
            n_alive -= 1
        if not rv:
            break
        rounds.append(tuple(np.asarray(a, dtype=np.int64) for a in (rv, rw, rf, rc, rs, df, ds)))
    return rounds, Farr, np.asarray(alive, dtype=bool)


def _find_target(v, Vl, Fl, vf, nbrs, lid, free_l, loop_count, min_loop, max_valence, scale):
    """The collapse target ``w`` of ``v`` (shortest legal edge first), or -1."""
    xv = Vl[v]
    lv = lid[v]
    if lv >= 0 and loop_count[lv] <= min_loop:
        return -1
    cands = []
    for w in nbrs[v]:
        xw = Vl[w]
        d = math.sqrt((xv[0] - xw[0]) ** 2 + (xv[1] - xw[1]) ** 2 + (xv[2] - xw[2]) ** 2)
        cands.append((round(d / scale * 1e6), w))
    cands.sort()
    for _, w in cands:
        shared = vf[v] & vf[w]
        if lv >= 0:
            # a boundary vertex slides along its own loop only
            if lid[w] != lv or len(shared) != 1 or free_l[w]:
                continue
        elif len(shared) != 2:
            continue
        # link condition
        opp = set()
        for f in shared:
            opp.update(Fl[f])
        opp.discard(v)
        opp.discard(w)
        if (nbrs[v] & nbrs[w]) != opp:
            continue
        new = nbrs[v] - nbrs[w] - {w}
        if len(nbrs[w]) + len(new) > max_valence:
            continue
        if lid[w] >= 0:
            bad = False
            for x in new:
                if lid[x] >= 0 and not (lv >= 0 and len(vf[v] & vf[x]) == 1):
                    bad = True
                    break
            if bad:
                continue
        if not _no_foldover(v, w, Vl, Fl, vf[v] - shared, scale):
            continue
        return w
    return -1


def _no_foldover(v, w, Vl, Fl, faces, scale):
    """No face of the star of ``v`` turns its normal by 90+ degrees or degenerates."""
    xw = Vl[w]
    tiny = 1e-10 * scale * scale
    for f in faces:
        a, b, c = (Vl[i] for i in Fl[f])
        n0 = _cross3(a, b, c)
        a2, b2, c2 = ((xw if i == v else Vl[i]) for i in Fl[f])
        n1 = _cross3(a2, b2, c2)
        nn = math.sqrt(n1[0] ** 2 + n1[1] ** 2 + n1[2] ** 2)
        if nn <= tiny:
            return False
        if n0[0] * n1[0] + n0[1] * n1[1] + n0[2] * n1[2] <= 0.0:
            return False
    return True


def _cross3(a, b, c):
    e1 = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
    e2 = (c[0] - a[0], c[1] - a[1], c[2] - a[2])
    return (e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0])


# ----------------------------------------------------------------------------
# 2. periodic convex-combination / harmonic embedding (base map)
# ----------------------------------------------------------------------------
def _periodic_embedding(V, F, start, end, arc, height, *, weights="mean_value"):
    """Map a tube onto the cylinder by a periodic linear (Tutte or harmonic) solve.

    Parameters
    ----------
    V : (n_v, 3) float
    F : (n_f, 3) int
        Only the vertices used by ``F`` are solved for; others are NaN.
    start, end : int arrays
        The two boundary loops in face order.
    arc : (n_v,) float
        Arc-length fraction of each boundary vertex along its loop (from its
        first vertex).
    height : float
    weights : {"mean_value", "cotan"}
        Mean-value (positive: the map is an embedding) or cotangent (the
        harmonic map; it may flip faces with obtuse angles).

    Returns
    -------
    u : (n_v, 2) float
        Per-vertex lifts (``u0`` not wrapped).
    k : (n_f, 3) int64
        Per-corner period shifts: corner ``c`` of face ``f`` lies at
        ``u[F[f, c]] + (2 pi k[f, c], 0)`` in the face's unrolled frame.
    """
    n_v = len(V)
    n_f = len(F)
    # dual path from a face on the start loop to a face on the end loop
    H = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
    n = n_v
    key = H[:, 0] * n + H[:, 1]
    order = np.argsort(key)
    ks = key[order]
    rk = H[:, 1] * n + H[:, 0]
    pos = np.searchsorted(ks, rk)
    pos = np.minimum(pos, len(ks) - 1)
    twin = np.where(ks[pos] == rk, order[pos], -1)
    loop_id = np.full(n_v, -1)
    loop_id[start] = 0
    loop_id[end] = 1
    he_bnd = twin < 0
    on_start = he_bnd & (loop_id[H[:, 0]] == 0)
    on_end = he_bnd & (loop_id[H[:, 0]] == 1)
    face_of = np.arange(3 * n_f) // 3
    src = np.flatnonzero(on_start)
    prev = np.full(n_f, -2, dtype=np.int64)  # -2 unvisited, -1 root
    entry_he = np.full(n_f, -1, dtype=np.int64)
    frontier = []
    for h in src.tolist():
        f = h // 3
        if prev[f] == -2:
            prev[f] = -1
            entry_he[f] = h
            frontier.append(f)
    end_face = set(face_of[on_end].tolist())
    target = -1
    twin_l = twin.tolist()
    head = 0
    while head < len(frontier):
        f = frontier[head]
        head += 1
        if f in end_face:
            target = f
            break
        for j in range(3):
            t = twin_l[3 * f + j]
            if t >= 0:
                g = t // 3
                if prev[g] == -2:
                    prev[g] = f
                    entry_he[g] = t
                    frontier.append(g)
    if target < 0:
        raise ParametrizationError("no path of faces joins the two boundary loops")
    omega = np.zeros(3 * n_f, dtype=np.int64)  # per half-edge: u_q lift rel. to p
    exit_he = int(np.flatnonzero(on_end[3 * target: 3 * target + 3])[0]) + 3 * target
    omega[exit_he] = -1
    f = target
    while True:
        h = entry_he[f]
        if prev[f] == -1:
            omega[h] = 1  # entering across the start loop
            break
        omega[h] = 1  # h is in f; its twin (in prev[f]) is crossed outward: -1
        omega[twin[h]] = -1
        f = prev[f]
    om = omega.reshape(n_f, 3)  # om[f, j]: shift of F[f,(j+1)%3] relative to F[f, j]
    k = np.zeros((n_f, 3), dtype=np.int64)
    k[:, 1] = om[:, 0]
    k[:, 2] = om[:, 0] + om[:, 1]

    # boundary values: start loop from the vertex after the cut (u0 increasing
    # in face order), end loop against face order from the vertex before the cut
    hs = entry_he[f]  # the start-loop edge where the path enters (f is its root face)
    q_start = H[hs, 1]
    p_end = H[exit_he, 0]
    u = np.full((n_v, 2), np.nan)
    for loop, first, sign, val in ((start, q_start, 1.0, 0.0), (end, p_end, -1.0, height)):
        i0 = int(np.flatnonzero(loop == first)[0])
        lp = np.roll(loop, -i0)
        a = arc[lp] - arc[first]
        if sign > 0:
            a = np.mod(a, 1.0)
        else:
            a = np.mod(-a, 1.0)
        u[lp, 0] = TWO_PI * a
        u[lp, 1] = val

    # weights per (face, corner i, neighbour j)
    X = V[F]
    if weights == "cotan":
        W = np.zeros((n_f, 3, 3))
        for c in range(3):
            a, b = (c + 1) % 3, (c + 2) % 3
            e1 = X[:, a] - X[:, c]
            e2 = X[:, b] - X[:, c]
            cr = np.linalg.norm(np.cross(e1, e2), axis=1)
            cot = np.einsum("ij,ij->i", e1, e2) / np.maximum(cr, 1e-300)
            W[:, a, b] = W[:, b, a] = 0.5 * cot
    elif weights == "mean_value":
        W = np.zeros((n_f, 3, 3))
        for c in range(3):
            a, b = (c + 1) % 3, (c + 2) % 3
            e1 = X[:, a] - X[:, c]
            e2 = X[:, b] - X[:, c]
            l1 = np.linalg.norm(e1, axis=1)
            l2 = np.linalg.norm(e2, axis=1)
            cosang = np.clip(np.einsum("ij,ij->i", e1, e2) / (l1 * l2), -1.0, 1.0)
            t = np.tan(0.5 * np.arccos(cosang))
            W[:, c, a] = t / l1
            W[:, c, b] = t / l2
    else:
        raise OptionError(f"weights must be 'mean_value' or 'cotan'; got {weights!r}")
    ii = []
    for c in range(3):
        for d in range(3):
            if c != d:
                ii.append((c, d))
    rows = np.concatenate([F[:, c] for c, _ in ii])
    cols = np.concatenate([F[:, d] for _, d in ii])
    wv = np.concatenate([W[:, c, d] for c, d in ii])
    shift = np.concatenate([k[:, d] - k[:, c] for c, d in ii]).astype(np.float64)
    free = np.zeros(n_v, dtype=bool)
    free[np.unique(F)] = True
    free[start] = False
    free[end] = False
    idx = np.full(n_v, -1)
    fv = np.flatnonzero(free)
    idx[fv] = np.arange(len(fv))
    if len(fv):
        m = free[rows]
        r, cc, ww, sh = idx[rows[m]], cols[m], wv[m], shift[m]
        diag = np.bincount(r, weights=ww, minlength=len(fv))
        fc = free[cc]
        A = sp.csr_matrix((ww[fc], (r[fc], idx[cc[fc]])), shape=(len(fv), len(fv)))
        A = A - sp.diags(diag)
        for dim in range(2):
            rhs = -np.bincount(r, weights=ww * (TWO_PI * sh if dim == 0 else 0.0),
                               minlength=len(fv))
            bc = ~fc
            rhs -= np.bincount(r[bc], weights=ww[bc] * u[cc[bc], dim], minlength=len(fv))
            u[fv, dim] = spla.spsolve(A.tocsc(), rhs)
    return u, k


# ----------------------------------------------------------------------------
# 3./4. insertion and optimization
# ----------------------------------------------------------------------------
#: A2 = x^T M x / 2 for x = (a0, a1, b0, b1, c0, c1) (shoelace formula)
_M_AREA = np.zeros((6, 6))
for _i, _j, _v in ((0, 3, 0.5), (1, 2, -0.5), (2, 5, 0.5), (3, 4, -0.5), (4, 1, 0.5), (5, 0, -0.5)):
    _M_AREA[_i, _j] = _M_AREA[_j, _i] = _v


def _solve_spd(A, b):
    """Solve the sparse symmetric system ``A x = b`` by SuperLU, symmetric mode.

    Minimum-degree ordering of ``A + A^T`` with static diagonal pivots: for
    these (quasi-)definite Hessians it is 2-20x faster than partial pivoting,
    whose row exchanges destroy the ordering (0.15 s against 2.6 s for 17k
    unknowns). An exactly singular pivot raises ``RuntimeError``; the caller
    then falls back to the projected Hessian or stops.
    """
    lu = spla.splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    x = lu.solve(b)
    if not np.all(np.isfinite(x)):
        raise RuntimeError("non-finite solution")
    return x


def _first_positive_root(a, b, c):
    """Smallest ``t > 0`` with ``a t^2 + b t + c = 0`` per entry (``c > 0``), or inf."""
    t = np.full(len(a), np.inf)
    lin = np.abs(a) <= 1e-14 * (np.abs(b) + np.abs(c))
    m = lin & (b < 0)
    t[m] = -c[m] / b[m]
    q = ~lin
    disc = b[q] ** 2 - 4 * a[q] * c[q]
    ok = disc >= 0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    r1 = (-b[q] - sq) / (2 * a[q])
    r2 = (-b[q] + sq) / (2 * a[q])
    r1 = np.where((r1 > 0) & ok, r1, np.inf)
    r2 = np.where((r2 > 0) & ok, r2, np.inf)
    t[q] = np.minimum(r1, r2)
    return t


class _Optimizer:
    """State of the progressive map: lifts ``u``, current faces, per-corner shifts."""

    def __init__(self, V, Fcur, alive, loop_id, height, w, free_bnd=None):
        self.V = V
        self.F = Fcur.copy()
        self.alive = alive.copy()
        self.loop_id = loop_id
        if free_bnd is None:
            free_bnd = np.zeros(len(V), dtype=bool)
        self.free_bnd = free_bnd  # chord endpoints: 2 DOFs, 0 <= u1 <= h
        self.bnd = (loop_id >= 0) & ~free_bnd  # on their line: u0 only
        self.h = height
        self.c1 = 1.0 - w
        self.c2 = w
        self.u = np.zeros((len(V), 2))
        self.k = np.zeros((len(Fcur), 3), dtype=np.int64)
        self.eps = tol.fold_accept * TWO_PI * height / len(Fcur)
        self._area_scale = 1.0

    # -- base ---------------------------------------------------------------
    def base_map(self, arc):
        Fa_idx = np.flatnonzero(self.alive)
        Fb = self.F[Fa_idx]
        loops = boundary_loops(self.V, Fb)
        lid = self.loop_id
        st = [lp for lp in loops if lid[lp[0]] == 0]
        en = [lp for lp in loops if lid[lp[0]] == 1]
        if len(loops) != 2 or len(st) != 1 or len(en) != 1:
            raise ParametrizationError("internal: the base mesh lost its tube topology")
        u, k = _periodic_embedding(self.V, Fb, st[0], en[0], arc, self.h, weights="mean_value")
        used = np.unique(Fb)
        self.u[used] = u[used]
        self.k[Fa_idx] = k
        A = self._signed_areas(Fa_idx)
        lf = self.loop_id[Fb]
        flat = (lf[:, 0] >= 0) & (lf[:, 0] == lf[:, 1]) & (lf[:, 1] == lf[:, 2])
        if not np.all(A[~flat] > 0):
            raise ParametrizationError(
                f"internal: base embedding has {np.count_nonzero(A[~flat] <= 0)} non-positive faces"
            )
        if self.free_bnd.any():
            self._lift_free()

    def _lift_free(self):
        """Move the chord endpoints off their line, into the cylinder, until no face is flat."""
        self._update_area_scale()
        free = np.flatnonzero(self.free_bnd)
        for _pass in range(4):
            for a in free.tolist():
                mask = np.zeros(len(self.u), dtype=bool)
                mask[a] = True
                inc = self._incidences(mask)
                d = np.array([0.0, 1.0 if self.loop_id[a] == 0 else -1.0])
                p = self.u[a]
                A20 = 0.5 * ((inc["qb"][:, 0] - p[0]) * (inc["qc"][:, 1] - p[1])
                             - (inc["qb"][:, 1] - p[1]) * (inc["qc"][:, 0] - p[0]))
                gd = 0.5 * ((inc["qb"][:, 1] - inc["qc"][:, 1]) * d[0]
                            + (inc["qc"][:, 0] - inc["qb"][:, 0]) * d[1])
                if np.any((A20 <= self.eps) & (gd <= 0)):
                    continue
                with np.errstate(divide="ignore", invalid="ignore"):
                    lim = (self.eps - A20) / gd
                t_lo = max(0.0, float(lim[gd > 0].max(initial=0.0)))
                t_hi = float(lim[gd < 0].min(initial=np.inf))
                ring = np.concatenate([inc["qb"], inc["qc"]]) - p
                cap = 0.25 * float(np.linalg.norm(ring, axis=1).mean())
                t_hi = min(t_hi, t_lo + cap, self.h / 4)
                if t_hi > t_lo:
                    self.u[a] = p + 0.5 * (t_lo + t_hi) * d
            A = self._signed_areas(np.flatnonzero(self.alive))
            if np.all(A > self.eps):
                return
        raise ParametrizationError(
            "could not move the endpoints of the boundary chords (interior edges joining two"
            f" vertices of one loop; {len(free)} endpoints) into the cylinder without folding:"
            " split those edges or remove the ear faces at the tube's ends"
        )

    # -- geometry -----------------------------------------------------------
    def _signed_areas(self, faces):
        Fc = self.F[faces]
        P = self.u[Fc].copy()
        P[:, :, 0] += TWO_PI * self.k[faces]
        a = P[:, 1] - P[:, 0]
        b = P[:, 2] - P[:, 0]
        return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])

    def _incidences(self, free_mask):
        """Star incidences of the free vertices: corner-0-first face data."""
        fa = np.flatnonzero(self.alive)
        Fc = self.F[fa]
        fi, ci = np.nonzero(free_mask[Fc])
        f = fa[fi]
        cb = (ci + 1) % 3
        cc = (ci + 2) % 3
        iv = Fc[fi, ci]
        ib = Fc[fi, cb]
        ic = Fc[fi, cc]
        kf = self.k[f]
        kv = kf[np.arange(len(f)), ci]
        qb = self.u[ib].copy()
        qb[:, 0] += TWO_PI * (kf[np.arange(len(f)), cb] - kv)
        qc = self.u[ic].copy()
        qc[:, 0] += TWO_PI * (kf[np.arange(len(f)), cc] - kv)
        Xv, Xb, Xc = self.V[iv], self.V[ib], self.V[ic]
        e1 = Xb - Xv
        e2 = Xc - Xv
        cr = np.linalg.norm(np.cross(e1, e2), axis=1)
        A3 = 0.5 * np.maximum(cr, self.eps)
        crs = np.maximum(cr, self.eps)  # 3D slivers: bounded cotangents
        cot_v = np.einsum("ij,ij->i", e1, e2) / crs
        cot_b = np.einsum("ij,ij->i", -e1, Xc - Xb) / crs
        cot_c = np.einsum("ij,ij->i", -e2, Xb - Xc) / crs
        A3 = A3 * self._area_scale
        return dict(f=f, iv=iv, ib=ib, ic=ic, qb=qb, qc=qc, A3=A3, cv=cot_v, cb=cot_b,
                    cc=cot_c)

    def _update_area_scale(self):
        fa = np.flatnonzero(self.alive)
        n = _face_normals(self.V, self.F[fa])
        total = 0.5 * np.linalg.norm(n, axis=1).sum()
        self._area_scale = TWO_PI * self.h / total

    def _energy_terms(self, inc, P, want_hess=True):
        """Per-incidence energy, gradient and Hessian w.r.t. the free corner ``P``."""
        qb, qc = inc["qb"], inc["qc"]
        A3 = inc["A3"]
        cb, cc = inc["cb"], inc["cc"]
        db = P - qb
        dc = P - qc
        D = 0.5 * (inc["cv"] * np.sum((qb - qc) ** 2, axis=1)
                   + cb * np.sum(dc ** 2, axis=1) + cc * np.sum(db ** 2, axis=1))
        g = 0.5 * np.column_stack([qb[:, 1] - qc[:, 1], qc[:, 0] - qb[:, 0]])
        A2 = 0.5 * ((qb[:, 0] - P[:, 0]) * (qc[:, 1] - P[:, 1])
                    - (qb[:, 1] - P[:, 1]) * (qc[:, 0] - P[:, 0]))
        N = A3 * (self.c1 * D + self.c2 * A3)
        with np.errstate(divide="ignore", invalid="ignore"):
            E = N / A2
        if not want_hess:
            return E, A2
        gN = (A3 * self.c1)[:, None] * (cb[:, None] * dc + cc[:, None] * db)
        gE = gN / A2[:, None] - (N / A2 ** 2)[:, None] * g
        hN = A3 * self.c1 * (cb + cc)
        inv = 1.0 / A2
        t2 = inv * inv
        t3 = 2.0 * N * t2 * inv
        Hxx = hN * inv - 2.0 * gN[:, 0] * g[:, 0] * t2 + t3 * g[:, 0] ** 2
        Hyy = hN * inv - 2.0 * gN[:, 1] * g[:, 1] * t2 + t3 * g[:, 1] ** 2
        Hxy = -(gN[:, 0] * g[:, 1] + gN[:, 1] * g[:, 0]) * t2 + t3 * g[:, 0] * g[:, 1]
        return E, A2, g, gE, Hxx, Hxy, Hyy

    def optimize(self, verts, n_iter=12, inc=None):
        """Damped Newton on independent free vertices ``verts`` (no two share a face)."""
        if len(verts) == 0:
            return
        n_v = len(self.u)
        slot_of = np.full(n_v, -1)
        slot_of[verts] = np.arange(len(verts))
        if inc is None:
            mask = np.zeros(n_v, dtype=bool)
            mask[verts] = True
            inc = self._incidences(mask)
        s = slot_of[inc["iv"]]
        nb = len(verts)
        bnd = self.bnd[verts]
        fb = self.free_bnd[verts]
        eps = self.eps
        active = np.ones(nb, dtype=bool)
        for _ in range(n_iter):
            P = self.u[verts][s]
            E, A2, g, gE, Hxx, Hxy, Hyy = self._energy_terms(inc, P)
            Es = np.bincount(s, weights=E, minlength=nb)
            gx = np.bincount(s, weights=gE[:, 0], minlength=nb)
            gy = np.bincount(s, weights=gE[:, 1], minlength=nb)
            hxx = np.bincount(s, weights=Hxx, minlength=nb)
            hxy = np.bincount(s, weights=Hxy, minlength=nb)
            hyy = np.bincount(s, weights=Hyy, minlength=nb)
            gy[bnd] = 0.0
            hxy[bnd] = 0.0
            hyy[bnd] = 1.0
            reg = 1e-12 * (hxx + hyy)
            hxx += reg
            hyy += reg
            det = hxx * hyy - hxy * hxy
            dx = -(hyy * gx - hxy * gy) / det
            dy = -(-hxy * gx + hxx * gy) / det
            bad = ~np.isfinite(dx) | ~np.isfinite(dy) | (det <= 0)
            dx[bad] = -gx[bad] / np.maximum(hxx[bad], 1e-300)
            dy[bad] = 0.0
            dy[bnd] = 0.0
            dec = -(gx * dx + gy * dy)  # Newton decrement^2 (>= 0)
            active &= dec > 1e-12 * np.maximum(Es, 1e-300)
            if not active.any():
                break
            t = np.where(active, 1.0, 0.0)
            pending = active.copy()
            u0 = self.u[verts].copy()
            for _ls in range(30):
                Pn = u0[s] + (t[s])[:, None] * np.column_stack([dx[s], dy[s]])
                En, A2n = self._energy_terms(inc, Pn, want_hess=False)
                okf = A2n > eps
                ok = np.bincount(s, weights=(~okf).astype(np.float64), minlength=nb) == 0
                En = np.where(okf, En, 0.0)
                Ens = np.bincount(s, weights=En, minlength=nb)
                newp = u0 + t[:, None] * np.column_stack([dx, dy])
                ok &= ~fb | ((newp[:, 1] >= 0.0) & (newp[:, 1] <= self.h))
                acc = pending & ok & (Ens <= Es - 1e-4 * t * dec)
                upd = verts[acc]
                self.u[upd] = newp[acc]
                pending &= ~acc
                if not pending.any():
                    break
                t = np.where(pending, 0.5 * t, 0.0)
            active &= ~pending  # a vertex whose line search failed is converged

    def sweep(self, active_mask, n_sweeps):
        """``n_sweeps`` Jacobi passes over a greedy colouring of the active vertices."""
        if n_sweeps <= 0:
            return
        self._update_area_scale()
        colours = self._colouring(active_mask)
        for _ in range(n_sweeps):
            for cl in colours:
                self.optimize(cl, n_iter=6)

    def _colouring(self, active_mask):
        fa = self.F[self.alive]
        E = np.concatenate([fa[:, [0, 1]], fa[:, [1, 2]], fa[:, [2, 0]]])
        n = len(self.u)
        A = sp.csr_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n))
        A = (A + A.T).tocsr()
        indptr, indices = A.indptr.tolist(), A.indices.tolist()
        colour = [-1] * n
        verts = np.flatnonzero(active_mask).tolist()
        for v in verts:
            used = {colour[x] for x in indices[indptr[v]:indptr[v + 1]]}
            c = 0
            while c in used:
                c += 1
            colour[v] = c
        col = np.asarray(colour)
        return [np.flatnonzero(col == c) for c in range(col.max() + 1)]

    # -- global projected Newton ------------------------------------------------
    def face_terms(self, faces, P, want_hess=True, raw_hessian=False):
        """Energy per face and its gradient / PSD-projected Hessian in the six corner coordinates.

        ``P`` is ``(n, 3, 2)`` unrolled corners of ``faces``. With ``x`` the six
        coordinates ``(a0, a1, b0, b1, c0, c1)``: ``D = x^T (L (x) I2) x / 2``
        (``L`` the 3x3 cotangent matrix of the 3D triangle), ``A2 = x^T M x / 2``
        and ``E = A3 ((1 - w) D + w A3) / A2``.
        """
        X = self.V[self.F[faces]]
        cot = np.empty((len(faces), 3))
        e1 = X[:, 1] - X[:, 0]
        e2 = X[:, 2] - X[:, 0]
        cr = np.maximum(np.linalg.norm(np.cross(e1, e2), axis=1), self.eps)
        A3 = 0.5 * cr * self._area_scale
        for c in range(3):
            p = X[:, (c + 1) % 3] - X[:, c]
            q = X[:, (c + 2) % 3] - X[:, c]
            cot[:, c] = np.einsum("ij,ij->i", p, q) / cr
        x = P.reshape(-1, 6)
        Lc = np.zeros((len(faces), 3, 3))
        for c in range(3):
            i, j = (c + 1) % 3, (c + 2) % 3
            Lc[:, i, i] += cot[:, c]
            Lc[:, j, j] += cot[:, c]
            Lc[:, i, j] -= cot[:, c]
            Lc[:, j, i] -= cot[:, c]
        HD = np.zeros((len(faces), 6, 6))
        HD[:, 0::2, 0::2] = Lc
        HD[:, 1::2, 1::2] = Lc
        gD = np.einsum("fij,fj->fi", HD, x)
        D = 0.5 * np.einsum("fi,fi->f", x, gD)
        gA = x @ _M_AREA
        A2 = 0.5 * np.einsum("fi,fi->f", x, gA)
        N = A3 * (self.c1 * D + self.c2 * A3)
        with np.errstate(divide="ignore", invalid="ignore"):
            E = N / A2
        if not want_hess:
            return E, A2
        gN = (A3 * self.c1)[:, None] * gD
        inv = 1.0 / A2
        g = gN * inv[:, None] - (N * inv * inv)[:, None] * gA
        H = (A3 * self.c1 * inv)[:, None, None] * HD
        H -= (inv * inv)[:, None, None] * (gN[:, :, None] * gA[:, None, :]
                                           + gA[:, :, None] * gN[:, None, :])
        H -= (N * inv * inv)[:, None, None] * _M_AREA
        H += (2.0 * N * inv ** 3)[:, None, None] * (gA[:, :, None] * gA[:, None, :])
        lam, Q = np.linalg.eigh(H)
        lam = np.maximum(lam, 1e-9 * np.abs(lam).max(axis=1, keepdims=True))
        Hp = np.einsum("fij,fj,fkj->fik", Q, lam, Q)
        if raw_hessian:
            return E, A2, g, Hp, gA, H
        return E, A2, g, Hp, gA

    def global_newton(self, active_mask, n_iter):
        """Projected Newton on all active vertices at once (boundary ``u1`` fixed)."""
        if n_iter <= 0:
            return
        self._update_area_scale()
        faces = np.flatnonzero(self.alive)
        Fc = self.F[faces]
        verts = np.flatnonzero(active_mask)
        n_v = len(self.u)
        dof = np.full((n_v, 2), -1, dtype=np.int64)
        dof[verts, 0] = np.arange(len(verts))
        inner = verts[~self.bnd[verts]]
        dof[inner, 1] = len(verts) + np.arange(len(inner))
        n_dof = len(verts) + len(inner)
        fd = dof[Fc].reshape(-1, 6)  # (n_f, 6)
        shift = np.zeros((len(faces), 3, 2))
        shift[:, :, 0] = TWO_PI * self.k[faces]
        keep = fd >= 0
        rows = np.broadcast_to(fd[:, :, None], (len(faces), 6, 6))
        cols = np.broadcast_to(fd[:, None, :], (len(faces), 6, 6))
        mask2 = (rows >= 0) & (cols >= 0)
        r_idx, c_idx = rows[mask2], cols[mask2]
        fb = np.flatnonzero(self.free_bnd & active_mask)
        use_true = False
        for _ in range(n_iter):
            P = self.u[Fc] + shift
            x = P.reshape(-1, 6)
            E, A2, g, H, gA, Hraw = self.face_terms(faces, P, raw_hessian=True)
            Etot = E.sum()
            G = np.bincount(fd[keep], weights=g[keep], minlength=n_dof)

            def step(Hf, max_halvings, G=G, A2=A2, gA=gA, x=x, Etot=Etot):
                Hs = sp.csr_matrix((Hf[mask2], (r_idx, c_idx)), shape=(n_dof, n_dof))
                diag = np.abs(Hs.diagonal())
                Hs = Hs + sp.diags(1e-9 * diag.mean() + 1e-12 * diag)
                try:
                    d = _solve_spd(Hs, -G)
                except RuntimeError:  # singular factorization
                    return None
                dec = -G @ d
                if not np.isfinite(dec) or dec <= 1e-13 * abs(Etot):
                    return None
                dU = np.zeros((n_v, 2))
                dU[verts, 0] = d[dof[verts, 0]]
                dU[inner, 1] = d[dof[inner, 1]]
                dx = dU[Fc].reshape(-1, 6)
                # largest step keeping every area above eps: a t^2 + b t + c > 0
                a = 0.5 * np.einsum("fi,ij,fj->f", dx, _M_AREA, dx)
                b = np.einsum("fi,fi->f", gA, dx)
                t = min(1.0, 0.9 * float(_first_positive_root(a, b, A2 - self.eps).min()))
                if len(fb):
                    du1, u1 = dU[fb, 1], self.u[fb, 1]
                    with np.errstate(divide="ignore", invalid="ignore"):
                        tb = np.where(du1 < 0, -u1 / du1,
                                      np.where(du1 > 0, (self.h - u1) / du1, np.inf))
                    t = min(t, 0.9 * float(tb.min()))
                for _ls in range(max_halvings):
                    En, A2n = self.face_terms(faces, (x + t * dx).reshape(-1, 3, 2),
                                              want_hess=False)
                    if np.all(A2n > self.eps) and En.sum() <= Etot - 1e-4 * t * dec:
                        return t, dU, En.sum()
                    t *= 0.5
                return None

            # near the minimum the true Hessian is positive definite and Newton on it
            # converges quadratically; the projected one is the safe, slower fallback
            res = step(Hraw, 3) if use_true else None
            if res is None:
                use_true = False
                res = step(H, 30)
                if res is None:
                    return
                use_true = res[0] == 1.0
            t, dU, Enew = res
            self.u += t * dU
            logger.debug("global Newton: E %.10g -> %.10g, step %.3g", Etot, Enew, t)
            if Etot - Enew <= 1e-12 * abs(Etot):
                return

    # -- insertion ------------------------------------------------------------
    def insert(self, rec):
        rv, rw, rf, rc, rs, df, ds = rec
        nb = len(rv)
        self._update_area_scale()
        # replaced faces get v back (shifts unchanged); v starts at w's lift
        self.F[rf, rc] = rv[rs]
        self.u[rv] = self.u[rw]
        # deleted faces come back; shifts of their third corner relative to w
        rel = {}
        Fr = self.F[rf]
        kr = self.k[rf]
        kv = kr[np.arange(len(rf)), rc]
        for j in range(3):
            xs = Fr[:, j]
            sh = kr[:, j] - kv
            for sl, x, s_ in zip(rs.tolist(), xs.tolist(), sh.tolist(), strict=True):
                rel[(sl, x)] = s_
        for f, sl in zip(df.tolist(), ds.tolist(), strict=True):
            v, w = int(rv[sl]), int(rw[sl])
            kk = [0, 0, 0]
            for c, x in enumerate(self.F[f].tolist()):
                if x != v and x != w:
                    kk[c] = rel[(sl, x)]
            self.k[f] = kk
        self.alive[df] = True

        mask = np.zeros(len(self.u), dtype=bool)
        mask[rv] = True
        inc = self._incidences(mask)
        slot_of = np.full(len(self.u), -1)
        slot_of[rv] = np.arange(nb)
        s = slot_of[inc["iv"]]
        p0 = self.u[rv]
        is_del = np.isin(inc["f"], df)
        # ray directions: bisector of the sector v's faces occupy around w
        x1 = np.full((nb, 2), np.nan)
        xk = np.full((nb, 2), np.nan)
        d_first = is_del & (inc["ib"] == rw[s])  # face (v, w, x1)
        d_last = is_del & (inc["ic"] == rw[s])  # face (v, xk, w)
        x1[s[d_first]] = inc["qc"][d_first]
        xk[s[d_last]] = inc["qb"][d_last]
        a1 = np.arctan2(x1[:, 1] - p0[:, 1], x1[:, 0] - p0[:, 0])
        ak = np.arctan2(xk[:, 1] - p0[:, 1], xk[:, 0] - p0[:, 0])
        sector = np.mod(ak - a1, TWO_PI)
        ang = a1 + 0.5 * sector
        dirs = [np.column_stack([np.cos(ang), np.sin(ang)])]
        for j in range(12):
            a = TWO_PI * j / 12
            dirs.append(np.tile([math.cos(a), math.sin(a)], (nb, 1)))
        bnd = self.bnd[rv]
        best_e = np.full(nb, np.inf)
        best_p = p0.copy()
        fracs = (0.15, 0.3, 0.5, 0.7, 0.85)
        for d in dirs:
            d = d.copy()
            d[bnd] = (1.0, 0.0)
            for sign in (1.0, -1.0):
                dd = sign * d
                _, A20 = self._energy_terms(inc, p0[s], want_hess=False)
                g = 0.5 * np.column_stack([inc["qb"][:, 1] - inc["qc"][:, 1],
                                           inc["qc"][:, 0] - inc["qb"][:, 0]])
                gd = np.einsum("ij,ij->i", g, dd[s])
                with np.errstate(divide="ignore", invalid="ignore"):
                    lim = (self.eps - A20) / gd  # A2(t) = A20 + t gd > eps
                t_lo = np.zeros(nb)
                t_hi = np.full(nb, np.inf)
                pos = gd > 0
                neg = gd < 0
                np.maximum.at(t_lo, s[pos], lim[pos])
                np.minimum.at(t_hi, s[neg], lim[neg])
                zero_bad = (gd == 0) & (A20 <= self.eps)
                infeasible = np.zeros(nb, dtype=bool)
                infeasible[s[zero_bad]] = True
                t_hi = np.where(np.isfinite(t_hi), t_hi, t_lo + 1.0)
                feas = (t_hi > t_lo) & ~infeasible
                for fr in fracs:
                    t = t_lo + fr * (t_hi - t_lo)
                    P = p0 + t[:, None] * dd
                    E, A2 = self._energy_terms(inc, P[s], want_hess=False)
                    okf = A2 > self.eps
                    ok = np.bincount(s, weights=(~okf).astype(np.float64), minlength=nb) == 0
                    Es = np.bincount(s, weights=np.where(okf, E, 0.0), minlength=nb)
                    better = feas & ok & (Es < best_e)
                    best_e[better] = Es[better]
                    best_p[better] = P[better]
        if not np.all(np.isfinite(best_e)):
            bad = rv[~np.isfinite(best_e)]
            raise ParametrizationError(
                f"internal: no flip-free position found for re-inserted vertices {bad[:5].tolist()}"
            )
        self.u[rv] = best_p
        # fix: the energy inputs depend on u of the ring only, so inc stays valid
        self.optimize(rv, n_iter=12, inc=inc)

    def check_positive(self, when):
        """Self-check (``tol.strict``): every current face has positive unrolled area."""
        A = self._signed_areas(np.flatnonzero(self.alive))
        if not np.all(A > 0):
            raise ParametrizationError(f"internal: {np.count_nonzero(A <= 0)} flipped faces {when}")

    # -- output -------------------------------------------------------------
    def finish(self, origin):
        fa = np.flatnonzero(self.alive)
        if len(fa) != len(self.F):
            raise ParametrizationError("internal: some faces were not re-inserted")
        A = self._signed_areas(fa)
        if not np.all(A > 0):
            raise ParametrizationError(
                f"internal: {np.count_nonzero(A <= 0)} flipped faces after optimization"
            )
        u = self.u.copy()
        u[(self.loop_id == 0) & self.bnd, 1] = 0.0
        u[(self.loop_id == 1) & self.bnd, 1] = self.h
        u[:, 1] = np.clip(u[:, 1], 0.0, self.h)
        u[:, 0] = wrap_angle(u[:, 0] - u[origin, 0])
        # seam-aware check with the face_u convention (corners within pi of corner 0)
        bad = flipped_faces(self.F, u)
        if bad.any():
            raise ParametrizationError(
                f"{np.count_nonzero(bad)} faces are flipped or span half the circumference"
                " in the wrapped parametrization (minimum signed area"
                f" {signed_areas(face_u(self.F, u)).min():.3g}); the mesh is too coarse"
            )
        return u
