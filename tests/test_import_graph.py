"""Imports run one way: no cycle in fovit or fovit_robot (not even one hidden in a function, under
``TYPE_CHECKING`` or behind a lazy ``__getattr__``), fovit never reaches fovit_robot, and the light
modules (the data path's vocabulary, the registries, the simulator) cost no torch import.

The graph is read from the source, so an import that only runs on some code path counts as much as
one at the top of a file. An edge ``a -> b`` is any of:

- ``import b`` / ``from b import x`` anywhere in ``a`` (``from pkg import sub`` is an edge to the
  submodule ``pkg.sub``; relative imports are resolved);
- ``importlib.import_module("b")`` with a literal name;
- in a package ``__init__``, a string naming one of its modules (``"fovit.vit"``, or ``"dataset"``
  for ``fovit_robot.data.dataset``): the tables a lazy ``__getattr__`` imports from;
- a ``"b:attribute"`` string (entry points, gymnasium's ``entry_point``).
"""

from __future__ import annotations

import ast
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("fovit", "fovit_robot")
_ENTRY_POINT = re.compile(r"^([A-Za-z_][\w.]*):[A-Za-z_][\w.]*$")


def _module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules(root: Path, packages: tuple[str, ...]) -> dict[str, Path]:
    return {
        _module_name(path, root): path
        for package in packages
        for path in sorted((root / package).rglob("*.py"))
    }


def _is_documentation(node: ast.AST) -> bool:
    """A string that is a statement of its own: a docstring, or an attribute's docstring."""
    return (
        isinstance(node, ast.Expr)
        and isinstance(node.value, ast.Constant)
        and isinstance(node.value.value, str)
    )


def _data_strings(tree: ast.AST) -> list[str]:
    """Every string constant of a module but its documentation."""
    documentation = {id(node.value) for node in ast.walk(tree) if _is_documentation(node)}
    return [
        node.value
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant)
        and isinstance(node.value, str)
        and id(node) not in documentation
    ]


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules among ``modules`` that module ``name`` (its file ``path``) imports."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == "__init__.py"
    found: set[str] = set()

    def add(target: str) -> None:
        # `import a.b.c` binds a package; the edge is to the deepest module that exists
        while target and target not in modules:
            target = target.rpartition(".")[0]
        if target:
            found.add(target)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")[: len(name.split(".")) + is_package - node.level]
                source = ".".join([*base, *([node.module] if node.module else [])])
            else:
                source = node.module or ""
            for alias in node.names:
                submodule = f"{source}.{alias.name}"
                add(submodule if submodule in modules else source)
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            add(node.args[0].value)
    for text in _data_strings(tree):
        entry_point = _ENTRY_POINT.match(text)
        if entry_point and entry_point.group(1) in modules:
            found.add(entry_point.group(1))
        if is_package:
            for candidate in (text, f"{name}.{text}"):
                if candidate in modules:
                    found.add(candidate)
    found.discard(name)
    return found


def import_graph(root: Path = REPO, packages: tuple[str, ...] = PACKAGES) -> dict[str, set[str]]:
    """Module name -> the modules of ``packages`` it imports (see the module docstring)."""
    modules = _modules(root, packages)
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (``[a, b, ..., a]``) through every strongly connected group of modules."""
    cycles = []
    done: set[str] = set()
    for start in sorted(graph):
        if start in done:
            continue
        stack = [(start, iter(sorted(graph[start])))]
        path = [start]
        on_path = {start}
        while stack:
            module, targets = stack[-1]
            target = next(targets, None)
            if target is None:
                stack.pop()
                path.pop()
                on_path.discard(module)
                done.add(module)
            elif target in on_path:
                cycles.append([*path[path.index(target) :], target])
            elif target not in done:
                stack.append((target, iter(sorted(graph.get(target, ())))))
                path.append(target)
                on_path.add(target)
    return cycles


def _python(code: str, *args: str) -> None:
    """Run ``code`` in a fresh interpreter that imports this checkout; fail with its stderr."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "disable"}
    command = [sys.executable, "-c", code, *args]
    run = subprocess.run(command, capture_output=True, env=env, timeout=300)
    assert run.returncode == 0, run.stderr.decode()


def test_the_graph_sees_every_kind_of_import(tmp_path: Path) -> None:
    """The reader finds cycles that only a function, ``TYPE_CHECKING``, a lazy ``__getattr__`` or
    a ``from package import submodule`` close, and leaves documentation strings alone."""
    files = {
        "pkg/__init__.py": '_EXPORTS = {"Thing": "lazy"}\n',
        "pkg/lazy.py": "def f():\n    from pkg import typed\n",
        "pkg/typed.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import pkg\n",
        "pkg/sub/__init__.py": "",
        "pkg/sub/a.py": "from pkg.sub import b\n",
        "pkg/sub/b.py": "from . import a\n",
        "pkg/entry.py": 'ENTRY = "pkg.plugin:register"\n',
        "pkg/plugin.py": '"""Registered by pkg.entry:ENTRY."""\nimport importlib\n'
        'def f():\n    importlib.import_module("pkg.entry")\n',
        "pkg/docs.py": '"""See pkg.lazy:f and pkg.docs."""\nX = 1\n"""pkg.lazy:f again."""\n',
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    graph = import_graph(tmp_path, ("pkg",))
    assert graph["pkg"] == {"pkg.lazy"} and graph["pkg.docs"] == set()
    cycles = {frozenset(cycle) for cycle in import_cycles(graph)}
    assert cycles == {
        frozenset({"pkg", "pkg.lazy", "pkg.typed"}),
        frozenset({"pkg.sub.a", "pkg.sub.b"}),
        frozenset({"pkg.entry", "pkg.plugin"}),
    }


def test_no_import_cycle_in_either_package() -> None:
    """``fovit.vit`` and ``fovit.timm`` used to import each other (the ViT factory recognised timm
    files, timm's mapping built the ViT; the factory now sits above both in ``fovit.factory``), and
    the LeRobot importer borrowed the dataset's resize while the dataset read LeRobot roots (the
    resize is ``fovit.images.resize`` now)."""
    graph = import_graph()
    assert "fovit.vit" in graph and "fovit_robot.data.dataset" in graph
    cycles = import_cycles(graph)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(cycle) for cycle in cycles)


def test_fovit_never_imports_fovit_robot() -> None:
    """fovit is the core; fovit_robot plugs into it through entry points declared in
    pyproject.toml, so no fovit module imports it or names it in a string it could import."""
    graph = import_graph()
    reaches = {
        module: sorted(target for target in targets if target.startswith("fovit_robot"))
        for module, targets in graph.items()
        if module.split(".")[0] == "fovit"
    }
    assert not {module: targets for module, targets in reaches.items() if targets}
    named = [
        f"{path.relative_to(REPO)}: {text!r}"
        for path in sorted((REPO / "fovit").rglob("*.py"))
        for text in _data_strings(ast.parse(path.read_text()))
        if re.search(r"\bfovit_robot\b", text)
    ]
    assert not named, "fovit names fovit_robot outside its documentation:\n" + "\n".join(named)


def test_every_module_imports_first() -> None:
    """Each module of both packages imports on its own in a fresh package state: none relies on
    another having been imported before it (``__main__`` modules run their command instead)."""
    # fovit_robot.lerobot imports LeRobot (Python >= 3.12), tested where it is installed
    without_lerobot = importlib.util.find_spec("lerobot") is None
    names = [
        name
        for name in import_graph()
        if not name.endswith("__main__")
        and not (without_lerobot and name.startswith("fovit_robot.lerobot"))
    ]
    code = (
        "import importlib, sys\n"
        f"packages = {PACKAGES!r}\n"
        "for name in sys.argv[1:]:\n"
        "    for loaded in [m for m in sys.modules if m.partition('.')[0] in packages]:\n"
        "        del sys.modules[loaded]\n"
        "    importlib.import_module(name)\n"
    )
    _python(code, *names)


def test_the_simulator_layout_is_a_leaf() -> None:
    """The names and numbers of the workcell and its XML writer import nothing of the simulator
    (the layout only the shared vocabulary)."""
    graph = import_graph()
    assert graph["fovit_robot.sim.layout"] <= {"fovit_robot.vocab"}
    assert graph["fovit_robot.sim.mjcf"] == set()


def test_vocabulary_is_a_leaf_and_imports_no_torch() -> None:
    """Everything in fovit_robot may import the vocabulary: it imports none of fovit_robot, and
    fovit only lazily, for the normalisation constants."""
    assert not {m for m in import_graph()["fovit_robot.vocab"] if m.startswith("fovit_robot")}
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
        "assert fovit.create_vit.__module__ == 'fovit.factory'\n"
    )
    _python(code)
