"""The import rule of docs/architecture.md, checked on the source (every ``import``, also
those inside functions): argparse only in ``alp.cli``; nothing imports ``alp.cli``;
each package imports only the packages below it, and that order has no cycle."""
from __future__ import annotations

import ast
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import pytest

ALP = Path(__file__).resolve().parent.parent / "alp"

GROUND = {"errors", "protocol", "fileio", "provenance", "signals"}
# Package (or top-level module) -> the alp packages it may import, besides itself.
# Keep in step with the table in docs/architecture.md.
ALLOWED: dict[str, set[str]] = {
    "errors": set(), "protocol": set(), "fileio": set(), "provenance": set(), "signals": set(),
    "allocator": set(),  # imported once, by alp/__init__.py, before anything allocates
    "config_schema": GROUND,  # the typed keys alp.config checks every loaded config against
    "config": GROUND | {"config_schema"},
    "envs": GROUND | {"config"},
    "models": GROUND | {"config"},
    "data": GROUND | {"config", "envs"},
    "eval": GROUND | {"config", "envs", "data"},
    "explore": GROUND | {"config", "envs", "eval"},
    "downstream": GROUND | {"config", "data", "eval", "models"},
    "rl": GROUND | {"config", "envs", "data", "eval", "explore", "models"},
    "ssl": GROUND | {"config", "models", "rl", "downstream"},
    "reproduce": GROUND | {"config", "rl"},
    "bench": GROUND | {"config", "envs", "rl"},  # measurement, apart from the library
    "cli": {"errors", "protocol", "fileio", "provenance", "signals", "config", "envs", "models", "data", "eval", "explore",
            "downstream", "rl", "ssl", "reproduce", "bench"},
}
# "config" is alp.config with its schema: the typed sections (Pretrain, PPO, Reward, ...) that
# load_config returns are what the code reads, so whoever may import the one may import the other.
for _allowed in ALLOWED.values():
    if "config" in _allowed:
        _allowed.add("config_schema")
# The one module outside alp.cli that may import it: a reproduce node runs the `alp`
# commands of its step in-process (alp.reproduce.node._alp), as a user would type them.
CLI_IMPORT_EXCEPTIONS = {"alp.reproduce.node"}


def imports_of(source: str) -> set[str]:
    """Every module name an ``import`` or ``from ... import`` names (absolute), at any depth."""
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)  # `from alp import cli`
    return out


def _modules():
    for path in sorted(ALP.rglob("*.py")):
        rel = path.relative_to(ALP.parent).with_suffix("")
        name = ".".join(p for p in rel.parts if p != "__init__")
        yield name, path, imports_of(path.read_text())


def _package(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "alp" and len(parts) > 1 else None


def test_the_scan_sees_imports_inside_functions():
    src = "def f():\n    import argparse\n    from alp.cli import main\n    from alp import cli\n"
    found = imports_of(src)
    assert {"argparse", "alp.cli", "alp.cli.main", "alp.cli"} <= found


def test_only_the_cli_package_imports_argparse():
    bad = [name for name, _, imps in _modules() if "argparse" in imps and _package(name) != "cli"]
    assert not bad, f"argparse outside alp.cli: {bad}"


def test_nothing_imports_the_cli_package():
    bad = [name for name, _, imps in _modules() if _package(name) != "cli" and name not in CLI_IMPORT_EXCEPTIONS
           and any(i == "alp.cli" or i.startswith("alp.cli.") for i in imps)]
    assert not bad, f"library modules import alp.cli: {bad}"


# Modules that name a higher package's code, loaded by importlib on first use (so the scan
# above does not see it): alp.envs.wrappers names alp.rl.wrappers' reward wrappers for
# gymnasium clients. The rule holds at run time because no alp module imports them.
LAZY_NAMES = {"alp.envs.wrappers": "alp.rl.wrappers"}


def test_lazily_named_modules_are_imported_by_no_alp_module():
    bad = [f"{name} imports {i}" for name, _, imps in _modules() for i in imps
           if any(i == m or i.startswith(m + ".") for m in LAZY_NAMES)]
    assert not bad, bad
    for module, home in LAZY_NAMES.items():
        src = (ALP.parent / (module.replace(".", "/") + ".py")).read_text()
        assert f'"{home}"' in src, f"{module} no longer names {home}: update LAZY_NAMES"


def test_every_package_is_in_the_rule():
    packages = {_package(name) for name, _, _ in _modules()} - {None}
    assert packages <= set(ALLOWED), f"packages missing from ALLOWED (and docs/architecture.md): {packages - set(ALLOWED)}"


def test_packages_import_only_what_the_rule_allows():
    bad = []
    for name, _, imps in _modules():
        pkg = _package(name)
        if pkg is None or name in CLI_IMPORT_EXCEPTIONS:
            continue
        for i in imps:
            target = _package(i)
            if target is not None and target != pkg and target not in ALLOWED[pkg]:
                bad.append(f"{name} imports {i}")
    assert not bad, "imports against docs/architecture.md's rule:\n" + "\n".join(sorted(set(bad)))


def test_the_rule_has_no_cycle():
    try:
        order = list(TopologicalSorter(ALLOWED).static_order())
    except CycleError as e:  # pragma: no cover - the failure message
        pytest.fail(f"the import rule has a cycle: {e.args[1]}")
    assert order.index("cli") == len(order) - 1
    assert order.index("downstream") < order.index("ssl") and order.index("rl") < order.index("ssl")


@pytest.mark.parametrize("module, forbidden", [
    ("alp.downstream", "rl"), ("alp.data", "rl"), ("alp.downstream", "envs"),
    ("alp.data.coco", "envs"), ("alp.eval.show", "envs"),
])
def test_stage2_does_not_reach_into_stage1(module, forbidden):
    """Stage 2 (datasets, fine-tuning) needs neither the RL code nor, for what it reads,
    the simulator; the category table comes from alp.protocol."""
    hits = [f"{name} imports {i}" for name, _, imps in _modules() if name == module or name.startswith(module + ".")
            for i in imps if _package(i) == forbidden]
    assert not hits, hits


# The documented calls of `alp.cli.main` from inside alp (docs/architecture.md): a reproduce node
# runs its step's `alp` commands in-process, and `alp smoke` runs `alp reproduce`'s. Only these
# edges may close a circle; every other module-level import graph (function-level imports
# counted) is acyclic.
CYCLE_EXCEPTIONS = {("alp.reproduce.node", "alp.cli"), ("alp.cli.smoke", "alp.cli")}


def _module_graph() -> dict[str, set[str]]:
    """Module -> the alp modules it imports (each import resolved to the longest module name)."""
    mods = {name: imps for name, _, imps in _modules()}
    graph = {}
    for name, imps in mods.items():
        deps = set()
        for i in imps:
            parts = i.split(".")
            for k in range(len(parts), 0, -1):
                cand = ".".join(parts[:k])
                if cand in mods:
                    if cand != name:
                        deps.add(cand)
                    break
        graph[name] = deps
    return graph


def _first_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    try:
        list(TopologicalSorter(graph).static_order())
        return None
    except CycleError as e:
        return e.args[1]


def test_the_cycle_check_finds_a_circle():
    assert _first_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) is not None
    assert _first_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_module_import_circle_but_the_documented_cli_calls():
    graph = _module_graph()
    for src, dst in CYCLE_EXCEPTIONS:
        assert dst in graph[src], f"{src} no longer imports {dst}: update CYCLE_EXCEPTIONS and docs/architecture.md"
        graph[src].discard(dst)
    cycle = _first_cycle(graph)
    assert cycle is None, "import circle (imports inside functions count): " + " -> ".join(cycle)
