"""The ``replay`` command line (typer), docs/cli.md.

Each subcommand lives in ``replay/commands/<name>.py`` and is imported only when it runs (or
its ``--help`` is asked for): ``replay --version`` and ``replay --help`` load typer and nothing
of the numerics. Every command gets ``-h/--help``, ``-q/--quiet`` and ``-v/--verbose`` here, and
runs under :func:`replay.console.guarded` (exit codes of docs/cli.md).
"""

from __future__ import annotations

import functools
import importlib
import inspect
import typing
from dataclasses import dataclass
from typing import Any, cast

import typer
from typer.core import TyperCommand, TyperGroup

from replay import __version__, console


@dataclass(frozen=True)
class _Entry:
    module: str
    function: str
    summary: str  # the line of ``replay --help`` (the module is not imported for it)


#: The commands in pipeline order (the order of ``replay --help``).
COMMANDS: dict[str, _Entry] = {
    "simulate": _Entry(
        "replay.commands.simulate",
        "simulate",
        "Simulate a flight segment as raw telemetry files (with truth.csv).",
    ),
    "convert": _Entry(
        "replay.commands.convert", "convert", "Raw telemetry → flight MCAP (/mag, /gyro, /orbit)."
    ),
    "estimate": _Entry(
        "replay.commands.estimate",
        "estimate",
        "Reconstruct the attitude and microacceleration → estimate MCAP.",
    ),
    "score": _Entry(
        "replay.commands.score",
        "score",
        "An estimate MCAP against a truth file: attitude, ω, microacceleration errors.",
    ),
    "compare": _Entry(
        "replay.commands.compare",
        "compare",
        "Two estimate MCAPs: their attitude difference over the common span.",
    ),
    "batch": _Entry(
        "replay.commands.batch",
        "batch",
        "A whole archive in segments on Dask → catalogue, segment estimates, timeline.mcap.",
    ),
    "export": _Entry(
        "replay.commands.export", "export", "A flight or estimate MCAP → CSV or Parquet files."
    ),
    "rrd": _Entry("replay.commands.view", "rrd", "An estimate MCAP → Rerun .rrd file (headless)."),
    "view": _Entry(
        "replay.commands.view", "view", "Open an estimate MCAP or a .rrd in the Rerun viewer."
    ),
    "demo": _Entry(
        "replay.commands.demo",
        "demo",
        "A bundled sample end to end (convert → estimate → .rrd) with its accuracy.",
    ),
}

CONTEXT = {"help_option_names": ["-h", "--help"]}


def _no_flag_metavars(params: list[Any]) -> list[Any]:
    """Flags show as ``--force``, without a ``<bool>`` type column."""
    for p in params:
        if getattr(p, "is_flag", False) and p.metavar is None:
            p.metavar = ""
    return params


class _Command(TyperCommand):
    def get_params(self, ctx: Any) -> list[Any]:
        return _no_flag_metavars(super().get_params(ctx))


class _Group(TyperGroup):
    """Commands listed from :data:`COMMANDS` and imported on first use."""

    def list_commands(self, ctx: Any) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        entry = COMMANDS.get(cmd_name)
        return None if entry is None else _Lazy(cmd_name, entry)

    def get_params(self, ctx: Any) -> list[Any]:
        return _no_flag_metavars(super().get_params(ctx))


class _Lazy(TyperCommand):
    """Stands for a command in the listing; parsing it imports the real one."""

    def __init__(self, name: str, entry: _Entry) -> None:
        super().__init__(name=name, help=entry.summary, short_help=entry.summary)
        self.entry = entry

    def make_context(
        self, info_name: Any, args: list[str], parent: Any = None, **extra: Any
    ) -> Any:  # the real command's context (typer's vendored click)
        return load(info_name or self.name).make_context(info_name, args, parent=parent, **extra)


@functools.cache
def load(name: str) -> Any:
    """The click command ``name``: its module imported, -q/-v added, run under the guard."""
    entry = COMMANDS[name]
    func = getattr(importlib.import_module(entry.module), entry.function)
    sub = typer.Typer(add_completion=False, context_settings=CONTEXT)
    sub.command(name, cls=_Command)(_with_common_options(func))
    return typer.main.get_command(sub)


def _with_common_options(func: Any) -> Any:
    signature = inspect.signature(func, eval_str=True)
    extra = [
        inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, default=False, annotation=a)
        for n, a in (("quiet", console.Quiet), ("verbose", console.Verbose))
    ]

    @functools.wraps(func)
    def command(*args: Any, quiet: bool = False, verbose: bool = False, **kwargs: Any) -> Any:
        console.set_verbosity(quiet, verbose)
        return console.guarded(func, *args, **kwargs)

    # typeshed's functools._Wrapped does not declare __signature__, which inspect honours
    cast(Any, command).__signature__ = signature.replace(
        parameters=[*signature.parameters.values(), *extra]
    )
    command.__annotations__ = {
        **typing.get_type_hints(func, include_extras=True),
        "quiet": console.Quiet,
        "verbose": console.Verbose,
    }
    return command


app = typer.Typer(
    cls=_Group,
    help="Replay a spacecraft flight segment: telemetry → MCAP → attitude estimate → Rerun.",
    no_args_is_help=True,
    add_completion=False,
    context_settings=CONTEXT,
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
    quiet: console.Quiet = False,
    verbose: console.Verbose = False,
) -> None:
    """Replay a spacecraft flight segment."""
    console.reset()
    console.set_verbosity(quiet, verbose)
