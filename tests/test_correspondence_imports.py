"""The import graph inside igl_tubecorr.correspondence: no cycle, no stage importing upward.

Every import is counted, at module level or inside a function: a lazy
import hides a cycle from the interpreter, not from the reader.
"""

import ast
from pathlib import Path

import igl_tubecorr.correspondence as pkg

PKG = "igl_tubecorr.correspondence"
FOLDER = Path(pkg.__file__).parent

#: the flow of ARCHITECTURE.md: a module imports only modules of a lower rank
#: (modules not listed here are only checked for cycles)
RANK = {
    "transforms": 0,
    "user_ends": 0,
    "caps": 1,
    "optimize": 1,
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


def _modules():
    return {p.stem: p for p in FOLDER.glob("*.py") if p.stem != "__init__"}


def _imports(path, modules):
    """Sibling modules imported anywhere in ``path``."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith(PKG + "."):
                    out.add(a.name[len(PKG) + 1:].split(".")[0])
        elif isinstance(node, ast.ImportFrom) and node.module:
            mod = node.module if node.level == 0 else f"{PKG}.{node.module}"
            if mod == PKG:
                out |= {a.name for a in node.names if a.name in modules}
            elif mod.startswith(PKG + "."):
                out.add(mod[len(PKG) + 1:].split(".")[0])
    return out - {path.stem}


def _graph():
    modules = _modules()
    return {m: _imports(p, modules) for m, p in modules.items()}


def test_the_graph_is_read():
    g = _graph()
    assert {"rigid", "nonrigid"} <= g["pipeline"]
    assert "optimize" in g["rigid"] and "optimize" in g["nonrigid"]


def test_no_import_cycle():
    g = _graph()
    state = {}

    def visit(m, path):
        state[m] = "open"
        for n in sorted(g.get(m, ())):
            if state.get(n) == "open":
                raise AssertionError("import cycle: " + " -> ".join(path + [m, n]))
            if n not in state:
                visit(n, path + [m])
        state[m] = "done"

    for m in sorted(g):
        if m not in state:
            visit(m, [])


def test_no_stage_imports_upward():
    upward = sorted((m, n) for m, deps in _graph().items() for n in deps
                    if m in RANK and n in RANK and RANK[n] >= RANK[m])
    assert upward == [], f"imports against the flow of ARCHITECTURE.md: {upward}"
