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
import dataclasses
import json
import os
import re
import sys
from collections.abc import Callable, Mapping
from typing import Any, NoReturn, TypeVar

from fovit.checkpoint import CheckpointError
from fovit.files import FolderInUseError, UntrustedFileError
from fovit.training import CLOCKS, RunError

__all__ = [
    "add_time_budget_arguments",
    "USER_ERRORS",
    "OneLineArgumentParser",
    "UsageError",
    "check_input",
    "check_output_file",
    "check_output_folder",
    "checked_config",
    "command_line",
    "config_command",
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


def add_time_budget_arguments(
    parser: argparse.ArgumentParser | Any,
    *,
    limit_help: str,
    schedule_help: str,
    limit_dest: str = "time_limit",
) -> None:
    """Add a trainer's ``--time-limit MIN``, ``--time-clock`` and ``--schedule steps|time``.

    Args:
        parser: the parser (or argument group) to add them to.
        limit_help: the help of ``--time-limit``.
        schedule_help: the help of ``--schedule``.
        limit_dest: the attribute ``--time-limit`` is stored in.
    """
    parser.add_argument(
        "--time-limit", dest=limit_dest, type=float, default=None, metavar="MIN", help=limit_help
    )
    parser.add_argument(
        "--time-clock",
        default="wall",
        choices=tuple(CLOCKS),
        help="clock of --time-limit: wall time, or this process's CPU time",
    )
    parser.add_argument(
        "--schedule", default="steps", choices=("steps", "time"), help=schedule_help
    )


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


def command_line(
    parser: argparse.ArgumentParser,
    values: Mapping[str, Any],
    flags: Mapping[str, str] | None = None,
    *,
    prog: str | None = None,
    command: str | None = None,
    unsettable: Mapping[str, Any] | None = None,
) -> list[str]:
    """The command line that ``parser`` parses into ``values``: what a typed call of a command's
    function (a config) would be on its command line, e.g. to log it.

    Each name of ``values`` (a config's field, a function's argument) stands for the option
    ``flags[name]`` (or the argument whose ``dest`` that is), else for the argument whose
    ``dest`` is ``name``. An option whose value is
    the parser's default is left out; a store-true ``--no-X`` option stands for a bool that is
    False when given (``amp`` -> ``--no-amp``); a mapping is written ``KEY=VALUE`` (values as
    JSON, as ``--set KEY=VALUE`` options read them); a sequence for one
    argument (a custom ``type``) is joined by commas. A name without an argument is left out when
    its value is ``unsettable[name]`` (what the command gives it), or None.

    Args:
        parser: the command's parser.
        values: name -> value.
        flags: name -> option string (or ``dest``), where the name is not the argument's
            ``dest``.
        prog: the words the line starts with (default ``parser.prog``).
        command: a subcommand: its parser's arguments, its name after ``prog``.
        unsettable: name -> value, for names the command line has no argument for.

    Returns:
        The words of the line (``shlex.join`` them to print).

    Raises:
        ValueError: a name has no argument (and not its ``unsettable`` value), or a value cannot
            be written for its argument (None for an option whose default is not None).
    """
    words = (prog or parser.prog).split()
    if command is not None:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[command]
        words.append(command)
    by_option = parser._option_string_actions
    by_dest = {a.dest: a for a in parser._actions if a.dest != argparse.SUPPRESS}
    positionals: list[str] = []
    options: list[str] = []
    for name, value in values.items():
        key = flags.get(name, name) if flags else name  # an option string, or a dest
        action = by_option.get(key) or by_dest.get(key)
        if action is None:
            if value is None or (unsettable and name in unsettable and value == unsettable[name]):
                continue
            raise ValueError(
                f"command_line: {parser.prog} has no option for {name!r} (= {value!r})"
            )
        if not action.option_strings:
            positionals.append(_argument_text(value, action))
            continue
        option = key if key in by_option else action.option_strings[-1]
        if isinstance(action, argparse.BooleanOptionalAction):
            if bool(value) != bool(action.default):
                options.append(action.option_strings[0 if value else 1])
        elif isinstance(action, argparse._StoreTrueAction):
            if bool(value) != option.startswith("--no-"):
                options.append(option)
        elif not _same(value, action.default):
            if value is None:
                raise ValueError(f"command_line: {option} cannot say None (its default is "
                                 f"{action.default!r})")  # fmt: skip
            written = _argument_text(value, action)
            options += [option, *(written if isinstance(written, list) else [written])]
    return [*words, *positionals, *options]


def config_command(
    parser: argparse.ArgumentParser,
    config: Any,
    flags: Mapping[str, str] | None = None,
    *,
    command: str | None = None,
    expand: Mapping[str, Callable[[Any], Mapping[str, Any]]] | None = None,
) -> list[str]:
    """The command line of a trainer's config dataclass: :func:`command_line` of its fields, a
    field without an option left out at its default.

    Args:
        parser: the trainer's parser.
        config: the config (a dataclass instance).
        flags: field -> option, where the option's ``dest`` is not the field's name.
        command: the parser's subcommand that takes the config (``"train"``).
        expand: field -> a function of its value giving several arguments by ``dest`` (e.g.
            a map of dataset keys as its ``--*-key`` options).

    Raises:
        ValueError: a field that has no option is not at its default.
    """
    values: dict[str, Any] = {}
    defaults: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if expand and f.name in expand:
            values.update(expand[f.name](value))
            continue
        values[f.name] = value
        if f.default is not dataclasses.MISSING:
            defaults[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            defaults[f.name] = f.default_factory()
    return command_line(parser, values, flags, command=command, unsettable=defaults)


def _same(value: Any, default: Any) -> bool:
    if isinstance(value, (list, tuple)) and isinstance(default, (list, tuple)):
        return list(value) == list(default)
    if isinstance(value, Mapping) and isinstance(default, (list, tuple)):
        return not value and not default
    return value == default


def _argument_text(value: Any, action: argparse.Action) -> Any:
    """One argument's value as the words that parse into it (a list for several)."""
    if isinstance(value, Mapping):
        return [f"{key}={_override_text(item)}" for key, item in value.items()]
    if isinstance(value, (list, tuple)):
        if action.nargs is None:  # one word its ``type`` splits
            return ",".join(str(item) for item in value)
        return [str(item) for item in value]
    return os.fspath(value) if isinstance(value, os.PathLike) else str(value)


def _override_text(value: Any) -> str:
    """``value`` as ``KEY=VALUE`` writes it: a string as it is unless it would read as JSON."""
    if isinstance(value, str):
        try:
            json.loads(value)
        except json.JSONDecodeError:
            return value
    return json.dumps(value)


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
