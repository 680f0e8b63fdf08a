"""MeshLab ``.mlx`` filter scripts holding both MeshLab's filters and ours.

The schema is MeshLab's: ``<FilterScript>`` with one ``<filter name=...>`` per
step and one ``<Param name= type= value= .../>`` per parameter. Our filters
appear under our names (``compute_texcoord_cylindrical_parametrization_per_vertex``
...) with the same ``Param`` types (``RichInt``, ``RichFloat``, ``RichBool``,
``RichEnum`` with ``enum_val<k>``/``enum_cardinality``, ``RichString`` and
``RichAbsPerc`` — an absolute distance, as MeshLab writes it). A MeshLab
filter is run by pymeshlab itself from its own XML, so a script can mix both.

Attributes are kept as the raw strings read, in their order, so writing a
parsed script gives back the same text (for our files and MeshLab's alike).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

from igl_tubecorr._io import write_text
from igl_tubecorr.errors import FilterScriptError, OptionError
from igl_tubecorr.meshlab._registry import REGISTRY, XML_TYPES


@dataclasses.dataclass
class Step:
    """One filter of a script: its name and ``Param`` elements as raw attribute lists."""

    name: str
    params: list  # list[list[tuple[str, str]]]

    @property
    def is_ours(self):
        return self.name in REGISTRY

    def param_dict(self):
        return {dict(p)["name"]: dict(p) for p in self.params}


def _escape(value):
    return (
        value.replace("&", "&amp;")
        .replace("<", "&lt;")
        .replace('"', "&quot;")
        .replace("\n", "&#10;")
        .replace("\t", "&#9;")
    )


def _format_value(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.10g}"
    return str(value)


class FilterScript:
    """An ordered list of filter steps, read from or written to ``.mlx``.

    Examples
    --------
    >>> s = FilterScript()
    >>> s.add("compute_texcoord_cylindrical_parametrization_per_vertex", method="harmonic")
    >>> "RichEnum" in s.to_xml()
    True
    """

    def __init__(self, steps=None):
        self.steps = list(steps or [])

    # ------------------------------------------------------------- building
    def add(self, name, **params):
        """Append our filter ``name`` with ``params`` (only those given are written)."""
        if name not in REGISTRY:
            raise OptionError(
                f"unknown igl_tubecorr filter {name!r}; use add_xml() for MeshLab's own filters"
            )
        f = REGISTRY[name]
        elements = []
        for key, value in params.items():
            p = f.param(key)
            attrs = [("name", p.name), ("type", XML_TYPES[p.type])]
            if p.type == "enum":
                if value not in p.choices:
                    raise OptionError(f"{name}: {key} must be one of {list(p.choices)}")
                attrs.append(("value", str(p.choices.index(value))))
                attrs += [(f"enum_val{k}", c) for k, c in enumerate(p.choices)]
                attrs.append(("enum_cardinality", str(len(p.choices))))
            else:
                if p.type == "distance" and not isinstance(value, (int, float)):
                    raise OptionError(
                        f"{name}: {key} in a script is an absolute distance (MeshLab's "
                        "RichAbsPerc); pass a number"
                    )
                attrs.append(("value", _format_value(value)))
            attrs += [("description", p.description.split(".")[0]), ("tooltip", p.description)]
            elements.append(attrs)
        self.steps.append(Step(name, elements))

    def add_xml(self, filter_xml):
        """Append a MeshLab filter given as its ``<filter ...>`` XML element text."""
        self.steps.extend(_parse_steps(f"<FilterScript>{filter_xml}</FilterScript>"))

    # ------------------------------------------------------------- text
    def to_xml(self):
        lines = ["<!DOCTYPE FilterScript>", "<FilterScript>"]
        for step in self.steps:
            if not step.params:
                lines.append(f' <filter name="{_escape(step.name)}"/>')
                continue
            lines.append(f' <filter name="{_escape(step.name)}">')
            for attrs in step.params:
                body = " ".join(f'{k}="{_escape(v)}"' for k, v in attrs)
                lines.append(f"  <Param {body}/>")
            lines.append(" </filter>")
        lines.append("</FilterScript>")
        return "\n".join(lines) + "\n"

    def save(self, path):
        """Write the script to ``path`` atomically."""
        write_text(path, self.to_xml())

    @classmethod
    def from_xml(cls, text):
        return cls(_parse_steps(text))

    @classmethod
    def load(cls, path):
        path = Path(path)
        if not path.is_file():
            raise FilterScriptError(f"filter script not found: {path}")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise FilterScriptError(f"cannot read filter script {path}: {e}") from e
        try:
            return cls.from_xml(text)
        except FilterScriptError as e:
            raise FilterScriptError(f"{path}: {e}") from e

    # ------------------------------------------------------------- running
    def run(self, ms, *, progress=False):
        """Apply every step to ``ms`` in order; return the list of result dicts."""
        import pymeshlab  # 0.8 s to import (-X importtime): only when used
        from tqdm.auto import tqdm  # 0.2 s to import (-X importtime): only with progress

        results = []
        for step in tqdm(self.steps, desc="filters", disable=not progress, leave=False):
            if step.is_ours:
                results.append(REGISTRY[step.name](ms, **_our_params(step)))
                continue
            if step.name in pymeshlab.filter_list():
                # a pymeshlab (Python) filter name, with typed parameters
                try:
                    with _quiet_stdout():
                        out = ms.apply_filter(step.name, **_native_params(step))
                except pymeshlab.PyMeshLabException as e:
                    raise FilterScriptError(f"pymeshlab filter {step.name!r} failed: {e}") from e
                results.append(dict(out) if out else {})
                continue
            one = FilterScript([step]).to_xml()
            with tempfile.TemporaryDirectory() as d:
                p = Path(d) / "step.mlx"
                p.write_text(one, encoding="utf-8")
                try:
                    with _quiet_stdout():
                        ms.clear_filter_script()
                        ms.load_filter_script(str(p))
                        ms.apply_filter_script()
                except pymeshlab.PyMeshLabException as e:
                    if "Something really bad happened" in str(e):
                        raise FilterScriptError(
                            f"unknown filter {step.name!r}: neither an igl_tubecorr filter nor a "
                            "MeshLab filter (MeshLab's scripts name filters as MeshLab shows them, "
                            "e.g. 'Remove Duplicate Vertices'; pymeshlab's Python names, e.g. "
                            "'meshing_remove_duplicate_vertices', work too; igl_tubecorr's "
                            "filters: igl_tubecorr.meshlab.filter_list())"
                        ) from None
                    raise FilterScriptError(f"MeshLab filter {step.name!r} failed: {e}") from e
                finally:
                    with _quiet_stdout():
                        ms.clear_filter_script()
            results.append({})
        return results


@contextlib.contextmanager
def _quiet_stdout():
    """Silence what MeshLab's C++ code prints (``FilterScript``, ``Reading filter ...``)
    on the process's standard output and error; its failures still arrive as
    exceptions."""
    streams = []
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
            streams.append(stream.fileno())
        except (AttributeError, OSError, ValueError):  # not a real file (e.g. captured)
            pass
    saved = [os.dup(fd) for fd in streams]
    try:
        with open(os.devnull, "w") as null:
            for fd in streams:
                os.dup2(null.fileno(), fd)
            try:
                yield
            finally:
                for fd, keep in zip(streams, saved, strict=True):
                    os.dup2(keep, fd)
    finally:
        for keep in saved:
            os.close(keep)


def _native_params(step):
    """Typed values of a pymeshlab filter's ``Param`` elements (by their XML types)."""
    import pymeshlab  # 0.8 s to import (-X importtime): only when used

    out = {}
    for name, attrs in step.param_dict().items():
        raw, kind = attrs.get("value"), attrs.get("type", "RichString")
        try:
            if kind == "RichBool":
                out[name] = raw == "true"
            elif kind in ("RichInt", "RichEnum"):
                out[name] = int(raw)
            elif kind == "RichFloat":
                out[name] = float(raw)
            elif kind == "RichAbsPerc":
                out[name] = pymeshlab.PureValue(float(raw))
            else:
                out[name] = raw
        except (TypeError, ValueError):
            raise FilterScriptError(
                f"{step.name}: parameter {name!r} has value {raw!r}, not a valid {kind}"
            ) from None
    return out


def _parse_steps(text):
    try:
        root = ET.fromstring(text.split(">", 1)[1] if text.lstrip().startswith("<!DOCTYPE")
                             else text)
    except (ET.ParseError, IndexError) as e:
        raise FilterScriptError(f"not a MeshLab filter script (invalid XML: {e})") from None
    if root.tag != "FilterScript":
        raise FilterScriptError(f"not a MeshLab filter script: root element is <{root.tag}>, "
                                "expected <FilterScript>")
    steps = []
    for el in root:
        if el.tag != "filter" or "name" not in el.attrib:
            raise FilterScriptError(f"unexpected element <{el.tag}> in <FilterScript>; "
                                    "expected <filter name=...>")
        params = [list(p.attrib.items()) for p in el if p.tag in ("Param", "xmlparam")]
        steps.append(Step(el.attrib["name"], params))
    return steps


def _our_params(step):
    f = REGISTRY[step.name]
    out = {}
    for name, attrs in step.param_dict().items():
        p = f.param(name)
        raw = attrs.get("value")
        if raw is None:
            raise FilterScriptError(f"{step.name}: parameter {name!r} has no value")
        try:
            if p.type == "bool":
                if raw not in ("true", "false"):
                    raise ValueError(raw)
                out[name] = raw == "true"
            elif p.type == "int":
                out[name] = int(raw)
            elif p.type in ("float", "distance"):
                out[name] = float(raw)
            elif p.type == "enum":
                out[name] = attrs.get(f"enum_val{int(raw)}", p.choices[int(raw)])
            else:
                out[name] = raw
        except (ValueError, IndexError):
            raise FilterScriptError(
                f"{step.name}: parameter {name!r} has value {raw!r}, not a valid "
                f"{XML_TYPES[p.type]}"
            ) from None
    return out
