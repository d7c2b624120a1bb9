"""What a resumed run may change (:class:`ResumeRules`, :class:`RunError`), settings by name.

Settings are JSON-able dicts; nested dicts compare as flat dotted names (``config.depth``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from fovit.training.jsonl import jsonable

__all__ = ["RunError", "ResumeRules", "NOT_RECORDED", "as_json", "flat_settings", "shorten"]


class RunError(ValueError):
    """A run folder cannot be used as asked (the message says why and what to do).

    Raised when the folder already holds a run and resuming was not asked for, when a resumed
    run's settings changed in a way that cannot be applied, or when nothing intact is left to
    resume.
    """


@dataclass(frozen=True)
class ResumeRules:
    """Which settings of a run may change when it is resumed; every setting not named is fixed.

    Settings are compared as flat dotted names (``config.depth`` for ``{"config": {"depth": 1}}``);
    a rule naming ``config`` covers every ``config.*``. Allowed changes take effect from the
    resume step on:

    - ``steps``: the total number of optimizer steps may be changed to any value >= the steps
      already done. The warm-up + cosine schedule is re-planned to end at the new total, as if the
      run had been started with it: from the resume step on the lr is
      ``base_lr * WarmupCosine(warmup, new_total)(step)`` (the warm-up keeps its length). So
      extending a finished run whose lr had decayed to ``min_ratio`` restarts from the lr that
      the longer schedule has at that step.
    - ``lrs``: base learning rates; the new value times the schedule's factor applies from the
      resume step on.
    - ``free``: settings that simply take the new value (logging and checkpoint cadence, data
      loader workers, device, evaluation settings, ...).
    - ``model``: settings that define the model's architecture; a change is refused as such (the
      checkpoint's weights belong to the model they were trained with).
    - ``added``: settings a trainer gained later, with the value every run before had (as JSON);
      a checkpoint that does not record one is checked as if it recorded that value.

    Attributes:
        steps: name of the total-steps setting.
        lrs: names of the base learning-rate settings.
        free: names (or prefixes) that may change freely.
        model: names (or prefixes) of the architecture.
        added: name -> the value runs had before the setting was recorded.
    """

    steps: str = "steps"
    lrs: tuple[str, ...] = ("lr",)
    free: tuple[str, ...] = ()
    model: tuple[str, ...] = ()
    added: Mapping[str, Any] = field(default_factory=dict)

    @staticmethod
    def _matches(name: str, names: tuple[str, ...]) -> bool:
        return any(name == n or name.startswith(n + ".") for n in names)

    def category(self, name: str) -> str:
        """``"steps"``, ``"lr"``, ``"free"``, ``"model"`` or ``"fixed"`` for a dotted name."""
        if name == self.steps:
            return "steps"
        if name in self.lrs:
            return "lr"
        if self._matches(name, self.free):
            return "free"
        if self._matches(name, self.model):
            return "model"
        return "fixed"

    def changeable(self) -> list[str]:
        """The names that may change on resume (for messages)."""
        return [self.steps, *self.lrs, *self.free]


NOT_RECORDED = object()  # the old value of a setting that a resumed checkpoint does not record


def as_json(value: Any) -> Any:
    """``value`` as JSON would give it back (tuples -> lists, paths -> strings)."""
    return json.loads(json.dumps(value, default=jsonable))


def flat_settings(settings: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested settings as one dict of dotted names (``{"config": {"depth": 1}}`` ->
    ``{"config.depth": 1}``); an empty dict stays a value."""
    flat: dict[str, Any] = {}
    for key, value in settings.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(flat_settings(value, name + "."))
        else:
            flat[name] = value
    return flat


def shorten(value: Any, width: int = 48) -> str:
    """A setting's value as JSON for a message, cut to ``width`` characters."""
    text = "(not recorded)" if value is NOT_RECORDED else json.dumps(value)
    return text if len(text) <= width else text[: width - 3] + "..."
