"""The whole correspondence pipeline, from mesh files to a result folder (paper §2, Fig. 1).

:func:`correspond` turns its keywords into one
:class:`~igl_tubecorr.correspondence.options.CorrespondOptions` (validated
once, one frozen object per stage) and an
:class:`~igl_tubecorr.correspondence.options.EndOptions`, and runs, in order,

1. per shape, in parallel (``jobs``, or Dask workers): every input is read
   once (:func:`igl_tubecorr.mesh.closed.load_whole` with ``puncture``, else
   :func:`igl_tubecorr.mesh.load_mesh`); a tube is parametrized
   (:func:`igl_tubecorr.parametrization.parametrize`, §3.1) and its B-spline
   surface ``x~_i`` fitted (§3.2). A closed input is kept whole;
2. the end stage (``ends="whole-shape"``) on the whole surfaces, closed ones
   uncut: every shape's start end and start pose
   (:func:`igl_tubecorr.correspondence.ends.choose_ends`);
3. the closed inputs cut in correspondence at the points the end stage
   gives (:func:`igl_tubecorr.mesh.closed.cut_closed`), then parametrized
   and fitted like the tubes, their caps kept
   (:mod:`igl_tubecorr.correspondence.caps`); every decided shape's
   parametrization turned to its start end
   (:func:`igl_tubecorr.correspondence.ends.orient_population`). With
   ``ends="rigid"`` a closed input is cut at its own tips in step 1 and
   steps 2-3 are left out;
4. the population size and ``lambda_c``, once
   (:func:`igl_tubecorr.model.mdl.mesh_population_size`,
   :func:`igl_tubecorr.model.mdl.resolve_lambda_c`);
5. the rigid correspondence (§5, Fig. 1a):
   :func:`igl_tubecorr.correspondence.rigid.run_rigid`;
6. the multiresolution nonrigid correspondence (§6, Fig. 1b), one level at a
   time: :func:`igl_tubecorr.correspondence.nonrigid.run_level`;
7. per-shape quality control (:mod:`igl_tubecorr.correspondence.qc`);

and returns a :class:`~igl_tubecorr.correspondence.result.CorrespondenceResult`
(also written as a folder when ``out`` is given). After every stage the
state is checkpointed under ``OUT/checkpoints/``
(:mod:`~igl_tubecorr.correspondence.checkpoints`: stages ``preprocess``,
``rigid``, ``level_1``, ...); ``resume=True`` continues an interrupted run
from the last finished stage, after checking that the checkpoints were made
from the same inputs (SHA-256 of each file or array,
:mod:`~igl_tubecorr.correspondence.inputs`) and the same options.
"""

from __future__ import annotations

import importlib.metadata
import logging
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import scipy
from tqdm.auto import tqdm

import igl_tubecorr
from igl_tubecorr import _io
from igl_tubecorr._cap_fraction import DEFAULT_CAP_FRACTION
from igl_tubecorr._engine import make_engine
from igl_tubecorr.bspline import BSplineSurface, uniform_parameters
from igl_tubecorr.correspondence import ends as ends_stage
from igl_tubecorr.correspondence import nonrigid, qc, rigid
from igl_tubecorr.correspondence.caps import make_cap_maps
from igl_tubecorr.correspondence.checkpoints import Checkpoints, jsonable
from igl_tubecorr.correspondence.inputs import check_sources, hash_source, source_label
from igl_tubecorr.correspondence.objective import population_mdl
from igl_tubecorr.correspondence.options import CorrespondOptions, EndOptions
from igl_tubecorr.correspondence.result import RESULT_PLACES, CorrespondenceResult
from igl_tubecorr.correspondence.surfaces import fit_surfaces, surface_grid
from igl_tubecorr.correspondence.transforms import ParamShape, ShapeState
from igl_tubecorr.errors import (
    CheckpointMismatchError,
    ConvergenceWarning,
    EngineError,
    MeshError,
    OptionError,
)
from igl_tubecorr.mesh import load_mesh
from igl_tubecorr.mesh.cleanup import DEFAULT_MAX_FACES
from igl_tubecorr.mesh.closed import cut_closed, load_whole
from igl_tubecorr.mesh.load import recording_simplifications
from igl_tubecorr.model.mdl import mesh_population_size, resolve_lambda_c
from igl_tubecorr.parametrization import parametrize

log = logging.getLogger(__name__)

__all__ = ["correspond", "CheckpointMismatchError", "versions"]


def _parametrize_one(V, F, name, opts, punctured=None):
    """Parametrize (§3.1) and fit (§3.2) one tube: ``(V, F, u, P, caps)``.

    ``P`` holds the control points of the B-spline approximation ``x~`` on
    the surface grid; ``caps`` the two removed caps of a punctured closed
    input (``punctured``) with their disk maps
    (:func:`igl_tubecorr.correspondence.caps.make_cap_maps`), else None.
    """
    par = parametrize(V, F, method=opts.method, height=opts.height,
                      **dict(opts.parametrize_options))
    F = np.ascontiguousarray(getattr(par, "F", None) if getattr(par, "F", None) is not None
                             else F, dtype=np.int64)
    V = np.ascontiguousarray(V, dtype=np.float64)
    u = np.ascontiguousarray(par.u, dtype=np.float64)
    surface = fit_surfaces([ParamShape(V=V, F=F, u=u, height=opts.height, name=name)],
                           opts.grid, n_samples=opts.n_samples)[0]
    caps = None
    if punctured is not None:
        caps = make_cap_maps(punctured, u, opts.height,
                             flipped=not np.array_equal(F, punctured.F))
    return V, F, u, np.ascontiguousarray(surface.P, dtype=np.float64), caps


class _Prepared(tuple):
    """``(V, F, u, P, caps)`` of :func:`_load_one`, with ``simplified``: how its input
    was simplified when read (:func:`igl_tubecorr.mesh.load.recording_simplifications`),
    or None."""

    simplified = None


def _simplified_records(sources, names, prepared):
    """``correspondence.json``'s ``simplified``: ``{name: {source, faces_in, faces_out,
    hausdorff}}`` of the inputs simplified when read."""
    out = {}
    for s, n, p in zip(sources, names, prepared, strict=True):
        rec = getattr(p, "simplified", None)
        if rec:
            out[n] = {"source": str(Path(s).resolve()) if isinstance(s, Path) else None,
                      **{k: rec[k] for k in ("faces_in", "faces_out", "hausdorff")}}
            log.info("%s: simplified %d -> %d faces (over max_faces), Hausdorff distance to "
                     "the input %.3g", n, rec["faces_in"], rec["faces_out"], rec["hausdorff"])
    return out


def _load_one(source, name, opts, keep_whole=False):
    """Read one input (once), and parametrize and fit it unless it is closed and kept whole.

    ``prepared`` is a :class:`_Prepared` that records how the input was
    simplified when read (inputs over ``max_faces``).

    Runs in a worker process. ``opts`` is a
    :class:`~igl_tubecorr.correspondence.options.PreprocessOptions`. Returns
    ``(prepared, whole)``: ``prepared`` is :func:`_parametrize_one`'s
    ``(V, F, u, P, caps)``, or for a closed genus-0 input with
    ``keep_whole`` and ``puncture`` the whole surface ``(V, F, None, None,
    None)``, which the pipeline cuts in correspondence after the end stage
    (:func:`_cut_one`); without ``keep_whole`` a closed input is punctured at
    its own tips. ``whole`` is the unpunctured surface of an open input read
    with ``puncture`` and ``keep_whole`` (the end stage aligns whole
    surfaces), else None.
    """
    with recording_simplifications() as records:
        prepared, whole = _read_one(source, name, opts, keep_whole)
    out = _Prepared(prepared)
    out.simplified = records[0] if records else None
    return out, whole


def _read_one(source, name, opts, keep_whole):
    """:func:`_load_one` without the record of the simplification."""
    src = str(source) if isinstance(source, Path) else source
    load = opts.load
    if not load.puncture:
        V, F = load_mesh(src, cap_fraction=load.cap_fraction, **load.cleanup())
        return _parametrize_one(V, F, name, opts), None
    V0, F0, closed = load_whole(src, **load.cleanup())
    if closed and keep_whole:
        return (V0, F0, None, None, None), None
    if closed:
        V, F, punctured = cut_closed(V0, F0, cap_fraction=load.cap_fraction)
        return _parametrize_one(V, F, name, opts, punctured), None
    # not closed: the usual checks and messages of a tube
    V, F = load_mesh((V0, F0), puncture=True, cap_fraction=load.cap_fraction)
    return _parametrize_one(V, F, name, opts), ((V0, F0) if keep_whole else None)


def _cut_one(V0, F0, name, opts, cut):
    """A closed surface cut into a tube and two caps (at ``cut``, or its own tips when
    None: :func:`igl_tubecorr.mesh.closed.cut_closed`), parametrized and fitted."""
    V, F, punctured = cut_closed(V0, F0, cut=cut, cap_fraction=opts.load.cap_fraction)
    return _parametrize_one(V, F, name, opts, punctured)


def _per_shape(fn, arglists, labels, *, jobs, progress, client=None, desc, skipped=None,
               log_skips=True):
    """``[fn(*a) for a in arglists]`` in ``jobs`` processes (or on Dask), every failure
    reported.

    ``client`` (a ``distributed.Client``, ``"local"`` or a scheduler address)
    sends the tasks to Dask workers (:mod:`igl_tubecorr._engine`); the
    result does not depend on where they ran.

    Every task is tried; if any fails, one error naming every failed input
    (``labels``) is raised (of the first failure's class), one line per
    input, so bad inputs are all reported at once and nothing is written.
    Given a list ``skipped``, the failures are logged instead (one warning
    line each, unless ``log_skips`` is False), appended to it as ``(index,
    message)`` and get None in the result.
    """
    n = len(arglists)
    results = [None] * n
    errors = []
    bar = tqdm(total=n, desc=desc, unit="shape", disable=not progress,
               file=sys.stderr)

    def record(k, fn):
        try:
            results[k] = fn()
        except EngineError:
            raise  # the cluster failed, not this input: the run stops
        except (MeshError, ValueError) as e:
            errors.append((k, e))
        bar.update(1)

    try:
        with make_engine(min(jobs, n), client) as engine:
            log.info("%s: %d inputs, %s", desc, n, engine.describe())
            for k, result in engine.as_completed(fn, arglists):
                record(k, result)
    finally:
        bar.close()
    errors.sort(key=lambda ke: ke[0])
    if errors and skipped is not None:
        for k, e in errors:
            msg = " ".join(str(e).split())
            if log_skips:
                log.warning("skipped %s: %s", labels[k], msg)
            skipped.append((k, msg))
        return results
    if errors:
        parts = [f"{labels[k]}: {' '.join(str(e).split())}" for k, e in errors]
        if len(errors) > 1:
            msg = (f"{len(errors)} of {n} inputs cannot be used (--skip-invalid / "
                   "skip_invalid=True goes on without them):\n  " + "\n  ".join(parts))
        else:
            msg = parts[0]
        cls = type(errors[0][1])
        try:
            err = cls(msg)
        except TypeError:
            err = MeshError(msg)
        raise err from errors[0][1]
    return results


def _preprocess(sources, names, opts, *, jobs, progress, client=None, skipped=None,
                keep_whole=False):
    """:func:`_load_one` for every input: ``[(prepared, whole)]`` (see there).

    Failures as in :func:`_per_shape`: all reported in one error, or with a
    list ``skipped`` logged, appended there and None in the result.
    """
    labels = [source_label(s, k) for k, s in enumerate(sources)]
    return _per_shape(_load_one, [(s, n, opts, keep_whole) for s, n in
                                  zip(sources, names, strict=True)], labels,
                      jobs=jobs, progress=progress, client=client, desc="load + parametrize",
                      skipped=skipped)


def _cut_in_correspondence(prepared, whole, choices, names, sources, pre, *, jobs, progress,
                           client, skip_invalid):
    """Cut the closed shapes (``prepared[i][2] is None``) at their corresponding points.

    Each closed shape's whole surface ``whole[i]`` is cut along the geodesic
    circles of :func:`~igl_tubecorr.correspondence.ends.cut_of` (its choice
    in ``choices``), so that a shape and a remeshed copy of it are cut along
    the same curves, and parametrized. A cut that fails there is made at the
    shape's own tips instead (a warning: a remeshed twin is then cut up to an
    edge length apart); a shape that cannot be cut at all raises, or with
    ``skip_invalid`` leaves the population.

    Returns ``(prepared, cut_names, gone)``: the shapes cut in
    correspondence by name, and ``[(index, message)]`` of those that left.
    """
    prepared = list(prepared)
    closed = [i for i, p in enumerate(prepared) if p[2] is None]
    if not closed:
        return prepared, [], []
    labels = [source_label(sources[i], i) for i in closed]
    cuts = [ends_stage.cut_of(choices[i], pre.load.cap_fraction) for i in closed]
    failed = []
    new = _per_shape(_cut_one, [(*whole[i], names[i], pre, c) for i, c in
                                zip(closed, cuts, strict=True)], labels,
                     jobs=jobs, progress=progress, client=client,
                     desc="puncture in correspondence", skipped=failed, log_skips=False)
    cut_names = []
    for i, p in zip(closed, new, strict=True):
        if p is not None:
            prepared[i] = p
            cut_names.append(names[i])
    for k, msg in failed:
        log.warning("%s: puncturing at the corresponding points failed (%s); it is "
                    "punctured at its own tips instead (a remeshed twin is then cut up "
                    "to an edge length apart)", names[closed[k]], msg)
    left = [closed[k] for k, _ in failed]
    gone = []
    if left:
        failed = [] if skip_invalid else None
        new = _per_shape(_cut_one, [(*whole[i], names[i], pre, None) for i in left],
                         [source_label(sources[i], i) for i in left], jobs=jobs,
                         progress=progress, client=client, desc="puncture",
                         skipped=failed, log_skips=False)
        for i, p in zip(left, new, strict=True):
            if p is not None:
                prepared[i] = p
        gone = [(left[k], msg) for k, msg in failed or ()]
    return prepared, cut_names, gone


def _without(sources, names, bad, when=""):
    """``(records, keep)`` for the inputs ``bad`` ``[(index, message)]`` that leave the
    population (``--skip-invalid``): their ``correspondence.json`` records and the kept
    indices; raises unless at least 2 are kept."""
    records = [{"name": names[k], "input": source_label(sources[k], k), "reason": msg}
               for k, msg in bad]
    gone = {k for k, _ in bad}
    keep = [k for k in range(len(sources)) if k not in gone]
    if len(keep) < 2:
        raise MeshError(
            f"only {len(keep)} of {len(sources)} inputs can be used ({len(bad)} skipped"
            f"{when}); a correspondence needs at least 2: fix the inputs (see the skipped "
            "lines above)")
    return records, keep


def _quality_control(result, sources, height):
    """QC figures per shape (:mod:`igl_tubecorr.correspondence.qc`), warnings logged."""
    names = result.names
    per = [qc.shape_qc(s.V, s.F, s.u, height=height, surface=s.surface, name=n)
           for s, n in zip(result.shapes, names, strict=True)]
    qc.population_qc(names, per, aligned=result.aligned(),
                     swapped=[st.swap for st in result.states])
    out = {}
    for n, s, q in zip(names, sources, per, strict=True):
        q = dict(q)
        q["input"] = str(s) if isinstance(s, Path) else "arrays"
        out[n] = jsonable(q)
    return out


# ------------------------------------------------------------- records
def versions():
    """Versions of igl_tubecorr and the libraries the results depend on."""
    def dist(name):
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            return None

    return {"igl_tubecorr": igl_tubecorr.__version__, "numpy": np.__version__,
            "scipy": scipy.__version__, "libigl": dist("libigl"),
            "python": platform.python_version()}


def _iterations(info):
    """Iteration counts in an optimizer report: an int, or a dict of them per sub-step."""
    if not isinstance(info, dict):
        return None
    it = info.get("iterations", info.get("nit"))
    if isinstance(it, (int, np.integer)):
        return int(it)
    if isinstance(it, dict):
        out = {}
        for k, v in it.items():
            if isinstance(v, dict):
                v = v.get("iterations", v.get("nit"))
            if isinstance(v, (int, np.integer)):
                out[str(k)] = int(v)
        return out or None
    return None


def _level(L):
    """The stage key of nonrigid level ``L`` (checkpoints, ``info["mdl"]``, timings)."""
    return f"level_{int(L)}"


def _record(opts):
    """The options that decide the result, as recorded in the checkpoints' manifest.

    ``levels`` is not among them (a run can be extended by more levels),
    nor ``jobs`` (the result does not depend on it) nor ``units`` (a label).
    """
    pre = opts.preprocess
    return {
        "height": pre.height, "lambda_c": opts.lambda_c, "alpha_rho": opts.nonrigid.alpha_rho,
        "method": pre.method, "puncture": pre.load.puncture,
        "cap_fraction": pre.load.cap_fraction, "largest_component": pre.load.largest_component,
        "repair": pre.load.repair, "remesh": pre.load.remesh,
        "fix_topology": pre.load.fix_topology, "max_faces": pre.load.max_faces,
        "n_landmarks": opts.n_landmarks,
        "parametrize_options": jsonable(dict(pre.parametrize_options)),
        "optimizer_options": jsonable(dict(opts.extra)),
    }


# ----------------------------------------------------------- the pipeline
def _deadline(t0, time_limit):
    """``time.perf_counter()`` value of the run's time limit, or None."""
    if time_limit is None:
        return None
    try:
        tl = float(time_limit)
    except (TypeError, ValueError):
        tl = float("nan")
    if not np.isfinite(tl) or tl <= 0:
        raise OptionError(
            f"time_limit must be a positive number of seconds (e.g. 600); got {time_limit!r}")
    return t0 + tl


def _convergence(stage_info):
    """Per stage: how it stopped and whether it converged (the report's and the CLI's summary)."""
    out = {}
    for key, rec in stage_info.items():
        if key == "rigid":
            its = rec.get("iterations", {})
            full = its.get("full", {})
            out[key] = {"stop": full.get("stop"), "converged": full.get("converged"),
                        "iterations": full.get("iterations"), "maxiter": full.get("maxiter")}
        else:
            out[key] = {k: rec.get(k) for k in
                        ("stop", "converged", "iterations", "maxiter", "max_gradient", "gtol")}
    return out


def correspond(meshes, *, names=None, height=2 * np.pi, levels=3, lambda_c=None,
               alpha_rho=0.2, method="harmonic", puncture=False, largest_component=False,
               repair=False, n_landmarks=4000, template="auto", out=None, resume=False,
               jobs=1, progress=False, callback=None, parametrize_options=None,
               cap_fraction=DEFAULT_CAP_FRACTION, units=None, time_limit=None, remesh=None,
               fix_topology=False, max_faces=DEFAULT_MAX_FACES, skip_invalid=False,
               overwrite=False, ends="whole-shape",
               start_direction=None, start_points=None, client=None, **optimizer_options):
    """Dense MDL correspondence of a population of tubes (paper §2, Fig. 1).

    Parameters
    ----------
    meshes : sequence of path or (V, F)
        At least two tubes (or closed genus-0 shapes with ``puncture=True``).
        Paths in any format :func:`igl_tubecorr.mesh.load_mesh` reads.
    names : sequence of str, optional
        One per mesh; default the file stems (``shape_000``... for arrays;
        colliding stems get their folder's name in front), made unique and
        file-safe.
    height : float, default=2*pi
        Height ``h`` of the parameter cylinder ``C_h`` (§3.1).
    levels : int, default=3
        Nonrigid resolution levels (§6; 0 stops after the rigid stage).
    lambda_c : float, optional
        MDL cut-off variance (eq. 15) in squared input units; default
        ``(0.01 * size)^2`` with ``size`` the population's area-weighted RMS
        radius (:func:`igl_tubecorr.model.mdl.mesh_population_size`).
    alpha_rho : float, default=0.2
        Weight of the Dirichlet regularizer of ``rho`` (eq. 33).
    method : {"harmonic", "progressive"}, default="harmonic"
        Cylindrical parametrization (§3.1).
    puncture, largest_component, repair : bool, default=False
        Passed to :func:`igl_tubecorr.mesh.load_mesh`.
    cap_fraction : float, default=DEFAULT_CAP_FRACTION (0.05)
        With ``puncture``: the geodesic radius of each cap as a fraction of
        the tube's length between its tips (:mod:`igl_tubecorr._cap_fraction`);
        with ``ends="whole-shape"`` the population's common length, so that
        the cuts correspond.
    remesh : None, True or float, default=None
        Isotropic remeshing of every input (for sliver meshes): True for the
        edge from each mesh, or an edge length in the meshes' units
        (:func:`igl_tubecorr.mesh.cleanup.remesh`).
    fix_topology : bool, default=False
        Drop tiny components and remove small handles of closed inputs
        (:func:`igl_tubecorr.mesh.cleanup.fix_topology`).
    max_faces : int, default=100_000
        An input with more faces is simplified once, when loaded, to half of
        them (:func:`igl_tubecorr.mesh.cleanup.simplify`); the result's
        ``info["simplified"]`` names each with its source path, face counts
        and Hausdorff distance to the input. 0: never.
    skip_invalid : bool, default=False
        Go on without the inputs that cannot be loaded or parametrized (one
        warning line each; listed in ``info["skipped"]`` and
        ``correspondence.json``) as long as two remain; by default any bad
        input stops the run before anything is written.
    n_landmarks : int, default=4000
        Landmarks of the rigid stage (§5), and of the MDL reported per stage
        in ``info["mdl"]`` (every stage measured by the same function on the
        same landmarks and ``lambda_c``, so the numbers compare).
    template : "auto" or (int, int or None), default="auto"
        The common triangulation. ``"auto"``: spread evenly over the mean
        shape's surface, edge length 3/4 of the inputs' median edge length, at
        most 20,000 vertices
        (:func:`igl_tubecorr.correspondence.template.population_template`);
        ``(n_around, n_along)``: the regular grid of
        :func:`igl_tubecorr.correspondence.template.cylinder_template`. For
        closed inputs (``puncture``) both get two cap patches, so the
        corresponded meshes are closed and cover the whole input.
    out : path, optional
        Write the result folder here (layout in ``ARCHITECTURE.md``) and
        checkpoint every stage under ``out/checkpoints/``.
        The folder is locked for the run (a second run on it raises
        :class:`~igl_tubecorr.errors.FolderLockedError` naming the first) and
        every file written is listed in ``out/manifest.json``. An existing
        non-empty folder needs ``overwrite`` or ``resume``
        (:class:`~igl_tubecorr.errors.OutputConflictError` otherwise); an input
        file is never written over.
    resume : bool, default=False
        Continue from the checkpoints in ``out``. They must have been made from
        the same inputs (file contents) and options (``levels`` aside: a run can
        be extended by more levels), else :class:`CheckpointMismatchError`; a
        folder without checkpoints raises
        :class:`~igl_tubecorr.errors.ResultFolderError` and is left unchanged.
    overwrite : bool, default=False
        Replace the result in ``out``: the files its manifest lists are
        replaced, or removed if this run does not write them again; a file in
        ``inputs/``, ``corresponded/``, ``coords/``, ``checkpoints/`` (or
        ``model.npz``, ``correspondence.json``) that tubecorr did not write is
        refused, named. Other files (notes, reports) are left alone.
    jobs : int, default=1
        Processes for the per-shape stages (loading, parametrization); 1 runs
        them in this process. The result does not depend on ``jobs``.
    client : None, ``distributed.Client``, ``"local"`` or a scheduler address
        Run the per-shape stages on Dask workers instead (``pip install
        'igl_tubecorr[dask]'``): ``"local"`` starts a ``LocalCluster`` of
        ``jobs`` workers for the call, an address (``"tcp://host:8786"``)
        connects to a running scheduler, a ``Client`` is used as it is. The
        workers need igl_tubecorr and the input paths; the optimization stays
        in this process. The result does not depend on it.
    progress : bool, default=False
        Progress bars per stage (tqdm, on stderr).
    callback : callable, optional
        ``callback(stage, states, info)`` after each optimization stage
        (``"rigid"``, ``"level_1"``, ...) once its checkpoint is written.
    parametrize_options : dict, optional
        Extra keyword options of :func:`igl_tubecorr.parametrization.parametrize`.
    units : str, optional
        The meshes' length unit (e.g. ``"mm"``), recorded in
        ``info["options"]["units"]`` for reports; it changes no computation.
    **optimizer_options
        Options of one stage, routed by
        :func:`igl_tubecorr.correspondence.options.split_options`: of the
        rigid stage (:class:`~igl_tubecorr.correspondence.options.RigidOptions`:
        ``gtol``, ``n_init``, ``n_angles``, ``reference``, ``minor_axes_swap``,
        ``coarse_first``, ``procrustes``, and ``rigid_maxiter`` for its
        ``maxiter``), of the nonrigid stage
        (:class:`~igl_tubecorr.correspondence.options.NonrigidOptions`:
        ``n_p0``, ``gtol0``, ``rho_grid0``, ``surface_grid0``, ``maxiter``
        (an int or one cap per level), ``gauge_weight``, ``fold_samples``,
        ``maxcor``), of both (``alpha_tau``), or of the surface fits (``grid``,
        ``n_samples``). Unknown names raise :class:`OptionError`.

    ends : {"whole-shape", "rigid"}, default="whole-shape"
        Who chooses which end of every shape is the start (``u1 = 0``):
        ``"whole-shape"``: rigid alignment of the whole surfaces (closed ones
        before puncturing; :mod:`igl_tubecorr.correspondence.ends`), which
        also gives the rigid stage its start poses; a shape whose ends the
        alignment cannot tell apart is left to the rigid stage (a warning,
        and ``ambiguous`` in ``info["ends"]``). ``"rigid"``: the rigid stage
        alone, from the principal axes of the parametrized tubes
        (:class:`~igl_tubecorr.correspondence.options.EndMode`).
    start_direction : (x, y, z) or "X,Y,Z", optional
        The start end of every shape is the one farther along this direction
        in its file's frame (scanner frames share a head-foot axis).
    start_points : path or mapping, optional
        One point near the start end of every shape: a CSV file of
        ``name,x,y,z`` rows or a mapping ``name -> (x, y, z)``; names as the
        shapes' ``names``.
    time_limit : float, optional
        Wall-clock bound of the run in seconds, from the call (``--time-limit``).
        A nonrigid level that is running when it passes stops after its
        current iteration (its record's ``stop`` is ``"time_limit"``), the
        later levels are skipped (``info["skipped_levels"]``) and a
        :class:`~igl_tubecorr.errors.ConvergenceWarning` says so; the result
        is that of the last level run. Loading and the rigid stage always run
        to the end. Not part of the checkpointed options: ``resume`` may
        change it.
    maxiter, gtol0, ... : optimizer options
        Routed to their stage (:func:`~igl_tubecorr.correspondence.options.split_options`):
        ``maxiter`` is the nonrigid iteration cap per level (an int, or one per
        level such as ``(400, 200, 100)``), ``gtol0`` its gradient tolerance
        (level ``L`` stops at ``gtol0 * 2^-L``), ``rigid_maxiter`` and ``gtol``
        the rigid stage's.

    Returns
    -------
    CorrespondenceResult
        ``info`` holds ``options``, ``mdl`` (per stage: ``initial`` =
        parametrization with principal-axes alignment, ``rigid``,
        ``level_1``...), ``iterations``, ``timings`` (seconds per stage,
        ``total``), ``versions`` and the optimizer's own reports under
        ``stages``.

    Examples
    --------
    >>> from igl_tubecorr.phantoms import make_population      # doctest: +SKIP
    >>> pop = make_population("disks", 6, seed=0)              # doctest: +SKIP
    >>> res = correspond(pop.meshes, levels=1)                 # doctest: +SKIP
    >>> res.corresponded(0).shape                              # doctest: +SKIP
    (2112, 3)
    """
    t0 = time.perf_counter()
    opts = CorrespondOptions.from_keywords(
        height=height, method=method, repair=repair, largest_component=largest_component,
        puncture=puncture, cap_fraction=cap_fraction, remesh=remesh, fix_topology=fix_topology,
        max_faces=max_faces, parametrize_options=parametrize_options,
        alpha_rho=alpha_rho, levels=levels, lambda_c=lambda_c, n_landmarks=n_landmarks,
        template=template, jobs=jobs, units=units, **optimizer_options)
    if resume and out is None:
        raise OptionError("resume=True needs the output folder (out) that holds the checkpoints")
    deadline = _deadline(t0, time_limit)
    if overwrite and out is None:
        raise OptionError("overwrite=True needs the output folder (out) to write into")
    end_opts = EndOptions(mode=ends, start_direction=start_direction, start_points=start_points)
    sources, names = check_sources(meshes, names)
    end_opts.check_names(names)
    if out is None:
        return _run(opts, sources, names, None, resume=False, progress=progress,
                    callback=callback, t0=t0, deadline=deadline, time_limit=time_limit,
                    skip_invalid=skip_invalid, end_opts=end_opts, client=client)
    # the result folder: locked for this run, every file recorded in its manifest
    # before it is written, nothing replaced that tubecorr did not write (or an input)
    with _io.OutputFolder(out, kind="correspond", places=RESULT_PLACES,
                          inputs=[s for s in sources if isinstance(s, Path)],
                          overwrite=overwrite, resume=resume, can_resume=True) as folder:
        return _run(opts, sources, names, folder, resume=resume, progress=progress,
                    callback=callback, t0=t0, deadline=deadline, time_limit=time_limit,
                    skip_invalid=skip_invalid, end_opts=end_opts, client=client)


def _run(opts, sources, names, folder, *, resume, progress, callback, t0, deadline,
         time_limit, skip_invalid, end_opts, client=None):
    """:func:`correspond` once its inputs are checked and its folder (if any) is open."""
    pre, levels, height = opts.preprocess, opts.levels, opts.preprocess.height
    record = _record(opts)
    record["ends"] = end_opts.record()

    ckpt, done = None, []
    if folder is not None:
        inputs = [{"name": n, "sha256": hash_source(s)} for n, s in zip(names, sources,
                                                                         strict=True)]
        ckpt = Checkpoints(folder, inputs, record)
        if resume:
            done = ckpt.check()
    timings, stage_info, resumed = {}, {}, []

    # 1-3. per shape: read, the ends, the cuts, parametrize, fit x~ (or the checkpoint)
    all_names, skipped_inputs, end_records, simplified = list(names), [], None, {}
    if "preprocess" in done:
        prepared, timings["preprocess"], kept, end_records = ckpt.load_shapes(len(sources),
                                                                              names)
        if kept is not None and len(kept) < len(names):
            skipped_inputs = [{"name": n, "input": source_label(s, k),
                               "reason": "skipped before"}
                              for k, (n, s) in enumerate(zip(names, sources, strict=True))
                              if n not in kept]
            keep_idx = [names.index(n) for n in kept]
            sources = [sources[k] for k in keep_idx]
            names = list(kept)
        simplified = ckpt.load_simplified()
        resumed.append("preprocess")
    else:
        t = time.perf_counter()
        bad = [] if skip_invalid else None
        whole_shape = end_opts.whole_shape
        # 1. read every input once; tubes are parametrized here, closed inputs kept
        # whole for the end stage (with the whole-shape ends)
        loaded = _preprocess(sources, names, pre, jobs=opts.jobs, progress=progress,
                             client=client, skipped=bad, keep_whole=whole_shape)
        timings["preprocess"] = time.perf_counter() - t
        if bad:
            skipped_inputs, keep_idx = _without(sources, names, bad)
            sources = [sources[k] for k in keep_idx]
            names = [names[k] for k in keep_idx]
            loaded = [loaded[k] for k in keep_idx]
        prepared = [p for p, _ in loaded]
        simplified = _simplified_records(sources, names, prepared)
        if whole_shape:
            t = time.perf_counter()
            # 2. the ends and start poses from the whole surfaces (closed ones uncut)
            whole = [w if w is not None else (p[0], p[1]) for p, w in loaded]
            del loaded
            choices = ends_stage.choose_ends(
                whole, names=names, start_direction=end_opts.start_direction,
                start_points=None if end_opts.start_points is None
                else dict(end_opts.start_points))
            # 3. the closed inputs cut at corresponding points, then parametrized
            prepared, cut_names, gone = _cut_in_correspondence(
                prepared, whole, choices, names, sources, pre, jobs=opts.jobs,
                progress=progress, client=client, skip_invalid=skip_invalid)
            del whole
            if gone:
                # closed inputs that could not be punctured at all (--skip-invalid)
                for k, msg in gone:
                    log.warning("skipped %s: %s", source_label(sources[k], k), msg)
                records, keep_idx = _without(sources, names, gone, " when puncturing")
                skipped_inputs += records
                sources = [sources[k] for k in keep_idx]
                names = [names[k] for k in keep_idx]
                prepared = [prepared[k] for k in keep_idx]
                choices = [choices[k] for k in keep_idx]
            # ... and every decided shape's parametrization turned to its chosen start end
            prepared, end_records = ends_stage.orient_population(
                prepared, choices, names, height=height, grid=pre.grid,
                n_samples=pre.n_samples, cut_names=cut_names)
            timings["ends"] = time.perf_counter() - t
        if ckpt is not None:
            if not done:
                ckpt.reset()
            ckpt.save_shapes(names, prepared, timings["preprocess"], ends=end_records,
                             simplified=simplified)
    grid = surface_grid(pre.grid, height)
    shapes = [ParamShape(V=V, F=F, u=u, height=height, name=n, surface=BSplineSurface(grid, P),
                         caps=caps)
              for (V, F, u, P, caps), n in zip(prepared, names, strict=True)]
    surfaces = [s.surface for s in shapes]

    # 4. the population's size and lambda_c, once for every stage
    size = mesh_population_size(shapes)
    lc = resolve_lambda_c(opts.lambda_c, size)

    # 5. rigid correspondence (§5)
    if "rigid" in done:
        states, stage_info["rigid"], timings["rigid"] = ckpt.load_states("rigid", len(names))
        resumed.append("rigid")
    else:
        t = time.perf_counter()
        start_poses, fixed_ends = ends_stage.rigid_hints(end_records)
        states, info = rigid.run_rigid(shapes, surfaces, lambda_c=lc, scale=size,
                                       n_landmarks=opts.n_landmarks, options=opts.rigid,
                                       progress=progress, start_poses=start_poses,
                                       fixed_ends=fixed_ends)
        timings["rigid"] = time.perf_counter() - t
        stage_info["rigid"] = info
        if ckpt is not None:
            ckpt.save_states("rigid", states, info, timings["rigid"])
        if callback is not None:
            callback("rigid", states, info)
    rigid_states = states

    # 6. nonrigid levels (§6), each from the previous one
    level_states, resuming, skipped = {}, True, []
    for lv in range(1, levels + 1):
        key = _level(lv)
        resuming = resuming and key in done
        if not resuming and deadline is not None and (
                skipped or time.perf_counter() > deadline):
            skipped.append(lv)
            continue
        if resuming:
            states, stage_info[key], timings[key] = ckpt.load_states(key, len(names))
            resumed.append(key)
        else:
            t = time.perf_counter()
            states, rec = nonrigid.run_level(surfaces, states, lv, height=height, lambda_c=lc,
                                             scale=size, options=opts.nonrigid,
                                             progress=progress, deadline=deadline)
            timings[key] = time.perf_counter() - t
            stage_info[key] = rec
            if ckpt is not None:
                ckpt.save_states(key, states, rec, timings[key])
            if callback is not None:
                callback(key, [s.copy() for s in states], rec)
        level_states[key] = states

    if skipped:
        warnings.warn(
            f"the time limit of {time_limit:g} s was reached: nonrigid level"
            f"{'s' if len(skipped) > 1 else ''} {', '.join(map(str, skipped))} skipped; the "
            f"result is that of {'the rigid stage' if not level_states else list(level_states)[-1]}"
            f" (give more time with --time-limit, or resume with --resume)",
            ConvergenceWarning, stacklevel=2)

    # MDL per stage, all on the same landmarks with the same lambda_c
    U = uniform_parameters(opts.n_landmarks, height)
    initial = [ShapeState.from_dict(d) for d in stage_info["rigid"]["initial_states"]]
    mdl = {"initial": float(population_mdl(shapes, initial, U, lambda_c=lc)),
           "rigid": float(population_mdl(shapes, rigid_states, U, lambda_c=lc))}
    for key, st in level_states.items():
        mdl[key] = float(population_mdl(shapes, st, U, lambda_c=lc))
    timings["total"] = time.perf_counter() - t0

    info = {
        "skipped": skipped_inputs,
        "simplified": simplified,
        "inputs_given": len(all_names),
        "options": {**record, "levels": levels,
                    "template": (opts.template if isinstance(opts.template, str)
                                 else list(opts.template)),
                    "jobs": opts.jobs, "units": opts.units, "lambda_c_used": lc},
        "lambda_c": lc,
        "mdl": mdl,
        "mdl_landmarks": opts.n_landmarks,
        "iterations": {k: _iterations(v) for k, v in stage_info.items()
                       if _iterations(v) is not None},
        "timings": timings,
        "resumed": resumed,
        "versions": versions(),
        "stages": jsonable(stage_info),
        "n_landmarks_final": opts.n_landmarks,
        "time_limit": None if time_limit is None else float(time_limit),
        "skipped_levels": skipped,
        "convergence": _convergence(stage_info),
    }
    if end_records is not None:
        info["ends"] = ends_stage.final_records(end_records, prepared, rigid_states)
    result = CorrespondenceResult(names, shapes, states, info, template=opts.template,
                                  rigid_states=rigid_states)
    # per-shape quality control (figures + one warning line per suspect shape)
    t = time.perf_counter()
    result.info["qc"] = _quality_control(result, sources, height)
    timings["qc"] = time.perf_counter() - t
    if folder is not None:
        result.save(folder)
    return result
