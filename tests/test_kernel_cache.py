"""The kernel package's cache rule (calt_env/physics/kernel/__init__.py, "The cache rule").

numba's on-disk cache checks only the source file of the function it loads (numba issue
1833), so a cached function whose call tree reaches another file must hold a key of that
file's source, or not be cached. Checked here two ways: on every jitted function of the
physics and task kernels, by what its code names (static), and by editing a callee in a
copy of the package and running the entry points on the old cache in a child process, with
an unkeyed function beside them that must go on returning the old result (dynamic: the
check can fail).
"""

from __future__ import annotations

import ast
import functools
import json
import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import pytest

pytest.importorskip("numba")

from numba.core.caching import NullCache  # noqa: E402
from numba.core.registry import CPUDispatcher  # noqa: E402
from numba.extending import _Intrinsic  # noqa: E402

from calt_env import task_kernel  # noqa: E402
from calt_env.physics import kernel  # noqa: E402
from calt_env.physics.kernel import codegen, loops  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# What a cached function may reach beyond its own module without a key: these never change
# under a cache (numba's cache key holds numba's version).
OUTSIDE = ("math", "numpy", "numba", "builtins")


@functools.cache
def _imported_from(module_name: str) -> dict[str, set[str]]:
    """name -> the modules a module-level name of the module comes from: X for a
    `from X import name`, and those of the imported names a module-level assignment of
    `name` computes it from."""
    tree = ast.parse(Path(sys.modules[module_name].__file__).read_text())
    origin: dict[str, set[str]] = {}
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                origin[alias.asname or alias.name] = {node.module}
        elif isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
            sources = set()
            for name in ast.walk(node.value):
                if isinstance(name, ast.Name) and name.id in origin:
                    sources |= origin[name.id]
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                for name in ast.walk(target):
                    if isinstance(name, ast.Name) and sources:
                        origin[name.id] = sources
    return origin


def _names(code: types.CodeType) -> set[str]:
    """The global and attribute names a code object and the code nested in it use."""
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _names(const)
    return names


def _cells(func) -> dict[str, object]:
    return {
        name: cell.cell_contents
        for name, cell in zip(func.__code__.co_freevars, func.__closure__ or ())
    }


def reached(dispatcher: CPUDispatcher) -> tuple[set[str], list[CPUDispatcher]]:
    """(the modules a jitted function's call tree reaches: its own, those of the jitted
    functions and intrinsics it calls or inlines, through closure cells too, and of the
    module-level constants it reads; the jitted functions in that tree)."""
    modules, seen, stack = set(), [], [dispatcher]
    while stack:
        d = stack.pop()
        if any(d is s for s in seen):
            continue
        seen.append(d)
        func = d.py_func
        modules.add(func.__module__)
        cells, origin = _cells(func), _imported_from(func.__module__)
        for name in _names(func.__code__):
            if name in cells:
                value = cells[name]
            elif name in func.__globals__:
                value = func.__globals__[name]
            else:
                continue  # an attribute or a builtin
            if isinstance(value, CPUDispatcher):
                stack.append(value)
            elif isinstance(value, _Intrinsic):
                modules.add(value._defn.__module__)
            elif isinstance(value, types.ModuleType):
                modules.add(value.__name__)
            elif name not in cells:
                modules |= origin.get(name, {func.__module__})
        stack.extend(v for v in cells.values() if isinstance(v, CPUDispatcher))
    return modules, seen


def _beyond(modules: set[str], own: str) -> set[str]:
    return {m for m in modules if m != own and m.split(".")[0] not in OUTSIDE}


def _roots() -> list[CPUDispatcher]:
    """The jitted functions the package and the task kernel define at module level or in
    module-level containers, and what their factories make (a layout code and RUNTIME_LAYOUT)."""
    code = kernel.layout_code((0, 1, 5), force_level=False)
    made = [*loops.step_loops(code, True), *loops.step_loops(kernel.RUNTIME_LAYOUT, False)]
    made += [*task_kernel.kernels(code), *task_kernel.kernels(kernel.RUNTIME_LAYOUT)]
    found = []
    for module in [*kernel_modules(), task_kernel]:
        for value in vars(module).values():
            values = value if isinstance(value, tuple) else (value,)
            found += [v for v in values if isinstance(v, CPUDispatcher)]
    return found + made


def kernel_modules() -> list[types.ModuleType]:
    return [sys.modules[f"{kernel.__name__}.{path.stem}"] for path in _package_files()] + [
        kernel
    ]


def _package_files() -> list[Path]:
    return sorted(p for p in Path(kernel.__file__).parent.glob("*.py") if p.stem != "__init__")


def _cached(dispatcher: CPUDispatcher) -> bool:
    return not isinstance(dispatcher._cache, NullCache)


def test_every_cached_function_that_reaches_another_file_is_keyed_on_the_package():
    checked, keyed = set(), []
    for root in _roots():
        for d in reached(root)[1]:
            if id(d) in checked:
                continue
            checked.add(id(d))
            own = d.py_func.__module__
            modules = reached(d)[0]
            beyond = _beyond(modules, own)
            if not (_cached(d) and beyond):
                continue
            assert kernel.SOURCE_KEY in _cells(d.py_func).values(), (
                f"{own}.{d.py_func.__qualname__} is cached and reaches {sorted(beyond)}: close "
                "over codegen.SOURCE_KEY (as loops.py's factories do) or use cache=False"
            )
            covered = {sys.modules[m].__file__ for m in beyond}
            assert covered <= {str(p) for p in codegen.SOURCES}, (
                f"{d.py_func.__qualname__} reaches {sorted(beyond)}, which SOURCE_KEY does not "
                "hash: add their files to codegen.SOURCES"
            )
            keyed.append(d.py_func.__qualname__)
    assert len(checked) > 50
    for name in ("advance_envs", "derive_envs", "step_envs", "reset_rows"):
        assert any(k.endswith(name) for k in keyed), name  # the rule has something to check


def test_the_source_key_hashes_every_file_of_the_package_and_contact():
    files = [Path(kernel.__file__).parent / "__init__.py", *_package_files()]
    assert sorted(codegen.SOURCES) == sorted([*files, ROOT / "calt_env/physics/contact.py"])
    assert codegen.source_key(codegen.SOURCES) == kernel.SOURCE_KEY
    assert task_kernel._PHYSICS_SOURCE == kernel.SOURCE_KEY
    for module in kernel_modules():
        assert Path(module.__file__) in codegen.SOURCES


# --- dynamic: a callee edited under a warm cache --------------------------------------------
# The edit: the body-frame arm of every agent moves 1 m along the body's x (kinematics._arm,
# inlined into both paths' observe).
EDIT = (
    "kinematics.py",
    "    xbx = a00 * tx + a01 * ty + a02 * tz\n",
    "    xbx = a00 * tx + a01 * ty + a02 * tz + 1.0\n",
)
# Beside the entry points, in the copy only: a cached function that calls kinematics._arm
# without a key. After the edit it must still return the old result (numba issue 1833),
# or this test no longer shows what the rule guards against.
PROBE = '''
from calt_env.physics.kernel.codegen import jit
from calt_env.physics.kernel.kinematics import _arm


@jit(cache=True)
def unkeyed(c):
    return _arm((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, -0.2, 0.0), c, 0.0,
                c, 0.0)[0]
'''
CHILD = """
import json, sys
import numpy as np
import calt_env
from calt_env import scenarios
from calt_env.physics import kernel
from calt_env.physics.kernel import probe
from calt_env.sim import TransportSim

assert calt_env.__file__.startswith(sys.argv[1]), calt_env.__file__
out = {"source_key": kernel.SOURCE_KEY, "probe": probe.unkeyed(1.0)}
for name, overrides in (("angle", {}), ("general", {"action_mode": "force"})):
    sim = TransportSim(scenarios.make("ring", n_agents=2, **overrides), 2)
    sim.reset(np.random.default_rng(0))  # reset_rows
    out[name + " reset"] = sim.ee_position.tolist()
    sim.q[:, :, 5] += 0.1
    kernel.derive(sim.state_arrays(), np.zeros((2, 2, 3)), sim.physics_arguments(),
                   sim.derived_arrays())
    out[name + " observe"] = sim.ee_position.tolist()
print(json.dumps(out))
"""


def _run_child(package_root: Path, cache: Path) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(package_root))
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(package_root)],
        capture_output=True,
        text=True,
        env=env,
        cwd=package_root,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.timeout(900)  # three child processes, each compiling on an empty cache
def test_an_edited_callee_reaches_the_cached_entry_points(tmp_path):
    """Copy the package, run reset_rows and observe in a child (cold cache), edit a callee
    in another file, run again on that cache: the entry points give what a cold compile of
    the edited package gives, the unkeyed probe its old result."""
    copy = tmp_path / "src"
    shutil.copytree(
        ROOT / "calt_env", copy / "calt_env", ignore=shutil.ignore_patterns("__pycache__")
    )
    package = copy / "calt_env/physics/kernel"
    (package / "probe.py").write_text(PROBE)
    before = _run_child(copy, tmp_path / "cache")
    path = package / EDIT[0]
    source = path.read_text()
    assert source.count(EDIT[1]) == 1, f"the edit's line is gone from {EDIT[0]}: choose another"
    path.write_text(source.replace(EDIT[1], EDIT[2]))
    after = _run_child(copy, tmp_path / "cache")
    cold = _run_child(copy, tmp_path / "cold")
    assert after["source_key"] != before["source_key"] == before["source_key"]
    assert after["probe"] == before["probe"] != cold["probe"], "numba no longer serves stale code"
    for name in ("angle reset", "angle observe", "general reset", "general observe"):
        assert after[name] != before[name], name
        assert after[name] == cold[name], name


# A child that resets and steps a ring batch (velocity mode, the angle path) and a force-mode
# batch (the general path's RK4), then prints how many functions numba compiled meanwhile and
# the entry points' cache hits.
SECOND_PROCESS = """
import json
import numpy as np
from numba.core import event
from calt_env import scenarios, task_kernel
from calt_env.batch import TransportBatch
from calt_env.physics.kernel import loops

with event.install_recorder("numba:compile") as recorder:
    for name, overrides, n in (("ring", {"n_agents": 4}, 4),
                               ("paper-5.1", {"action_mode": "force"}, 2)):
        batch = TransportBatch(scenarios.make(name, **overrides), 8)
        batch.reset(seed=0)
        batch.step(np.zeros((8, n, 3)))
compiled = sorted({e[1].data["dispatcher"].py_func.__qualname__
                   for e in recorder.buffer if e[1].is_start})
entries = [loops.reset_rows, *[d for ks in task_kernel._KERNELS.values() for d in ks]]
hits = sum(sum(d.stats.cache_hits.values()) for d in entries)
print(json.dumps({"compiled": compiled, "hits": hits}))
"""


@pytest.mark.timeout(600)  # the first child compiles if the cache is cold
def test_a_second_process_loads_the_kernels_from_the_cache():
    """What one process compiled, the next loads: the second of two children on the same
    (default) cache compiles nothing for a reset and a step of both kernel paths."""

    def child() -> dict:
        done = subprocess.run([sys.executable, "-c", SECOND_PROCESS], capture_output=True,
                              text=True, cwd=ROOT, timeout=580)  # fmt: skip
        assert done.returncode == 0, done.stderr[-3000:]
        return json.loads(done.stdout.strip().splitlines()[-1])

    child()  # compiles what the cache lacks, and writes it
    second = child()
    assert second["compiled"] == [], f"compiled again in a second process: {second['compiled']}"
    assert second["hits"] > 0
