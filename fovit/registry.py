"""Named things of one kind (patterns, ViT sizes, profile workloads, ...): one helper for every
registry in the project.

A :class:`Registry` maps names to values. A value is registered as it is, or as a zero-argument
factory that builds it the first time it is asked for (so that registering costs nothing at import
time), optionally with the decorator form::

    from fovit.registry import Registry

    SIZES: Registry[dict[str, int]] = Registry("ViT size")
    SIZES.register("vit_tiny", {"embed_dim": 192, "depth": 12, "num_heads": 3})
    SIZES.register("vit_huge", factory=lambda: {"embed_dim": 1280, "depth": 32, "num_heads": 16})

    EXPERTS: Registry[type] = Registry("expert")

    @EXPERTS.register("CubeTransfer")
    class CubeTransferExpert: ...

    SIZES.get("vit_tiny")   # {"embed_dim": 192, ...}
    SIZES.get("vit_large")  # ValueError: unknown ViT size 'vit_large'; expected one of: ...

Registering a taken name raises ``ValueError`` unless ``overwrite=True``. ``value_type`` makes the
registry reject values (and factory results) of the wrong type with a ``TypeError``; ``prepare``
adjusts or checks each value once, before it is handed out (e.g. to stamp the name onto it).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, Generic, TypeVar, overload

__all__ = ["Registry"]

T = TypeVar("T")
Decorated = TypeVar("Decorated")


class _Missing:
    """The ``value`` argument when none was given (``None`` may be a registered value)."""

    def __repr__(self) -> str:
        return "<missing>"


_MISSING: Any = _Missing()


class Registry(Generic[T]):
    """Names -> values of one kind, each registered as a value or a zero-argument factory.

    Args:
        kind: what the values are, for messages ("pattern", "ViT size", "workload").
        value_type: if given, a value (or a factory's result) that is not an instance of it raises
            ``TypeError``.
        prepare: if given, ``prepare(name, value)`` is called once per value before it is stored
            (for factories: on first :meth:`get`); it returns the value to hand out and may raise.

    Names are non-empty strings; :meth:`names` and iteration keep registration order.
    """

    def __init__(
        self,
        kind: str,
        *,
        value_type: type | tuple[type, ...] | None = None,
        prepare: Callable[[str, T], T] | None = None,
    ) -> None:
        if not isinstance(kind, str) or not kind:
            raise ValueError(f"Registry: kind must be a non-empty string, got {kind!r}")
        self.kind = kind
        self._value_type = value_type
        self._prepare = prepare
        self._values: dict[str, T] = {}
        self._factories: dict[str, Callable[[], T]] = {}
        self._order: dict[str, None] = {}  # registration order of both kinds of entry

    @overload
    def register(self, name: str, value: T, *, overwrite: bool = ...) -> T: ...

    @overload
    def register(
        self, name: str, *, factory: Callable[[], T], overwrite: bool = ...
    ) -> Callable[[], T]: ...

    @overload
    def register(self, name: str, *, overwrite: bool = ...) -> Callable[[Decorated], Decorated]: ...

    def register(
        self,
        name: str,
        value: Any = _MISSING,
        *,
        factory: Callable[[], T] | None = None,
        overwrite: bool = False,
    ) -> Any:
        """Register ``value`` under ``name``, or a ``factory`` that builds it on first use.

        With neither, returns a decorator that registers the decorated object (a class or a
        function) as the value and returns it unchanged.

        Args:
            name: the key, a non-empty string.
            value: the value itself.
            factory: a zero-argument callable returning the value; not called until :meth:`get`.
            overwrite: replace an existing entry instead of raising.

        Returns:
            ``value``, ``factory``, or the decorator.

        Raises:
            TypeError: ``name`` is not a string, ``factory`` is not callable, ``value`` is not a
                ``value_type``, or both ``value`` and ``factory`` are given.
            ValueError: ``name`` is empty or taken and ``overwrite`` is False.
        """
        self._check_name(name)
        if value is not _MISSING and factory is not None:
            raise TypeError(
                f"register({name!r}): pass a value or a factory, not both "
                f"(got {type(value).__name__} and {type(factory).__name__})"
            )
        if value is _MISSING and factory is None:

            def decorator(obj: Decorated) -> Decorated:
                self.register(name, obj, overwrite=overwrite)  # type: ignore[arg-type]
                return obj

            return decorator
        if factory is not None and not callable(factory):
            raise TypeError(
                f"register({name!r}): factory must be a zero-argument callable, "
                f"got {type(factory).__name__}"
            )
        if name in self._order and not overwrite:
            raise ValueError(
                f"{self.kind} {name!r} is already registered; pass overwrite=True to replace it"
            )
        if factory is None:
            prepared = self._finish(name, value)
            self._factories.pop(name, None)
            self._values[name] = prepared
        else:
            self._values.pop(name, None)
            self._factories[name] = factory
        self._order[name] = None
        return value if factory is None else factory

    def get(self, name: str) -> T:
        """The value registered under ``name`` (built by its factory on the first call).

        Raises:
            TypeError: ``name`` is not a string, or a factory returned a wrong type.
            ValueError: no such name (the message lists the known ones).
        """
        if not isinstance(name, str):
            raise TypeError(f"{self.kind} name must be a string, got {type(name).__name__}")
        if name in self._values:
            return self._values[name]
        if name not in self._factories:
            known = ", ".join(self._order) or "(none registered)"
            raise ValueError(f"unknown {self.kind} {name!r}; expected one of: {known}")
        value = self._finish(name, self._factories[name]())
        self._values[name] = value  # built once, then handed out as a value
        del self._factories[name]
        return value

    def unregister(self, name: str) -> None:
        """Remove ``name`` (e.g. a plugin's entry, or one a test registered).

        Raises:
            ValueError: no such name.
        """
        if name not in self._order:
            known = ", ".join(self._order) or "(none registered)"
            raise ValueError(f"unknown {self.kind} {name!r}; expected one of: {known}")
        del self._order[name]
        self._values.pop(name, None)
        self._factories.pop(name, None)

    def names(self) -> list[str]:
        """Registered names in registration order."""
        return list(self._order)

    def __contains__(self, name: object) -> bool:
        return name in self._order

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._order))

    def __len__(self) -> int:
        return len(self._order)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, names={self.names()})"

    def _check_name(self, name: Any) -> None:
        if not isinstance(name, str):
            raise TypeError(f"{self.kind} name must be a string, got {type(name).__name__}")
        if not name:
            raise ValueError(f"{self.kind} name must be a non-empty string")

    def _finish(self, name: str, value: Any) -> T:
        if self._value_type is not None and not isinstance(value, self._value_type):
            expected = (
                " or ".join(t.__name__ for t in self._value_type)
                if isinstance(self._value_type, tuple)
                else self._value_type.__name__
            )
            raise TypeError(
                f"{self.kind} {name!r} must be of type {expected}, got {type(value).__name__}"
            )
        return self._prepare(name, value) if self._prepare is not None else value
