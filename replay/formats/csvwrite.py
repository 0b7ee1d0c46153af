"""CSV writing: ISO ``...Z`` times and floats that parse back to the same bits."""

from __future__ import annotations

import csv
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from replay.atomic import atomic_file
from replay.formats.times import format_times

#: The value formats an input can have (``timeseries._value_format``): ``.Nf`` / ``.Ne``,
#: N ≤ 20; anything else (a crafted provenance value) falls back to ``repr``.
_SPEC = re.compile(r"\.(1?\d|20)[fe]")


def format_floats(x: np.ndarray, spec: str | None = None) -> list[str]:
    """Text of each float64 that parses back to the same bits: ``format(v, spec)`` when that
    round-trips for every value (how the input was written), else ``repr``."""
    values = np.asarray(x, dtype=float).tolist()
    if spec and _SPEC.fullmatch(spec):
        fmt = f"{{:{spec}}}".format
        text = list(map(fmt, values))
        if np.array_equal(np.array(text, dtype=float), np.asarray(x, dtype=float)):
            return text
    return list(map(repr, values))


def write_csv(
    path: str | Path,
    t: npt.ArrayLike,
    columns: dict[str, np.ndarray],
    time_digits: int | None = None,
    extra: dict[str, list[str]] | None = None,
    value_format: str | None = None,
    force: bool = False,
) -> Path:
    """A CSV ``time,<columns>`` with ISO ``...Z`` times and exactly round-tripping floats
    (:func:`format_floats`), written atomically (:func:`replay.atomic.atomic_file`, its rows
    counted back before it is published; an existing ``path`` only with ``force``)."""
    path = Path(path)
    cols: list[list[str]] = [format_times(t, time_digits).tolist()]
    header = ["time"]
    for name, text in (extra or {}).items():
        header.append(name)
        cols.append(list(text))
    for name, values in columns.items():
        header.append(name)
        cols.append(format_floats(values, value_format))
    with atomic_file(path, force=force, text=True, verify=rows_check(len(cols[0]))) as out:
        writer = csv.writer(out.file, lineterminator="\n")  # quotes names with , " or newlines
        writer.writerow(header)
        writer.writerows(zip(*cols, strict=True))
    return path


def rows_check(rows: int) -> Callable[[Path], None]:
    """A check for :func:`replay.atomic.atomic_file`: the CSV has a header and ``rows`` rows
    (counted by the ``csv`` reader, so quoted fields with line breaks count once)."""

    def check(path: Path) -> None:
        with open(path, newline="", encoding="utf-8") as f:
            found = sum(1 for _ in csv.reader(f)) - 1
        if found != rows:
            raise ValueError(f"{path}: {found} rows read back, {rows} written")

    return check
