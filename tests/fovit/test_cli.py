"""fovit.cli: every command line fails on a user's mistake with one line and exit status 2."""

from __future__ import annotations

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
