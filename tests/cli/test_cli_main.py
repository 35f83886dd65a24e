"""The `hil` entry point: version, help on every subcommand, error handling."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hil import __version__
from hil.cli import build_parser, main

SUBCOMMANDS = ["demo", "simulate", "log", "can", "record", "eval"]


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"hil {__version__}"


def test_every_subcommand_is_registered() -> None:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(SUBCOMMANDS) <= set(sub.choices)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_help(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    assert f"hil {name}" in capsys.readouterr().out


def test_no_command_is_usage_error() -> None:
    assert main([]) == 2


def test_console_script_one_line_error_and_debug(tmp_path) -> None:  # type: ignore[no-untyped-def]
    missing = tmp_path / "missing.mcap"
    hil = [sys.executable, "-m", "hil.cli"]
    plain = subprocess.run([*hil, "log", "info", str(missing)], capture_output=True, text=True)
    assert plain.returncode == 2
    assert plain.stderr.strip().count("\n") == 0 and "missing.mcap" in plain.stderr
    debug = subprocess.run([*hil, "--debug", "log", "info", str(missing)],
                           capture_output=True, text=True)
    assert debug.returncode != 0 and "Traceback" in debug.stderr
