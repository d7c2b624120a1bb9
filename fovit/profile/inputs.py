"""Checks of what :func:`fovit.profile.profile` is asked for: device, dtype, counts and patterns.

Each raises ``ValueError`` (``TypeError`` for a pattern of the wrong type) naming the bad value.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import torch

from fovit.files import UntrustedFileError, read_json

__all__ = [
    "DTYPES",
    "check_patterns",
    "parse_device",
    "parse_dtype",
    "positive_int",
    "resolve_item",
]

DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def parse_device(device: str | torch.device | None) -> torch.device:
    """ "cpu", "cuda", "cuda:N" (or None: CUDA if available) -> a device that exists here."""
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError) as error:
        raise ValueError(
            f"unknown device {device!r}; expected 'cpu', 'cuda' or 'cuda:N'"
        ) from error
    if parsed.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(
                f"device {device!r} requested but CUDA is not available on this machine"
            )
        if parsed.index is not None and parsed.index >= torch.cuda.device_count():
            raise ValueError(
                f"device {device!r} requested but only {torch.cuda.device_count()} CUDA "
                "device(s) exist"
            )
    elif parsed.type not in ("cpu", "mps"):
        raise ValueError(f"unsupported device {device!r}; expected 'cpu', 'cuda' or 'cuda:N'")
    return parsed


def parse_dtype(dtype: str | torch.dtype) -> torch.dtype:
    """A name in :data:`DTYPES` or one of those torch dtypes -> the torch dtype."""
    if isinstance(dtype, torch.dtype) and dtype in DTYPES.values():
        return dtype
    if isinstance(dtype, str) and dtype in DTYPES:
        return DTYPES[dtype]
    raise ValueError(f"unsupported dtype {dtype!r}; expected one of {list(DTYPES)}")


def positive_int(value: Any, what: str, minimum: int = 1) -> int:
    """``value`` if it is an int >= ``minimum`` (not a bool); ``what`` names it in the error."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{what} must be an integer >= {minimum}, got {value!r}")
    return value


def resolve_item(item: Any) -> tuple[str, Any]:
    """A pattern name, a Pattern, or a ``Pattern.to_dict()`` JSON path -> (label, item)."""
    import fovit

    if isinstance(item, fovit.Pattern):
        return item.name or f"custom{item.num_tokens}", item
    if not isinstance(item, str):
        raise TypeError(
            f"pattern must be a name, a Pattern or a JSON path, got {type(item).__name__}"
        )
    if item.endswith(".json") or os.path.sep in item:
        if not os.path.isfile(item):
            raise ValueError(f"pattern file {item!r} does not exist")
        try:
            pattern = fovit.Pattern.from_dict(read_json(item, "a Pattern.to_dict() JSON file"))
        except (UntrustedFileError, KeyError, TypeError) as error:
            raise ValueError(
                f"pattern file {item!r} is not a Pattern.to_dict() JSON: {error}"
            ) from error
        stem = os.path.splitext(os.path.basename(item))[0]
        return pattern.name or stem, pattern
    return item, item


def check_patterns(items: Sequence[tuple[str, Any]]) -> None:
    """Every pattern given by name (from :func:`resolve_item`) is registered."""
    import fovit

    known = fovit.list_patterns()
    for _, item in items:
        if isinstance(item, str) and item not in known:
            raise ValueError(
                f"unknown pattern {item!r}; expected one of {known} "
                "or a Pattern.to_dict() JSON file"
            )
