"""The simulator's modules import one way: no cycle, not even one hidden in a function."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SIM = REPO / "fovit_robot" / "sim"


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _sim_imports(path: Path) -> set[str]:
    """The fovit_robot.sim modules ``path`` imports, at module level, in functions or only for
    type checking."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {m for m in found if m.startswith("fovit_robot.sim")}


def _import_graph() -> dict[str, set[str]]:
    return {_module_name(p): _sim_imports(p) for p in sorted(SIM.rglob("*.py"))}


def test_sim_imports_form_no_cycle() -> None:
    """workcell and distractors used to import each other (one import inside build_mjcf), and so
    did the builder and the task base class (under TYPE_CHECKING), and env and registry."""
    graph = _import_graph()
    done: set[str] = set()

    def visit(module: str, path: tuple[str, ...]) -> None:
        if module in path:
            cycle = " -> ".join((*path[path.index(module) :], module))
            pytest.fail(f"import cycle: {cycle}")
        if module in done:
            return
        for target in graph.get(module, ()):
            visit(target, (*path, module))
        done.add(module)

    for module in graph:
        visit(module, ())


def test_every_sim_module_imports_first_and_the_layout_is_a_leaf() -> None:
    graph = _import_graph()
    assert graph["fovit_robot.sim.layout"] == set() and graph["fovit_robot.sim.mjcf"] == set()
    code = (
        "import importlib, sys\n"
        "for name in sys.argv[1:]:\n"
        "    for loaded in [m for m in sys.modules if m.startswith('fovit_robot')]:\n"
        "        del sys.modules[loaded]\n"
        "    importlib.import_module(name)\n"
    )
    modules = list(graph)
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "disable"}
    result = subprocess.run(
        [sys.executable, "-c", code, *modules], capture_output=True, text=True, env=env, timeout=120
    )
    assert result.returncode == 0, result.stderr
