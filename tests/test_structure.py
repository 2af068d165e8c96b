"""The packages' import graph, read from the source with ``ast`` (imports inside functions
included): no import circle, no private name imported across modules, and data flowing one
way, ``sim -> intent -> control -> scenarios``."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "intent", "control", "scenarios")  # in the direction data flows


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _modules() -> dict[str, ast.Module]:
    return {_module_name(p): ast.parse(p.read_text(), str(p))
            for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


MODULES = _modules()


def _resolve(name: str, current: str, level: int) -> str:
    """The absolute module of ``from <level dots><name> import ...`` in module ``current``."""
    if level == 0:
        return name
    is_package = (ROOT / Path(*current.split("."))).is_dir()
    parts = current.split(".")[: len(current.split(".")) - level + is_package]
    return ".".join([*parts, name] if name else parts)


def _imports(module: str, tree: ast.Module) -> list[tuple[str, str | None, int]]:
    """(imported project module, the name taken from it or None, line) for every import anywhere in the module."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names if a.name.split(".")[0] in PACKAGES]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node.module or "", module, node.level)
            if base.split(".")[0] not in PACKAGES:
                continue
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub in MODULES:  # ``from scenarios import pickup``: the module itself
                    out.append((sub, None, node.lineno))
                else:
                    out.append((base, a.name, node.lineno))
    return out


def _graph() -> dict[str, set[str]]:
    graph = {}
    for name, tree in MODULES.items():
        deps = {dep for dep, _, _ in _imports(name, tree) if dep in MODULES and dep != name}
        # a package's __init__ is imported on the way to each of its modules: not an edge of a circle
        graph[name] = {d for d in deps if d not in PACKAGES}
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_graph_sees_imports_inside_functions():
    """(The test's own check: a function-level import is an edge.)"""
    tree = ast.parse("def f():\n    from scenarios.sweep_files import read_grid\n")
    assert ("scenarios.sweep_files", "read_grid", 2) in _imports("scenarios.x", tree)


def test_no_import_circle_in_any_package():
    circles = _circles(_graph())
    assert not circles, "import circles (imports inside functions count): " + "; ".join(" <-> ".join(c) for c in circles)


def test_no_private_name_imported_across_modules():
    bad = []
    for name, tree in MODULES.items():
        modules_here = {}  # local name -> project module, for ``module._private`` attribute reads
        for dep, taken, line in _imports(name, tree):
            if taken is not None and taken.startswith("_") and not taken.startswith("__"):
                bad.append(f"{name}:{line} imports {dep}.{taken}")
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                base = _resolve(node.module or "", name, node.level)
                for a in node.names:
                    if f"{base}.{a.name}" in MODULES:
                        modules_here[a.asname or a.name] = f"{base}.{a.name}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in MODULES and a.asname:
                        modules_here[a.asname] = a.name
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules_here
                    and node.attr.startswith("_") and not node.attr.startswith("__")):
                bad.append(f"{name}:{node.lineno} reads {modules_here[node.value.id]}.{node.attr}")
    assert not bad, "private names used across modules: " + "; ".join(bad)


def test_data_flows_one_way():
    """A package imports only itself and the packages before it in PACKAGES."""
    bad = []
    for name, tree in MODULES.items():
        mine = PACKAGES.index(name.split(".")[0])
        for dep, _, line in _imports(name, tree):
            if PACKAGES.index(dep.split(".")[0]) > mine:
                bad.append(f"{name}:{line} imports {dep}")
    assert not bad, "imports against sim -> intent -> control -> scenarios: " + "; ".join(bad)


# ----------------------------------------------------------------------------- the tests themselves
TESTS = {p: ast.parse(p.read_text(), str(p)) for p in sorted((ROOT / "tests").rglob("*.py"))}


def _is_test_module(name: str) -> bool:
    last = name.rsplit(".", 1)[-1]
    return last.startswith("test_") or last == "conftest"


def test_no_test_module_imports_another():
    """What tests share lives in tests/helpers.py (or a helper module such as tests/scenarios/bad_estimators.py)."""
    bad = []
    for path, tree in TESTS.items():
        here = _module_name(path)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):  # (``from .conftest import x`` included)
                base = _resolve(node.module or "", here, node.level)
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            bad += [f"{path.relative_to(ROOT)}:{node.lineno} imports {n}" for n in names
                    if n.startswith("tests.") and _is_test_module(n)]
    assert not bad, "; ".join(bad)


def test_no_module_level_state_shared_between_tests():
    """No empty list, dict or set at a test module's top level for tests to fill (one test's
    leftovers would be another's input): state lives in fixtures, tmp_path or what a fake returns."""
    bad = []
    for path, tree in TESTS.items():
        for node in tree.body:
            value = node.value if isinstance(node, (ast.Assign, ast.AnnAssign)) else None
            empty = (isinstance(value, (ast.List, ast.Set)) and not value.elts) or \
                (isinstance(value, ast.Dict) and not value.keys) or \
                (isinstance(value, ast.Call) and isinstance(value.func, ast.Name)
                 and value.func.id in ("list", "dict", "set") and not value.args)
            if empty:
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not bad, "module-level containers to fill: " + "; ".join(bad)


def test_no_module_state_written_after_import():
    """No ``global`` statement and no empty module-level container for functions to fill: state
    lives in objects (caches, workers' models), and the process's thread counts are set by the
    CLIs' ``main`` (sim.cli.one_thread_per_process)."""
    bad = []
    for name, tree in MODULES.items():
        bad += [f"{name}:{n.lineno} global {', '.join(n.names)}" for n in ast.walk(tree) if isinstance(n, ast.Global)]
        for node in tree.body:
            value = node.value if isinstance(node, (ast.Assign, ast.AnnAssign)) else None
            if (isinstance(value, (ast.List, ast.Set)) and not value.elts) or (isinstance(value, ast.Dict) and not value.keys):
                bad.append(f"{name}:{node.lineno} an empty module-level container")
    assert not bad, "; ".join(bad)
