"""LeRobot's JSON, JSON-lines and parquet files: reading them with errors that name the file, and
writing the data rows (one row group per episode, files rotated by size) and the task table.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fovit import files
from fovit_robot.data.lerobot.layout import (
    DATA_PATH,
    LeRobotFormatError,
    chunk_file,
    require,
)


def read_json(path: Path) -> Any:
    """A JSON file of the dataset, through fovit's bounded reader (:func:`fovit.files.read_json`).

    Raises:
        LeRobotFormatError: missing, not a regular file, or not JSON within the reader's limits.
    """
    try:
        return files.read_json(path, "a LeRobot JSON file")
    except FileNotFoundError:
        raise LeRobotFormatError(path, "file is missing") from None
    except files.UntrustedFileError as error:
        raise LeRobotFormatError(path, _reason(error, path)) from None


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """A JSON-lines file of the dataset, each line through the bounded reader; every row must be
    an object."""
    try:
        with files.open_regular(path, "a LeRobot JSON-lines file") as stream:
            data = stream.read(files.MAX_JSON_BYTES + 1)
    except FileNotFoundError:
        raise LeRobotFormatError(path, "file is missing") from None
    except files.UntrustedFileError as error:
        raise LeRobotFormatError(path, _reason(error, path)) from None
    if len(data) > files.MAX_JSON_BYTES:
        raise LeRobotFormatError(path, f"holds more than {files.MAX_JSON_BYTES} bytes")
    rows = []
    for number, line in enumerate(data.splitlines(), 1):
        if line.strip():
            try:
                row = files.parse_json(line, f"{path} line {number}")
            except files.UntrustedFileError as error:
                raise LeRobotFormatError(path, _reason(error, path)) from None
            if not isinstance(row, dict):
                raise LeRobotFormatError(path, f"line {number} is not a JSON object")
            rows.append(row)
    return rows


def _reason(error: files.UntrustedFileError, path: Path) -> str:
    """The message of a fovit.files error without the file's name (the LeRobot error names it)."""
    return error.reason


def read_parquet(path: Path, columns: Sequence[str] | None = None) -> Any:
    pq = require("pyarrow.parquet")
    try:
        files.regular_file(path, "a LeRobot parquet file")
    except FileNotFoundError:
        raise LeRobotFormatError(path, "file is missing") from None
    except files.UntrustedFileError as error:
        raise LeRobotFormatError(path, _reason(error, path)) from None
    try:
        return pq.read_table(path, columns=list(columns) if columns is not None else None)
    except Exception as error:  # pyarrow raises several types for unreadable or short files
        raise LeRobotFormatError(
            path, f"unreadable parquet ({type(error).__name__}: {error})"
        ) from error


def column_array(table: Any, name: str, path: Path) -> np.ndarray:
    """A parquet column as an (N,) or (N, D) numpy array (list columns are stacked)."""
    pa = require("pyarrow")
    column = table.column(name).combine_chunks()
    if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type):
        lengths = column.value_lengths().to_numpy(zero_copy_only=False)
        if len(lengths) and (lengths.min() != lengths.max() or column.null_count):
            raise LeRobotFormatError(path, f"column {name!r} has rows of different lengths")
        values = column.flatten().to_numpy(zero_copy_only=False)
        return values.reshape(len(column), -1 if len(column) else 0)
    if column.null_count:
        raise LeRobotFormatError(path, f"column {name!r} has missing values")
    return column.to_numpy(zero_copy_only=False)


def tasks_table(tasks: list[str]) -> Any:
    """``meta/tasks.parquet``: task strings as the pandas index "task", plus ``task_index``."""
    pa = require("pyarrow")
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": tasks})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.0.0",
    }  # fmt: skip
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


class RotatingParquet:
    """Data rows into ``data/chunk-XXX/file-XXX.parquet``, one row group per episode, starting a
    new file when the next episode would take the current one past ``limit_mb``."""

    def __init__(self, root: Path, schema: Any, limit_mb: float, chunks_size: int) -> None:
        self.root, self.schema, self.limit = root, schema, limit_mb * 1024 * 1024
        self.chunks_size = chunks_size
        self.position = -1
        self.writer: Any = None
        self.path: Path | None = None
        self.rows = 0

    def write(self, table: Any) -> dict[str, int]:
        pq = require("pyarrow.parquet")
        if self.writer is not None:
            size = self.path.stat().st_size
            if size + size / self.rows * table.num_rows >= self.limit:
                self.close()
        if self.writer is None:
            self.position += 1
            where = chunk_file(self.position, self.chunks_size)
            self.path = self.root / DATA_PATH.format(**where)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self.path, self.schema, compression="snappy")
            self.rows = 0
        self.writer.write_table(table)
        self.rows += table.num_rows
        return chunk_file(self.position, self.chunks_size)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
