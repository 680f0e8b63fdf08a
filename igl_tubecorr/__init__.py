"""igl_tubecorr: dense correspondences and shape models for tubular surfaces.

The pipeline (see ``ARCHITECTURE.md``): mesh -> parametrization -> bspline
-> correspondence -> model -> evaluation, with a MeshLab-style filter layer
and a command-line tool (``tubecorr``) on top.
"""

__version__ = "0.1.0"

from igl_tubecorr.errors import (  # noqa: E402
    MeshError,
    NotATubeError,
    TubecorrError,
)

__all__ = ["__version__", "TubecorrError", "MeshError", "NotATubeError"]
