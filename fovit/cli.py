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
import sys
from collections.abc import Callable
from typing import Any, NoReturn

from fovit.checkpoint import CheckpointError
from fovit.files import FolderInUseError, UntrustedFileError
from fovit.training import RunError

__all__ = ["USER_ERRORS", "OneLineArgumentParser", "one_line", "run_command"]

USER_ERRORS: tuple[type[BaseException], ...] = (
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
