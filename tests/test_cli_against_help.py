"""The console script answers --version and --help on every subcommand."""

import subprocess
import sys

from typer.testing import CliRunner

from replay import __version__
from replay.cli import COMMANDS, app

runner = CliRunner()


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert __version__ in result.output


def test_help_on_every_subcommand():
    for name in COMMANDS:
        result = runner.invoke(app, [name, "--help"])
        assert result.exit_code == 0, (name, result.output)
        assert "Usage" in result.output


def test_console_script_installed():
    out = subprocess.run(
        [sys.executable, "-m", "replay", "--version"], capture_output=True, text=True, check=True
    )
    assert __version__ in out.stdout
