"""The import graph of calt_env, read from the source with ast (nothing is imported): no
circle, and every arrow points down the layers of docs/architecture.md ("Layers and
imports"); the core (adapters, batch, physics, task, config) imports nothing from the
scripted controllers of calt_env.baselines.

Every import counts: at module level, inside a function (a lazy import is a dependency
too) and under TYPE_CHECKING."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "calt_env"
# calt_env.baselines has its source in baselines/ (pyproject's package-dir)
SOURCES = {PACKAGE: ROOT / "calt_env", f"{PACKAGE}.baselines": ROOT / "baselines"}

# Lowest first. A module may import its own layer's modules and lower layers' only; a name
# stands for the module and everything under it (the longest name that fits decides).
LAYERS = (
    ("helpers", ("checks", "kept", "extras", "cli", "schedules")),
    ("physics", ("physics",)),
    ("config", ("config", "scenarios")),
    ("simulation", ("sim",)),
    ("task", ("task", "task_kernel")),
    ("engine", ("batch", "policy")),
    ("drivers", ("evaluation", "render", "plots")),
    ("adapters", ("envs",)),
    ("frameworks", ("torchrl", "normalization", "benchmarl")),
    ("controllers", ("baselines",)),
    ("entry", ("", "registration")),  # "": calt_env/__init__.py
)
CORE = ("envs", "batch", "physics", "task", "task_kernel", "config")


def modules(sources: dict[str, Path] = SOURCES) -> dict[str, Path]:
    """{dotted module name: its file} of every module under the sources."""
    found = {}
    for package, folder in sources.items():
        for path in sorted(folder.rglob("*.py")):
            parts = path.relative_to(folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join((package, *parts))] = path
    return found


def imports(path: Path, known: dict[str, Path]) -> set[str]:
    """The modules of `known` that the file imports anywhere: `from a.b import c` counts as
    a.b.c where that is a module, else as a.b; `import a.b` as a.b."""

    def module_of(name: str) -> str | None:
        while name and name not in known:
            name = name.rpartition(".")[0]
        return name or None

    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [f"{node.module}.{alias.name}" for alias in node.names]
        elif isinstance(node, ast.ImportFrom):  # relative: the package uses none
            raise AssertionError(f"{path}: relative import; write it absolute")
        else:
            continue
        found.update(m for m in map(module_of, names) if m is not None)
    return found


def graph(sources: dict[str, Path] = SOURCES) -> dict[str, set[str]]:
    """{module: the modules of calt_env it imports, itself left out}."""
    known = modules(sources)
    return {name: imports(path, known) - {name} for name, path in known.items()}


def cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One circle of imports (its modules in order, the first repeated at the end), or
    None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for target in sorted(edges.get(node, ())):
            if state.get(target) == 1:
                return path[path.index(target) :] + [target]
            if target not in state and (found := visit(target)):
                return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (found := visit(node)):
            return found
    return None


def layer(module: str) -> int:
    """The index in LAYERS of the module's layer (KeyError: it has none)."""
    rest = module.removeprefix(PACKAGE).removeprefix(".")
    best, rank = -1, None
    for index, (_, names) in enumerate(LAYERS):
        for name in names:
            fits = rest == name or name == "" or rest.startswith(name + ".")
            if fits and len(name) > best:
                best, rank = len(name), index
    if rank is None:
        raise KeyError(module)
    return rank


def upward(edges: dict[str, set[str]]) -> list[str]:
    """Every import of a higher layer's module, as "a (layer) -> b (layer)"."""
    return sorted(
        f"{a} ({LAYERS[layer(a)][0]}) -> {b} ({LAYERS[layer(b)][0]})"
        for a, targets in edges.items()
        for b in targets
        if layer(b) > layer(a)
    )


EDGES = graph()
BASELINES = f"{PACKAGE}.baselines"


def test_the_package_has_no_import_circle():
    """Counting the scripted controllers: their gains live in baselines/gains.py, below the
    laws and the sampled-loop check that both read them."""
    assert cycle(EDGES) is None, " -> ".join(cycle(EDGES))
    assert f"{BASELINES}.gains" in EDGES[f"{BASELINES}.stability"]


def test_every_module_has_a_layer_and_imports_only_its_own_and_lower_layers():
    for module in EDGES:
        layer(module)  # KeyError names a module with no layer: add it to LAYERS (and the doc)
    assert upward(EDGES) == []


def test_the_core_imports_nothing_from_the_scripted_controllers():
    core = [m for m in EDGES if any(m == f"{PACKAGE}.{c}" or m.startswith(f"{PACKAGE}.{c}.")
                                    for c in CORE)]  # fmt: skip
    assert f"{PACKAGE}.envs.gym" in core and f"{PACKAGE}.physics.integration" in core
    offending = {m: sorted(t for t in EDGES[m] if t.startswith(BASELINES)) for m in core}
    assert {m: t for m, t in offending.items() if t} == {}
    # the engine reaches the physics through the simulation and the task kernel only
    assert not [t for t in EDGES[f"{PACKAGE}.batch"] if t.startswith(f"{PACKAGE}.physics")]


def test_the_checks_find_a_circle_an_upward_arrow_and_a_lazy_import(tmp_path):
    """The checks can fail: a planted circle through a function-level import, and a
    physics module that imports the config, are both found."""
    (tmp_path / "physics").mkdir()
    (tmp_path / "__init__.py").write_text("")
    (tmp_path / "physics" / "__init__.py").write_text("")
    (tmp_path / "physics" / "integration.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
        "    from calt_env.config import TransportConfig\n"
    )
    (tmp_path / "config.py").write_text(
        "def f():\n    from calt_env.physics.integration import x\n"
    )
    edges = graph({PACKAGE: tmp_path})
    assert edges["calt_env.config"] == {"calt_env.physics.integration"}
    assert cycle(edges) == ["calt_env.config", "calt_env.physics.integration", "calt_env.config"]
    assert upward(edges) == ["calt_env.physics.integration (physics) -> calt_env.config (config)"]
