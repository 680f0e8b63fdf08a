"""Baseline correspondence builders for ``benchmarks/compare_baselines.py`` (issue 8)."""

from baselines.builders import (
    METHODS,
    cpd,
    gias3_rbf,
    nricp,
    parametrization_points,
    project_to_mesh,
    register_template,
    rigid_init,
)

__all__ = [
    "METHODS",
    "cpd",
    "gias3_rbf",
    "nricp",
    "parametrization_points",
    "project_to_mesh",
    "register_template",
    "rigid_init",
]
