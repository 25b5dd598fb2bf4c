"""The package's import graph has no cycles, counting the imports inside functions too (issue 23).

Cycles used to hide behind function-local imports (``calibration -> estimation -> ... -> results -> calibration``,
``design/campaign -> optimise -> export -> run -> campaign``, ``resources <-> estimation``); a module that can only
be imported after another has been is a trap for whoever takes the code over. The graph is read from the source
(``ast``), so a cycle fails here before it can fail at run time; then every module is imported in one fresh
interpreter, leaves first.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "calibopt"


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        parts = p.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _targets(mod: str, path: Path, node: ast.AST, mods: dict[str, Path]) -> list[str]:
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    elif isinstance(node, ast.ImportFrom):
        if node.level:
            base = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
            base = base[:len(base) - node.level + 1]
            base_mod = ".".join(base + ([node.module] if node.module else []))
        else:
            base_mod = node.module or ""
        names = [f"{base_mod}.{a.name}" if f"{base_mod}.{a.name}" in mods else base_mod for a in node.names]
    else:
        return []
    return [n for n in names if n in mods and n != mod]


def import_graph() -> dict[str, set[str]]:
    """Every module's imports of the package's own modules, at top level or inside functions.

    A module importing its own subpackage's ``__init__`` from inside it is not counted as going up when the
    ``__init__`` only re-exports (the package ``calibopt`` itself is the public API: nothing inside may import it).
    """
    mods = _modules()
    graph = {}
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        graph[mod] = {t for node in ast.walk(tree) for t in _targets(mod, path, node, mods)}
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module (the cycles)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(graph)))

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    assert len(graph) > 50  # the walk found the package
    assert strongly_connected(graph) == []


def test_the_cycle_finder_finds_a_cycle():
    assert strongly_connected({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_module_imports_the_package_itself():
    """``calibopt/__init__`` is the public API over the modules; a module importing it (for ``__version__``, say)
    runs back up and ties everything into one knot. The CLI is the one layer above the API (its commands call
    ``calibopt.*``), and the API never imports the CLI."""
    graph = import_graph()
    above = [m for m in graph if m in ("calibopt.cli", "calibopt.__main__") or m.startswith("calibopt.cli.")]
    assert [m for m, deps in graph.items() if "calibopt" in deps and m != "calibopt" and m not in above] == []
    assert [m for m in graph if m not in above and set(above) & graph[m]] == []  # nothing below imports the CLI
    assert {"calibopt.cli.run", "calibopt.cli.design", "calibopt.cli.estimate"} <= {
        m for m in above if "calibopt" in graph[m]}  # the commands over the API


def test_every_module_imports_in_a_fresh_interpreter_leaves_first():
    graph = import_graph()
    order, seen = [], set()

    def visit(m):
        if m not in seen:
            seen.add(m)
            for d in sorted(graph[m]):
                visit(d)
            order.append(m)

    for m in sorted(graph):
        visit(m)
    order = [m for m in order if not m.endswith("__main__")]  # running it is the command line, not an import
    code = f"import importlib\nfor m in {order!r}:\n    importlib.import_module(m)\n"
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
