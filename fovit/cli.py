"""What fovit's command lines share: a user's mistake ends in one line and exit status 2.

Bad arguments (:class:`OneLineArgumentParser`), a file that is not the checkpoint expected
(:class:`fovit.checkpoint.CheckpointError`), a run folder that cannot be used as asked
(:class:`fovit.training.RunError`), a file refused by :mod:`fovit.files` (not a regular file,
malformed, beyond its limits: :class:`~fovit.files.UntrustedFileError`), a folder another process
writes (:class:`~fovit.files.FolderInUseError`) and a missing file (:func:`run_command`) are the
user's to fix,
not bugs: the command prints ``PROG: error: MESSAGE`` on stderr, as argparse does, and exits with
status 2 instead of showing a usage block or a traceback.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Callable, Mapping
from typing import Any, NoReturn, TypeVar

from fovit.checkpoint import CheckpointError
from fovit.files import FolderInUseError, UntrustedFileError
from fovit.training import RunError

__all__ = [
    "USER_ERRORS",
    "OneLineArgumentParser",
    "UsageError",
    "check_input",
    "check_output_file",
    "check_output_folder",
    "checked_config",
    "one_line",
    "run_command",
]

T = TypeVar("T")


class UsageError(ValueError):
    """A command-line value that cannot be used (the message names the option, the value and
    what was expected); :func:`run_command` prints it as one line and returns 2."""


USER_ERRORS: tuple[type[BaseException], ...] = (
    UsageError,
    CheckpointError,
    RunError,
    FileNotFoundError,
    UntrustedFileError,
    FolderInUseError,
)
ERROR_FORMAT = "{prog}: error: {message}"


def one_line(message: object) -> str:
    """``str(message)`` with every run of whitespace, newlines included, as one space."""
    return " ".join(str(message).split())


class OneLineArgumentParser(argparse.ArgumentParser):
    """An ``argparse.ArgumentParser`` whose errors are one line on stderr and exit status 2.

    argparse prints its usage block before the message; this parser prints only the message line,
    ``error_format`` with ``{prog}`` and ``{message}`` filled in (by default the line
    :func:`run_command` prints). ``parser.error(message)`` reports a bad combination of arguments
    the same way.

    Args:
        *args: as for ``argparse.ArgumentParser``.
        error_format: the line printed, e.g. ``"error: {message} (see {prog} --help)"``.
        **kwargs: as for ``argparse.ArgumentParser``.
    """

    def __init__(self, *args: Any, error_format: str = ERROR_FORMAT, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.error_format = error_format

    def error(self, message: str) -> NoReturn:
        line = self.error_format.format(prog=self.prog, message=one_line(message))
        self.exit(2, f"{line}\n")


def run_command(prog: str, command: Callable[[], int]) -> int:
    """Run ``command`` and return its exit status; a user error prints one line and returns 2.

    Args:
        prog: the command's name, e.g. ``"python -m fovit_robot.eval"``.
        command: the body of ``main``.
    """
    try:
        return command()
    except USER_ERRORS as error:
        line = ERROR_FORMAT.format(prog=prog, message=one_line(error))
        print(line, file=sys.stderr, flush=True)
        return 2


def checked_config(build: Callable[[], T], flags: Mapping[str, str] | None = None) -> T:
    """``build()`` (a trainer's config from its options) with a bad value as a :class:`UsageError`.

    The configs validate every field in ``__post_init__`` (``"PolicyTrainConfig: batch_size must
    be an int >= 1, got 0"``); here the field is renamed to its option, so the line says
    ``--batch must be an int >= 1, got 0``.

    Args:
        build: makes the config (raising TypeError/ValueError for a bad value).
        flags: config field -> option, where they differ (``{"batch_size": "--batch"}``); any
            other field ``name`` is shown as ``--name`` with dashes.
    """
    try:
        return build()
    except (TypeError, ValueError) as error:
        message = str(error)
        found = re.match(r"^\w+: (\w+) (must|is|needs)\b", message)
        if found:
            field = found.group(1)
            flag = (flags or {}).get(field, "--" + field.replace("_", "-"))
            message = f"{flag} {message[found.start(2) :]}"
        raise UsageError(message) from None


def check_output_file(path: str | os.PathLike | None, option: str) -> None:
    """An output file option (``--json``, ``--video``, ``--out``) names no folder, before any
    work is done.

    Raises:
        UsageError: ``path`` is an existing folder, or its parent is an existing file.
    """
    if path is None:
        return
    path = os.fspath(path)
    if os.path.isdir(path):
        raise UsageError(f"{option} {path!r} is a folder; expected a file name")
    parent = os.path.dirname(os.path.abspath(path))
    while parent and not os.path.exists(parent):
        parent = os.path.dirname(parent) if os.path.dirname(parent) != parent else ""
    if parent and not os.path.isdir(parent):
        raise UsageError(f"{option} {path!r} is inside {parent!r}, which is a file")


def check_output_folder(path: str | os.PathLike, option: str) -> None:
    """An output folder option (a run's ``--out``, a dataset's ``--out``) names no file.

    Raises:
        UsageError: ``path`` (or a folder above it) is an existing file.
    """
    path = os.fspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(f"{option} {path!r} is a file; expected a folder")
    check_output_file(os.path.join(path, "x"), option)


def check_input(path: str | os.PathLike | None, option: str, expected: str) -> None:
    """An input option names something that exists (checked before any work is done).

    Raises:
        FileNotFoundError: nothing at ``path`` (the message names the option and what it takes).
    """
    if path is not None and not os.path.exists(os.fspath(path)):
        where = os.fspath(path)
        raise FileNotFoundError(f"{option} {where!r} does not exist (expected {expected})")
