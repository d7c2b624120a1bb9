"""What can be profiled: :class:`WorkloadSpec` (what to build), :class:`Workload` (what was built),
the registry of workload builders, and the plugins that add workloads.

A package adds a workload without fovit knowing its module path, by Python's entry-point convention:
its ``pyproject.toml`` names a zero-argument callable that calls :func:`register_workload`::

    [project.entry-points."fovit.profile.workloads"]
    policy = "fovit_robot.policy.profile:register"

:func:`list_workloads` lists the entry points' names without importing them; the plugin is imported
(and its callable run) the first time its workload is asked for.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import torch

from fovit.registry import Registry

__all__ = [
    "DEFAULT_PATTERNS",
    "ENTRY_POINT_GROUP",
    "Workload",
    "WorkloadBuilder",
    "WorkloadEntry",
    "WorkloadSpec",
    "WorkloadUnavailableError",
    "get_workload",
    "list_workloads",
    "register_workload",
]

DEFAULT_PATTERNS = ("foveated", "fine", "coarse")

ENTRY_POINT_GROUP = "fovit.profile.workloads"
"""Entry-point group of workload plugins: ``NAME = "module:register"``, where ``register()`` calls
``register_workload(NAME, builder, ...)``."""


class WorkloadUnavailableError(RuntimeError):
    """A workload was asked for whose plugin (e.g. fovit_robot's policies) cannot be loaded."""


@dataclass(frozen=True)
class WorkloadSpec:
    """What a workload builder is asked to build.

    Attributes:
        item: the pattern (a name, or a Pattern, e.g. loaded from a JSON file), or for workloads
            that take other variants (e.g. policies: "fov-act") the variant name as given.
        label: the row's name in the table.
        model: ViT size, "vit_tiny" | "vit_small" | "vit_base".
        batch: images per call.
        device: where to build; ``meta`` when only FLOPs are counted.
        dtype: parameter and input dtype.
        num_registers: register tokens of the ViT.
        final_norm: whether the ViT ends with a LayerNorm (the paper's policy encoder has none).
        image_size: (H, W) of the input images, or None for each pattern's canvas.
        seed: seed for weights and inputs.
    """

    item: Any
    label: str
    model: str = "vit_base"
    batch: int = 64
    device: torch.device = torch.device("cpu")
    dtype: torch.dtype = torch.float32
    num_registers: int = 1
    final_norm: bool = False
    image_size: tuple[int, int] | None = None
    seed: int = 0

    @property
    def pattern(self):
        """The item as a :class:`fovit.Pattern`."""
        import fovit

        return self.item if isinstance(self.item, fovit.Pattern) else fovit.get_pattern(self.item)


@dataclass
class Workload:
    """One thing to profile, built by a workload builder for one :class:`WorkloadSpec`.

    Attributes:
        step: one call of the work (a forward, a tokenization, a training step) on ``spec.device``.
        tokens: tokens per image (registers excluded).
        params: trainable parameters.
        images: images processed per call (for images/s).
        inference: run ``step`` under ``torch.inference_mode`` (False for training).
        resident: what the step keeps alive between calls (modules, optimizers, input tensors),
            counted in its peak memory.
    """

    step: Callable[[], Any]
    tokens: int
    params: int
    images: int
    inference: bool = True
    resident: list[Any] = field(default_factory=list)


WorkloadBuilder = Callable[[WorkloadSpec], Workload]


@dataclass(frozen=True)
class WorkloadEntry:
    """A registered workload.

    Attributes:
        builder: ``builder(spec) -> Workload``.
        description: one line for ``--help``.
        default_items: the rows profiled when no patterns are given.
    """

    builder: WorkloadBuilder
    description: str
    default_items: tuple[str, ...]


_WORKLOADS: Registry[WorkloadEntry] = Registry("workload", value_type=WorkloadEntry)


def register_workload(
    name: str,
    builder: WorkloadBuilder,
    *,
    description: str = "",
    default_items: Sequence[str] = DEFAULT_PATTERNS,
    overwrite: bool = False,
) -> None:
    """Make ``builder`` profilable as ``--what NAME`` / ``profile(NAME, ...)``.

    ``fovit_robot``'s policy workload is registered this way by its plugin hook (see the module
    docstring), e.g.::

        def build_policy(spec: WorkloadSpec) -> Workload:
            policy = make_policy(spec.item).to(spec.device, spec.dtype)  # spec.item: "fov-act"
            batch = fake_batch(spec.batch, spec.device)
            return Workload(step=lambda: policy.select_action(batch), tokens=..., params=...,
                            images=spec.batch, resident=[policy, batch])

        def register() -> None:  # the entry point
            register_workload("policy", build_policy, default_items=("fine", "coarse", "fov-act"))

    The builder is called once with ``spec.device = meta`` to count FLOPs (if that raises, FLOPs are
    counted on the real device instead) and once on the real device to time.

    Args:
        name: the workload's name.
        builder: ``builder(spec) -> Workload``.
        description: one line for ``--help``.
        default_items: the rows profiled when no patterns are given.
        overwrite: replace an existing registration instead of raising ValueError.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_workload: name must be a non-empty string, got {name!r}")
    if not callable(builder):
        raise TypeError(
            f"register_workload: builder must be callable, got {type(builder).__name__}"
        )
    entry = WorkloadEntry(builder, description, tuple(default_items))
    _WORKLOADS.register(name, entry, overwrite=overwrite)


def _plugins() -> dict[str, metadata.EntryPoint]:
    """The installed entry points of :data:`ENTRY_POINT_GROUP`, by name (nothing imported)."""
    return {point.name: point for point in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def list_workloads() -> list[str]:
    """Names accepted by ``--what``: the registered workloads and those plugins add."""
    return sorted(set(_WORKLOADS) | set(_plugins()))


def _load_plugin(name: str, plugin: metadata.EntryPoint) -> None:
    """Import ``plugin`` and run its hook, which should register the workload ``name``."""
    try:
        hook = plugin.load()
    except ImportError as error:
        raise WorkloadUnavailableError(
            f"--what {name} needs {plugin.module}, which could not be imported ({error}); "
            "install it with pip install 'fovit[robot]'"
        ) from error
    except AttributeError as error:
        raise WorkloadUnavailableError(
            f"--what {name}: the plugin {plugin.value!r} (entry point group "
            f"{ENTRY_POINT_GROUP!r}) names no such function ({error})"
        ) from error
    if not callable(hook):
        raise WorkloadUnavailableError(
            f"--what {name}: the plugin {plugin.value!r} is a {type(hook).__name__}, "
            "not a function to call"
        )
    hook()
    if name not in _WORKLOADS:
        raise WorkloadUnavailableError(
            f"--what {name}: {plugin.value} ran but registered no {name!r} workload "
            f"(it should call fovit.profile.register_workload({name!r}, builder))"
        )


def get_workload(name: str) -> WorkloadEntry:
    """The registered workload ``name``, loading its plugin first if it has not registered yet.

    Raises:
        ValueError: no workload and no plugin of that name.
        WorkloadUnavailableError: the plugin cannot be imported or registers nothing.
    """
    if name not in _WORKLOADS:
        plugin = _plugins().get(name)
        if plugin is None:
            raise ValueError(
                f"unknown workload {name!r}; expected one of: {', '.join(list_workloads())}"
            )
        _load_plugin(name, plugin)
    return _WORKLOADS.get(name)
