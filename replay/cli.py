"""The ``replay`` command line (typer). Each subcommand lives in the module named after it."""

from __future__ import annotations

import typer

from replay import __version__

app = typer.Typer(
    help="Replay a spacecraft flight segment: telemetry → MCAP → attitude estimate → Rerun.",
    no_args_is_help=True,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"replay {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Replay a spacecraft flight segment."""


# Subcommands: one line each, ``app.command("name")(module.function)``.
from replay.commands import view  # noqa: E402

app.command("rrd")(view.rrd)
app.command("view")(view.view)
from replay.commands import simulate as simulation  # noqa: E402

app.command("simulate")(simulation.simulate)
from replay.commands import convert, export  # noqa: E402

app.command("convert")(convert.convert)
app.command("export")(export.export)
from replay.commands import demo  # noqa: E402

app.command("demo")(demo.demo)
from replay.commands import estimate  # noqa: E402

app.command("estimate")(estimate.estimate)
