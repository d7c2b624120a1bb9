"""Imports run one way: the simulator's modules form no cycle (not even one hidden in a function)
and the data path's vocabulary is a leaf that costs nothing to import."""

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


def _imports(path: Path, prefix: str) -> set[str]:
    """The modules under ``prefix`` that ``path`` imports, at module level, in functions or only
    for type checking."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {m for m in found if m.startswith(prefix)}


def _import_graph() -> dict[str, set[str]]:
    return {_module_name(p): _imports(p, "fovit_robot.sim") for p in sorted(SIM.rglob("*.py"))}


def _python(code: str, *args: str) -> None:
    """Run ``code`` in a fresh interpreter that imports this checkout; fail with its stderr."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "disable"}
    command = [sys.executable, "-c", code, *args]
    run = subprocess.run(command, capture_output=True, env=env, timeout=300)
    assert run.returncode == 0, run.stderr.decode()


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
    _python(code, *graph)


def test_vocabulary_is_a_leaf_and_imports_no_torch() -> None:
    """Everything in fovit_robot may import the vocabulary: it imports none of fovit_robot, and
    fovit only lazily, for the normalisation constants."""
    assert not _imports(REPO / "fovit_robot" / "vocab.py", "fovit_robot")
    code = (
        "import sys\n"
        "import fovit_robot.vocab, fovit_robot.sim.workcell, fovit_robot.data.format\n"
        "assert 'torch' not in sys.modules and 'mujoco' not in sys.modules, 'heavy import'\n"
        "from fovit_robot.vocab import IMAGENET_MEAN\n"
        "import fovit.images\n"
        "assert IMAGENET_MEAN is fovit.images.IMAGENET_MEAN\n"
    )
    _python(code)


def test_registries_and_the_simulator_import_no_torch() -> None:
    """``import fovit`` is lazy, so the task and expert registries (fovit.registry) and the
    simulator's modules cost no torch import; ``fovit.Foveator`` still imports it on use."""
    code = (
        "import sys\n"
        "import fovit, fovit.registry, fovit_robot.sim.tasks, fovit_robot.experts\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
        "assert fovit_robot.experts.list_experts() == fovit_robot.sim.tasks.TASKS.names()\n"
        "assert fovit.Foveator.__module__ == 'fovit.foveate' and 'torch' in sys.modules\n"
        "assert {'Foveator', 'checkpoint', 'create_vit'} <= set(dir(fovit))\n"
    )
    _python(code)
