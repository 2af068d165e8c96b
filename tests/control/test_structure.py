"""control/ stays a set of modules a reader can hold in mind: no module over 500 lines, no function
over 80, no import circle between its modules, and no module-level state that others write."""

import ast
from pathlib import Path

CONTROL = Path(__file__).resolve().parents[2] / "control"
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80


def _modules() -> dict[str, ast.Module]:
    return {p.stem: ast.parse(p.read_text()) for p in sorted(CONTROL.glob("*.py"))}


def test_modules_and_functions_are_small():
    for path in CONTROL.glob("*.py"):
        n = len(path.read_text().splitlines())
        assert n <= MAX_MODULE_LINES, f"{path.name}: {n} lines"
    for name, tree in _modules().items():
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                assert length <= MAX_FUNCTION_LINES, f"control/{name}.py: {node.name} has {length} lines"


def _imports(tree: ast.Module) -> set[str]:
    """The control modules a module imports at import time (not inside functions)."""
    out = set()
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("control."):
            out.add(node.module.split(".")[1])
        elif isinstance(node, ast.ImportFrom) and node.module == "control":
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[1] for a in node.names if a.name.startswith("control."))
    return out


def test_no_import_circle_between_control_modules():
    graph = {name: _imports(tree) for name, tree in _modules().items()}
    done: set[str] = set()

    def visit(name: str, path: tuple[str, ...]) -> None:
        assert name not in path, "import circle: " + " -> ".join((*path, name))
        if name in done:
            return
        for dep in graph.get(name, ()):
            visit(dep, (*path, name))
        done.add(name)

    for name in graph:
        visit(name, ())


def test_no_module_level_mutable_state():
    """Module-level names are constants (upper case, immutable) or definitions: the via
    experience and every other piece of planner state is an object passed in."""
    for name, tree in _modules().items():
        for node in tree.body:
            if isinstance(node, (ast.Assign, ast.AnnAssign)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                value = node.value
                for t in targets:
                    if isinstance(t, ast.Name):
                        assert not isinstance(value, (ast.List, ast.Dict, ast.Set, ast.ListComp, ast.DictComp)), \
                            f"control/{name}.py: module-level mutable {t.id}"
