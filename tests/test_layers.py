"""The package's shape: layers as folders, imports only downwards, no cycle, one error base.

Read from the source with :mod:`ast` (nothing is imported but the error classes), so a violation names
the file and the line.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
from pathlib import Path

import pytest

import planner
from planner.core.errors import PlannerError

ROOT = Path(planner.__file__).parent

#: the layers, lowest first: a module may import its own layer and the ones before it
LAYERS = ("core", "model", "ik", "sensing", "planning", "smoothing", "world", "evaluation", "viz", "runs", "cli")
#: the doors above every layer: the front door and the extension points
DOORS = ("planner", "planner.extend")
#: optional extras, imported where they are used (an import inside a function is allowed for these only)
OPTIONAL = ("meshcat", "dask", "distributed", "pandas", "pyarrow", "pink", "qpsolvers", "proxsuite",
            "nbclient", "nbformat", "mujoco", "ompl", "tomllib", "tomli", "IPython", "serial.tools",
            "webbrowser", "http.server", "PIL", "pinocchio.visualize")


def _modules() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _package(module: str, path: Path) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _imports(module: str, path: Path):
    """``(line, imported module, inside a function, under TYPE_CHECKING)`` for every import of ``module``."""
    tree = ast.parse(path.read_text())
    parents = {}
    for node in ast.walk(tree):
        for child in ast.iter_child_nodes(node):
            parents[child] = node

    def context(node):
        func = checking = False
        while node in parents:
            node = parents[node]
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                func = True
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                checking = True
        return func, checking

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package(module, path).split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in MODULES]
            # ``from pkg import submodule`` imports the submodule (and runs the package's __init__, which
            # for the front door loads nothing)
            names = subs if len(subs) == len(node.names) else [mod] + subs
        else:
            continue
        func, checking = context(node)
        for name in names:
            yield node.lineno, name, func, checking


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else None


def _edges() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {m: set() for m in MODULES}
    for module, path in MODULES.items():
        for _, name, _, checking in _imports(module, path):
            if not checking and name in MODULES and name != module:
                edges[module].add(name)
    return edges


def test_every_module_is_in_a_layer_or_a_door():
    loose = [m for m in MODULES if m not in DOORS and _layer(m) is None and m != "planner.experiments"]
    assert not loose, f"modules outside the layer folders {LAYERS}: {loose}"


def test_imports_run_downwards():
    rank = {name: i for i, name in enumerate(LAYERS)}
    bad = []
    for module, path in MODULES.items():
        lm = _layer(module)
        if lm is None:
            continue
        for line, name, _, checking in _imports(module, path):
            if checking or not name.startswith("planner"):
                continue
            if name in DOORS and lm != "cli":
                bad.append(f"{path.relative_to(ROOT.parent)}:{line} imports the door {name}")
                continue
            ln = _layer(name)
            if ln is not None and rank[ln] > rank[lm]:
                bad.append(f"{path.relative_to(ROOT.parent)}:{line} ({lm}) imports {name} ({ln})")
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_no_import_cycle():
    edges = _edges()
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(edges[m]):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state and m not in DOORS:
            visit(m)
    # a package importing its own submodules (re-exports) and those importing a sibling is not a cycle
    real = [c for c in cycles if not any(a == b.rpartition(".")[0] for a, b in zip(c, c[1:]))]
    assert not real, "import cycles:\n" + "\n".join(" -> ".join(c) for c in real)


def test_no_import_hidden_in_a_function_but_optional_extras():
    hidden = []
    for module, path in MODULES.items():
        if module in DOORS:
            continue
        for line, name, func, checking in _imports(module, path):
            if func and not checking and not name.startswith(OPTIONAL):
                hidden.append(f"{path.relative_to(ROOT.parent)}:{line} imports {name} inside a function")
    assert not hidden, "\n".join(hidden)


def test_the_front_door_names_exist_and_lead_to_their_modules():
    for name in planner.__all__:
        value = getattr(planner, name)
        assert value is not None, name
        source = planner._SOURCES.get(name)
        if source is not None:
            assert getattr(importlib.import_module(source), name) is value
    with pytest.raises(AttributeError, match="no attribute 'nonsense'"):
        planner.nonsense  # noqa: B018


def _error_classes():
    for info in pkgutil.walk_packages(planner.__path__, "planner."):
        if info.name.endswith("__main__") or ".experiments" in info.name:
            continue
        mod = importlib.import_module(info.name)
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if issubclass(cls, BaseException) and cls.__module__ == info.name:
                yield cls


def test_every_error_of_the_library_is_a_planner_error():
    others = sorted(f"{c.__module__}.{c.__qualname__}" for c in _error_classes()
                    if not issubclass(c, PlannerError) and not c.__name__.startswith("_"))
    assert not others, f"errors that do not derive from PlannerError: {others}"


BUILTINS = {"ValueError", "TypeError", "KeyError", "IndexError", "RuntimeError", "OSError", "FileNotFoundError",
            "Exception", "LookupError", "ArithmeticError", "EOFError", "TimeoutError"}


def test_the_library_raises_no_bare_builtin():
    bare = []
    for module, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Raise) and node.exc is not None:
                exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
                if isinstance(exc, ast.Name) and exc.id in BUILTINS:
                    bare.append(f"{path.relative_to(ROOT.parent)}:{node.lineno} raises {exc.id}")
    assert not bare, "\n".join(bare)
