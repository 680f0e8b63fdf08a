"""The import graph of the whole package: no cycle, no upward import, no private name across.

Every import is counted, at module level or inside a function: a lazy import
hides a cycle from the interpreter, not from the reader. The layers are those
of ARCHITECTURE.md; the top-level modules (``errors``, ``_tol``, ``_geometry``,
``_io``, ``_threads``, ``_engine``, ``_interrupt``, ...) are the base every
layer may use, and use no layer themselves.
"""

import ast
from pathlib import Path

import igl_tubecorr

ROOT = "igl_tubecorr"
FOLDER = Path(igl_tubecorr.__file__).parent

#: subpackages by layer (ARCHITECTURE.md): a module imports only from its own
#: subpackage, a lower layer or the base (layer 0: the top-level modules)
LAYER = {
    "mesh": 1,
    "phantoms": 2,  # test populations with a known ideal correspondence: mesh only
    "parametrization": 3,
    "bspline": 4,
    "model": 5,  # the objective of correspondence is the model's description length
    "correspondence": 6,
    "evaluation": 7,
    "export": 8,
    "stats": 9,
    "meshlab": 10,
    "cli": 11,
}

#: the flow inside correspondence (ARCHITECTURE.md): a module imports only
#: modules of a lower rank (modules not listed here are only checked for cycles)
CORRESPONDENCE_RANK = {
    "transforms": 0,
    "user_ends": 0,
    "caps": 1,
    "surfaces": 1,
    "chain": 1,
    "optimize": 1,
    "objective": 2,
    "template": 2,
    "options": 2,
    "checkpoints": 2,
    "result": 3,
    "rigid": 3,
    "nonrigid": 3,
    "ends": 3,
    "inputs": 3.5,
    "pipeline": 4,
}

#: imports that break a rule today in files other helpers of issue 22 are
#: editing; each is to be removed when that work is merged
ALLOWED: set[tuple[str, str]] = set()  # (importer, imported) pairs excused from the rules


def _module_names():
    out = {}
    for p in FOLDER.rglob("*.py"):
        rel = p.relative_to(FOLDER.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _resolve(importer, node, modules):
    """``[(module, name or None)]`` of the package imported by ``node`` in ``importer``."""
    out = []
    if isinstance(node, ast.Import):
        for a in node.names:
            if a.name == ROOT or a.name.startswith(ROOT + "."):
                out.append((a.name, None))
        return out
    if node.level:
        pkg = importer if modules[importer].name == "__init__.py" else importer.rsplit(".", 1)[0]
        for _ in range(node.level - 1):
            pkg = pkg.rsplit(".", 1)[0]
        mod = f"{pkg}.{node.module}" if node.module else pkg
    else:
        mod = node.module or ""
    if not (mod == ROOT or mod.startswith(ROOT + ".")):
        return out
    for a in node.names:
        sub = f"{mod}.{a.name}"
        out.append((sub, None) if sub in modules else (mod, a.name))
    return out


def _imports():
    """``{module: [(imported module, imported name or None)]}`` over the whole package."""
    modules = _module_names()
    graph = {}
    for m, p in modules.items():
        found = []
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                found += _resolve(m, node, modules)
        graph[m] = found
    return graph


def _subpackage(module):
    """The layer name of ``module`` (its subpackage), or None for the base."""
    parts = module.split(".")
    if len(parts) < 2 or parts[1] not in LAYER:
        return None
    return parts[1]


def _layer(module):
    if module == f"{ROOT}.__main__":  # ``python -m igl_tubecorr``: the CLI
        return LAYER["cli"]
    s = _subpackage(module)
    return 0 if s is None else LAYER[s]


def test_the_graph_is_read():
    g = _imports()
    assert "igl_tubecorr.correspondence.pipeline" in g
    deps = {m for m, _ in g["igl_tubecorr.correspondence.rigid"]}
    assert "igl_tubecorr.correspondence.optimize" in deps
    pipeline = {m for m, _ in g["igl_tubecorr.correspondence.pipeline"]}
    assert {"igl_tubecorr.correspondence.rigid", "igl_tubecorr.correspondence.nonrigid"} <= pipeline
    subs = {p.name for p in FOLDER.iterdir() if (p / "__init__.py").is_file()}
    assert subs - {"_io"} <= set(LAYER), f"subpackages with no layer: {subs - set(LAYER)}"


def test_no_import_cycle():
    g = {m: sorted({d for d, _ in deps} - {m}) for m, deps in _imports().items()}
    state = {}

    def visit(m, path):
        state[m] = "open"
        for n in g.get(m, ()):
            # a package's __init__ imports its own modules to re-export them; a
            # module importing its own package is what closes a cycle
            if state.get(n) == "open":
                raise AssertionError("import cycle: " + " -> ".join(path + [m, n]))
            if n not in state:
                visit(n, path + [m])
        state[m] = "done"

    for m in sorted(g):
        if m not in state:
            visit(m, [])


def test_no_upward_import_between_layers():
    upward = sorted(
        (m, d) for m, deps in _imports().items() for d, _ in deps
        if _layer(d) > _layer(m) and (m, d) not in ALLOWED
    )
    assert upward == [], f"imports against the layers of ARCHITECTURE.md: {upward}"


def test_no_private_name_from_another_subpackage():
    """A leading-underscore module or name is its subpackage's own.

    The top-level private modules (``_io``, ``_tol``, ...) are the base of the
    whole package; their private names are theirs too.
    """
    bad = []
    for m, deps in _imports().items():
        for d, name in deps:
            full = d if name is None else f"{d}.{name}"
            same = _subpackage(d) is not None and _subpackage(d) == _subpackage(m)
            if same or (m, full) in ALLOWED:
                continue
            parts = full.split(".")[1:]
            if parts and _subpackage(d) is None:
                parts = parts[1:]  # a top-level module is package-wide; its private names are not
            if any(p.startswith("_") and not p.startswith("__") for p in parts):
                bad.append((m, full))
    assert sorted(bad) == [], f"private names imported across subpackages: {sorted(bad)}"


def test_correspondence_modules_follow_the_flow():
    pre = "igl_tubecorr.correspondence."
    rank = {pre + k: v for k, v in CORRESPONDENCE_RANK.items()}
    upward = sorted((m, d) for m, deps in _imports().items() for d, _ in deps
                    if m in rank and d in rank and m != d and rank[d] >= rank[m])
    assert upward == [], f"imports against the flow of ARCHITECTURE.md: {upward}"
