"""fovit.cli: every command line fails on a user's mistake with one line and exit status 2."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
from pathlib import Path

import pytest

from fovit.cli import OneLineArgumentParser, one_line, run_command


def _fail(parser: OneLineArgumentParser, argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args(argv)
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    return captured.err.rstrip("\n")


def test_argparse_errors_are_one_line_without_the_usage_block(capsys) -> None:
    parser = OneLineArgumentParser(prog="python -m tool")
    parser.add_argument("--n", type=int, required=True)
    assert _fail(parser, ["--n", "x"], capsys) == (
        "python -m tool: error: argument --n: invalid int value: 'x'"
    )
    assert _fail(parser, [], capsys) == (
        "python -m tool: error: the following arguments are required: --n"
    )


def test_error_format_and_multi_line_messages(capsys) -> None:
    parser = OneLineArgumentParser(prog="tool", error_format="error: {message} (see {prog} --help)")
    with pytest.raises(SystemExit):
        parser.error("first line\n  second line")
    assert capsys.readouterr().err == "error: first line second line (see tool --help)\n"
    assert one_line(ValueError("a\n\tb  c")) == "a b c"


def test_run_command_prints_the_same_line(capsys) -> None:
    def command() -> int:
        raise FileNotFoundError("no\nsuch file")

    assert run_command("python -m tool", command) == 2
    assert capsys.readouterr().err == "python -m tool: error: no such file\n"


def test_the_record_and_profile_command_lines_use_it() -> None:
    """Both used to carry their own copy of this parser."""
    from fovit.profile import cli as profile_cli
    from fovit_robot import record

    assert isinstance(profile_cli._build_parser(), OneLineArgumentParser)
    assert isinstance(record._parser(), OneLineArgumentParser)


def _toy_parser() -> tuple[OneLineArgumentParser, OneLineArgumentParser]:
    parser = OneLineArgumentParser(prog="python -m toy")
    commands = parser.add_subparsers(dest="command", required=True)
    train = commands.add_parser("train")
    train.add_argument("data")
    train.add_argument("--steps", type=int, required=True)
    train.add_argument("--lr", type=float, default=1e-4)
    train.add_argument("--size", type=int, nargs=2, default=(120, 160))
    train.add_argument("--widths", type=lambda t: tuple(int(v) for v in t.split(",")),
                       default=(8, 4))  # fmt: skip
    train.add_argument("--set", nargs="*", default=[])
    train.add_argument("--no-amp", action="store_true")
    train.add_argument("--norm", action=argparse.BooleanOptionalAction, default=True)
    train.add_argument("--limit", dest="limit_min", type=float, default=None)
    return parser, train


@dataclasses.dataclass
class _ToyConfig:
    data: str
    steps: int
    lr: float = 1e-4
    size: tuple[int, int] = (120, 160)
    widths: tuple[int, ...] = (8, 4)
    overrides: dict = dataclasses.field(default_factory=dict)
    amp: bool = True
    norm: bool = True
    limit_min: float | None = None
    log_every: int = 10  # no option: the command line keeps the default


def _toy_config(args: argparse.Namespace) -> _ToyConfig:
    overrides = {}
    for pair in args.set:
        key, text = pair.split("=", 1)
        try:
            overrides[key] = json.loads(text)
        except json.JSONDecodeError:
            overrides[key] = text
    return _ToyConfig(
        data=args.data, steps=args.steps, lr=args.lr, size=tuple(args.size), widths=args.widths,
        overrides=overrides, amp=not args.no_amp, norm=args.norm, limit_min=args.limit_min,
    )  # fmt: skip


FLAGS = {"overrides": "--set", "amp": "--no-amp"}


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"lr": 3e-4, "size": (48, 64), "widths": (16, 8, 2), "amp": False, "norm": False},
        {"overrides": {"depth": 1, "name": "a b", "flag": True, "text": "12"}, "limit_min": 0.5},
        {"data": "/a folder/with spaces"},
    ],
)
def test_config_command_parses_back_into_the_config(changes) -> None:
    from fovit.cli import config_command

    parser, _ = _toy_parser()
    config = dataclasses.replace(_ToyConfig(data="/data", steps=5), **changes)
    words = config_command(parser, config, FLAGS, command="train")
    assert words[:4] == ["python", "-m", "toy", "train"]
    args = parser.parse_args(shlex.split(shlex.join(words))[3:])  # through a shell's quoting
    assert _toy_config(args) == config
    defaults = _ToyConfig(data="/data", steps=5)
    if config == defaults:  # options at their defaults are left out
        assert words[4:] == ["/data", "--steps", "5"]


def test_command_line_refuses_what_the_command_cannot_say() -> None:
    from fovit.cli import command_line, config_command

    parser, train = _toy_parser()
    with pytest.raises(ValueError, match="no option for 'log_every'"):
        config_command(parser, _ToyConfig("/data", 5, log_every=3), FLAGS, command="train")
    with pytest.raises(ValueError, match="no option for 'seed'"):
        command_line(train, {"data": "/data", "steps": 5, "seed": 1})
    command_line(train, {"data": "/data", "steps": 5, "seed": None})  # None: nothing to say
    with pytest.raises(ValueError, match="--lr cannot say None"):
        command_line(train, {"data": "/data", "steps": 5, "lr": None})


def test_command_line_names_a_positional_through_flags() -> None:
    from fovit.cli import command_line

    _, train = _toy_parser()
    words = command_line(train, {"policy": Path("/runs/a"), "steps": 2}, {"policy": "data"},
                         prog="python -m toy train")  # fmt: skip
    assert words == ["python", "-m", "toy", "train", "/runs/a", "--steps", "2"]
