"""The package's shape, checked from its source with :mod:`ast` (docs/design.md §1).

- no import cycle between the package's parts (module-level and
  function-level imports alike: a lazy import is still a dependency);
- nothing outside :mod:`localillum.commands` imports it (the command line is
  the top floor; ``python -m localillum`` is its entry point);
- the floors, bottom to top: shading, scene, renderer, validation, and
  above them batch, bench and commands; a floor never imports one above it;
- no function longer than :data:`MAX_FUNCTION_LINES` lines.

The render stage is ``localillum/renderer/`` (formerly ``localillum/render/``);
both names are the same floor here.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "localillum"
ROOT = "localillum"
#: ``render`` and ``renderer`` are one floor (the stage package's old and new name)
ALIASES = {"render": "renderer"}
#: floor -> the floors it must never import
FORBIDDEN = {
    "shading": {"scene", "renderer", "validation", "batch", "bench", "commands"},
    "scene": {"renderer", "validation", "batch", "bench", "commands"},
    "renderer": {"validation", "batch", "bench", "commands"},
    "validation": {"batch", "bench", "commands"},
}
#: the entry points that may import the command line
CLI_ENTRY = {f"{ROOT}.__main__"}
MAX_FUNCTION_LINES = 150


def _modules() -> dict[str, Path]:
    mods = {}
    for path in sorted(PKG.rglob("*.py")):
        parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _is_package(mod: str) -> bool:
    return MODULES[mod].name == "__init__.py"


def _resolve(mod: str, node: ast.ImportFrom) -> str:
    """The absolute module name of a ``from X import ...``."""
    if not node.level:
        return node.module or ""
    base = mod.split(".") if _is_package(mod) else mod.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(mod: str) -> set[str]:
    """Every ``localillum`` module ``mod`` imports, at any depth of its code."""
    tree = ast.parse(MODULES[mod].read_text(), str(MODULES[mod]))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(mod, node)
            # ``from pkg import sub`` imports the module pkg.sub when there is one
            names = [
                f"{target}.{a.name}" if f"{target}.{a.name}" in MODULES else target
                for a in node.names
            ]
        else:
            continue
        for name in names:
            while name and name not in MODULES:  # ``import a.b.c`` of a non-module
                name = name.rpartition(".")[0]
            if name.startswith(ROOT) and name != ROOT:  # the root package is the façade
                found.add(name)
    return found - {mod}


GRAPH = {mod: _imports(mod) for mod in MODULES}


def _part(mod: str) -> str:
    """The package part a module belongs to: ``localillum.scene.plugins`` -> ``scene``."""
    parts = mod.split(".")
    part = parts[1] if len(parts) > 1 else ROOT
    return ALIASES.get(part, part)


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (a list of nodes, first = last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m) :] + [m]
            if m not in state and (c := visit(m)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_the_graph_sees_lazy_imports():
    # function-level imports count: variant selection sets Mitsuba's variant lazily
    assert f"{ROOT}.errors" in GRAPH[f"{ROOT}.variant"]
    assert any(_part(m) == "renderer" for m in GRAPH[f"{ROOT}.api"])


def test_no_import_cycle_between_modules():
    assert _cycle(GRAPH) is None, " -> ".join(_cycle(GRAPH))


def test_no_import_cycle_between_parts():
    parts: dict[str, set[str]] = {}
    for mod, deps in GRAPH.items():
        parts.setdefault(_part(mod), set()).update(_part(d) for d in deps if _part(d) != _part(mod))
    assert _cycle(parts) is None, " -> ".join(_cycle(parts))


def test_only_the_command_line_imports_commands():
    bad = sorted(
        f"{mod} imports {dep}"
        for mod, deps in GRAPH.items()
        for dep in deps
        if _part(dep) == "commands" and _part(mod) != "commands" and mod not in CLI_ENTRY
    )
    assert not bad, bad


@pytest.mark.parametrize("floor", sorted(FORBIDDEN))
def test_floors_import_only_downwards(floor):
    bad = sorted(
        f"{mod} imports {dep}"
        for mod, deps in GRAPH.items()
        if _part(mod) == floor
        for dep in deps
        if _part(dep) in FORBIDDEN[floor]
    )
    assert not bad, bad


def _functions():
    for mod, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield mod, node


def test_no_function_over_150_lines():
    long = sorted(
        (node.end_lineno - node.lineno + 1, f"{mod}.{node.name} (line {node.lineno})")
        for mod, node in _functions()
        if node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    )
    assert not long, long
