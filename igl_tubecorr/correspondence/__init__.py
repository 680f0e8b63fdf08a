"""Rigid (§5) and multiresolution nonrigid (§6) MDL correspondence, and the pipeline."""

from igl_tubecorr.correspondence.template import cylinder_template

__all__ = ["cylinder_template"]
