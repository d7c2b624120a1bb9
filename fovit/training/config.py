"""The base of every trainer's config: validated fields, ``to_dict`` / ``from_dict``, run settings.

A trainer's options are one dataclass deriving from :class:`RunConfig` (its fields are the
command-line options, its ``__post_init__`` validates them, naming the field); the settings that
a run records in its settings file and compares on resume (:meth:`RunFolder.check_settings
<fovit.training.RunFolder.check_settings>`) come from that same dataclass through
:meth:`RunConfig.settings`, so each trainer has one list of its settings::

    @dataclasses.dataclass
    class MyTrainConfig(RunConfig):
        out: str
        steps: int
        lr: float = 1e-4
        resume: bool = False

        def __post_init__(self) -> None:
            self.check_int("steps", minimum=1)
            self.check_number("lr", above=0.0)

    run = RunFolder(cfg.out, resume=cfg.resume)
    settings = cfg.settings(samples=len(dataset))        # fields + what the run derived
    run.check_settings(settings, RESUME_RULES)
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterable, Mapping
from typing import Any, ClassVar, TypeVar

import torch

__all__ = ["RunConfig"]

ConfigT = TypeVar("ConfigT", bound="RunConfig")


def _json_value(value: Any) -> Any:
    """A field's value as JSON data: tuples as lists, paths as strings, objects by ``to_dict``."""
    if hasattr(value, "to_dict"):
        return value.to_dict()
    if isinstance(value, Mapping):
        return {str(key): _json_value(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_value(item) for item in value]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


@dataclasses.dataclass
class RunConfig:
    """Base class of the trainers' config dataclasses (it has no fields of its own).

    Class attributes:
        NOT_SETTINGS: fields that are not settings of the run: where and how it starts
            (``out``, ``resume``) and inputs that the run records in another form (e.g. options
            folded into a model config that is recorded instead). :meth:`settings` leaves them
            out.
    """

    NOT_SETTINGS: ClassVar[tuple[str, ...]] = ("out", "resume")

    # -- dictionaries ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Every field as JSON data (``from_dict(to_dict())`` gives an equal config)."""
        return {f.name: _json_value(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls: type[ConfigT], values: Mapping[str, Any]) -> ConfigT:
        """The config of ``values`` (e.g. :meth:`to_dict`'s output), validated.

        Raises:
            TypeError: ``values`` is not a mapping, or misses a required field.
            ValueError: ``values`` holds names that are not fields, or a field is invalid.
        """
        if not isinstance(values, Mapping):
            raise TypeError(f"{cls.__name__}.from_dict: expected a mapping, got {type(values)}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - set(fields))
        if unknown:
            raise ValueError(
                f"{cls.__name__}.from_dict: unknown fields {unknown} (known: {sorted(fields)})"
            )
        required = [
            name
            for name, f in fields.items()
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        ]
        missing = [name for name in required if name not in values]
        if missing:
            raise TypeError(f"{cls.__name__}.from_dict: missing required fields {missing}")
        return cls(**values)

    def settings(self, **derived: Any) -> dict[str, Any]:
        """The run's settings: every field but :attr:`NOT_SETTINGS`, as JSON data, then
        ``derived``.

        Args:
            **derived: values the run fixes when it starts (resolved paths and defaults, facts of
                the data); one of a field's name replaces that field's value.
        """
        values = {
            name: value for name, value in self.to_dict().items() if name not in self.NOT_SETTINGS
        }
        values.update({name: _json_value(value) for name, value in derived.items()})
        return values

    # -- validation helpers for __post_init__ ------------------------------------------------------
    def _fail(self, name: str, expected: str, error: type[Exception] = ValueError) -> None:
        raise error(
            f"{type(self).__name__}: {name} must be {expected}, got {getattr(self, name)!r}"
        )

    def check_int(self, name: str, *, minimum: int | None = None, optional: bool = False) -> None:
        """Field ``name`` is an int (not a bool) >= ``minimum``; None too when ``optional``."""
        value = getattr(self, name)
        if value is None and optional:
            return
        bound = "" if minimum is None else f" >= {minimum}"
        if isinstance(value, bool) or not isinstance(value, int):
            self._fail(name, f"an int{bound}", TypeError)
        if minimum is not None and value < minimum:
            self._fail(name, f"an int{bound}")

    def check_number(
        self,
        name: str,
        *,
        minimum: float | None = None,
        above: float | None = None,
        below: float | None = None,
        optional: bool = False,
    ) -> None:
        """Field ``name`` is a finite number, >= ``minimum``, > ``above``, < ``below``; None too
        when ``optional``. An int is stored as a float."""
        value = getattr(self, name)
        if value is None and optional:
            return
        bounds = [
            f"{sign} {bound}"
            for sign, bound in ((">=", minimum), (">", above), ("<", below))
            if bound is not None
        ]
        expected = "a number" + (f" {' and '.join(bounds)}" if bounds else "")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self._fail(name, expected, TypeError)
        if not math.isfinite(value) or not (
            (minimum is None or value >= minimum)
            and (above is None or value > above)
            and (below is None or value < below)
        ):
            self._fail(name, expected)
        setattr(self, name, float(value))

    def check_choice(self, name: str, choices: Iterable[Any], *, optional: bool = False) -> None:
        """Field ``name`` is one of ``choices``; None too when ``optional``."""
        value = getattr(self, name)
        choices = tuple(choices)
        if value is None and optional:
            return
        if value not in choices:
            self._fail(name, f"one of {list(choices)}")

    def check_device(self, name: str) -> None:
        """Field ``name`` is None (CUDA when available) or a device name such as "cpu", "cuda",
        "cuda:1"."""
        value = getattr(self, name)
        if value is None:
            return
        if not isinstance(value, str):
            self._fail(name, 'None or a device name ("cpu", "cuda", "cuda:1")', TypeError)
        try:
            torch.device(value)
        except RuntimeError:
            self._fail(name, 'None or a device name ("cpu", "cuda", "cuda:1")')

    def check_bool(self, name: str) -> None:
        """Field ``name`` is True or False."""
        if not isinstance(getattr(self, name), bool):
            self._fail(name, "True or False", TypeError)

    def check_ints(self, name: str, length: int, *, minimum: int | None = None) -> None:
        """Field ``name`` is ``length`` ints >= ``minimum`` (stored as a tuple)."""
        value = getattr(self, name)
        bound = "" if minimum is None else f" >= {minimum}"
        expected = f"{length} ints{bound}"
        if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Iterable):
            self._fail(name, expected, TypeError)
        items = tuple(value)
        if any(isinstance(item, bool) or not isinstance(item, int) for item in items):
            self._fail(name, expected, TypeError)
        if len(items) != length or (minimum is not None and min(items) < minimum):
            self._fail(name, expected)
        setattr(self, name, items)

    def check_betas(self, name: str) -> None:
        """Field ``name`` is Adam's two betas, numbers in [0, 1) (stored as a tuple of floats)."""
        value = getattr(self, name)
        expected = "two numbers in [0, 1) (Adam's betas)"
        if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Iterable):
            self._fail(name, expected, TypeError)
        items = tuple(value)
        if any(isinstance(item, bool) or not isinstance(item, (int, float)) for item in items):
            self._fail(name, expected, TypeError)
        if len(items) != 2 or not all(0.0 <= item < 1.0 for item in items):
            self._fail(name, expected)
        setattr(self, name, tuple(float(item) for item in items))

    def check_instance(self, name: str, kind: type, *, optional: bool = False) -> None:
        """Field ``name`` is a ``kind``, or a mapping of its fields (as ``to_dict`` wrote it,
        then stored as a ``kind``); None too when ``optional``."""
        value = getattr(self, name)
        if value is None and optional:
            return
        if isinstance(value, Mapping):
            try:
                value = kind(**value)
            except TypeError as error:
                raise TypeError(f"{type(self).__name__}: {name}: {error}") from None
            setattr(self, name, value)
        if not isinstance(value, kind):
            self._fail(name, f"a {kind.__name__}", TypeError)

    def check_path(self, name: str, *, optional: bool = False) -> None:
        """Field ``name`` is a non-empty path (stored as a string); None too when ``optional``."""
        value = getattr(self, name)
        if value is None and optional:
            return
        if not isinstance(value, (str, os.PathLike)) or not os.fspath(value):
            self._fail(name, "a path", TypeError)
        setattr(self, name, os.fspath(value))
