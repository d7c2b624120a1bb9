"""Files that others wrote, and folders that one writer owns: the checks every reader shares.

Every file the project loads may come from someone else, damaged or hostile, so each reader takes
it through these helpers, never through a bare ``open`` / ``json.loads``:

- :func:`parse_json` / :func:`read_json`: one bounded JSON reader (checkpoint headers and metadata,
  ``run.json``, ``config.json``, ``meta.json``, LeRobot's ``info.json``, ``stats.json`` and episode
  lists, ``experiment.json``). Size, nesting depth and the length of each number are limited, so
  a 100,000-deep array or a 10-million-digit integer is an :class:`UntrustedFileError` naming the
  file, never a ``RecursionError`` or minutes of CPU.
- :func:`regular_file` / :func:`open_regular`: only regular files are read (a symbolic link is
  followed and its target checked like any path); a FIFO, a device or a socket named like a
  checkpoint, an episode or a video would block a reader forever or feed it without end.
- :func:`image_header_size`: the size a PNG or JPEG declares, read from its header, so a frame
  claiming 100000 x 100000 pixels is refused before a decoder allocates them.
- :func:`inside_root`: a path read from a file (an episode's ``file``, LeRobot's ``data_path`` /
  ``video_path``) stays inside the folder it belongs to, symlinks resolved.
- :class:`FolderLock`: one writer per folder (a training run, a dataset), an OS lock held for the
  writer's life. A second writer is refused with :class:`FolderInUseError` naming the holder's pid
  and host; the operating system drops the lock of a process that dies (its forked workers do not
  inherit it), so a killed run resumes at once.
"""

from __future__ import annotations

import contextlib
import errno
import gc
import json
import os
import socket
import stat
import sys
import time
import weakref
from pathlib import Path
from typing import Any, BinaryIO

__all__ = [
    "LOCK_FILE",
    "MAX_JSON_BYTES",
    "MAX_JSON_DEPTH",
    "MAX_NUMBER_CHARS",
    "FolderInUseError",
    "FolderLock",
    "UntrustedFileError",
    "image_header_size",
    "inside_root",
    "open_regular",
    "parse_json",
    "read_json",
    "regular_file",
]

MAX_JSON_BYTES = 64 * 2**20
"""Largest JSON document read (a ``meta.json`` of 10,000 episodes is ~5 MB)."""
MAX_JSON_DEPTH = 64
"""Deepest nesting of arrays and objects (fovit's own files nest < 12 levels)."""
MAX_NUMBER_CHARS = 64
"""Longest number, in characters (a 64-bit integer has 20 digits, a float's repr <= 24)."""
LOCK_FILE = ".writer.lock"
"""The lock file :class:`FolderLock` keeps in the folder it locks while it holds it (it names the
holder)."""


class UntrustedFileError(ValueError):
    """A file refused before it is used: not a regular file, malformed, beyond its reader's limits,
    or a path read from a file that leads outside its folder. The message names the file.

    Attributes:
        path: the file (or the path read from one).
        reason: what is wrong, without the file's name (for a message that names it itself).
    """

    def __init__(self, path: str | os.PathLike, message: str, reason: str | None = None) -> None:
        self.path = Path(path)
        quoted = repr(str(self.path))
        if reason is None:  # the message without the file's quoted name in front
            reason = message[len(quoted) :].strip(" :") if message.startswith(quoted) else message
        self.reason = reason
        super().__init__(message)


class FolderInUseError(RuntimeError):
    """Another writer holds the folder (the message names its pid and host).

    Attributes:
        path: the folder.
        holder: what the holder recorded (``pid``, ``host``, ``since``, ``writer``), possibly empty.
    """

    def __init__(self, path: str | os.PathLike, message: str, holder: dict[str, Any]) -> None:
        self.path = Path(path)
        self.holder = holder
        super().__init__(message)


# --------------------------------------------------------------------------------------------------
# Bounded JSON
# --------------------------------------------------------------------------------------------------


class _Limit(Exception):
    """Raised inside the JSON parser's hooks: a number beyond the limit."""


def _number_hook(limit: int, convert: Any) -> Any:
    def parse(text: str) -> Any:
        if len(text) > limit:
            raise _Limit(f"holds a number of {len(text)} characters (at most {limit} are read)")
        return convert(text)

    return parse


def _refuse_constant(name: str) -> Any:
    raise _Limit(f"holds {name}, which is not a JSON number")


def _depth_beyond(value: Any, limit: int) -> bool:
    """Whether arrays and objects in ``value`` nest deeper than ``limit`` (walked without
    recursion)."""
    stack = [(value, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict):
            children = node.values()
        elif isinstance(node, list):
            children = node
        else:
            continue
        if depth > limit:
            return True
        stack.extend((child, depth + 1) for child in children if isinstance(child, (dict, list)))
    return False


def parse_json(
    data: bytes | bytearray | str,
    source: str | os.PathLike,
    *,
    max_bytes: int = MAX_JSON_BYTES,
    max_depth: int = MAX_JSON_DEPTH,
    max_number_chars: int = MAX_NUMBER_CHARS,
    allow_nan: bool = True,
) -> Any:
    """Parse a JSON document within limits; every problem is one error naming ``source``.

    Args:
        data: the document (UTF-8 bytes or text).
        source: the file it came from, for messages.
        max_bytes: longest document.
        max_depth: deepest nesting of arrays and objects (1: a flat array or object).
        max_number_chars: longest number literal.
        allow_nan: accept ``NaN`` and ``Infinity`` (Python's JSON extension, which fovit's
            checkpoints use for non-finite floats).

    Returns:
        The parsed value.

    Raises:
        UntrustedFileError: not UTF-8, not JSON, or beyond a limit (the message says which).
    """
    where = str(os.fspath(source))
    if len(data) > max_bytes:
        raise UntrustedFileError(
            where, f"{where!r} holds {len(data)} bytes of JSON; at most {max_bytes} are read"
        )
    if isinstance(data, (bytes, bytearray)):
        try:
            data = bytes(data).decode("utf-8")
        except UnicodeDecodeError as error:
            raise UntrustedFileError(where, f"{where!r} is not UTF-8 text ({error})") from None
    try:
        value = json.loads(
            data,
            parse_int=_number_hook(max_number_chars, int),
            parse_float=_number_hook(max_number_chars, float),
            parse_constant=(lambda name: float(name)) if allow_nan else _refuse_constant,
        )
    except _Limit as error:
        raise UntrustedFileError(where, f"{where!r} {error}") from None
    except RecursionError:
        raise UntrustedFileError(
            where, f"{where!r} nests JSON arrays or objects deeper than {max_depth} levels"
        ) from None
    except json.JSONDecodeError as error:
        raise UntrustedFileError(where, f"{where!r} is not valid JSON ({error})") from None
    if _depth_beyond(value, max_depth):
        raise UntrustedFileError(
            where, f"{where!r} nests JSON arrays or objects deeper than {max_depth} levels"
        )
    return value


def read_json(path: str | os.PathLike, what: str = "a JSON file", **limits: Any) -> Any:
    """Read a regular file of JSON within limits (see :func:`parse_json`, whose keyword arguments
    ``limits`` are).

    Args:
        path: the file.
        what: what the caller expects, for messages (e.g. ``"a dataset index (meta.json)"``).

    Raises:
        FileNotFoundError: no such file.
        UntrustedFileError: not a regular file, too large, not UTF-8 or not JSON within limits.
    """
    max_bytes = limits.get("max_bytes", MAX_JSON_BYTES)
    with open_regular(path, what) as stream:
        data = stream.read(max_bytes + 1)
    return parse_json(data, path, **limits)


# --------------------------------------------------------------------------------------------------
# Regular files only
# --------------------------------------------------------------------------------------------------


def _kind_of(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def _refuse(path: str | os.PathLike, mode: int, what: str) -> UntrustedFileError:
    where = os.fspath(path)
    return UntrustedFileError(
        where, f"{where!r} is {_kind_of(mode)}, not a regular file; expected {what}"
    )


def regular_file(path: str | os.PathLike, what: str = "a file") -> Path:
    """``path``, checked to be a regular file (a symbolic link is followed, its target checked).

    Raises:
        FileNotFoundError: no such file (or a link to nothing).
        UntrustedFileError: a folder, FIFO, device or socket.
    """
    where = os.fspath(path)
    try:
        mode = os.stat(where).st_mode
    except FileNotFoundError:
        raise FileNotFoundError(f"{where!r} does not exist (expected {what})") from None
    if not stat.S_ISREG(mode):
        raise _refuse(where, mode, what)
    return Path(where)


def open_regular(path: str | os.PathLike, what: str = "a file") -> BinaryIO:
    """Open a regular file for reading in binary mode; anything else is refused without blocking.

    The file is opened non-blocking and checked on the open descriptor, so a FIFO put in its place
    between a check and the open cannot hang the reader.

    Raises:
        FileNotFoundError: no such file.
        UntrustedFileError: a folder, FIFO, device or socket.
    """
    where = os.fspath(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        handle = os.open(where, flags)
    except FileNotFoundError:
        raise FileNotFoundError(f"{where!r} does not exist (expected {what})") from None
    except IsADirectoryError:
        raise _refuse(where, stat.S_IFDIR, what) from None
    try:
        mode = os.fstat(handle).st_mode
        if not stat.S_ISREG(mode):
            raise _refuse(where, mode, what)
        if hasattr(os, "set_blocking"):
            os.set_blocking(handle, True)
        return os.fdopen(handle, "rb")
    except BaseException:
        os.close(handle)
        raise


# --------------------------------------------------------------------------------------------------
# Image headers
# --------------------------------------------------------------------------------------------------

_JPEG_FRAMES = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}  # start-of-frame markers


def image_header_size(data: Any) -> tuple[int, int] | None:
    """(H, W) that a PNG or JPEG declares in its header (read without decoding), or None.

    Lets a reader refuse an image that claims 100000 x 100000 pixels before the decoder
    allocates them.

    Args:
        data: the encoded image (bytes, or a uint8 numpy array of them).
    """
    head = bytes(data[:65536])
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" and len(head) >= 24:
        return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big")
    if head[:2] != b"\xff\xd8":
        return None
    position = 2
    while position + 9 <= len(head) and head[position] == 0xFF:
        marker = head[position + 1]
        if marker == 0xFF:  # fill byte
            position += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:
            position += 2
            continue
        if marker in _JPEG_FRAMES:
            height = int.from_bytes(head[position + 5 : position + 7], "big")
            width = int.from_bytes(head[position + 7 : position + 9], "big")
            return height, width
        position += 2 + int.from_bytes(head[position + 2 : position + 4], "big")
    return None


# --------------------------------------------------------------------------------------------------
# Paths read from files stay inside their root
# --------------------------------------------------------------------------------------------------


def inside_root(root: str | os.PathLike, relative: Any, what: str) -> Path:
    """``root / relative`` for a path read from a file, refused unless it stays inside ``root``.

    Symbolic links are resolved before the check, so a link inside ``root`` that points elsewhere
    is refused too.

    Args:
        root: the folder the path belongs to.
        relative: the path as the file gives it (a relative path, ``/`` separated).
        what: what the path names, for messages (e.g. ``"episode 3's file"``).

    Returns:
        The resolved path.

    Raises:
        UntrustedFileError: not a non-empty string, absolute, or leading outside ``root``.
    """
    base = Path(root)
    if not isinstance(relative, str) or not relative or "\0" in relative:
        raise UntrustedFileError(base, f"{what} is {relative!r}: expected a path inside {base}")
    candidate = Path(relative)
    if candidate.is_absolute() or candidate.drive:
        raise UntrustedFileError(
            base, f"{what} {relative!r} is an absolute path; expected a path inside {base}"
        )
    resolved_root = base.resolve()
    resolved = (resolved_root / candidate).resolve()
    if resolved != resolved_root and resolved_root not in resolved.parents:
        raise UntrustedFileError(
            base, f"{what} {relative!r} leads outside {base} (to {resolved}); it is not read"
        )
    return resolved


# --------------------------------------------------------------------------------------------------
# One writer per folder
# --------------------------------------------------------------------------------------------------


def _read_holder(handle: int) -> dict[str, Any]:
    with contextlib.suppress(OSError, ValueError):
        os.lseek(handle, 0, os.SEEK_SET)
        holder = json.loads(os.read(handle, 4096).decode("utf-8"))
        if isinstance(holder, dict):
            return holder
    return {}


# The locks this process holds, by the lock file's (device, inode). POSIX locks belong to the
# process, so a second lock of the same file in this process would not conflict (and closing any
# descriptor of the file would drop the first): it is refused here, without opening the file.
_HELD: dict[tuple[int, int], weakref.ref[FolderLock]] = {}


def _holder_in_process(path: Path) -> FolderLock | None:
    try:
        info = os.stat(path)
    except OSError:
        return None
    found = _HELD.get((info.st_dev, info.st_ino))
    lock = found() if found is not None else None
    return lock if lock is not None and lock.held else None


class FolderLock:
    """An exclusive OS lock on a folder (``FOLDER/.writer.lock``) for one writer.

    The lock is a POSIX record lock (``fcntl.lockf``): it belongs to this process and lasts as
    long as this object holds it (or until :meth:`release`). The operating system drops it when
    the process ends, however it ends, and processes forked from the writer (DataLoader workers)
    do not inherit it: a killed writer never blocks the next one, even while its workers wind
    down. A second lock of the same folder in this process is refused too. The lock file
    records the holder (pid, host, start time, writer) for the message a second writer gets; it
    is removed when the lock is released.
    On systems without ``fcntl`` (Windows) nothing is locked.

    Args:
        directory: the folder (created if missing).
        writer: what holds it, for messages (e.g. ``"a training run"``).

    Example::

        lock = FolderLock("runs/x", "a training run").acquire()  # FolderInUseError if held
        ...
        lock.release()
    """

    def __init__(self, directory: str | os.PathLike, writer: str = "a writer") -> None:
        self.directory = Path(directory)
        self.writer = writer
        self.path = self.directory / LOCK_FILE
        self._handle: int | None = None
        self._key: tuple[int, int] | None = None
        self._finalizer: weakref.finalize | None = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._handle is not None

    def acquire(self) -> FolderLock:
        """Take the lock (without waiting); returns ``self``.

        Raises:
            FolderInUseError: another writer (another process, or another object of this one)
                holds the folder.
            UntrustedFileError: the lock file is not a regular file.
            OSError: the folder cannot be created.
        """
        if self._handle is not None:
            return self
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows
            return self
        self.directory.mkdir(parents=True, exist_ok=True)
        holder = _holder_in_process(self.path)
        if holder is not None:
            gc.collect()  # a writer of this process that nothing references any more
            holder = _holder_in_process(self.path)
        if holder is not None:
            raise self._in_use(holder.record)
        flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0)
        flags |= getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
        while True:
            handle = os.open(self.path, flags, 0o644)
            try:
                info = os.fstat(handle)
                if not stat.S_ISREG(info.st_mode):
                    raise _refuse(self.path, info.st_mode, "the folder's lock file")
                try:
                    fcntl.lockf(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError as error:
                    if error.errno not in (errno.EACCES, errno.EAGAIN):
                        raise
                    holder = _read_holder(handle)
                    for _ in range(20):  # the holder writes its record just after locking
                        if holder:
                            break
                        time.sleep(0.05)
                        holder = _read_holder(handle)
                    raise self._in_use(holder) from None
                try:  # the holder before us removes the file when it releases: lock the new one
                    current = os.stat(self.path, follow_symlinks=False)
                except FileNotFoundError:
                    current = None
            except BaseException:
                os.close(handle)
                raise
            if current is not None and (current.st_dev, current.st_ino) == (
                info.st_dev,
                info.st_ino,
            ):
                break
            os.close(handle)
        self.record = {
            "pid": os.getpid(),
            "host": _host(),
            "since": time.strftime("%Y-%m-%d %H:%M:%S"),
            "writer": self.writer,
            "command": " ".join(sys.argv)[:500],
        }
        os.ftruncate(handle, 0)
        os.lseek(handle, 0, os.SEEK_SET)
        os.write(handle, (json.dumps(self.record) + "\n").encode("utf-8"))
        self._handle = handle
        self._key = (info.st_dev, info.st_ino)
        _HELD[self._key] = weakref.ref(self)
        self._finalizer = weakref.finalize(self, _close, handle, self._key, str(self.path))
        return self

    def _in_use(self, holder: dict[str, Any]) -> FolderInUseError:
        pid, host = holder.get("pid", "unknown"), holder.get("host", "unknown")
        who = f"{holder.get('writer', 'another writer')} (pid {pid} on host {host}"
        who += f", since {holder['since']})" if "since" in holder else ")"
        same = pid == os.getpid() and host == _host()
        hint = (
            "this process already holds it through another object; close that one first"
            if same
            else "wait until it ends or stop it; a writer that was killed releases it by itself"
        )
        return FolderInUseError(
            self.directory,
            f"{str(self.directory)!r} is in use by {who}: one writer at a time; {hint}",
            holder,
        )

    def release(self) -> None:
        """Drop the lock and remove its file (no-op when not held). A writer that is killed
        leaves the file, which the next writer takes over."""
        if self._finalizer is not None:
            self._finalizer()  # closes the descriptor, which releases the lock
        self._handle = None
        self._finalizer = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


def _close(handle: int, key: tuple[int, int], path: str) -> None:
    """Release a lock: remove its file while still holding it (a writer waiting on the old file
    sees it gone and locks a new one), then close it, which drops the lock."""
    _HELD.pop(key, None)
    with contextlib.suppress(OSError):
        current = os.stat(path, follow_symlinks=False)
        if (current.st_dev, current.st_ino) == key:
            os.unlink(path)
    with contextlib.suppress(OSError):
        os.close(handle)


def _host() -> str:
    return socket.gethostname()
