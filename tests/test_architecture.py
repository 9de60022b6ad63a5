"""The layering rules of docs/ARCHITECTURE.md, checked on every import statement (nested ones too).

Run ``pytest tests/test_architecture.py -q`` to see the rules hold; a failure
names the module and the import that breaks one.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PKGS = ("spjctl", "drivers")


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PKGS:
        for f in (ROOT / pkg).rglob("*.py"):
            mods[".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")] = f
    return mods


MODS = _modules()


def _resolve(name: str) -> str | None:
    while name and name not in MODS:
        name = name.rpartition(".")[0]
    return name or None


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in MODS}
    for m, f in MODS.items():
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            for t in targets:
                r = _resolve(t)
                if r and r != m and not m.startswith(r + ".") and r not in PKGS:
                    graph[m].add(r)
    return graph


GRAPH = _graph()


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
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
    return out


def _importers(target: str) -> set[str]:
    return {m for m, deps in GRAPH.items() if any(d == target or d.startswith(target + ".") for d in deps)}


def test_the_core_never_imports_drivers() -> None:
    bad = {m: sorted(d for d in deps if d.startswith("drivers")) for m, deps in GRAPH.items() if m.startswith("spjctl")}
    assert {m: d for m, d in bad.items() if d} == {}


def test_no_import_circles() -> None:
    """Among spjctl/ and drivers/, every import statement counted (lazy and TYPE_CHECKING ones too)."""
    assert _cycles(GRAPH) == []


def test_the_cli_is_imported_by_nothing() -> None:
    """Nothing outside the CLI package (spjctl/cli/) imports it, but ``python -m spjctl``."""
    outside = {m for m in _importers("spjctl.cli") if m != "spjctl.cli" and not m.startswith("spjctl.cli.")}
    assert outside <= {"spjctl.__main__"}
    assert "spjctl.cli.edge" in MODS and "spjctl.cli" in _importers("spjctl.cli.edge")  # the walk sees the package
    assert _importers("spjctl.experiments.frontend") <= {"spjctl.cli"}


MATH = {"spjctl.geometry", "spjctl.kinematics", "spjctl.laws", "spjctl.step"}
CONTROL = MATH | {"spjctl.fastpath", "spjctl.controller", "spjctl.config", "spjctl.target", "spjctl.metrics"}
EDGES = ("spjctl.record", "spjctl.replay", "spjctl.golden", "spjctl.plot", "spjctl.bench",
         "spjctl.diff", "spjctl.pytest_plugin", "spjctl.experiments", "spjctl.cli")


def test_laws_are_pure_math() -> None:
    for m in MATH:
        assert GRAPH[m] <= MATH, f"{m} imports {sorted(GRAPH[m] - MATH)}"


def _with_submodules(names: set[str]) -> set[str]:
    """The modules named and, for a package (spjctl.config), every module inside it."""
    return {m for m in MODS if any(m == n or m.startswith(n + ".") for n in names)}


def test_the_control_step_and_the_loop_know_nothing_of_the_edges() -> None:
    inner = _with_submodules(CONTROL | {"spjctl.loop", "spjctl.safety", "spjctl.sink", "spjctl.driver", "spjctl.rate"})
    assert "spjctl.config.load" in inner  # the config package's modules are held to the rule too
    for m in inner:
        edge = sorted(d for d in GRAPH[m] if d.startswith(EDGES))
        assert edge == [], f"{m} imports {edge}"


def test_executors_see_episodes_and_rows_not_the_front_end() -> None:
    allowed = ("spjctl.experiments.executors", "spjctl.experiments.spec", "spjctl.experiments.rows",
               "spjctl.experiments.expand")
    for m, deps in GRAPH.items():
        if m.startswith("spjctl.experiments.executors"):
            bad = sorted(d for d in deps if d.startswith("spjctl.experiments") and not d.startswith(allowed))
            assert bad == [], f"{m} imports {bad}"
            assert not any(d.startswith(("spjctl.cli", "spjctl.bench")) for d in deps)


def test_the_graph_walk_finds_known_edges() -> None:
    """The walker itself: a planted circle is found, and real edges are seen."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert "spjctl.fastpath" in GRAPH["spjctl.controller"]
    assert "spjctl.controller" not in GRAPH["spjctl.fastpath"]  # the circle issue 15 broke
