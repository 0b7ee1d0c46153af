"""The ``replay`` command line (typer), docs/cli.md.

Each subcommand lives in ``replay/commands/<name>.py`` and is imported only when it runs (or
its ``--help`` is asked for): ``replay --version`` and ``replay --help`` load typer and nothing
of the numerics. Every command gets ``-h/--help``, ``-q/--quiet`` and ``-v/--verbose`` here, and
runs under :func:`replay.console.guarded` (exit codes of docs/cli.md). Option values of the
plain types (str, bool, float, int, Path) are converted without typer's pydantic adapters, whose
import costs more than the conversion (:class:`PlainValue`); typer converts everything else, and
reports every bad value in its own words.
"""

from __future__ import annotations

import atexit
import functools
import importlib
import inspect
import os
import re
import sys
import threading
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import typer
from typer._click.exceptions import (
    BadParameter,
    ClickException,
    MissingParameter,
    NoArgsIsHelpError,
    UsageError,
)
from typer._coercion import RuntimeParam, TypeDescriptor, build_runtime_param
from typer._param_types import coerce_cli_path
from typer.core import TyperCommand, TyperGroup

from replay import __version__, console


@dataclass(frozen=True)
class _Entry:
    module: str
    function: str
    summary: str  # the line of ``replay --help`` (the module is not imported for it)
    #: the process ends without the interpreter's teardown once the command is done
    #: (:func:`end_process`): commands whose outputs are all closed and published when they return
    quick_exit: bool = False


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
    "calibrate": _Entry(
        "replay.commands.calibrate",
        "calibrate",
        "A flight MCAP → magnetometer calibration (magcal.toml): bias, scale, coils, mounting.",
    ),
    "estimate": _Entry(
        "replay.commands.estimate",
        "estimate",
        "Reconstruct the attitude and microacceleration → estimate MCAP.",
        quick_exit=True,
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
        "replay.commands.export",
        "export",
        "A flight or estimate MCAP → CSV, Parquet or CCSDS AEM files.",
    ),
    "rrd": _Entry("replay.commands.view", "rrd", "An estimate MCAP → Rerun .rrd file (headless)."),
    "view": _Entry(
        "replay.commands.view", "view", "Open an estimate MCAP or a .rrd in the Rerun viewer."
    ),
    "report": _Entry(
        "replay.commands.report",
        "report",
        "An estimate MCAP → one self-contained HTML report (verdict, summary, figures).",
    ),
    "demo": _Entry(
        "replay.commands.demo",
        "demo",
        "A bundled sample end to end (convert → estimate → .rrd) with its accuracy.",
    ),
}

CONTEXT = {"help_option_names": ["-h", "--help"]}
#: OpenBLAS's thread count, 1 in a ``replay`` process unless the user set it (docs/cli.md): the
#: estimator's matrices are small, and a second BLAS thread only spins (−13 % of the CPU of
#: an estimate on the 3 h sample, the same numbers to 1e-9: bench/restructure_check.py).
BLAS_THREADS_ENV = "OPENBLAS_NUM_THREADS"


def _prepared(params: list[Any]) -> list[Any]:
    """Flags show as ``--force``, without a ``<bool>`` type column; values of plain types are
    converted by :class:`PlainValue`."""
    for p in params:
        if getattr(p, "is_flag", False) and p.metavar is None:
            p.metavar = ""
        _plain_coercion(p)
    return params


class _Command(TyperCommand):
    def get_params(self, ctx: Any) -> list[Any]:
        return _prepared(super().get_params(ctx))


class _Group(TyperGroup):
    """Commands listed from :data:`COMMANDS` and imported on first use; a usage error (an
    unknown option, a missing one, a value of the wrong type) is one ``error: ...`` line."""

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        os.environ.setdefault(BLAS_THREADS_ENV, "1")  # read when numpy loads OpenBLAS
        argv = list(sys.argv[1:] if args is None else args)
        console.set_argv(argv)
        run = functools.partial(
            super().main, argv, prog_name, complete_var, False, windows_expand_args, **extra
        )
        if not standalone_mode:
            return run()
        try:
            code = run()
        except NoArgsIsHelpError as exc:  # `replay` alone: the help
            exc.show()
            sys.exit(exc.exit_code)
        except ClickException as exc:
            text = usage_error(exc, argv) if isinstance(exc, UsageError) else exc.format_message()
            console.err().print(f"error: {console.safe_text(text)}", markup=False)
            sys.exit(exc.exit_code)
        except typer.Abort:
            sys.stderr.write("Aborted!\n")
            sys.exit(1)
        code = code if isinstance(code, int) else 0
        command = next((a for a in argv if a in COMMANDS), None)
        if args is None and command is not None and COMMANDS[command].quick_exit:
            end_process(code)  # this process's own command line: the process ends with it
        sys.exit(code)

    def list_commands(self, ctx: Any) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        entry = COMMANDS.get(cmd_name)
        return None if entry is None else _Lazy(cmd_name, entry)

    def get_params(self, ctx: Any) -> list[Any]:
        return _prepared(super().get_params(ctx))


class _Lazy(TyperCommand):
    """Stands for a command in the listing; parsing it imports the real one."""

    def __init__(self, name: str, entry: _Entry) -> None:
        super().__init__(name=name, help=entry.summary, short_help=entry.summary)
        self.entry = entry

    def make_context(
        self, info_name: Any, args: list[str], parent: Any = None, **extra: Any
    ) -> Any:  # the real command's context (typer's vendored click)
        return load(info_name or self.name).make_context(info_name, args, parent=parent, **extra)


def end_process(code: int) -> None:
    """End the process with ``code`` as a normal exit would, the interpreter's teardown of
    every module and object aside (~0.2 s of CPU after an estimate whose kernels ran just in
    time, numba's and LLVM's most of it; it writes nothing): the atexit functions run and
    stdout/stderr are flushed, then ``os._exit``. Returns (for a normal exit) when another
    thread runs or a flush fails."""
    if threading.active_count() > 1:
        return
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):  # a closed pipe: the interpreter reports it as it does
        return
    os._exit(code)


#: what a value of the wrong type should have been (pydantic's error types, as typer reports)
_EXPECTED = {
    "float_parsing": "expected a number",
    "int_parsing": "expected an integer",
    "int_from_float": "expected an integer",
    "bool_parsing": "expected true or false",
}


def usage_error(exc: UsageError, argv: list[str]) -> str:
    """A usage error as one line in the words of docs/cli.md: the option as typed, the value
    as typed, what was expected, and where the help is."""
    command = next((a for a in argv if a in COMMANDS), None)  # the command typed, if any
    where = f"replay {command} -h" if command else "replay -h"
    param = getattr(exc, "param", None)
    if isinstance(exc, MissingParameter) and param is not None:
        names = "/".join(param.opts) if param.param_type_name == "option" else param.metavar
        return f"missing {param.param_type_name} {names or param.name} (see `{where}`)"
    if isinstance(exc, BadParameter) and param is not None:
        typed = [a.split("=", 1)[0] for a in argv if a.split("=", 1)[0] in param.opts]
        name = typed[0] if typed else (param.opts or [param.metavar or param.name])[-1]
        cause = exc.__cause__
        errors = getattr(cause, "errors", None)
        first = errors()[0] if callable(errors) and errors() else {}
        expected = _EXPECTED.get(first.get("type", ""), exc.message)
        if "input" in first:
            return f"{name} {console.shown(first['input'])}: {expected}"
        return f"{name}: {expected}"
    text = exc.format_message().rstrip(".")
    return f"{text[:1].lower()}{text[1:]} (see `{where}`)"


#: a number as typer's pydantic float adapter reads it to the same value (others go to typer)
_FLOAT = re.compile(r"-?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]{1,3})?")
_INT = re.compile(r"-?(?:0|[1-9][0-9]{0,17})")


def plain_value(annotation: Any, value: Any) -> Any:
    """``value`` (as typed, or a default) converted to ``annotation`` (str, bool, float, int or
    Path) the way typer's pydantic coercion converts it, or None when it is left to typer: a value
    spelt otherwise (``1_000``, `` 5``, ``inf``), a bad one (typer's message), another type."""
    if (annotation is str and isinstance(value, str)) or (
        annotation is bool and isinstance(value, bool)
    ):
        return value
    if annotation is float:
        if type(value) is float:
            return value
        if isinstance(value, str) and _FLOAT.fullmatch(value):
            return float(value)
    if annotation is int:
        if type(value) is int:
            return value
        if isinstance(value, str) and _INT.fullmatch(value):
            return int(value)
    if annotation is Path:
        if isinstance(value, Path):
            return value
        if isinstance(value, str) and value and "\0" not in value:
            return Path(value)
    return None


@dataclass(frozen=True)
class PlainValue(RuntimeParam):
    """typer's conversion of an option of a plain type (:func:`plain_value`), typer's own
    (a pydantic TypeAdapter, built on first use) for what that leaves; a Path is then checked
    by typer (``exists``, ``-``, ``resolve_path``) as it would be."""

    descriptor: TypeDescriptor

    def _coerce_value(self, value: Any, param: Any, ctx: Any) -> Any:
        plain = plain_value(self.annotation, value)
        if plain is None:
            typer_own = build_runtime_param(self.descriptor)
            return typer_own._coerce_value(value, param=param, ctx=ctx)
        if isinstance(plain, Path):
            return coerce_cli_path(plain, self.parameter_info, path_type=Path, param=param, ctx=ctx)
        return plain


def _plain_coercion(param: Any) -> None:
    """Give ``param`` the :class:`PlainValue` conversion when it is one value of a plain type
    without a parser, range or path type of its own (and typer has not built its own yet)."""
    d: TypeDescriptor | None = getattr(param, "type_descriptor", None)
    if d is None:  # not a typer parameter
        return
    info = d.parameter_info
    plain = d.annotation in (str, bool, float, int, Path) and d.file_annotation is None
    own = (info.parser, info.min, info.max, info.path_type) != (None,) * 4 or info.clamp
    built = param._runtime_param is not None
    if plain and not own and not built and param.nargs == 1 and not param.multiple:
        param._runtime_param = PlainValue(info, d.annotation, d)


@functools.cache
def load(name: str) -> Any:
    """The click command ``name``: its module imported, -q/-v added, run under the guard."""
    entry = COMMANDS[name]
    func = getattr(importlib.import_module(entry.module), entry.function)
    sub = typer.Typer(add_completion=False, context_settings=CONTEXT)
    sub.command(name, cls=_Command)(_with_common_options(func))
    return typer.main.get_command(sub)


def _reader_gone(self: Any) -> None:
    """``rich.console.Console.on_broken_pipe`` for every command: when the reader of stdout
    stops reading (``replay estimate ... | head -1``) the rest of stdout goes to /dev/null and
    the command ends with its own exit code (rich's default exits 1, which for ``replay
    estimate`` means an unreliable estimate, though its output was written)."""
    self.quiet = True
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


class _Stdout:
    """``sys.stdout`` while a command runs: a write error of what stdout leads to (a full
    disk, ``> /dev/full``) is kept, not raised, and stdout then goes to /dev/null, so that the
    command's outputs and exit code stand (it was exit 2 though the output was written);
    :func:`_with_common_options` reports it once on stderr. A closed pipe is left to
    :func:`_reader_gone`."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream
        self.error: OSError | None = None

    def _guard(self, action: Callable[[], Any], default: Any) -> Any:
        if self.error is not None:
            return default
        try:
            return action()
        except BrokenPipeError:
            raise
        except OSError as exc:
            self.error = exc
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self.stream.fileno())  # what is still buffered goes nowhere
            os.close(devnull)
            return default

    def write(self, text: str) -> int:
        return int(self._guard(lambda: self.stream.write(text), len(text)))

    def flush(self) -> None:
        self._guard(self.stream.flush, None)

    def __getattr__(self, name: str) -> Any:  # fileno, isatty, encoding, ...
        return getattr(self.stream, name)


def _with_common_options(func: Any) -> Any:
    signature = inspect.signature(func, eval_str=True)
    extra = [
        inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, default=False, annotation=a)
        for n, a in (("quiet", console.Quiet), ("verbose", console.Verbose))
    ]

    @functools.wraps(func)
    def command(*args: Any, quiet: bool = False, verbose: bool = False, **kwargs: Any) -> Any:
        if not quiet or "rich.console" in sys.modules:  # -q prints nothing, loads no rich
            import rich.console

            setattr(rich.console.Console, "on_broken_pipe", _reader_gone)  # noqa: B010
        console.set_verbosity(quiet, verbose)
        if sys.stdout is not sys.__stdout__ or sys.stdout is None:  # captured (tests, API)
            return console.guarded(func, *args, **kwargs)
        stdout = sys.stdout = _Stdout(sys.stdout)
        try:
            return console.guarded(func, *args, **kwargs)
        finally:
            sys.stdout = stdout.stream
            if stdout.error is not None:
                reason = stdout.error.strerror or str(stdout.error)
                console.warn(f"stdout: cannot write ({reason.lower()}); the rest was not printed")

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
