"""CSV writing: ISO ``...Z`` times and floats that parse back to the same bits."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from replay.formats.times import format_times


def format_floats(x: np.ndarray, spec: str | None = None) -> list[str]:
    """Text of each float64 that parses back to the same bits: ``format(v, spec)`` when that
    round-trips for every value (how the input was written), else ``repr``."""
    values = np.asarray(x, dtype=float).tolist()
    if spec:
        fmt = f"{{:{spec}}}".format
        text = list(map(fmt, values))
        if np.array_equal(np.array(text, dtype=float), np.asarray(x, dtype=float)):
            return text
    return list(map(repr, values))


def write_csv(
    path: str | Path,
    t,
    columns: dict[str, np.ndarray],
    time_digits: int | None = None,
    extra: dict[str, list[str]] | None = None,
    value_format: str | None = None,
) -> Path:
    """A CSV ``time,<columns>`` with ISO ``...Z`` times and exactly round-tripping floats
    (:func:`format_floats`), written to a temporary name and renamed."""
    path = Path(path)
    cols = [format_times(t, time_digits).tolist()]
    header = ["time"]
    for name, values in (extra or {}).items():
        header.append(name)
        cols.append(list(values))
    for name, values in columns.items():
        header.append(name)
        cols.append(format_floats(values, value_format))
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", newline="") as f:
            f.write(",".join(header) + "\n")
            f.writelines(",".join(row) + "\n" for row in zip(*cols, strict=True))
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
