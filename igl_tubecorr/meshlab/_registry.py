"""The registry of igl_tubecorr's MeshLab-style filters.

pymeshlab cannot register Python filters, so we keep our own registry of
:class:`Filter` objects, named and parameterized the way pymeshlab's are
(``compute_*`` writes attributes, ``meshing_*`` changes topology,
``generate_*`` adds layers, ``get_*`` returns a dict of measures), each acting
on a :class:`pymeshlab.MeshSet`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import pymeshlab

from igl_tubecorr.errors import OptionError

#: parameter types, with the MeshLab XML type each is written as in ``.mlx``
XML_TYPES = {
    "int": "RichInt",
    "float": "RichFloat",
    "bool": "RichBool",
    "enum": "RichEnum",
    "string": "RichString",
    "distance": "RichAbsPerc",
}


@dataclasses.dataclass(frozen=True)
class Param:
    """One filter parameter.

    ``default`` is a value or a callable ``default(ms) -> value`` (a default
    that depends on the current mesh, as MeshLab's do). ``distance``
    parameters accept :class:`pymeshlab.PercentageValue` (percent of the
    current mesh's bounding-box diagonal), :class:`pymeshlab.PureValue` or a
    plain number (absolute), and reach the filter as an absolute float.
    """

    name: str
    type: str
    default: Any
    description: str
    choices: tuple = ()

    def __post_init__(self):
        if self.type not in XML_TYPES:
            raise ValueError(f"unknown parameter type {self.type!r}")

    def default_value(self, ms):
        return self.default(ms) if callable(self.default) else self.default

    def coerce(self, value, ms, filter_name):
        """Check and convert a user value into what the filter function gets."""
        where = f"filter {filter_name!r}, parameter {self.name!r}"
        if self.type == "distance":
            return to_absolute(value, ms, where=where)
        if self.type == "bool":
            if isinstance(value, (bool, np.bool_)):
                return bool(value)
            raise OptionError(f"{where}: expected a bool, got {value!r}")
        if self.type == "int":
            if isinstance(value, (bool, np.bool_)) or not float(value).is_integer():
                raise OptionError(f"{where}: expected an integer, got {value!r}")
            return int(value)
        if self.type == "float":
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise OptionError(f"{where}: expected a number, got {value!r}") from None
            if not np.isfinite(v):
                raise OptionError(f"{where}: expected a finite number, got {value!r}")
            return v
        if self.type == "enum":
            if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
                if 0 <= value < len(self.choices):
                    return self.choices[value]
            if value in self.choices:
                return value
            raise OptionError(f"{where}: expected one of {list(self.choices)}, got {value!r}")
        return str(value)


def bbox_diagonal(ms):
    """Bounding-box diagonal of the current mesh of ``ms`` (what pymeshlab uses)."""
    return float(ms.current_mesh().bounding_box().diagonal())


def to_absolute(value, ms, *, where="distance"):
    """Convert a distance as pymeshlab does.

    ``PercentageValue(p)`` is ``p / 100`` times the bounding-box diagonal of
    the current mesh; ``PureValue(x)`` and plain numbers are absolute.
    """
    if isinstance(value, pymeshlab.PercentageValue):
        return float(value.value()) / 100.0 * bbox_diagonal(ms)
    if isinstance(value, pymeshlab.PureValue):
        return float(value.value())
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return float(value)
    raise OptionError(
        f"{where}: expected pymeshlab.PercentageValue, pymeshlab.PureValue or a number, "
        f"got {value!r}"
    )


@dataclasses.dataclass(frozen=True)
class Filter:
    name: str
    function: Callable
    params: tuple
    description: str
    reads: str
    writes: str

    def param(self, name):
        for p in self.params:
            if p.name == name:
                return p
        raise OptionError(
            f"filter {self.name!r} has no parameter {name!r}; "
            f"its parameters are {[p.name for p in self.params]}"
        )

    def resolve(self, ms, params):
        """All parameters as the function gets them: user values over defaults."""
        for key in params:
            self.param(key)
        out = {}
        for p in self.params:
            value = params[p.name] if p.name in params else p.default_value(ms)
            out[p.name] = None if value is None else p.coerce(value, ms, self.name)
        return out

    def __call__(self, ms, **params):
        if ms.mesh_number() == 0:
            raise OptionError(f"filter {self.name!r} needs a mesh in the MeshSet; it is empty")
        return self.function(ms, **self.resolve(ms, params)) or {}


REGISTRY: dict[str, Filter] = {}


def register(name, *, params=(), description, reads, writes):
    """Decorator: add ``function(ms, **params) -> dict | None`` as filter ``name``."""

    def deco(function):
        REGISTRY[name] = Filter(name, function, tuple(params), description, reads, writes)
        return function

    return deco
