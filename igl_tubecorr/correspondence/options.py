"""The options of each correspondence stage: frozen dataclasses, validated once.

:func:`~igl_tubecorr.correspondence.pipeline.correspond` takes its options as
keywords (the documented API) and :func:`split_options` sends each keyword to
the stage that uses it, building one object per stage:

- :class:`LoadOptions`: how a mesh file becomes a tube
  (:func:`igl_tubecorr.mesh.load_mesh`);
- :class:`PreprocessOptions`: the per-shape stage, loading plus the
  cylindrical parametrization (§3.1) and the B-spline surface fit (§3.2);
- :class:`RigidOptions`: the rigid stage (§5,
  :func:`~igl_tubecorr.correspondence.rigid.run_rigid`);
- :class:`NonrigidOptions`: the multiresolution nonrigid stage (§6,
  :func:`~igl_tubecorr.correspondence.nonrigid.run_level`);
- :class:`EndOptions`: who chooses every shape's start end (:class:`EndMode`)
  and the user's start direction or start points
  (:mod:`~igl_tubecorr.correspondence.ends`).

Every object checks and normalizes its fields when it is built (a bad value
raises :class:`~igl_tubecorr.errors.OptionError` naming the option, what it
got and what it needs) and cannot change afterwards, so a stage never checks
its options again. Options that several stages share (the cylinder height,
``lambda_c``, the landmark count) are arguments of the stage functions, not
fields.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from enum import Enum
from pathlib import Path

import numpy as np

from igl_tubecorr._cap_fraction import DEFAULT_CAP_FRACTION, check_cap_fraction
from igl_tubecorr.correspondence.surfaces import DEFAULT_FIT_SAMPLES
from igl_tubecorr.correspondence.user_ends import (
    parse_start_direction,
    read_start_points,
    start_points_for,
)
from igl_tubecorr.errors import OptionError
from igl_tubecorr.mesh.cleanup import DEFAULT_MAX_FACES, check_max_faces
from igl_tubecorr.model.mdl import check_lambda_c
from igl_tubecorr.parametrization import METHODS

__all__ = [
    "LoadOptions",
    "PreprocessOptions",
    "RigidOptions",
    "NonrigidOptions",
    "EndMode",
    "EndOptions",
    "CorrespondOptions",
    "split_options",
]



# ------------------------------------------------------------ checks
def _set(obj, name, value):
    object.__setattr__(obj, name, value)


def _number(obj, name, *, low=None, strict=True, high=None, example=None):
    """Coerce field ``name`` to a finite float in the given range."""
    v = getattr(obj, name)
    try:
        x = float(v)
    except (TypeError, ValueError):
        x = math.nan
    ok = math.isfinite(x) and (low is None or (x > low if strict else x >= low)) and (
        high is None or x < high)
    if not ok:
        rng = []
        if low is not None:
            rng.append(f"{'>' if strict else '>='} {low:g}")
        if high is not None:
            rng.append(f"< {high:g}")
        hint = f" (e.g. {example})" if example is not None else ""
        raise OptionError(f"{name} must be a number {' and '.join(rng)}{hint}; got {v!r}")
    _set(obj, name, x)


def _whole(obj, name, *, low, example=None):
    """Coerce field ``name`` to an int ``>= low``."""
    v = getattr(obj, name)
    try:
        ok = int(v) == v and int(v) >= low
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok or isinstance(v, bool):
        hint = f" (e.g. {example})" if example is not None else ""
        raise OptionError(f"{name} must be a whole number >= {low}{hint}; got {v!r}")
    _set(obj, name, int(v))


def _grid_pair(obj, name, *, low0=3, low1=2, allow_object=False):
    """``None``, an ``(m0, m1)`` pair of ints, or (``allow_object``) a CylinderGrid."""
    v = getattr(obj, name)
    if v is None:
        return
    if allow_object and hasattr(v, "m0") and hasattr(v, "m1"):
        return
    try:
        m0, m1 = v
        ok = int(m0) == m0 and int(m1) == m1 and int(m0) >= low0 and int(m1) >= low1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise OptionError(
            f"{name} must be a pair (m0, m1) of control intervals around and along, with "
            f"m0 >= {low0} and m1 >= {low1}"
            + (", or a bspline.CylinderGrid" if allow_object else "") + f"; got {v!r}")
    _set(obj, name, (int(m0), int(m1)))


# ------------------------------------------------------------ stages
@dataclass(frozen=True)
class LoadOptions:
    """How a mesh file becomes a validated tube (:func:`igl_tubecorr.mesh.load_mesh`).

    Attributes
    ----------
    repair : bool
        Remove degenerate/duplicate faces and unreferenced vertices, re-orient.
    largest_component : bool
        Keep the connected component with the largest area.
    puncture : bool
        Puncture closed genus-0 shapes at the tube's two ends.
    cap_fraction : float
        With ``puncture``: the geodesic radius of each cap as a fraction of the
        tube's length between its tips along the surface, in ``(0, 0.5)``
        (:mod:`igl_tubecorr._cap_fraction`). With the
        whole-shape ends the length is the population's common one
        (:func:`~igl_tubecorr.correspondence.ends.choose_ends`'s ``cut_length``),
        so that the cuts correspond; otherwise each shape's own.
    remesh : None, True or float
        Isotropic remeshing: True for the edge from the mesh, or the edge
        length (:func:`igl_tubecorr.mesh.cleanup.remesh`); None (or False): none.
    fix_topology : bool
        Drop tiny components, remove small handles
        (:func:`igl_tubecorr.mesh.cleanup.fix_topology`).
    max_faces : int
        Face budget: an input with more faces is simplified once, when it is
        loaded, to half of them (:func:`igl_tubecorr.mesh.cleanup.simplify`);
        0: never. The default, 100,000, simplifies a femur at 1 mm (60-90k
        vertices) to 50,000 faces, more than the template's at most 20,000
        vertices can use.
    """

    repair: bool = False
    largest_component: bool = False
    puncture: bool = False
    cap_fraction: float = DEFAULT_CAP_FRACTION
    remesh: object = None
    fix_topology: bool = False
    max_faces: int = DEFAULT_MAX_FACES

    def __post_init__(self):
        for name in ("repair", "largest_component", "puncture", "fix_topology"):
            _set(self, name, bool(getattr(self, name)))
        _set(self, "cap_fraction", check_cap_fraction(self.cap_fraction))
        if self.remesh is False:
            _set(self, "remesh", None)
        elif self.remesh is not None and self.remesh is not True:
            _number(self, "remesh", low=0.0, example="True, or an edge length such as 1.5")
        _set(self, "max_faces", check_max_faces(self.max_faces))

    def kwargs(self):
        """The keyword arguments of :func:`igl_tubecorr.mesh.load_mesh`."""
        return asdict(self)

    def cleanup(self):
        """The clean-up keywords (all but ``puncture`` and ``cap_fraction``) of
        :func:`igl_tubecorr.mesh.load_mesh` and :func:`igl_tubecorr.mesh.closed.load_whole`."""
        return {"repair": self.repair, "largest_component": self.largest_component,
                "remesh": self.remesh, "fix_topology": self.fix_topology,
                "max_faces": self.max_faces}


@dataclass(frozen=True)
class PreprocessOptions:
    """The per-shape stage: load, parametrize (§3.1), fit the B-spline surface (§3.2).

    Attributes
    ----------
    height : float
        Height ``h`` of the parameter cylinder.
    method : {"harmonic", "progressive"}
        Cylindrical parametrization.
    load : LoadOptions
    parametrize_options : tuple of (name, value)
        Extra keywords of :func:`igl_tubecorr.parametrization.parametrize`
        (a dict is accepted and stored sorted, so the object stays hashable).
    grid : (m0, m1), CylinderGrid or None
        Surface grid of every shape's fit ``x~_i``; None: ``32 x (32 h / 2pi + 1)``.
    n_samples : int
        Mesh samples per surface fit.
    """

    height: float = 2 * math.pi
    method: str = "harmonic"
    load: LoadOptions = field(default_factory=LoadOptions)
    parametrize_options: tuple = ()
    grid: object = None
    n_samples: int = DEFAULT_FIT_SAMPLES

    def __post_init__(self):
        _number(self, "height", low=0.0, example="2*pi")
        if self.method not in METHODS:
            raise OptionError(f"method must be one of {list(METHODS)}; got {self.method!r}")
        if not isinstance(self.load, LoadOptions):
            raise OptionError(f"load must be a LoadOptions; got {type(self.load).__name__}")
        po = self.parametrize_options
        if po is None:
            po = ()
        if isinstance(po, dict):
            po = tuple(sorted(po.items()))
        _set(self, "parametrize_options", tuple(po))
        _grid_pair(self, "grid", allow_object=True)
        _whole(self, "n_samples", low=10, example=DEFAULT_FIT_SAMPLES)


@dataclass(frozen=True)
class RigidOptions:
    """Options of the rigid stage (§5).

    See :func:`~igl_tubecorr.correspondence.rigid.rigid_correspondence` for
    their meaning. ``correspond`` takes them under the same names, except ``maxiter``, which
    it takes as ``rigid_maxiter`` (its ``maxiter`` is the nonrigid stage's).
    """

    gtol: float = 0.01
    alpha_tau: float = 1e6
    n_init: int = 1000
    n_angles: int = 36
    maxiter: int = 500
    reference: int | None = None
    minor_axes_swap: bool = True
    coarse_first: bool = True
    procrustes: bool = True

    def __post_init__(self):
        _number(self, "gtol", low=0.0, example=0.01)
        _number(self, "alpha_tau", low=0.0, strict=False, example="1e6")
        _whole(self, "n_init", low=2, example=1000)
        _whole(self, "n_angles", low=1, example=36)
        _whole(self, "maxiter", low=0, example=500)
        if self.reference is not None:
            _whole(self, "reference", low=0)
        for name in ("minor_axes_swap", "coarse_first", "procrustes"):
            _set(self, name, bool(getattr(self, name)))


@dataclass(frozen=True)
class NonrigidOptions:
    """Options of the nonrigid stage (§6).

    See :func:`~igl_tubecorr.correspondence.nonrigid.nonrigid_correspondence`
    for their meaning. ``maxiter`` is stored as a tuple, one cap per level, the last repeating
    for further levels (an int gives one cap for every level).
    """

    alpha_rho: float = 0.2
    alpha_tau: float = 1e6
    n_p0: int = 250
    n_p_growth: int = 4
    gtol0: float = 0.01
    rho_grid0: tuple | None = None
    surface_grid0: tuple | None = None
    maxiter: tuple = (400, 200, 100)
    gauge_weight: float = 1.0
    fold_samples: int = 3
    maxcor: int = 20
    barrier_weight: float = 1.0
    barrier_delta: float = 0.25
    flat_window: int = 20
    flat_rtol: float = 1e-5
    round_gains: tuple = (0.0, 0.0)

    def __post_init__(self):
        _number(self, "alpha_rho", low=0.0, strict=False, example=0.2)
        _number(self, "alpha_tau", low=0.0, strict=False, example="1e6")
        _whole(self, "n_p0", low=2, example=250)
        _whole(self, "n_p_growth", low=1, example=4)
        _number(self, "gtol0", low=0.0, example=0.01)
        _grid_pair(self, "rho_grid0", low0=3, low1=2)
        _grid_pair(self, "surface_grid0", low0=3, low1=2)
        m = self.maxiter
        try:
            caps = (m,) if not isinstance(m, (tuple, list)) else tuple(m)
            ok = len(caps) > 0 and all(
                not isinstance(c, bool) and int(c) == c and int(c) >= 0 for c in caps)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise OptionError(
                f"maxiter must be a whole number >= 0 or a sequence of them, one cap per "
                f"nonrigid level (e.g. (400, 200, 100)); got {m!r}")
        _set(self, "maxiter", tuple(int(c) for c in caps))
        _number(self, "gauge_weight", low=0.0, strict=False, example=1.0)
        _whole(self, "fold_samples", low=1, example=3)
        _whole(self, "maxcor", low=1, example=20)
        _number(self, "barrier_weight", low=0.0, strict=False, example=1.0)
        _number(self, "barrier_delta", low=0.0, high=1.0, example=0.25)
        _whole(self, "flat_window", low=1, example=20)
        _number(self, "flat_rtol", low=0.0, strict=False, example="1e-5")
        try:
            gains = tuple(float(g) for g in self.round_gains)
        except (TypeError, ValueError):
            gains = ()
        if len(gains) != 2 or not all(math.isfinite(g) and g >= 0 for g in gains):
            raise OptionError(
                f"round_gains must be two numbers >= 0 (angular, axial), the regularizer's "
                f"extra weight on round sections (e.g. (20, 9); (0, 0) is the paper's); got "
                f"{self.round_gains!r}")
        _set(self, "round_gains", gains)

    def cap(self, level):
        """Iteration cap of ``level`` (1-based)."""
        return self.maxiter[min(int(level), len(self.maxiter)) - 1]


class EndMode(str, Enum):
    """Who chooses which end of every shape is its start (``u1 = 0``).

    ``WHOLE_SHAPE`` (``"whole-shape"``, the default): rigid alignment of the
    whole surfaces (closed ones before puncturing,
    :func:`~igl_tubecorr.correspondence.ends.choose_ends`), which also gives
    the rigid stage its start poses and the closed shapes their cuts in
    correspondence. ``RIGID`` (``"rigid"``): the rigid stage alone, from the
    principal axes of the parametrized tubes (§5.1).
    """

    WHOLE_SHAPE = "whole-shape"
    RIGID = "rigid"


@dataclass(frozen=True)
class EndOptions:
    """How :func:`~igl_tubecorr.correspondence.pipeline.correspond` chooses the ends.

    Attributes
    ----------
    mode : EndMode or its value (``"whole-shape"``, ``"rigid"``)
    start_direction : (3,) unit vector or None
        Given as ``"X,Y,Z"`` or three numbers; stored normalized. The start
        end of every shape is the one farther along it.
    start_points : tuple of (name, (x, y, z)) or None
        Given as a CSV path (``name,x,y,z`` rows) or a mapping name -> point;
        stored sorted by name. The start end of every shape is the one
        nearer its point.

    A start direction and start points exclude each other, and both need
    ``mode=EndMode.WHOLE_SHAPE``.
    """

    mode: EndMode = EndMode.WHOLE_SHAPE
    start_direction: tuple | None = None
    start_points: tuple | None = None

    def __post_init__(self):
        try:
            _set(self, "mode", EndMode(self.mode))
        except ValueError:
            raise OptionError(f"ends must be one of {[m.value for m in EndMode]}; "
                              f"got {self.mode!r}") from None
        if self.start_direction is not None and self.start_points is not None:
            raise OptionError("give a start direction or start points, not both")
        if self.start_direction is not None:
            d = parse_start_direction(self.start_direction)
            _set(self, "start_direction", tuple(float(x) for x in d))
        if self.start_points is not None:
            sp = self.start_points
            if isinstance(sp, (str, Path)):
                sp = read_start_points(sp)
            elif isinstance(sp, tuple) and all(isinstance(r, tuple) and len(r) == 2 for r in sp):
                sp = dict(sp)
            try:
                pts = tuple(sorted((str(k), tuple(float(x) for x in np.asarray(
                    v, dtype=np.float64).reshape(3))) for k, v in dict(sp).items()))
            except (TypeError, ValueError) as e:
                raise OptionError(
                    f"start_points must be a CSV path or a mapping name -> (x, y, z); {e}") from e
            if any(not np.all(np.isfinite(p)) for _, p in pts):
                raise OptionError("start_points must be finite numbers")
            _set(self, "start_points", pts)
        if self.mode is EndMode.RIGID and (self.start_direction is not None or
                                           self.start_points is not None):
            raise OptionError(
                "a start direction or start points needs ends='whole-shape' (with "
                "ends='rigid' the rigid stage chooses the ends by itself)")

    @property
    def whole_shape(self):
        """Whether the end stage runs (:attr:`EndMode.WHOLE_SHAPE`)."""
        return self.mode is EndMode.WHOLE_SHAPE

    def check_names(self, names):
        """Unknown or missing start-point names -> OptionError (before any work)."""
        if self.start_points is not None:
            start_points_for(list(names), dict(self.start_points))

    def record(self):
        return {"mode": self.mode.value, "start_direction": None if self.start_direction is None
                else list(self.start_direction),
                "start_points": None if self.start_points is None
                else {k: list(v) for k, v in self.start_points}}


# ------------------------------------------------------------ routing
def _names(cls):
    return {f.name for f in fields(cls)}


#: ``correspond`` keyword -> (stage, field): the optimizer options it routes
ROUTES = {
    **{k: (("rigid", k),) for k in _names(RigidOptions) - {"maxiter", "alpha_tau"}},
    "rigid_maxiter": (("rigid", "maxiter"),),
    "alpha_tau": (("rigid", "alpha_tau"), ("nonrigid", "alpha_tau")),
    **{k: (("nonrigid", k),) for k in _names(NonrigidOptions) - {"alpha_rho", "alpha_tau"}},
    "grid": (("preprocess", "grid"),),
    "n_samples": (("preprocess", "n_samples"),),
}


def split_options(options):
    """Send each extra ``correspond`` keyword to its stage.

    Returns three dicts of field values, ``(preprocess, rigid, nonrigid)``;
    an unknown name raises :class:`OptionError` listing the known ones.
    ``alpha_tau`` (the quaternion penalty, eq. 27) goes to both optimization
    stages; ``maxiter`` is the nonrigid stage's (an int or one cap per
    level) and ``rigid_maxiter`` the rigid stage's.
    """
    out = {"preprocess": {}, "rigid": {}, "nonrigid": {}}
    for k, v in options.items():
        if k not in ROUTES:
            raise OptionError(
                f"unknown correspondence option {k!r}; the optimizer takes {sorted(ROUTES)} "
                f"(besides lambda_c, levels, alpha_rho and n_landmarks)")
        for stage, name in ROUTES[k]:
            out[stage][name] = v
    return out["preprocess"], out["rigid"], out["nonrigid"]


@dataclass(frozen=True)
class CorrespondOptions:
    """Every option of one :func:`~igl_tubecorr.correspondence.pipeline.correspond` run.

    Built by :meth:`from_keywords` from ``correspond``'s keywords; the
    stage objects are the fields ``preprocess``, ``rigid`` and ``nonrigid``;
    the rest are the options every stage shares.

    Attributes
    ----------
    levels : int
        Nonrigid levels (0: rigid only).
    lambda_c : float or None
        The user's cut-off variance (None: the default of the population size).
    n_landmarks : int
        Landmarks of the rigid stage and of the MDL reported per stage.
    template : "auto" or (int, int or None)
        ``"auto"`` (spread over the mean surface) or ``(n_around, n_along)``
        of the regular common triangulation.
    jobs : int
        Processes of the per-shape stage.
    units : str or None
        The meshes' length unit (e.g. ``"mm"``): recorded, never used in a computation.
    extra : tuple of (name, value)
        The optimizer keywords as given, sorted (for the record).
    """

    preprocess: PreprocessOptions = field(default_factory=PreprocessOptions)
    rigid: RigidOptions = field(default_factory=RigidOptions)
    nonrigid: NonrigidOptions = field(default_factory=NonrigidOptions)
    levels: int = 3
    lambda_c: float | None = None
    n_landmarks: int = 4000
    template: tuple | str = "auto"
    jobs: int = 1
    units: str | None = None
    extra: tuple = ()

    def __post_init__(self):
        _whole(self, "levels", low=0, example="3; 0 = rigid only")
        if self.lambda_c is not None:
            _set(self, "lambda_c", check_lambda_c(self.lambda_c))
        _whole(self, "n_landmarks", low=10, example=4000)
        if self.template is None or (isinstance(self.template, str)
                                     and self.template == "auto"):
            _set(self, "template", "auto")
        else:
            try:
                n_around, n_along = self.template
                n_around = int(n_around)
                n_along = None if n_along is None else int(n_along)
            except (TypeError, ValueError) as e:
                raise OptionError(
                    f"template must be 'auto' or a pair (n_around, n_along or None); got "
                    f"{self.template!r}") from e
            if n_around < 3 or (n_along is not None and n_along < 2):
                raise OptionError(
                    f"template needs n_around >= 3 and n_along >= 2; got {(n_around, n_along)}")
            _set(self, "template", (n_around, n_along))
        _whole(self, "jobs", low=1, example=2)
        if self.units is not None:
            if not isinstance(self.units, str) or not self.units.strip():
                raise OptionError(
                    f"units must be a non-empty string naming the meshes' length unit "
                    f"(e.g. 'mm') or None; got {self.units!r}")
            _set(self, "units", self.units.strip())
        _set(self, "extra", tuple(sorted(dict(self.extra).items())))

    @classmethod
    def from_keywords(cls, *, height=2 * math.pi, method="harmonic", repair=False,
                      largest_component=False, puncture=False,
                      cap_fraction=DEFAULT_CAP_FRACTION,
                      remesh=None, fix_topology=False, max_faces=DEFAULT_MAX_FACES,
                      parametrize_options=None,
                      alpha_rho=0.2, levels=3, lambda_c=None,
                      n_landmarks=4000, template="auto", jobs=1, units=None,
                      **optimizer_options):
        """The options of ``correspond(...)``'s keywords (see :func:`split_options`)."""
        pre, rig, non = split_options(optimizer_options)
        load = LoadOptions(repair=repair, largest_component=largest_component,
                           puncture=puncture, cap_fraction=cap_fraction, remesh=remesh,
                           fix_topology=fix_topology, max_faces=max_faces)
        return cls(
            preprocess=PreprocessOptions(height=height, method=method, load=load,
                                         parametrize_options=parametrize_options, **pre),
            rigid=RigidOptions(**rig),
            nonrigid=NonrigidOptions(alpha_rho=alpha_rho, **non),
            levels=levels, lambda_c=lambda_c, n_landmarks=n_landmarks, template=template,
            jobs=jobs, units=units, extra=tuple(optimizer_options.items()))
