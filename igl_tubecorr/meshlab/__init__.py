"""MeshLab-style filter layer acting on a :class:`pymeshlab.MeshSet`.

>>> import pymeshlab
>>> from igl_tubecorr import meshlab
>>> "get_tube_validation" in meshlab.filter_list()
True

``apply_filter(ms, name, **params)`` runs one of our filters, or passes any
other name through to pymeshlab's own ``MeshSet.apply_filter`` so a script
can mix both. :func:`install` adds our filters as ``MeshSet`` methods; it is
never done on import.
"""

from __future__ import annotations

import pymeshlab

from igl_tubecorr.meshlab import filters as _filters  # noqa: F401  (registers the filters)
from igl_tubecorr.meshlab._registry import REGISTRY, Filter, Param, bbox_diagonal, to_absolute
from igl_tubecorr.meshlab.script import FilterScript, FilterScriptError

__all__ = [
    "filter_list",
    "print_filter_parameter_list",
    "apply_filter",
    "install",
    "uninstall",
    "FilterScript",
    "FilterScriptError",
    "Filter",
    "Param",
    "REGISTRY",
    "to_absolute",
    "bbox_diagonal",
]


def filter_list():
    """Names of igl_tubecorr's filters (sorted)."""
    return sorted(REGISTRY)


def _describe(f):
    lines = [f"{f.name} filter - {f.description}", f"  reads: {f.reads}", f"  writes: {f.writes}",
             "list of parameter names:"]
    for p in f.params:
        if p.type == "distance":
            t = "PercentageValue | PureValue | float"
        elif p.type == "enum":
            t = "str in " + "{" + ", ".join(p.choices) + "}"
        else:
            t = p.type
        d = "depends on the mesh" if callable(p.default) else repr(p.default)
        lines.append(f"\t{p.name} : {t} = {d}\n\t\t{p.description}")
    return "\n".join(lines)


def print_filter_parameter_list(name):
    """Print a filter's description and parameters (ours, or pymeshlab's for other names)."""
    if name in REGISTRY:
        print(_describe(REGISTRY[name]))
    else:
        pymeshlab.print_filter_parameter_list(name)


def apply_filter(ms, name, **params):
    """Apply filter ``name`` to MeshSet ``ms``; return its dict of results.

    Our filters take precedence; any other name goes to ``ms.apply_filter``.
    """
    if name in REGISTRY:
        return REGISTRY[name](ms, **params)
    out = ms.apply_filter(name, **params)
    return dict(out) if out else {}


_INSTALLED = []


def install():
    """Add every igl_tubecorr filter as a method of :class:`pymeshlab.MeshSet`.

    Explicit, never on import; an existing pymeshlab method is never replaced.
    Returns the names added.
    """
    added = []
    for name, f in REGISTRY.items():
        if hasattr(pymeshlab.MeshSet, name):
            continue

        def method(self, _f=f, **params):
            return _f(self, **params)

        method.__name__ = name
        method.__doc__ = _describe(f)
        setattr(pymeshlab.MeshSet, name, method)
        added.append(name)
    _INSTALLED.extend(added)
    return added


def uninstall():
    """Remove the methods :func:`install` added."""
    while _INSTALLED:
        delattr(pymeshlab.MeshSet, _INSTALLED.pop())
