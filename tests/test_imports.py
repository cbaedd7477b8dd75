"""The house's data flow: every import in ``swarm/`` runs down the layers, never up, and no
two modules import each other, directly or round a loop.

The layers, lowest first (a module may import its own layer and those below):

    ranges < model < control < setpoints < scenario < formation < engine < analysis
           < link < env < cli

Every import counts: at the top of a module, inside a function (a lazy one), and under
``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SWARM = Path(__file__).resolve().parent.parent / "swarm"

LAYERS = ("ranges", "model", "control", "setpoints", "scenario", "formation", "engine",
          "analysis", "link", "env", "cli")
# Top-level modules that are not a layer of their own: the command line's helpers, and
# the actions on a run (the scenario's own events moved in time: the scenario's layer).
TOP = {"ranges": "ranges", "setpoints": "setpoints", "scenario": "scenario", "cli": "cli",
       "warmup": "cli", "actions": "scenario"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SWARM.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(SWARM.rglob("*.py"))}


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The swarm modules ``name`` imports (``from swarm.x import y`` is ``swarm.x.y``
    where that is a module)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "swarm"}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, *([base] if base else [])])
            if base.split(".")[0] != "swarm":
                continue
            for a in node.names:
                out.add(f"{base}.{a.name}" if f"{base}.{a.name}" in known else base)
    return out - {name}


def layer(name: str) -> int | None:
    """The layer of module ``swarm.a.b`` (None for the package's own ``swarm``)."""
    parts = name.split(".")
    if len(parts) == 1:
        return None
    return LAYERS.index(TOP.get(parts[1], parts[1]))


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {name: imports(name, path, set(mods)) for name, path in mods.items()}


def test_every_module_has_a_layer():
    for name in modules():
        parts = name.split(".")
        if len(parts) > 1:
            assert TOP.get(parts[1], parts[1]) in LAYERS, f"{name}: in no layer of {LAYERS}"


def test_no_import_runs_up():
    upward = [f"{a} ({LAYERS[layer(a)]}) imports {b} ({LAYERS[layer(b)]})"
              for a, deps in graph().items() for b in deps
              if layer(a) is not None and layer(b) is not None and layer(b) > layer(a)]
    assert not upward, "\n".join(upward)


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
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

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_no_cycle_between_modules():
    # (a package's __init__ that re-exports its modules is not a cycle with them)
    g = {a: {b for b in deps if not (b == a.rpartition(".")[0] and modules()[b].name
                                     == "__init__.py" and b in a)}
         for a, deps in graph().items()}
    assert cycles(g) == []


def test_the_checker_sees_a_cycle_and_an_upward_import():
    """The tests above could fail: the same functions on a graph with both faults."""
    g = {"swarm.model.a": {"swarm.engine.b"}, "swarm.engine.b": {"swarm.model.a"}}
    assert cycles(g) == [["swarm.engine.b", "swarm.model.a"]]
    assert layer("swarm.engine.b") > layer("swarm.model.a")
    assert layer("swarm.warmup") == LAYERS.index("cli")


@pytest.mark.parametrize("public", [
    "swarm.engine.sim:simulate", "swarm.scenario:load_scenario",
    "swarm.env.formation_v0:parallel_env",
    "swarm.control.kinds:register", "swarm.analysis.rundir:read_run",
])
def test_public_names_import(public):
    """The names CHANGELOG.md promises (a move is one line there)."""
    import importlib

    mod, _, attr = public.partition(":")
    assert hasattr(importlib.import_module(mod), attr)
