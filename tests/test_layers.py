"""The package arrows, drawn from the imports (ast, every import, lazy ones too).

    cli > daemon > study > campaign > report > machine > estimate > ground
    orthod -> drivers <- sim_backends;  drivers imports no orthod

A module may import its own package, any package below it and ``drivers``;
``orthod`` reaches ``sim_backends`` only from the study (simulation studies)
and the CLI (``simbench``). What breaks a rule today is listed below with its
reason, as debt: a new arrow against the table, or a new import circle, fails, and
so does a listed arrow that is gone (the table says what is true now).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOPS = ("orthod", "drivers", "sim_backends")
#: orthod's packages, highest first; every other module of orthod is ground
LAYERS = ["cli", "daemon", "study", "campaign", "report", "machine", "estimate"]
#: who in orthod may use the simulator itself
SIM_USERS = ("orthod.study", "orthod.cli")

#: (importer, imported): the arrows against the table that remain, and why
KNOWN_ARROWS = {
    ("orthod.config", "orthod.estimate.settings"): "config re-exports the analysis settings",
    ("orthod.config", "orthod.estimate.angles"): "pair names of the campaign's analysis",
    ("orthod.config", "sim_backends.config"): (
        "a bench's sim: section is the simulator's model, imported when a bench with sim: "
        "is validated, never with config (test_import_arrows)"
    ),
    ("orthod.store", "orthod.estimate.analysis"): "samples.csv rows as TrajectorySamples",
    ("orthod.campaign.bench_access", "sim_backends.devices"): "opening a simulated bench",
}
#: import circles that remain (a circle found must lie inside one of these)
KNOWN_CIRCLES: list[set[str]] = []  # none left: a circle found is new


def _modules() -> dict[str, Path]:
    out = {}
    for top in TOPS:
        for f in (ROOT / top).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


def _imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            found |= {f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in known}
    return {m for m in found if m.split(".")[0] in TOPS}


def _layer(module: str) -> int:
    parts = module.split(".")
    if len(parts) > 1 and parts[1] in LAYERS:
        return len(LAYERS) - LAYERS.index(parts[1])
    return 0  # ground: config, errors, store, locks, …


def _against_the_table(src: str, dst: str) -> bool:
    a, b = src.split(".")[0], dst.split(".")[0]
    if a == "drivers":
        return b != "drivers"
    if a == "sim_backends":
        return b == "orthod"
    if b == "sim_backends":
        return not src.startswith(SIM_USERS)
    if b == "orthod" and dst != "orthod":
        same = src.split(".")[:2] == dst.split(".")[:2]
        return not same and _layer(dst) > _layer(src)
    return False


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {n: _imports(n, p, mods) for n, p in mods.items()}


def _circles(graph: dict[str, set[str]]) -> list[set[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_every_arrow_follows_the_table() -> None:
    graph = _graph()
    bad = {
        (src, dst) for src, dsts in graph.items() for dst in dsts if _against_the_table(src, dst)
    }
    assert bad - set(KNOWN_ARROWS) == set()
    # and the debt listed is still there: an arrow removed leaves the table
    assert set(KNOWN_ARROWS) - bad == set()


def test_drivers_import_no_orthod() -> None:
    graph = _graph()
    assert [
        (s, d)
        for s, ds in graph.items()
        if s.startswith("drivers")
        for d in ds
        if d.startswith("orthod")
    ] == []


def test_no_new_import_circle() -> None:
    new = [c for c in _circles(_graph()) if not any(c <= k for k in KNOWN_CIRCLES)]
    assert new == []


def test_the_table_sees_what_it_pins() -> None:
    """The checker itself: an upward arrow and a circle are found."""
    graph = {"orthod.estimate.x": {"orthod.report.y"}, "orthod.report.y": {"orthod.estimate.x"}}
    assert _against_the_table("orthod.estimate.x", "orthod.report.y")
    assert not _against_the_table("orthod.report.y", "orthod.estimate.x")
    assert not _against_the_table("orthod.study.s", "sim_backends.bench")
    assert _against_the_table("drivers.grbl", "orthod.config")
    assert _circles(graph) == [{"orthod.estimate.x", "orthod.report.y"}]


def test_orthod_top_level_stays_small() -> None:
    modules = [p.stem for p in (ROOT / "orthod").glob("*.py") if p.stem != "__init__"]
    assert len(modules) <= 8, sorted(modules)
