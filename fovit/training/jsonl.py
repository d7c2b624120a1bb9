"""JSONL logs: one JSON object per line, appended and flushed at once, written by rank 0."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fovit.files import UntrustedFileError, open_regular, parse_json
from fovit.training.distributed import is_main_process
from fovit.utils import atomic_write_bytes

__all__ = ["JsonlLogger", "read_jsonl", "jsonable"]


def jsonable(value: Any) -> Any:
    """``json.dumps``'s ``default``: tensors, numpy values and paths as JSON values."""
    if isinstance(value, torch.Tensor):
        return value.item() if value.numel() == 1 else value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot write {type(value).__name__} to a JSON log")


def read_jsonl(path: str | os.PathLike) -> list[dict[str, Any]]:
    """All records of a JSONL log (an unfinished last line, from a killed writer, is ignored).

    Each line goes through the bounded reader (:func:`fovit.files.parse_json`): a line that is
    not a JSON object within its limits is skipped like an unfinished one.

    Raises:
        fovit.files.UntrustedFileError: the log is not a regular file.
    """
    records = []
    with open_regular(path, "a JSONL log") as handle:
        for raw in handle:
            line = raw.strip()
            if not line:
                continue
            try:
                record = parse_json(line, path)
            except UntrustedFileError:
                continue
            if isinstance(record, dict):
                records.append(record)
    return records


class JsonlLogger:
    """Append one JSON object per line, flushed at once; only rank 0 writes.

    Args:
        path: the log file (parent folders are created).
        enabled: write at all; None means "on rank 0 only".
    """

    def __init__(self, path: str | os.PathLike, *, enabled: bool | None = None) -> None:
        self.path = Path(path)
        self.enabled = is_main_process() if enabled is None else enabled
        self._handle = None

    def _open(self):
        if self._handle is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._handle = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 (kept open)
        return self._handle

    def log(self, **record: Any) -> None:
        """Write ``record`` (tensors, numpy scalars and paths are converted)."""
        if not self.enabled:
            return
        handle = self._open()
        handle.write(json.dumps(record, default=jsonable) + "\n")
        handle.flush()

    def truncate_after(self, step: int, key: str = "step") -> None:
        """Drop records with ``record[key] > step`` (what a killed run logged after its last
        checkpoint).

        Rewrites the file atomically; records without ``key`` are kept.
        """
        if not self.enabled or not self.path.exists():
            return
        self.close()
        kept = [r for r in read_jsonl(self.path) if not (key in r and r[key] > step)]
        text = "".join(json.dumps(r, default=jsonable) + "\n" for r in kept)
        atomic_write_bytes(text.encode("utf-8"), self.path)

    def close(self) -> None:
        """Close the file (it reopens on the next log)."""
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def __enter__(self) -> JsonlLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
