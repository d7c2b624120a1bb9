"""What fovit's command lines share: a bad file or run folder ends in one line and exit status 2.

A file that is not the checkpoint expected (:class:`fovit.checkpoint.CheckpointError`), a run
folder that cannot be used as asked (:class:`fovit.training.RunError`) and a missing file are
the user's to fix, not bugs: the command prints ``PROG: error: MESSAGE`` on stderr, as argparse
does for bad arguments, and returns 2 instead of showing a traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from fovit.checkpoint import CheckpointError
from fovit.training import RunError

__all__ = ["USER_ERRORS", "run_command"]

USER_ERRORS: tuple[type[BaseException], ...] = (CheckpointError, RunError, FileNotFoundError)


def run_command(prog: str, command: Callable[[], int]) -> int:
    """Run ``command`` and return its exit status; a user error prints one line and returns 2.

    Args:
        prog: the command's name, e.g. ``"python -m fovit_robot.eval"``.
        command: the body of ``main``.
    """
    try:
        return command()
    except USER_ERRORS as error:
        message = " ".join(str(error).split())  # one line, whatever the message holds
        print(f"{prog}: error: {message}", file=sys.stderr, flush=True)
        return 2
