"""No import circle among the modules of ``drivers`` (issue 20).

Every import statement of every module (at module level or inside a
function; not those under ``if TYPE_CHECKING:``, which never run) is an
edge, and so is every module the registry names by string (a driver's
settings model and opener, imported when a bench is loaded or opened). The
graph must be acyclic, and ``drivers`` must import nothing of ``orthod``.
"""

from __future__ import annotations

import ast
from pathlib import Path

from drivers.registry import DRIVERS

ROOT = Path(__file__).resolve().parent.parent
DRIVERS_DIR = ROOT / "drivers"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(DRIVERS_DIR.rglob("*.py"))}


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST, package: str) -> set[str]:
    """Absolute names of every module imported outside ``if TYPE_CHECKING:``."""
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            found.add(base)
            # `from drivers.grbl import protocol` imports the submodule too
            found.update(f"{base}.{alias.name}" for alias in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        imported = _imports(ast.parse(path.read_text(encoding="utf-8")), package)
        graph[name] = {m for m in imported if m in modules and m != name}
    # the registry imports these by name (importlib) when a bench is loaded/opened
    for reg in DRIVERS.values():
        for target in (reg.settings, reg.opener):
            graph["drivers.registry"].add(target.partition(":")[0])
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (as a path that returns to its start), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def dfs(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if state.get(nxt) is None:
                found = dfs(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = dfs(node)
            if found:
                return found
    return None


def test_the_graph_sees_the_edges_it_must() -> None:
    graph = _graph()
    # a sanity check of the parser: known edges, static and registry ones
    assert "drivers.errors" in graph["drivers.base"]
    assert (
        "drivers.grbl.protocol" in graph["drivers.grbl.session"]
    )  # from drivers.grbl import protocol
    assert "drivers.grbl.stage" in graph["drivers.registry"]
    assert "drivers.hgc_config" in graph["drivers.registry"]
    assert "drivers.registry" in graph["drivers.config"]
    # TYPE_CHECKING-only imports are no edge
    assert "drivers.hgc_config" not in graph["drivers.config"]


def test_cycle_finder_finds_a_planted_circle() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_import_circle_among_driver_modules() -> None:
    assert _cycle(_graph()) is None


def test_drivers_import_nothing_of_orthod() -> None:
    for name, path in _modules().items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        tree = ast.parse(path.read_text(encoding="utf-8"))
        bad = sorted(m for m in _imports(tree, package) if m.split(".")[0] == "orthod")
        assert bad == [], f"{name} imports {bad}"


def test_every_registered_settings_module_is_light() -> None:
    """Loading a bench file imports every registered settings model: none of them
    may pull in a transport or protocol library (drivers/registry.py)."""
    import json
    import subprocess
    import sys

    modules = sorted({reg.settings.partition(":")[0] for reg in DRIVERS.values()})
    code = (
        "import sys, json\n"
        + "".join(f"import {m}\n" for m in modules)
        + "print(json.dumps(sorted(sys.modules)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout
    loaded = json.loads(out)
    heavy = ("serial", "pymodbus", "httpx", "requests", "urllib3", "numpy")
    assert [m for m in loaded if m.split(".")[0] in heavy] == []
    # and no device module: a settings module imports its settings only
    assert "drivers.bus" not in loaded and "drivers.grbl.stage" not in loaded
