"""The command line's conversion of plain option values (replay.cli.PlainValue) against typer's
own (its pydantic TypeAdapters): the same value of the same type for every text it converts,
typer's result and message for everything it leaves to typer."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer._click.exceptions import BadParameter
from typer._coercion import build_runtime_param, resolve_type_descriptor
from typer.models import OptionInfo

from replay import cli

TYPES = (str, bool, float, int, Path)

#: spellings at the edges of the two parsers (signs, exponents, digits, spaces, words)
TEXTS = [
    *("0", "-0", "+0", "007", "1.", ".5", "-.5", "1.e5", "1e3", "1E-3", "1e+308", "1e309"),
    *("1e400", "-1e400", "1e-400", "4.9e-324", "2.2250738585072014e-308", "0.1", "00.5"),
    *("9007199254740993", "123456789012345678", "1111111111111111111", "1" * 40, "-" + "9" * 18),
    *("1_000", " 1", "1 ", "inf", "-inf", "nan", "NaN", "", "-", "e3", "1e", "0x10", "٣", "1,5"),
    *("a", "a//b", "./x", "~/x", "a b", "/tmp/x.mcap", "x\0y"),
]

NUMERIC = st.text(alphabet="0123456789.eE+-_ ", max_size=12)


def _typer(annotation: type, value: Any) -> Any:
    own = build_runtime_param(resolve_type_descriptor(annotation, OptionInfo()))
    try:
        return own._coerce_value(value, param=None, ctx=None)
    except BadParameter as exc:
        return ("error", str(exc))


def _plain(annotation: type, value: Any) -> Any:
    descriptor = resolve_type_descriptor(annotation, OptionInfo())
    ours = cli.PlainValue(descriptor.parameter_info, annotation, descriptor)
    try:
        return ours._coerce_value(value, param=None, ctx=None)
    except BadParameter as exc:
        return ("error", str(exc))


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):  # bit for bit: -0.0, nan, inf
        return math.copysign(1, a) == math.copysign(1, b) and (
            a == b or (math.isnan(a) and math.isnan(b))
        )
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("annotation", TYPES)
@pytest.mark.parametrize("text", TEXTS)
def test_plain_value_as_typer_converts_it(annotation, text):
    assert _same(_plain(annotation, text), _typer(annotation, text))


@pytest.mark.parametrize(
    ("annotation", "default"),
    [(float, 60.0), (float, 1e4), (int, 9090), (Path, Path("out")), (bool, False), (bool, True)],
)
def test_defaults_pass_as_typer_passes_them(annotation, default):
    assert _same(_plain(annotation, default), _typer(annotation, default))


@settings(max_examples=300, deadline=None)
@given(text=NUMERIC, annotation=st.sampled_from([float, int]))
def test_numbers_as_typer_reads_them(text, annotation):
    assert _same(_plain(annotation, text), _typer(annotation, text))


@settings(max_examples=200, deadline=None)
@given(text=st.from_regex(cli._FLOAT, fullmatch=True))
def test_every_text_the_fast_path_takes_reads_as_typer_reads_it(text):
    """Each float the fast path converts itself (not handed to typer) is typer's float."""
    assert cli.plain_value(float, text) is not None
    assert _same(cli.plain_value(float, text), _typer(float, text))


@pytest.mark.parametrize("name", list(cli.COMMANDS))
def test_every_option_of_every_command_uses_it(name):
    """Every parameter of every command (``-h`` included) converts through PlainValue: no
    command builds a pydantic adapter for a value typed as expected."""
    command = cli.load(name)
    params = command.get_params(command.make_context(name, ["-h"], resilient_parsing=True))
    assert {p.name: type(p.get_runtime_param()).__name__ for p in params} == {
        p.name: "PlainValue" for p in params
    }
