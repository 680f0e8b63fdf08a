"""Exceptions of igl_tubecorr.

Every error raised for bad *input* subclasses ``ValueError`` (through
:class:`TubecorrError`), so callers can catch one type, and its message says
what was found, what a tube needs and how to fix it. The CLI prints the
message of any :class:`TubecorrError` on one line and exits non-zero, without a
traceback.
"""


class TubecorrError(ValueError):
    """Base class of every input error raised by igl_tubecorr."""


class MeshError(TubecorrError):
    """A mesh file or a (V, F) pair that cannot be used."""


class MeshFileError(MeshError):
    """Missing, unreadable or empty file, or an unsupported format."""


class InvalidGeometryError(MeshError):
    """NaN/infinite coordinates, face indices out of range, degenerate or
    duplicate faces, unreferenced vertices."""


class NonManifoldError(MeshError):
    """Non-manifold edges or vertices."""


class MultipleComponentsError(MeshError):
    """More than one connected component."""


class OrientationError(MeshError):
    """Inconsistently oriented faces."""


class NotATubeError(MeshError):
    """Wrong topology for a tube (a tube is one component with Euler
    characteristic 0 and exactly two boundary loops)."""


class PinchedBoundaryError(NonManifoldError, NotATubeError):
    """Boundary loops that touch at a vertex (a boundary vertex on two loops,
    or where one loop touches itself): non-manifold boundary vertices."""


class ClosedSurfaceError(NotATubeError):
    """A closed genus-0 surface: puncture it to make a tube."""


class ParametrizationError(TubecorrError):
    """A parametrization could not be built (e.g. not bijective)."""


class OptionError(TubecorrError):
    """An option value outside its documented range."""


class BSplineInputError(TubecorrError):
    """B-spline parameter or point arrays of the wrong shape or with NaN/inf values."""


class FilterScriptError(TubecorrError):
    """A MeshLab ``.mlx`` filter script that cannot be read or run."""


class ResultFolderError(TubecorrError):
    """A results folder that is missing, incomplete or of another version."""


class CheckpointMismatchError(ResultFolderError):
    """``resume=True`` on checkpoints made from other inputs or options."""


class FoldedReparametrizationError(TubecorrError):
    """A reparametrization ``rho`` that folds (not one-to-one): the optimizer's
    starting point must be one-to-one (trial steps that fold are rejected)."""


class VTKFormatError(MeshFileError):
    """A VTK file (legacy, VTP or VTU) that cannot be parsed: what was found
    and how to save it again."""


class FolderLockedError(ResultFolderError):
    """Another run is writing the same output folder (it holds the folder's lock)."""


class OutputConflictError(TubecorrError):
    """A run would replace or delete files it does not own (files it did not
    write, or its own inputs)."""


class EngineError(TubecorrError):
    """The machinery that runs the per-shape tasks failed, not an input: a Dask cluster that
    cannot start, a scheduler that cannot be reached or was lost, or a task whose worker
    died on each of its tries.

    A per-shape stage that reports the error of one input and goes on without
    it (``skip_invalid``) re-raises this one: a failed engine stops the run.
    """


class TubecorrWarning(UserWarning):
    """Base class of the warnings igl_tubecorr issues (the CLI prints each on one line)."""


class ConvergenceWarning(TubecorrWarning):
    """An optimization stage stopped before its convergence test held (issue 15).

    Raised through :func:`warnings.warn` (never an exception, as in
    scikit-learn): the result is usable, but the stage stopped at its
    iteration cap, at the run's time limit or in a failed line search. The
    CLI prints it as one line on stderr; ``correspondence.json`` records the
    stop of every stage (``stop``, ``converged``).
    """


class GeneralizationWarning(TubecorrWarning):
    """The nonrigid model generalizes worse than the rigid one at the modes holding 95 % of
    its variance (:func:`igl_tubecorr.evaluation.guards.nonrigid_vs_rigid`)."""


class StatisticsWarning(TubecorrWarning):
    """A shape-statistics test runs, but on a design that weakens it: unbalanced groups,
    groups too small for the number of modes, or the modes capped
    (:mod:`igl_tubecorr.stats`)."""
