"""The layer rules of the code base, and a checker that reads every import (a short AST walk, no imports run).

Layers, bottom first (a component may import its own modules and those of the components it lists):

- ``vlacell.contracts``: messages, the topic table, the reference data layout, scenarios, ports, image codec;
- ``vlacell.core``: bus, transports, runtime, HTTP, settings, logging (imports contracts);
- ``vlacell.mcap`` (the recording format) and ``vlacell.dataset`` (LeRobot export, on top of mcap);
- the services ``vlacell.camera``, ``vlacell.policy``, ``vlacell.robot``, ``vlacell.recorder``, ``vlacell.console``:
  each imports only the layers above, never another service;
- ``vlacell.tools``: command-line tools and the launcher, on top of everything.

Every import counts, including those inside functions and under ``TYPE_CHECKING``. Cycles are checked between
modules over their module-level imports.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

BOTTOM = ("vlacell.contracts", "vlacell.core")
LIBRARIES = ("vlacell.mcap", "vlacell.dataset")
SERVICES = ("vlacell.camera", "vlacell.policy", "vlacell.robot", "vlacell.recorder", "vlacell.console")

#: component -> the components it may import (besides itself)
ALLOWED: dict[str, frozenset[str]] = {
    "vlacell.contracts": frozenset(),
    "vlacell.core": frozenset({"vlacell.contracts"}),
    "vlacell.mcap": frozenset(BOTTOM),
    "vlacell.dataset": frozenset({*BOTTOM, "vlacell.mcap"}),
    **{service: frozenset({*BOTTOM, *LIBRARIES}) for service in SERVICES},
    "vlacell.tools": frozenset({*BOTTOM, *LIBRARIES, *SERVICES}),
}
#: names product code must never import (the old top-level packages, the tests)
FORBIDDEN_ROOTS = ("shared", "services", "tests", "benchmarks")


@dataclass(frozen=True)
class Import:
    """One import statement: who imports what, where, and whether at module level."""

    module: str
    target: str
    path: Path
    line: int
    top_level: bool


def module_name(path: Path) -> str | None:
    """``.../vlacell/robot/safety.py`` -> ``vlacell.robot.safety`` (None outside the namespace)."""
    parts = path.with_suffix("").parts
    if "vlacell" not in parts:
        return None
    names = list(parts[len(parts) - 1 - parts[::-1].index("vlacell") :])
    if names[-1] == "__init__":
        names.pop()
    return ".".join(names)


def component(module: str) -> str:
    """The layer component a ``vlacell.*`` module belongs to (its first two name parts)."""
    return ".".join(module.split(".")[:2])


def _resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def imports_of(path: Path) -> Iterator[Import]:
    """Every import in ``path`` (a file below a ``vlacell`` directory)."""
    module = module_name(path)
    if module is None:
        return
    tree = ast.parse(path.read_text(), str(path))
    top = {id(node) for node in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield Import(module, alias.name, path, node.lineno, id(node) in top)
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(node, module, path.name == "__init__.py")
            yield Import(module, target, path, node.lineno, id(node) in top)
            for (
                alias
            ) in node.names:  # ``from vlacell.robot import safety`` imports the module vlacell.robot.safety
                yield Import(module, f"{target}.{alias.name}", path, node.lineno, id(node) in top)


def violations(files: Iterable[Path]) -> list[str]:
    """Every import that breaks the layer rules, and every import cycle, as readable lines."""
    found: dict[str, str] = {}  # one finding per import statement (path:line)
    graph: dict[str, set[str]] = {}
    modules: set[str] = set()
    collected = [imp for path in files for imp in imports_of(path)]
    for path in files:
        name = module_name(path)
        if name is not None:
            modules.add(name)
    for imp in collected:
        root = imp.target.split(".")[0]
        where = f"{imp.path}:{imp.line}"
        if root in FORBIDDEN_ROOTS:
            found.setdefault(where, f"{where}: {imp.module} imports {imp.target} (not a product module)")
            continue
        if root != "vlacell" or imp.target == "vlacell":
            continue
        source, target = component(imp.module), component(imp.target)
        if source == target:
            if imp.top_level and imp.target in modules and imp.target != imp.module:
                graph.setdefault(imp.module, set()).add(imp.target)
            continue
        if source not in ALLOWED:
            found.setdefault(where, f"{where}: {imp.module} is in no layer ({source})")
        elif target not in ALLOWED:
            found.setdefault(where, f"{where}: {imp.module} imports {imp.target}, which is in no layer")
        elif target not in ALLOWED[source]:
            found.setdefault(
                where, f"{where}: {imp.module} ({source}) must not import {imp.target} ({target})"
            )
        elif imp.top_level and imp.target in modules:
            graph.setdefault(imp.module, set()).add(imp.target)
    return sorted(found.values()) + [f"import cycle: {' -> '.join(cycle)}" for cycle in cycles(graph)]


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0

    def visit(node: str) -> None:
        nonlocal counter
        index[node] = low[node] = counter
        counter += 1
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component_: list[str] = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component_.append(member)
                if member == node:
                    break
            if len(component_) > 1:
                out.append(sorted(component_))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return out


def product_files(repo: Path) -> list[Path]:
    """Every Python file of the product (below a ``vlacell`` directory of shared/, services/ or tools/)."""
    return sorted(
        path
        for folder in ("shared", "services", "tools")
        for path in (repo / folder).rglob("*.py")
        if "vlacell" in path.parts
    )
