"""Model quality measures as functions of the number of modes (paper §7.2, eqs. 37–40).

Compactness ``C(m)`` (eq. 37), reconstruction ``R(m)`` (eq. 38),
generalization ``G(m)`` (eq. 39) and specificity ``S(m)`` (eq. 40), each with
its standard error. The three distance measures are always taken to the
*original input meshes* (never to landmarks), so that no correspondence is
favoured by the measure itself (the bias the paper warns about).

Choices where the paper is terse (all documented in the returned dict):

- ``D`` for reconstruction and generalization is the mean closest-point
  distance *from the input mesh to the fitted model surface* (the paper's
  ``D(x, y)``, "from surface y to surface x"), estimated on ``n_points``
  area-uniform, seeded sample points of the input mesh; the model surface is
  the common triangulation, queried with libigl's AABB tree.
- ``D`` for specificity is the mean closest-point distance *from the sample
  surface to the input mesh*, an area-weighted mean over the sample's
  vertices (barycentric vertex areas), estimated on ``n_measure`` random
  vertices per sample: every part of a sample must resemble some real
  shape, which is what specificity asks; the input meshes' AABB trees are
  built once. Each sample is rigidly fitted (ICP, batched Kabsch) to
  the ``n_candidates`` meshes nearest at the identity pose (screened on a
  vertex subset against each mesh's sample points; all shapes are in the
  model frame already), the minimum over those is its distance.
- Standard errors: for ``C(m)`` Davies et al. (2002), ``sqrt(2 / n_s) *
  sum_{i<=m} lambda_i`` (the large-sample standard error of a Gaussian
  sample eigenvalue is ``lambda sqrt(2 / n_s)``); for ``R, G, S`` the
  standard error of the mean, ``std(ddof=1) / sqrt(n)`` over the shapes or
  samples (equal to Davies's ``sigma / sqrt(n - 1)``).
- Variances are per landmark (the model's ``variances_``), in squared input
  units, the same as the MDL's; ``C(m)`` is their cumulative sum.
- Leave-one-out models (generalization) reuse the given alignment (no
  re-alignment without the left-out shape).
- Cost (``benchmarks/bench_evaluation.py``, one 30-shape disks model with 29
  modes, m = 1..7 and 29, 2112 template points): 45 s CPU, of which the
  ~480 Gauss-Newton fits of R and G take two thirds (per iteration: one
  libigl AABB build and query on the moving model surface, one query on the
  input mesh's prebuilt tree, a 35-unknown normal-equation solve) and S one
  third (closest-point queries of 200 x 2112 posed vertices per ``m``; at
  most ``n_measure = 512`` per sample whatever the template's size;
  profiles in ``benchmarks/results/evaluate_profile.md``). The fits of one
  shape share their setup (the mesh's iteration points in query order, its
  face normals, the model's vertex subset), each reconstruction fit over ``m``
  begins at the final state of the one over the previous ``m`` (the same
  surface at the same pose: not evaluated twice; a generalization fit starts
  at the reconstruction's fitted pose of its ``m``), and the first fit of a
  curve starts at the shape's own coefficients (R) or their projection on the
  leave-one-out model (G) rather than at the mean. All of it runs
  with one BLAS thread (:func:`single_threaded_blas`): with the default
  multi-threaded OpenBLAS the same run took 97 s CPU, the tiny
  products spending their time in thread wake-ups and spinning.
- Specificity uses common random numbers: the same standard-normal draws
  ``z (n_samples, k)`` for every ``m``, ``b^m = z[:, :m] * sqrt(eigenvalues)``.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse as sp

from igl_tubecorr._engine import make_engine
from igl_tubecorr._geometry import as_mesh, kabsch
from igl_tubecorr._threads import single_threaded_blas
from igl_tubecorr.errors import OptionError, TubecorrError
from igl_tubecorr.evaluation._geometry import MeshTarget
from igl_tubecorr.evaluation.fitting import _fit, _FitSetup, closest_on
from igl_tubecorr.model import ShapeModel, modes_for_fraction

log = logging.getLogger(__name__)

MEASURES = ("compactness", "reconstruction", "generalization", "specificity")


def _progress(iterable, progress, desc, total=None):
    if not progress:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, total=total, leave=False)


def _se(values, axis=-1):
    values = np.asarray(values, dtype=np.float64)
    n = values.shape[axis]
    if n < 2:
        return np.zeros(np.delete(values.shape, axis))
    return values.std(axis=axis, ddof=1) / np.sqrt(n)


def mode_counts(variances, *, fraction=0.99, max_modes=None, include_all=True):
    """The numbers of modes ``m`` at which the measures are evaluated.

    ``1 .. M`` where ``M`` is the number of modes for ``fraction`` of the total
    variance (or ``max_modes`` if given, capped at the model's modes), plus
    the full model if ``include_all``.
    """
    lam = np.asarray(variances, dtype=np.float64)
    k = int(np.sum(lam > lam.max(initial=0.0) * 1e-12)) if lam.size else 0
    if k == 0:
        return []
    if max_modes is None:
        M = modes_for_fraction(lam[:k], fraction)
    else:
        if int(max_modes) < 1:
            raise OptionError(f"max_modes must be >= 1; got {max_modes}")
        M = int(max_modes)
    M = min(M, k)
    ms = list(range(1, M + 1))
    if include_all and k not in ms:
        ms.append(k)
    return ms


def compactness(variances, n_shapes, ms):
    """Compactness ``C(m) = sum_{i<=m} lambda_i`` (eq. 37) and its standard error.

    Returns ``(C, se)``, each ``(len(ms),)``; ``se = sqrt(2 / n_s) C(m)``
    (Davies et al. 2002).
    """
    lam = np.asarray(variances, dtype=np.float64)
    c = np.cumsum(lam)
    C = np.array([c[m - 1] for m in ms])
    return C, np.sqrt(2.0 / n_shapes) * C


def _prepare(aligned, faces, meshes, n_points, rng):
    X = np.ascontiguousarray(aligned, dtype=np.float64)
    if X.ndim != 3 or X.shape[2] != 3:
        raise TubecorrError(f"aligned must be an (n_s, n_t, 3) array; found {X.shape}")
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= X.shape[1]:
        raise TubecorrError(
            f"faces must be an (n_f, 3) triangulation of the {X.shape[1]} corresponded points"
        )
    meshes = list(meshes)
    if len(meshes) != len(X):
        raise TubecorrError(
            f"got {len(meshes)} meshes for {len(X)} corresponded shapes; pass the input mesh "
            f"of every shape, in the same order"
        )
    seeds = _seeds(rng, len(X))
    targets = []
    for i, (V, F) in enumerate(meshes):
        V, F = as_mesh(V, F, what=f"input mesh {i}")
        targets.append(MeshTarget(V, F, n_points=n_points, rng=np.random.default_rng(seeds[i])))
    return X, faces, targets


def _seeds(rng, n):
    """The per-shape seeds of the mesh sample points (one stream per shape, so a shape's
    points do not depend on which process builds them)."""
    return np.random.SeedSequence(np.random.default_rng(rng).integers(2**32)).spawn(n)


# ------------------------------------------------------------- parallel runs ---
#
# The per-shape fits (reconstruction and generalization of shape i) and the
# specificity's per-mesh ICP and distance queries are independent tasks, run by
# the engine of the run (igl_tubecorr._engine: serial, --jobs processes or Dask
# workers). A task is the same function on the same inputs wherever it runs, so
# the results do not depend on the engine: each worker rebuilds the meshes' trees
# and sample points from the same seeds, and every task runs with one BLAS thread.


def _state_of(X, faces, targets):
    return {"X": X, "faces": faces, "targets": targets, "model": None}


def _worker_state(X, faces, meshes, n_points, seeds):
    """The population a worker holds (built once per worker by the engine)."""
    targets = [MeshTarget(V, F, n_points=n_points, rng=np.random.default_rng(sd))
               for (V, F), sd in zip(meshes, seeds, strict=True)]
    return _state_of(X, faces, targets)


class _Runner:
    """Runs tasks ``fn(state, *args)`` on the engine of ``jobs`` / ``client``; the workers
    each hold the population (``state``: ``X``, ``faces``, ``targets``), this process
    holds it too (serial runs, and the specificity's screening)."""

    def __init__(self, X, faces, targets, *, jobs=1, n_points=2000, seeds=None, client=None):
        self.state = _state_of(X, faces, targets)
        self.engine = make_engine(max(1, int(jobs)), client)
        self._init = (X, faces, [(t.V, t.F) for t in targets], int(n_points), seeds)

    def map(self, fn, arglists):
        """``[fn(state, *a) for a in arglists]``, in order (``arglists`` may be a
        generator: here each task's arguments are made when it runs)."""
        if self.engine.kind == "serial":
            return [fn(self.state, *a) for a in arglists]
        arglists = list(arglists)
        if len(arglists) <= 1:
            return [fn(self.state, *a) for a in arglists]
        return self.engine.map_with_state(fn, arglists, _worker_state, self._init)

    def close(self):
        self.engine.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _full_model(state):
    if state["model"] is None:
        state["model"] = ShapeModel().fit(state["X"])
    return state["model"]


@single_threaded_blas
def _shape_task(state, i, ms, n_iter, bound, which):
    """Reconstruction and generalization errors of shape ``i``, ``(len(ms),)`` each (or
    None if not in ``which``), and the CPU seconds each took."""
    faces, target = state["faces"], state["targets"][i]
    setup = _FitSetup(faces, state["X"].shape[1], target)
    r = g = None
    t0 = time.process_time()
    poses = None
    if "reconstruction" in which or "generalization" in which:
        full = _full_model(state)
        r, poses = _fit_curve(full, faces, target, ms, n_iter=n_iter, bound=bound,
                              setup=setup, b0=full.scores_[i])
    t1 = time.process_time()
    if "generalization" in which:
        loo = ShapeModel().fit(np.delete(state["X"], i, axis=0))
        g = _fit_curve(loo, faces, target, ms, n_iter=n_iter, bound=bound, init=poses,
                       setup=setup, b0=loo.project(state["X"][i][None])[0])[0]
    return r, g, t1 - t0, time.process_time() - t1


@single_threaded_blas
def _icp_task(state, j, samples, w, n_iter):
    return _batched_icp(samples, w, state["targets"][j], n_iter=n_iter)


@single_threaded_blas
def _closest_task(state, j, Y):
    return closest_on(state["targets"][j], Y)[0]


def _fit_curve(model, faces, target, ms, *, n_iter, bound, init=None, setup=None, b0=None):
    """Errors ``(len(ms),)`` and fitted poses of the m-mode fits of ``model`` to
    ``target`` for every ``m`` in ``ms``: each warm-started from the previous ``m``
    (its coefficients and pose, the fit beginning at that one's final state); the
    first from the identity pose and from the coefficients ``b0`` (default 0).
    ``init[a]``, when given, is the starting pose for ``ms[a]`` instead (the full
    model's fitted poses start the leave-one-out fits: a chain of its own drifted
    into worse fits on the demo's rigid model, up to 0.96 standard errors of G).

    ``setup`` (:class:`~igl_tubecorr.evaluation.fitting._FitSetup`) is shared by
    every ``m`` and may be passed in to share it with other fits of the same target.
    """
    errs, poses = [], []
    pose, b, state = None, b0, None
    k = len(model.variances_)
    setup = setup or _FitSetup(faces, len(model.mean_), target)
    prev = None
    for a, m in enumerate(ms):
        mm = min(m, k)
        modes = model.modes_[:mm]
        sd = np.sqrt(model.eigenvalues_[:mm])
        if mm == prev and state is not None:  # the same fit again (m beyond the modes)
            errs.append(errs[-1])
            poses.append(pose)
            continue
        if init is not None:  # another start than the previous final state
            pose, state = init[a], None
        b, pose, _, err, state = _fit(model.mean_, modes, sd, faces, target, pose=pose, b=b,
                                      n_iter=n_iter, bound=bound, setup=setup, start=state,
                                      with_state=True)
        prev = mm
        errs.append(err)
        poses.append(pose)
    return np.array(errs), poses


@single_threaded_blas
def reconstruction(aligned, faces, targets, ms, *, model=None, n_iter=8, bound=None,
                   progress=False, return_poses=False):
    """Reconstruction errors (eq. 38): per ``m`` and shape, ``(len(ms), n_s)``.

    With ``return_poses`` also the fitted poses, ``poses[i][a]`` for shape ``i``
    and ``ms[a]`` (they warm-start :func:`generalization`).
    """
    model = model or ShapeModel().fit(aligned)
    out = np.empty((len(ms), len(targets)))
    poses = []
    for i in _progress(range(len(targets)), progress, "reconstruction"):
        out[:, i], p = _fit_curve(model, faces, targets[i], ms, n_iter=n_iter, bound=bound)
        poses.append(p)
    return (out, poses) if return_poses else out


@single_threaded_blas
def generalization(aligned, faces, targets, ms, *, n_iter=8, bound=None, progress=False,
                   init_poses=None):
    """Generalization errors (eq. 39) with leave-one-out models, ``(len(ms), n_s)``.

    The model without shape ``i`` has at most ``n_s - 2`` modes; larger ``m``
    use all of them. ``init_poses`` (from :func:`reconstruction`) start each
    fit at the full model's fitted pose.
    """
    X = np.asarray(aligned)
    ns = len(X)
    if ns < 3:
        raise TubecorrError(f"generalization needs at least 3 shapes; found {ns}")
    out = np.empty((len(ms), ns))
    for i in _progress(range(ns), progress, "generalization"):
        loo = ShapeModel().fit(np.delete(X, i, axis=0))
        init = None if init_poses is None else init_poses[i]
        out[:, i] = _fit_curve(loo, faces, targets[i], ms, n_iter=n_iter, bound=bound,
                               init=init)[0]
    return out


def _batched_icp(samples, w, target, *, n_iter):
    """Rigid ICP of a batch of sample surfaces onto one mesh.

    ``samples (b, n, 3)`` (a vertex subset), weights ``w (b, n)``; returns
    the fitted rotations ``(b, 3, 3)``, translations ``(b, 3)``, the
    weighted mean distance of the posed points to the mesh ``(b,)`` and their
    squared distances ``(b, n)``.
    """
    b, n, _ = samples.shape
    R = np.broadcast_to(np.eye(3), (b, 3, 3)).copy()
    t = np.zeros((b, 3))
    Wn = w / w.sum(axis=1, keepdims=True)
    for _ in range(n_iter):
        Y = np.einsum("bij,bnj->bni", R, samples) + t[:, None]
        _, C = closest_on(target, Y.reshape(-1, 3))
        R, t = kabsch(samples, C.reshape(b, n, 3), w)
    Y = np.einsum("bij,bnj->bni", R, samples) + t[:, None]
    sqd, _ = closest_on(target, Y.reshape(-1, 3))
    sqd = sqd.reshape(b, n)
    return R, t, np.sum(Wn * np.sqrt(sqd), axis=1), sqd


def _vertex_areas_batch(S, faces, *, block=32):
    """Barycentric vertex areas of the surfaces ``S (b, n_t, 3)`` on ``faces``,
    ``(b, n_t)`` (:func:`igl_tubecorr._geometry.vertex_areas` of each, in blocks)."""
    n_t, n_f = S.shape[1], len(faces)
    M = sp.csr_matrix((np.full(3 * n_f, 1.0 / 3.0), (faces.T.ravel(), np.tile(np.arange(n_f), 3))),
                      shape=(n_t, n_f))
    out = np.empty(S.shape[:2])
    for a in range(0, len(S), block):
        X = S[a:a + block]
        x0 = X[:, faces[:, 0]]
        e1 = X[:, faces[:, 1]] - x0
        e2 = X[:, faces[:, 2]] - x0
        # |e1 x e2| by components (np.cross and np.linalg.norm take twice as long here)
        cx = e1[..., 1] * e2[..., 2] - e1[..., 2] * e2[..., 1]
        cy = e1[..., 2] * e2[..., 0] - e1[..., 0] * e2[..., 2]
        cz = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
        area = 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)  # (b, n_f)
        out[a:a + block] = (M @ area.T).T
    return out


@single_threaded_blas
def specificity(model, faces, targets, ms, *, n_samples=200, rng=0, n_candidates=2,
                n_screen=64, n_icp=256, n_measure=512, n_iter=3, progress=False,
                runner=None):
    """Specificity distances (eq. 40): per ``m`` and sample, ``(len(ms), n_samples)``.

    Each random shape ``x(b)``, ``b ~ N(0, diag(eigenvalues[:m]))``, is
    compared with every input mesh at the identity pose on ``n_screen``
    random vertices (distance to the mesh's area-uniform sample points, a
    KD-tree query; no landmarks involved); it is then rigidly fitted (ICP, ``n_iter`` Kabsch steps
    on ``n_icp`` random vertices) to the ``n_candidates`` nearest meshes. Its
    distance is the area-weighted mean distance of its vertices to the mesh
    that fitted best, at the fitted pose, over ``n_measure`` random vertices
    (all vertices when the surface has no more). How many is what the
    standard error needs: the subset adds a sampling error per sample of the
    order of the spread of its distances over ``sqrt(n_measure)``, which the
    mean over the samples divides by ``sqrt(n_samples)`` again, while the
    standard error is the spread *between* samples over ``sqrt(n_samples)``;
    at ``n_measure = 512`` the first is of the order of 2 % of the second
    (it adds about 0.02 % to the standard error in quadrature), and S(m) of
    the demo disks and the bone phantoms moved by at most 0.16 standard
    errors against 2048 vertices (``benchmarks/results/evaluate_profile.md``).
    The rigid fits need more: with ``n_icp = 128`` instead of 256, S(m) of the
    demo disks moved by 0.85 standard errors. Each sample has its own random
    vertices (the same for every ``m``): one set for all would give every
    sample the same error.

    The work runs as one ICP task per mesh and one distance task per mesh for
    all ``m`` at once (``runner``, internal: the engine's workers); the result
    does not depend on where they run.
    """
    if runner is None:
        with _Runner(None, faces, targets) as r:
            return specificity(model, faces, targets, ms, n_samples=n_samples, rng=rng,
                               n_candidates=n_candidates, n_screen=n_screen, n_icp=n_icp,
                               n_measure=n_measure, n_iter=n_iter, progress=progress,
                               runner=r)
    if n_samples < 2:
        raise OptionError(f"n_samples must be at least 2; got {n_samples}")
    gen = np.random.default_rng(rng)
    k = len(model.variances_)
    ns_ = int(n_samples)
    z = gen.standard_normal((ns_, k))
    n_t = model.mean_.shape[0]
    screen = np.sort(gen.choice(n_t, size=min(n_screen, n_t), replace=False))
    subset = np.sort(gen.choice(n_t, size=min(n_icp, n_t), replace=False))
    # the vertices each sample is measured at: its own random set (the same for every
    # m), so that the sets' errors average out over the samples
    if n_measure >= n_t:
        measured = np.broadcast_to(np.arange(n_t), (ns_, n_t))
    else:
        keys = gen.random((ns_, n_t))
        measured = np.sort(np.argpartition(keys, int(n_measure), axis=1)[:, :int(n_measure)],
                           axis=1)
    rows_ = np.arange(ns_)[:, None]
    ns = len(targets)
    nc = max(1, min(int(n_candidates), ns))
    # per m: the samples at the measured and the ICP's vertices, their area weights and
    # candidate meshes, as one batch of n_m * n_samples surfaces (filled in place)
    nm, n_meas = len(ms), measured.shape[1]
    flat_S = np.empty((nm * ns_, n_meas, 3))
    flat_W = np.empty((nm * ns_, n_meas))
    flat_Si = np.empty((nm * ns_, len(subset), 3))
    flat_Wi = np.empty((nm * ns_, len(subset)))
    flat_c = np.empty((nm * ns_, nc), dtype=np.int64)
    for a, m in enumerate(_progress(ms, progress, "specificity")):
        mm = min(m, k)
        b = z[:, :mm] * np.sqrt(model.eigenvalues_[:mm])
        S = model.reconstruct(b) if mm else np.repeat(model.mean_[None], ns_, axis=0)
        W = _vertex_areas_batch(S, faces)
        # screen at the identity pose on a vertex subset
        Ss = np.ascontiguousarray(S[:, screen])
        Ws = W[:, screen] / W[:, screen].sum(axis=1, keepdims=True)
        D0 = np.empty((ns_, ns))
        for j, tg in enumerate(targets):
            d0 = tg.screen_distance(Ss.reshape(-1, 3))
            D0[:, j] = np.sum(Ws * d0.reshape(ns_, -1), axis=1)
        block = slice(a * ns_, (a + 1) * ns_)
        flat_c[block] = np.argsort(D0, axis=1)[:, :nc]
        flat_Si[block], flat_Wi[block] = S[:, subset], W[:, subset]
        flat_S[block], flat_W[block] = S[rows_, measured], W[rows_, measured]
        del S, W
    nb = len(flat_S)
    best_d = np.full(nb, np.inf)
    best_j = np.zeros(nb, dtype=np.int64)
    best_R = np.broadcast_to(np.eye(3), (nb, 3, 3)).copy()
    best_t = np.zeros((nb, 3))
    # one ICP task per mesh: every (m, sample) that has it among its candidates
    jobs = [(j, np.nonzero(np.any(flat_c == j, axis=1))[0]) for j in range(ns)]
    jobs = [(j, rows) for j, rows in jobs if len(rows)]
    fitted = runner.map(_icp_task, [(j, flat_Si[rows], flat_Wi[rows], n_iter)
                                    for j, rows in jobs])
    for (j, rows), (R, t, d, _) in zip(jobs, fitted, strict=True):
        better = d < best_d[rows]
        r = rows[better]
        best_d[r], best_j[r], best_R[r], best_t[r] = d[better], j, R[better], t[better]
    # the measure itself: the measured vertices, area weighted, at the fitted pose
    Wn = flat_W / flat_W.sum(axis=1, keepdims=True)
    groups = [(j, np.nonzero(best_j == j)[0]) for j in np.unique(best_j)]
    posed = ((j, (np.einsum("bij,bnj->bni", best_R[rows], flat_S[rows])
                  + best_t[rows][:, None]).reshape(-1, 3)) for j, rows in groups)
    out = np.empty(nb)
    for (_, rows), sqd in zip(groups, runner.map(_closest_task, posed), strict=True):
        sqd = sqd.reshape(len(rows), -1)
        out[rows] = np.sum(Wn[rows] * np.sqrt(sqd), axis=1)
    return out.reshape(len(ms), ns_)


@single_threaded_blas
def evaluate_correspondence(aligned, faces, meshes, *, max_modes=None, n_samples=200, rng=0,
                            n_points=2000, n_iter=8, bound=None, n_candidates=2,
                            n_icp=256, n_measure=512, measures=MEASURES, progress=False,
                            jobs=1, client=None):
    """Compactness, reconstruction, generalization and specificity of a correspondence.

    Parameters
    ----------
    aligned : (n_s, n_t, 3)
        Corresponded shapes on the common triangulation, in the model frame.
    faces : (n_f, 3) int
        The common triangulation.
    meshes : list of (V, F)
        The original input meshes, **in the same frame as** ``aligned``
        (transform them with the inverse of the result's poses).
    max_modes : int, optional
        Evaluate ``m = 1 .. max_modes``; default the modes for 99 % of the
        variance. The full model (all modes) is always added.
    n_samples : int, default=200
        Random model samples for the specificity (``n_t`` of eq. 40).
    rng : int, default=0
        Seed (mesh sample points, specificity samples).
    n_points : int, default=2000
        Area-uniform sample points per input mesh for the mesh -> model distance.
    n_iter : int, default=8
        Alternating pose / coefficient iterations per fit (warm-started over m).
    bound : float, optional
        Bound fitted coefficients to ``+-bound`` standard deviations.
    n_candidates : int, default=2
        Meshes each specificity sample is rigidly fitted to.
    n_icp : int, default=256
        Sample vertices the specificity's rigid fits (ICP) use.
    n_measure : int, default=512
        Vertices (random, the ICP's among them) at which a specificity sample's
        distance to the mesh is measured; all when the surface has fewer.
    measures : tuple of str
        Subset of ``MEASURES`` to compute.
    progress : bool, default=False
        tqdm progress bars on stderr.
    jobs : int, default=1
        Worker processes for the per-shape fits (reconstruction and
        generalization of one shape are one task) and the specificity's
        per-mesh queries. The result does not depend on ``jobs``: every task
        is the same computation on the same seeded inputs.
    client : None, ``distributed.Client``, ``"local"`` or a scheduler address
        Run those tasks on Dask workers instead (:mod:`igl_tubecorr._engine`;
        each worker builds the population's mesh trees once). Same results.

    Returns
    -------
    dict
        ``m`` (list), for each measure ``{"value": [...], "se": [...]}`` (lists
        over ``m``), ``per_shape`` (reconstruction / generalization errors
        ``(len(m), n_s)`` and specificity ``(len(m), n_samples)`` as lists),
        ``variances``, ``eigenvalues``, ``modes_99``, ``n_shapes``,
        ``n_points``, ``timings`` (seconds) and the ``options``.

    Examples
    --------
    >>> # metrics = evaluate_correspondence(aligned, faces, meshes_in_model_frame)
    >>> # metrics["generalization"]["value"]
    """
    unknown = set(measures) - set(MEASURES)
    if unknown:
        raise OptionError(f"unknown measures {sorted(unknown)}; choose from {list(MEASURES)}")
    t0 = time.perf_counter()
    X, faces, targets = _prepare(aligned, faces, meshes, n_points, rng)
    model = ShapeModel(faces=faces).fit(X)
    ms = mode_counts(model.variances_, max_modes=max_modes)
    if not ms:
        raise TubecorrError("the corresponded shapes are all identical: the model has no modes")
    ns = len(X)
    res = {
        "m": ms,
        "n_shapes": ns,
        "n_points": int(X.shape[1]),
        "n_modes": int(len(model.variances_)),
        "modes_99": int(model.n_modes_for(0.99)),
        "variances": model.variances_.tolist(),
        "eigenvalues": model.eigenvalues_.tolist(),
        "total_variance": float(model.variances_.sum()),
        "per_shape": {},
        "timings": {"prepare": time.perf_counter() - t0},
        "options": {
            "n_samples": int(n_samples), "rng": rng, "n_points": int(n_points),
            "n_iter": int(n_iter), "bound": bound, "n_candidates": int(n_candidates),
            "n_icp": int(n_icp), "n_measure": int(n_measure),
            "distance_reconstruction": "mean closest-point distance from the input mesh "
                                       "(area-uniform samples) to the fitted model surface",
            "distance_specificity": "area-weighted mean closest-point distance from the "
                                    "rigidly fitted sample surface to the nearest input mesh",
            "se_compactness": "sqrt(2/n_s) * C(m) (Davies et al. 2002)",
            "se_distances": "std(ddof=1)/sqrt(n)",
        },
    }
    if "compactness" in measures:
        C, se = compactness(model.variances_, ns, ms)
        res["compactness"] = {"value": C.tolist(), "se": se.tolist()}
    if int(jobs) < 1:
        raise OptionError(f"jobs must be at least 1; got {jobs}")
    which = tuple(mm for mm in ("reconstruction", "generalization") if mm in measures)
    if "generalization" in which and ns < 3:
        raise TubecorrError(f"generalization needs at least 3 shapes; found {ns}")
    with _Runner(X, faces, targets, jobs=jobs, n_points=n_points,
                 seeds=_seeds(rng, ns), client=client) as runner:
        if which:
            t = time.perf_counter()
            desc = "reconstruction + generalization" if len(which) == 2 else which[0]
            tasks = runner.map(_shape_task, [(i, ms, n_iter, bound, which) for i in range(ns)])
            rows = list(_progress(tasks, progress, desc, total=ns))
            for k, name in enumerate(("reconstruction", "generalization")):
                if name not in which:
                    continue
                E = np.stack([row[k] for row in rows], axis=1)
                res["per_shape"][name] = E.tolist()
                res[name] = {"value": E.mean(axis=1).tolist(), "se": _se(E, axis=1).tolist()}
                # CPU seconds of the fits (summed over the workers)
                res["timings"][name] = float(sum(row[2 + k] for row in rows))
            res["timings"]["fits_wall"] = time.perf_counter() - t
            log.info("%s done in %.1f s", desc, res["timings"]["fits_wall"])
        if "specificity" in measures:
            t = time.perf_counter()
            E = specificity(model, faces, targets, ms, n_samples=n_samples, rng=rng,
                            n_candidates=n_candidates, n_icp=n_icp, n_measure=n_measure,
                            progress=progress, runner=runner)
            res["per_shape"]["specificity"] = E.tolist()
            res["specificity"] = {"value": E.mean(axis=1).tolist(), "se": _se(E, axis=1).tolist()}
            res["timings"]["specificity"] = time.perf_counter() - t
            log.info("specificity done in %.1f s", res["timings"]["specificity"])
    res["options"]["jobs"] = int(jobs)
    res["timings"]["total"] = time.perf_counter() - t0
    return res


__all__ = [
    "MEASURES",
    "compactness",
    "evaluate_correspondence",
    "generalization",
    "mode_counts",
    "reconstruction",
    "specificity",
]
