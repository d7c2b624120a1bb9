"""One file format for everything fovit saves: safetensors tensors plus JSON metadata, checksummed.

A fovit checkpoint is a plain `safetensors <https://huggingface.co/docs/safetensors>`_ file: the
tensors under their own names, and in the header's ``__metadata__`` (string -> string):

- ``format``: ``"fovit"``; ``version``: ``"1"`` (this module reads versions <= :data:`VERSION`);
- ``kind``: what the file holds (``"vit"``, ``"gaze_unet"``, ``"gaze_policy"``, ``"training"``);
- ``meta``: JSON of everything that is not a tensor (configs, pattern, training state such as
  optimizer hyper-parameters, RNG states, loader position, step). Nested state is stored with
  :func:`flatten`: each tensor becomes ``{"__tensor__": name}`` in the JSON tree, tuples become
  ``{"__tuple__": [...]}`` and dicts with non-string keys ``{"__items__": [[key, value], ...]}``, so
  :func:`unflatten` rebuilds it exactly (floats are written with ``repr`` precision);
- ``sha256``: a digest of format, version, kind, meta and every tensor's name, dtype, shape and
  bytes. Loading recomputes it: one changed byte anywhere is a :class:`CorruptCheckpointError`.

Loading never executes code: the header is parsed as JSON here (by the bounded reader of
:mod:`fovit.files`, so a hostile header is an error, not a ``RecursionError``) and the tensors are
read by safetensors, which holds no code. Only regular files are opened (a FIFO named like a
checkpoint is refused, not waited on). Files of the old pickle-based ``.pt`` format are read only
with ``torch.load(weights_only=True)`` (and only on torch >= 2.6, whose restricted unpickler is not
known to be bypassable); anything that would need ``weights_only=False`` is refused with
:class:`UnsafeCheckpointError`. Files are written to a temporary name and renamed
(:mod:`fovit.utils`), so a crash never leaves a partial file.

Every kind of saved object is one :class:`FileKind` (its kind tag, what its errors call it, how
to re-create it, its old ``.pt`` reader), which saves and loads it and builds the model a file
describes only after checking, on the meta device, that the file's config agrees with its tensors
and asks for no more memory than they hold (:func:`build_checked`).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import Tensor

from fovit.files import UntrustedFileError, open_regular, parse_json
from fovit.utils import atomic_write_bytes

__all__ = [
    "FORMAT",
    "VERSION",
    "SUFFIX",
    "LEGACY_SUFFIX",
    "CheckpointError",
    "CorruptCheckpointError",
    "UnsafeCheckpointError",
    "Checkpoint",
    "tagged_legacy",
    "save",
    "load",
    "flatten",
    "unflatten",
    "read_state_dict",
    "file_kind",
    "FileKind",
    "build_checked",
    "check_config",
    "state_differences",
]

FORMAT = "fovit"
VERSION = 1
SUFFIX = ".safetensors"
LEGACY_SUFFIX = ".pt"

_TENSOR, _TUPLE, _ITEMS = "__tensor__", "__tuple__", "__items__"
_MARKERS = frozenset({_TENSOR, _TUPLE, _ITEMS})
_MAX_HEADER_BYTES = 100 * 2**20  # safetensors' own limit
_ZIP_MAGIC = b"PK\x03\x04"  # torch.save's default container
_PICKLE_PROTOCOLS = (b"\x80\x02", b"\x80\x03", b"\x80\x04", b"\x80\x05")  # pickle >= 2
_SAFE_LEGACY_TORCH = (2, 6)  # CVE-2025-32434: weights_only=True was bypassable before 2.6
_DEFAULT_RECREATE = (
    "Re-create it with this version of fovit, which writes .safetensors files that hold no code."
)


class CheckpointError(ValueError):
    """A file cannot be read as the fovit checkpoint that was expected (the message names it)."""


class CorruptCheckpointError(CheckpointError):
    """A fovit checkpoint whose bytes changed after it was written: truncated, or checksum wrong."""


class UnsafeCheckpointError(CheckpointError):
    """An old pickle-based file that could only be loaded by running code from it."""


@dataclass(frozen=True)
class Checkpoint:
    """A file as read by :func:`load`.

    Attributes:
        path: the file.
        kind: what it holds (``"vit"``, ``"training"``, ...).
        meta: its JSON metadata.
        tensors: name -> tensor.
        version: format version; 0 for an old ``.pt`` file (no checksum).
    """

    path: Path
    kind: str
    meta: dict[str, Any]
    tensors: dict[str, Tensor]
    version: int


# --------------------------------------------------------------------------------------------------
# Nested state <-> JSON tree + named tensors
# --------------------------------------------------------------------------------------------------


def _scalar(value: Any, where: str) -> Any:
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value)
    try:  # numpy scalars, without importing numpy here
        import numpy as np

        if isinstance(value, np.generic):
            return value.item()
    except ImportError:  # pragma: no cover
        pass
    raise TypeError(
        f"cannot store {type(value).__name__} at {where or 'the top level'!r} in a fovit "
        "checkpoint: only tensors, numbers, strings, None, lists, tuples and dicts"
    )


def flatten(obj: Any, prefix: str = "") -> tuple[Any, dict[str, Tensor]]:
    """Split nested state into a JSON-able tree and named tensors (see the module docstring).

    Args:
        obj: tensors, python numbers/strings/None, and lists, tuples and dicts of them (dict keys:
            strings, numbers, None or tuples of those).
        prefix: prepended to every tensor name.

    Returns:
        ``(tree, tensors)``: tensor names are the ``/``-joined paths, e.g.
        ``"state/optimizer/state/0/exp_avg"``.

    Raises:
        TypeError: for any other value, naming where it is.
    """
    tensors: dict[str, Tensor] = {}

    def walk(value: Any, path: str) -> Any:
        if isinstance(value, Tensor):
            name = path or "tensor"
            while name in tensors:
                name += "'"
            tensors[name] = value
            return {_TENSOR: name}
        if isinstance(value, tuple):
            return {_TUPLE: [walk(v, f"{path}/{i}") for i, v in enumerate(value)]}
        if isinstance(value, list):
            return [walk(v, f"{path}/{i}") for i, v in enumerate(value)]
        if isinstance(value, Mapping):
            if all(isinstance(k, str) for k in value) and not _MARKERS & set(value):
                return {k: walk(v, f"{path}/{k}") for k, v in value.items()}
            return {_ITEMS: [[walk_key(k, path), walk(v, f"{path}/{k}")] for k, v in value.items()]}
        return _scalar(value, path)

    def walk_key(key: Any, path: str) -> Any:
        if isinstance(key, tuple):
            return {_TUPLE: [walk_key(k, path) for k in key]}
        return _scalar(key, f"{path} (a dict key)")

    return walk(obj, prefix), tensors


def unflatten(tree: Any, tensors: Mapping[str, Tensor]) -> Any:
    """Rebuild what :func:`flatten` split (exactly: tuples, non-string keys and floats included).

    Raises:
        KeyError: a tensor named in the tree is missing.
        ValueError: a marker (``__tensor__``, ``__tuple__``, ``__items__``) that :func:`flatten`
            cannot have written (a tree from another writer).
    """

    def build(node: Any) -> Any:
        if isinstance(node, list):
            return [build(v) for v in node]
        if isinstance(node, dict):
            if len(node) == 1 and _TENSOR in node:
                if not isinstance(node[_TENSOR], str):
                    raise ValueError(f"a tensor is named by {node[_TENSOR]!r}, not a string")
                return tensors[node[_TENSOR]]
            if len(node) == 1 and _TUPLE in node:
                if not isinstance(node[_TUPLE], list):
                    raise ValueError(f"a tuple is stored as {node[_TUPLE]!r}, not a list")
                return tuple(build(v) for v in node[_TUPLE])
            if len(node) == 1 and _ITEMS in node:
                items = node[_ITEMS]
                if not isinstance(items, list) or not all(
                    isinstance(pair, list) and len(pair) == 2 for pair in items
                ):
                    raise ValueError(f"dict items are stored as {items!r}, not [key, value] pairs")
                built = [(build(k), build(v)) for k, v in items]
                try:
                    return {_hashable(k): v for k, v in built}
                except TypeError as error:
                    raise ValueError(f"a dict key cannot be rebuilt ({error})") from None
            return {k: build(v) for k, v in node.items()}
        return node

    return build(tree)


def _hashable(key: Any) -> Any:
    return tuple(_hashable(k) for k in key) if isinstance(key, (list, tuple)) else key


# --------------------------------------------------------------------------------------------------
# Checksum
# --------------------------------------------------------------------------------------------------


def _tensor_bytes(tensor: Tensor) -> Any:
    """A buffer of the tensor's bytes in memory order (no copy for a contiguous CPU tensor)."""
    flat = tensor.detach().cpu().contiguous().reshape(-1)
    return flat.view(torch.uint8).numpy()


def _digest(header: str, tensors: Mapping[str, Tensor]) -> str:
    """SHA-256 over the metadata text and every tensor's name, dtype, shape and bytes."""
    digest = hashlib.sha256()
    digest.update(header.encode("utf-8"))
    for name in sorted(tensors):
        tensor = tensors[name]
        digest.update(f"\0{name}\0{tensor.dtype}\0{list(tensor.shape)}\0".encode())
        digest.update(_tensor_bytes(tensor))
    return digest.hexdigest()


def _header_text(kind: str, version: int, meta_json: str) -> str:
    return f"{FORMAT}\0{version}\0{kind}\0{meta_json}"


# --------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------


def _storable(tensors: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """CPU, contiguous tensors that share no memory (what safetensors accepts)."""
    out: dict[str, Tensor] = {}
    seen: set[int] = set()
    for name, tensor in tensors.items():
        if not isinstance(name, str):
            raise TypeError(f"tensor names must be strings, got {name!r}")
        if not isinstance(tensor, Tensor):
            raise TypeError(f"{name!r} is a {type(tensor).__name__}, not a tensor")
        value = tensor.detach().to("cpu").contiguous()
        pointer = value.untyped_storage().data_ptr()
        if value.numel() and pointer in seen:
            value = value.clone()  # tied or viewed weights: stored as separate copies
        elif value.numel():
            seen.add(pointer)
        out[name] = value
    return out


def save(
    path: str | os.PathLike,
    kind: str,
    tensors: Mapping[str, Tensor],
    meta: Mapping[str, Any] | None = None,
) -> Path:
    """Write a fovit checkpoint atomically.

    Args:
        path: the file (``.safetensors`` is the usual suffix; parent folders are created).
        kind: what the file holds, checked by :func:`load`.
        tensors: name -> tensor (any device; moved to the CPU).
        meta: JSON-able metadata (floats keep full precision; NaN and infinities are allowed).

    Returns:
        The written path.
    """
    from safetensors.torch import save as safetensors_save

    if not isinstance(kind, str) or not kind:
        raise ValueError(f"kind must be a non-empty string, got {kind!r}")
    stored = _storable(tensors)
    meta_json = json.dumps(dict(meta or {}))  # insertion order: state dicts keep their order
    header = _header_text(kind, VERSION, meta_json)
    metadata = {
        "format": FORMAT,
        "version": str(VERSION),
        "kind": kind,
        "meta": meta_json,
        "sha256": _digest(header, stored),
    }
    return atomic_write_bytes(safetensors_save(stored, metadata=metadata), path)


# --------------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------------


def _not_a_checkpoint(path: Path, expected: str, reason: str) -> CheckpointError:
    return CheckpointError(
        f"{str(path)!r} is not a fovit checkpoint (expected {expected}: a safetensors file "
        f"written by fovit); {reason}"
    )


def _describe_start(data: bytes) -> str:
    for cut in range(4):  # the sample may end inside a multi-byte character
        try:
            text = data[: len(data) - cut].decode("utf-8")
        except UnicodeDecodeError:
            continue
        if text and all(c.isprintable() or c.isspace() for c in text):
            return f"it is a text file starting {text[:40]!r}"
        break
    return f"it starts with the bytes {data[:16]!r}"


def _read_header(path: Path, expected: str) -> tuple[dict[str, Any], int]:
    """The safetensors header of ``path`` and the length of its data section, checked."""
    with _open(path, expected) as handle:
        size = os.fstat(handle.fileno()).st_size
        start = handle.read(64)
        if size == 0:
            raise CheckpointError(f"{str(path)!r} is empty (0 bytes): expected {expected}")
        if size < 8:
            raise _not_a_checkpoint(path, expected, f"it holds only {size} bytes")
        header_len = int.from_bytes(start[:8], "little")
        looks_like_header = start[8:10] == b'{"'  # safetensors headers open a JSON object
        if header_len > min(_MAX_HEADER_BYTES, size - 8):
            if looks_like_header and header_len <= _MAX_HEADER_BYTES:
                raise CorruptCheckpointError(
                    f"{str(path)!r} is truncated: its header alone needs {header_len + 8} bytes, "
                    f"the file holds {size} (an interrupted copy or download?)"
                )
            raise _not_a_checkpoint(path, expected, _describe_start(start))
        handle.seek(8)
        raw = handle.read(header_len)
    try:
        header = parse_json(raw, path, max_bytes=_MAX_HEADER_BYTES, allow_nan=False)
    except UntrustedFileError as error:
        if looks_like_header:
            raise CorruptCheckpointError(
                f"{str(path)!r} is damaged: its safetensors header {error.reason}"
            ) from None
        raise _not_a_checkpoint(path, expected, _describe_start(start)) from None
    if not isinstance(header, dict):
        raise _not_a_checkpoint(path, expected, "its header is not a JSON object")
    if raw.rstrip(b" ").rstrip() != raw.rstrip(b" "):
        # safetensors pads its header with spaces only: other whitespace there is a changed byte
        # that JSON alone would not notice
        raise CorruptCheckpointError(f"{str(path)!r} is damaged: its header's padding changed")
    data_len = 0
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        offsets = entry.get("data_offsets") if isinstance(entry, dict) else None
        if (
            not isinstance(offsets, list)
            or len(offsets) != 2
            or not all(isinstance(o, int) for o in offsets)
        ):
            raise CorruptCheckpointError(
                f"{str(path)!r} is damaged: tensor {name!r} has no valid data offsets in its header"
            )
        data_len = max(data_len, offsets[1])
    expected_size = 8 + header_len + data_len
    if size < expected_size:
        raise CorruptCheckpointError(
            f"{str(path)!r} is truncated: it holds {size} bytes, its header describes "
            f"{expected_size} (an interrupted copy or download?)"
        )
    if size > expected_size:
        raise CorruptCheckpointError(
            f"{str(path)!r} is damaged: {size - expected_size} bytes follow the data its header "
            "describes"
        )
    return header, data_len


def _legacy_torch_ok() -> bool:
    version = tuple(int(part) for part in re.findall(r"\d+", torch.__version__)[:2])
    return version >= _SAFE_LEGACY_TORCH


def _read_legacy(path: Path, expected: str, recreate: str) -> Any:
    """``torch.load(weights_only=True)`` of an old ``.pt`` file, with errors that say what to do."""
    import pickle

    if not _legacy_torch_ok():
        raise UnsafeCheckpointError(
            f"{str(path)!r} is an old pickle-based .pt checkpoint; torch {torch.__version__} "
            "cannot load such files safely (its weights_only loader could be made to run code "
            "before torch 2.6, CVE-2025-32434). Upgrade torch to >= 2.6 to read it, or "
            f"{recreate[0].lower()}{recreate[1:]}"
        )
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        text = str(error)
        if "Weights only load failed" not in text:
            raise CorruptCheckpointError(
                f"{str(path)!r} looks like an old .pt checkpoint but cannot be read "
                f"({_first_line(text)}); it may be truncated or damaged (expected {expected})"
            ) from None
        found = re.search(r"GLOBAL (\S+)", text)
        asks = f" (it asks for {found.group(1)})" if found else ""
        raise UnsafeCheckpointError(
            f"{str(path)!r} is an old pickle-based .pt checkpoint that cannot be loaded safely: "
            f"unpickling it would run code{asks}, and fovit never runs code from a file. Only "
            f"tensors and plain data can be read from an old file. {recreate}"
        ) from None
    except Exception as error:  # zip and stream errors come in many types
        raise CorruptCheckpointError(
            f"{str(path)!r} looks like an old .pt checkpoint but cannot be read "
            f"({type(error).__name__}: {_first_line(str(error))}); it may be truncated or damaged "
            f"(expected {expected})"
        ) from None


def _is_legacy(start: bytes) -> bool:
    """True for the first bytes of a torch.save file (zip or bare pickle), not of safetensors.

    A safetensors file starts with its header length (any bytes) and then ``{"``.
    """
    if start[8:10] == b'{"':
        return False
    return start.startswith(_ZIP_MAGIC) or start[:2] in _PICKLE_PROTOCOLS


def _first_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[0][:200] if lines else "no details"


def load(
    path: str | os.PathLike,
    kind: str | Iterable[str],
    *,
    expected: str,
    legacy: Callable[[Any], tuple[str, dict[str, Any], dict[str, Tensor]]] | None = None,
    recreate: str = _DEFAULT_RECREATE,
    map_location: str | torch.device = "cpu",
) -> Checkpoint:
    """Read and verify a fovit checkpoint; never runs code from the file.

    Args:
        path: the file.
        kind: the kind(s) accepted.
        expected: what the caller wants, for messages (e.g. ``"a ViT written by vit.save()"``).
        legacy: converts an old ``.pt`` file's content (read with ``weights_only=True``) to
            ``(kind, meta, tensors)``, raising ``ValueError`` for foreign content; None refuses
            old files.
        recreate: the sentence telling the user how to get the file in the current format.
        map_location: device of the returned tensors.

    Returns:
        The :class:`Checkpoint`.

    Raises:
        FileNotFoundError: no such file.
        CorruptCheckpointError: truncated, or the checksum does not match.
        UnsafeCheckpointError: an old pickle that would need code execution.
        CheckpointError: any other reason it is not the expected checkpoint (the message says
            which file, what it is and what was expected).
    """
    path = Path(path)
    kinds = {kind} if isinstance(kind, str) else set(kind)
    start = _first_bytes(path, f" (expected {expected})", expected)
    if _is_legacy(start):
        return _load_legacy(path, kinds, expected, legacy, recreate, map_location)

    header, _ = _read_header(path, expected)
    metadata = header.get("__metadata__")
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        raise CheckpointError(
            f"{str(path)!r} is a safetensors file but not a fovit checkpoint (no fovit metadata); "
            f"expected {expected}"
        )
    version_text = metadata.get("version", "")
    if not isinstance(version_text, str) or not version_text.isdigit() or len(version_text) > 9:
        raise CorruptCheckpointError(
            f"{str(path)!r} is damaged: its format version {version_text!r} is not a number"
        )
    version = int(version_text)
    if version > VERSION:
        raise CheckpointError(
            f"{str(path)!r} was written by a newer fovit (checkpoint format version {version}; "
            f"this fovit reads versions up to {VERSION}): upgrade fovit to read it"
        )
    for key in ("kind", "meta", "sha256"):
        if not isinstance(metadata.get(key), str):
            raise CorruptCheckpointError(
                f"{str(path)!r} is damaged: its fovit metadata has no {key!r} entry"
            )
    file_kind = metadata["kind"]
    if file_kind not in kinds:
        raise CheckpointError(
            f"{str(path)!r} is a fovit {file_kind!r} checkpoint, expected {expected}"
        )

    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), framework="pt", device="cpu") as reader:
            tensors = {name: reader.get_tensor(name) for name in reader.keys()}  # noqa: SIM118
    except (SafetensorError, RuntimeError, ValueError) as error:
        raise CorruptCheckpointError(
            f"{str(path)!r} is damaged: safetensors cannot read it ({_first_line(str(error))})"
        ) from None
    actual = _digest(_header_text(file_kind, version, metadata["meta"]), tensors)
    if actual != metadata["sha256"]:
        raise CorruptCheckpointError(
            f"{str(path)!r} is damaged: the SHA-256 of its contents ({actual[:16]}...) differs "
            f"from the one recorded when it was written ({metadata['sha256'][:16]}...)"
        )
    try:  # bounded: a checksum is no signature, anyone can re-save a file with hostile metadata
        meta = parse_json(metadata["meta"], path, max_bytes=_MAX_HEADER_BYTES)
    except UntrustedFileError as error:
        damaged = f"{str(path)!r} is damaged: its metadata {error.reason}"
        raise CorruptCheckpointError(damaged) from None
    if not isinstance(meta, dict):
        raise CorruptCheckpointError(f"{str(path)!r} is damaged: its metadata is not an object")
    return Checkpoint(path, file_kind, meta, _to_device(tensors, map_location), version)


def _to_device(tensors: dict[str, Tensor], device: str | torch.device) -> dict[str, Tensor]:
    if torch.device(device).type == "cpu":
        return tensors
    return {name: value.to(device) for name, value in tensors.items()}


def _load_legacy(
    path: Path,
    kinds: set[str],
    expected: str,
    legacy: Callable[[Any], tuple[str, dict[str, Any], dict[str, Tensor]]] | None,
    recreate: str,
    map_location: str | torch.device,
) -> Checkpoint:
    content = _read_legacy(path, expected, recreate)  # refuses anything that needs code
    if legacy is None:
        raise CheckpointError(
            f"{str(path)!r} is an old .pt file; only the current format is read here "
            f"(expected {expected}). {recreate}"
        )
    try:
        file_kind, meta, tensors = legacy(content)
    except (KeyError, TypeError, ValueError) as error:
        detail = f": {error}" if isinstance(error, ValueError) else ""
        raise CheckpointError(
            f"{str(path)!r} is a .pt file but not an old fovit checkpoint (expected {expected})"
            f"{detail}"
        ) from None
    if file_kind not in kinds:
        raise CheckpointError(
            f"{str(path)!r} is an old fovit {file_kind!r} checkpoint, expected {expected}"
        )
    warnings.warn(
        f"read {str(path)!r} in the old .pt format (no checksum); save it again to get the "
        f"current format ({SUFFIX})",
        stacklevel=3,
    )
    return Checkpoint(path, file_kind, meta, _to_device(dict(tensors), map_location), 0)


def read_state_dict(path: str | os.PathLike, expected: str = "a state dict") -> dict[str, Tensor]:
    """The tensors of any safetensors file (fovit's or not), or of a ``weights_only`` ``.pt`` file.

    For third-party weights such as a torchvision ResNet18 state dict or a timm ViT. A fovit
    checkpoint is verified as :func:`load` does. A ``.pt`` / ``.pth`` file may hold the state dict
    itself, ``{"state_dict": ...}`` or ``{"model": ...}`` (DeiT and MAE releases).

    Raises:
        FileNotFoundError, CheckpointError: as :func:`load`.
    """
    path = Path(path)
    if _is_legacy(_first_bytes(path, f" (expected {expected})", expected)):
        content = _read_legacy(path, expected, _DEFAULT_RECREATE)
        for key in ("state_dict", "model"):
            if isinstance(content, dict) and isinstance(content.get(key), dict):
                content = content[key]
                break
        if not isinstance(content, dict) or not all(
            isinstance(k, str) and isinstance(v, Tensor) for k, v in content.items()
        ):
            raise CheckpointError(
                f"{str(path)!r} does not hold a state dict (name -> tensor); expected {expected}"
            )
        return dict(content)
    header, _ = _read_header(path, expected)
    metadata = header.get("__metadata__")
    if isinstance(metadata, dict) and metadata.get("format") == FORMAT:
        kind = metadata.get("kind", "")
        return load(path, kind, expected=expected).tensors
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        return load_file(str(path), device="cpu")
    except (SafetensorError, RuntimeError, ValueError) as error:
        raise CorruptCheckpointError(
            f"{str(path)!r} is damaged: safetensors cannot read it ({_first_line(str(error))})"
        ) from None


def _open(path: Path, expected: str) -> Any:
    """``path`` opened for reading if it is a regular file; else a CheckpointError naming it."""
    try:
        return open_regular(path, expected)
    except UntrustedFileError as error:
        raise CheckpointError(str(error)) from None


def _first_bytes(path: Path, suffix: str = "", expected: str = "a fovit checkpoint") -> bytes:
    """The first 10 bytes of a file (enough to tell a pickle/zip ``.pt`` from safetensors).

    Raises:
        FileNotFoundError: no such file (``suffix`` is appended to the message).
        CheckpointError: a folder, FIFO, device or socket (never opened in a way that blocks).
    """
    if not path.exists():
        raise FileNotFoundError(f"{str(path)!r} does not exist{suffix}")
    with _open(path, expected) as handle:
        return handle.read(10)


def file_kind(path: str | os.PathLike) -> str | None:
    """The kind a fovit checkpoint's header records (``"vit"``, ``"training"``, ...), or None.

    Reads the header only and verifies nothing (:func:`load` does): a quick way to tell a fovit
    file from a third-party one. None for every file that is not a fovit safetensors checkpoint
    (another safetensors file, an old ``.pt`` file, anything unreadable).

    Raises:
        FileNotFoundError: no such file.
    """
    path = Path(path)
    try:
        if _is_legacy(_first_bytes(path)):
            return None
        header, _ = _read_header(path, "a fovit checkpoint")
    except CheckpointError:
        return None
    metadata = header.get("__metadata__")
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        return None
    kind = metadata.get("kind")
    return kind if isinstance(kind, str) else None


# --------------------------------------------------------------------------------------------------
# Building the model a file describes: config and tensors checked against each other first
# --------------------------------------------------------------------------------------------------

ModelT = TypeVar("ModelT", bound=torch.nn.Module)

#: Slack of the memory a model built from a file may ask for beyond the file's own tensors (its
#: non-persistent buffers, e.g. a Foveator's index tables, and temporaries of its constructor).
BUILD_SLACK_ELEMENTS = 1 << 22
BUILD_SLACK_TENSORS = 1024


class _OverBudget(Exception):
    def __init__(self, elements: int, tensors: int) -> None:
        self.elements, self.tensors = elements, tensors


def _constructors() -> frozenset[Any]:
    try:
        from torch.utils._device import _device_constructors

        return frozenset(_device_constructors())
    except ImportError:  # pragma: no cover - a torch without that helper
        names = ("empty", "zeros", "ones", "full", "rand", "randn", "randint", "arange", "tensor")
        return frozenset(getattr(torch, name) for name in names)


class _MetaBudget(torch.overrides.TorchFunctionMode):
    """Builds on the meta device (nothing is allocated) and counts what the constructors ask for;
    past the budget the build stops at once (a config of 4096 blocks never builds them all)."""

    def __init__(self, elements: int, tensors: int) -> None:
        super().__init__()
        self.constructors = _constructors()
        self.limits = (elements, tensors)
        self.elements = self.tensors = 0

    def __torch_function__(self, func: Any, types: Any, args: Any = (), kwargs: Any = None) -> Any:
        kwargs = dict(kwargs or {})
        constructor = func in self.constructors
        if constructor and kwargs.get("device") is None:
            kwargs["device"] = "meta"
        result = func(*args, **kwargs)
        if constructor and isinstance(result, Tensor):
            self.elements += result.numel()
            self.tensors += 1
            if self.elements > self.limits[0] or self.tensors > self.limits[1]:
                raise _OverBudget(self.elements, self.tensors)
        return result


def state_differences(
    expected: Mapping[str, Any], found: Mapping[str, Any], limit: int = 3
) -> list[str]:
    """How the tensors ``found`` (a file's) differ from the state dict ``expected`` (a model's).

    Args:
        expected: name -> tensor (or anything with ``shape``) of the model.
        found: name -> tensor of the file.
        limit: names shown per kind of difference.

    Returns:
        Phrases such as ``"2 tensors of another shape (blocks.0.mlp.fc1.weight (64, 16) saved vs
        (32, 16) here; ...)"``, ``"1 tensors missing (...)"``, ``"3 unknown tensors (...)"``;
        empty when names and shapes agree.
    """
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(found) - set(expected))
    reshaped = [
        f"{key} {tuple(found[key].shape)} saved vs {tuple(value.shape)} here"
        for key, value in expected.items()
        if key in found
        and isinstance(found[key], Tensor)
        and tuple(found[key].shape) != tuple(value.shape)
    ]
    reshaped += [f"{key} is not a tensor" for key in expected if key in found and not isinstance(
        found[key], Tensor)]  # fmt: skip
    details = []
    if reshaped:
        details.append(f"{len(reshaped)} tensors of another shape ({'; '.join(reshaped[:limit])})")
    if missing:
        details.append(f"{len(missing)} tensors missing ({', '.join(missing[:limit])})")
    if unexpected:
        details.append(f"{len(unexpected)} unknown tensors ({', '.join(unexpected[:limit])})")
    return details


def check_config(
    factory: Callable[[], torch.nn.Module],
    tensors: Mapping[str, Tensor],
    source: str,
    what: str,
) -> None:
    """Check that the model a file's config describes fits the file's tensors; nothing is
    allocated.

    ``factory`` (which builds the model from the file's config) runs on the meta device under a
    budget: the model may ask for at most twice the elements the file's tensors hold (plus
    :data:`BUILD_SLACK_ELEMENTS` for buffers that are not saved) and a bounded number of tensors,
    so a config edited to ``embed_dim=16384, depth=4096`` is refused before any memory is taken
    (and before thousands of blocks are even constructed). Then the skeleton's state dict must
    have the file's tensor names and shapes.

    Args:
        factory: builds the model (it may raise TypeError/ValueError/KeyError for a bad config).
        tensors: the file's tensors (name -> tensor).
        source: the file, for messages (e.g. its quoted path).
        what: what the model is, for messages (e.g. ``"ViT"``).

    Raises:
        CheckpointError: an invalid config, a model larger than the file accounts for, or tensors
            whose names or shapes disagree with the config (the message names the file).
    """
    held = sum(t.numel() for t in tensors.values() if isinstance(t, Tensor))
    budget = _MetaBudget(2 * held + BUILD_SLACK_ELEMENTS, 4 * len(tensors) + BUILD_SLACK_TENSORS)
    try:
        with budget:
            skeleton = factory()
    except _OverBudget as over:
        raise CheckpointError(
            f"{source} describes a {what} larger than its tensors: building it would take more "
            f"than {over.elements:,} values in {over.tensors:,} tensors, the file holds {held:,} "
            f"values in {len(tensors):,} tensors (its config was changed, or it is not a {what})"
        ) from None
    except (TypeError, ValueError, KeyError) as error:
        raise CheckpointError(f"{source} holds an invalid {what} config: {error}") from None
    differences = state_differences(skeleton.state_dict(), tensors)
    if differences:
        raise CheckpointError(
            f"{source}: its tensors do not fit the {what} its config describes: "
            f"{', '.join(differences)}"
        )


def build_checked(
    factory: Callable[[], ModelT], tensors: Mapping[str, Tensor], source: str, what: str
) -> ModelT:
    """The model a file describes, built and loaded only after :func:`check_config` passed.

    Returns:
        The model, on the CPU, with ``tensors`` loaded.

    Raises:
        CheckpointError: see :func:`check_config`.
    """
    check_config(factory, tensors, source, what)
    model = factory()
    model.load_state_dict(tensors)
    return model


def tagged_legacy(kind: str) -> Callable[[Any], tuple[dict[str, Any], dict[str, Tensor]]]:
    """The ``legacy`` reader of old ``.pt`` files laid out as ``{"kind": kind, "model": tensors,
    ...}`` (the gaze UNet's and the policy's): the other keys become the metadata."""

    def convert(content: Any) -> tuple[dict[str, Any], dict[str, Tensor]]:
        if not isinstance(content, dict) or content.get("kind") != kind:
            raise ValueError(f"it holds no {kind!r} checkpoint")
        meta = {key: value for key, value in content.items() if key not in ("kind", "model")}
        return meta, content["model"]

    return convert


@dataclass(frozen=True)
class FileKind:
    """One kind of object fovit saves: its kind tag, its words in errors and its old reader.

    Every saved object (ViT, gaze UNet, policy, training checkpoint) is one ``FileKind``; saving,
    loading, reading its metadata and building its model go through it, so the checks are the
    same for all.

    Attributes:
        kind: the tag stored in the file (``"vit"``, ``"gaze_unet"``, ...).
        expected: what the loaders expect, for messages (``"a ViT written by ..."``).
        recreate: the sentence telling a user how to get the file in the current format.
        legacy: converts an old ``.pt`` file's content (read with ``weights_only=True``) to
            ``(meta, tensors)``, raising ValueError/KeyError/TypeError for foreign content; None
            refuses old files.
        what: a short name of the object for messages (default: ``kind``).
    """

    kind: str
    expected: str
    recreate: str = _DEFAULT_RECREATE
    legacy: Callable[[Any], tuple[dict[str, Any], dict[str, Tensor]]] | None = None
    what: str = ""

    @property
    def name(self) -> str:
        return self.what or self.kind

    def save(
        self,
        path: str | os.PathLike,
        tensors: Mapping[str, Tensor],
        meta: Mapping[str, Any] | None = None,
    ) -> Path:
        """Write a file of this kind atomically (see :func:`save`)."""
        return save(path, self.kind, tensors, meta)

    def load(self, path: str | os.PathLike, map_location: str | torch.device = "cpu") -> Checkpoint:
        """Read and verify a file of this kind (see :func:`load`)."""
        legacy = None
        if self.legacy is not None:
            convert = self.legacy

            def legacy(content: Any) -> tuple[str, dict[str, Any], dict[str, Tensor]]:
                return (self.kind, *convert(content))

        return load(
            path,
            self.kind,
            expected=self.expected,
            legacy=legacy,
            recreate=self.recreate,
            map_location=map_location,
        )

    def meta_dict(self, stored: Checkpoint, key: str) -> dict[str, Any]:
        """``stored.meta[key]``, which must be a JSON object (a CheckpointError naming the file
        otherwise)."""
        value = stored.meta.get(key)
        if not isinstance(value, dict):
            raise CheckpointError(
                f"{str(stored.path)!r} is a fovit {self.name} file without its {key!r} metadata"
            )
        return value

    def check(self, stored: Checkpoint, factory: Callable[[], torch.nn.Module]) -> None:
        """Check ``stored``'s config (as ``factory`` builds it) against its tensors, allocating
        nothing (see :func:`check_config`)."""
        check_config(factory, stored.tensors, repr(str(stored.path)), self.name)

    def build(self, stored: Checkpoint, factory: Callable[[], ModelT]) -> ModelT:
        """The model ``factory`` builds from ``stored``'s config, checked against ``stored``'s
        tensors first, then loaded (see :func:`build_checked`)."""
        return build_checked(factory, stored.tensors, repr(str(stored.path)), self.name)
