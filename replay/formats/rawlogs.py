"""Raw telemetry files: parsers (with errors naming file, line and field) and writers.

Formats (docs/ingest.md): ``mag.csv`` (time,bx,by,bz nT, sensor frame), ``gyro.csv``
(time,wx,wy,wz rad/s, body frame), TLE files, ephemeris CSV (time,x,y,z[,vx,vy,vz] km, km/s,
Greenwich), CCSDS OEM in KVN form, and ``spacecraft.toml`` (→ :class:`Spacecraft`).

CSV files may use comma, semicolon or tab delimiters and ``#`` comment lines. Times are
ISO-8601 (``Z``, an offset or none = UTC), UNIX seconds, seconds from an epoch, or GPS seconds
(GPS − UTC leap seconds removed). Numbers are parsed to the correctly rounded float64, time
stamps to the exact nanosecond, so a CSV written back with ``repr`` floats reproduces them.
"""

from __future__ import annotations

import difflib
import io
import re
import tomllib
from dataclasses import dataclass, field
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from estimator.astro.frames import nominal_matrix, quat_to_matrix, teme_to_greenwich
from estimator.astro.timescale import NS, parse_iso
from estimator.environment import orbit as orbit_mod
from estimator.spacecraft import (
    AtmosphereIndices,
    FlightMode,
    Mode,
    Point,
    Spacecraft,
    inertia_ratios,
)

MAG_UNITS: dict[str, float] = {"nT": 1.0, "uT": 1e3, "µT": 1e3, "G": 1e5, "T": 1e9}
TIME_FORMATS = ("iso", "unix", "epoch", "gps")
MAX_FIELD_NT = 100_000.0
GPS_EPOCH = np.datetime64("1980-01-06T00:00:00", "ns")

# GPS − UTC (s) from each UTC date on (IERS Bulletin C; no leap second announced after 2017).
GPS_UTC_LEAPS: tuple[tuple[str, int], ...] = (
    ("1981-07-01", 1),
    ("1982-07-01", 2),
    ("1983-07-01", 3),
    ("1985-07-01", 4),
    ("1988-01-01", 5),
    ("1990-01-01", 6),
    ("1991-01-01", 7),
    ("1992-07-01", 8),
    ("1993-07-01", 9),
    ("1994-07-01", 10),
    ("1996-01-01", 11),
    ("1997-07-01", 12),
    ("1999-01-01", 13),
    ("2006-01-01", 14),
    ("2009-01-01", 15),
    ("2012-07-01", 16),
    ("2015-07-01", 17),
    ("2017-01-01", 18),
)
_LEAP_UTC_NS = np.array([np.datetime64(d, "ns").astype("int64") for d, _ in GPS_UTC_LEAPS])
_LEAP_VALUE = np.array([k for _, k in GPS_UTC_LEAPS], dtype=np.int64)
_SEC = 10**9

KINDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # kind: (required value columns, optional value columns); "time" is always required
    "mag": (("bx", "by", "bz"), ()),
    "gyro": (("wx", "wy", "wz"), ()),
    "ephemeris": (("x", "y", "z"), ("vx", "vy", "vz")),
}


class RawLogError(ValueError):
    """Bad input: the message names the file, the line and the field when they are known."""

    def __init__(
        self, file: str | Path, message: str, line: int | None = None, field: str | None = None
    ) -> None:
        self.file, self.line, self.field, self.reason = str(file), line, field, message
        where = self.file + (f", line {line}" if line is not None else "")
        what = f"field {field!r}: " if field else ""
        super().__init__(f"{where}: {what}{message}")


# --------------------------------------------------------------------------------------
# Time scales
# --------------------------------------------------------------------------------------


def gps_minus_utc(t) -> np.ndarray:
    """GPS − UTC in whole seconds at UTC instants ``t`` (0 before 1981-07-01)."""
    ns = np.asarray(t, dtype=NS).view("int64")
    k = np.searchsorted(_LEAP_UTC_NS, ns, side="right")
    return np.where(k > 0, _LEAP_VALUE[np.maximum(k - 1, 0)], 0)


def gps_to_utc(gps_ns) -> np.ndarray:
    """GPS time (ns since 1980-01-06, no leap seconds) to UTC ``datetime64[ns]``."""
    gps_ns = np.asarray(gps_ns, dtype=np.int64)
    continuous = GPS_EPOCH.astype("int64") + gps_ns  # UTC + (GPS − UTC)
    thresholds = _LEAP_UTC_NS + _LEAP_VALUE * _SEC  # each leap date on the GPS scale
    k = np.searchsorted(thresholds, continuous, side="right")
    offset = np.where(k > 0, _LEAP_VALUE[np.maximum(k - 1, 0)], 0)
    return (continuous - offset * _SEC).view(NS)


def utc_to_gps(t) -> np.ndarray:
    """UTC ``datetime64[ns]`` to GPS ns since 1980-01-06 (inverse of :func:`gps_to_utc`)."""
    ns = np.asarray(t, dtype=NS).view("int64")
    return ns - GPS_EPOCH.astype("int64") + gps_minus_utc(t) * _SEC


def _decimal_ns(text: str) -> int:
    """Decimal seconds text (``1174478400.25``, ``-3``, ``1.2e3``) to exact integer ns."""
    value = Decimal(text.strip())
    if not value.is_finite():
        raise InvalidOperation
    return int(value.scaleb(9).to_integral_value(ROUND_HALF_EVEN))


_DECIMAL_RE = r"^(?P<sign>[+-]?)(?P<int>\d+)(?:\.(?P<frac>\d{0,9}))?$"


def _seconds_column_ns(col: pa.Array) -> np.ndarray | None:
    """Vectorized exact decimal-seconds → ns; None if some value needs the general parser."""
    if pc.any(pc.invert(pc.match_substring_regex(col, _DECIMAL_RE))).as_py():
        return None
    parts = pc.extract_regex(col, _DECIMAL_RE)
    whole = _numpy(pc.cast(parts.field("int"), pa.int64()), np.int64)
    frac = pc.utf8_rpad(parts.field("frac"), width=9, padding="0")
    frac = _numpy(pc.cast(frac, pa.int64()), np.int64)
    sign = np.where(_numpy(pc.cast(pc.equal(parts.field("sign"), "-"), pa.int8()), np.int8), -1, 1)
    return sign * (whole * _SEC + frac)


def format_times(t, digits: int | None = None) -> np.ndarray:
    """ISO-8601 ``...Z`` strings with ``digits`` sub-second digits (None: the fewest of
    0, 3, 6, 9 that represent every time stamp exactly); more digits are used if needed."""
    ns = np.asarray(t, dtype=NS).view("int64")
    rem = ns % _SEC
    exact = next(d for d in (0, 3, 6, 9) if not np.any(rem % 10 ** (9 - d)))
    if digits is None or np.any(rem % 10 ** (9 - min(max(digits, 0), 9))):
        digits = exact
    base = np.datetime_as_string(ns.view(NS), unit="ns")  # ...T12:00:02.500000000
    width = 19 + (digits + 1 if digits else 0)  # YYYY-MM-DDTHH:MM:SS[.fff...]
    return np.char.add(base.astype(f"U{width}"), "Z")


def iso_text(t) -> str:
    """One time stamp as ISO-8601 ``...Z`` with just the sub-second digits it needs."""
    return str(format_times(np.atleast_1d(t))[0])


# --------------------------------------------------------------------------------------
# CSV time series
# --------------------------------------------------------------------------------------


@dataclass
class TimeSeries:
    """A parsed CSV time series; ``values`` columns in the order of ``names``.

    ``lines`` holds each row's line number in the file; ``time_digits`` the sub-second digits
    of ISO time stamps and ``value_format`` the common format of the values (``.3f``, ``.9e``)
    if they share one (both used to write the file back identically); ``sorted_count`` and
    ``duplicates_removed`` say what ``sort`` / ``dedupe`` changed.
    """

    path: Path
    t: np.ndarray
    names: tuple[str, ...]
    values: np.ndarray
    lines: np.ndarray
    time_format: str = "iso"
    time_digits: int | None = None
    value_format: str | None = None
    units: str = ""
    sorted_count: int = 0
    duplicates_removed: int = 0
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t)


def parse_columns_option(text: str | None) -> dict[str, str]:
    """``time=t,bx=Bx`` → ``{"time": "t", "bx": "Bx"}`` (canonical name → file column)."""
    if not text:
        return {}
    out = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ValueError(f"--columns: expected NAME=COLUMN pairs, got {item!r}")
        out[key.strip()] = value.strip()
    return out


def _delimiter(header: str) -> str:
    counts = {d: header.count(d) for d in (",", ";", "\t")}
    best = max(counts, key=counts.get)
    return best if counts[best] else ","


def _data_lines(
    path: Path, raw: bytes, filtered: bool = False
) -> tuple[int, str, np.ndarray | None, bytes]:
    """(header line number, header, line numbers of the data rows or None when they simply
    follow the header, the data rows as bytes). Comment and blank lines are dropped."""
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    data = raw.rstrip(b"\r\n")
    simple = not filtered and b"#" not in data and b"\n\n" not in data and b"\n\r\n" not in data
    if simple and data[:1] not in (b"\n", b"\r", b" ", b"\t"):
        head, _, body = data.partition(b"\n")
        return 1, _decode(path, head).rstrip("\r"), None, body + b"\n" if body else b""
    lines = _decode(path, raw).splitlines()
    kept = [(k, s) for k, s in enumerate(lines, 1) if s.strip() and not s.lstrip().startswith("#")]
    if not kept:
        return 0, "", np.empty(0, np.int64), b""
    numbers = np.array([k for k, _ in kept[1:]], dtype=np.int64)
    return kept[0][0], kept[0][1], numbers, "\n".join(s for _, s in kept[1:]).encode()


def _decode(path: Path, data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RawLogError(path, f"not UTF-8 text (byte {exc.start})") from None


def read_timeseries(
    path: str | Path,
    kind: str,
    *,
    time_format: str = "iso",
    time_epoch: str | None = None,
    columns: dict[str, str] | None = None,
    units: str | None = None,
    sort: bool = False,
    dedupe: bool = False,
    max_field_nt: float = MAX_FIELD_NT,
) -> TimeSeries:
    """Parse a CSV time series: ``kind`` is ``"mag"``, ``"gyro"`` or ``"ephemeris"``.

    ``columns`` maps canonical names (``time``, ``bx``, ...) to the file's column names.
    Magnetometer values are converted from ``units`` to nT. Raises :class:`RawLogError`
    naming the file, the line and the field for anything that does not fit.
    """
    path = Path(path)
    if time_format not in TIME_FORMATS:
        raise ValueError(f"time format {time_format!r}: expected one of {', '.join(TIME_FORMATS)}")
    if time_format == "epoch" and not time_epoch:
        raise RawLogError(path, "--time-format epoch needs --time-epoch ISO-8601")
    required, optional = KINDS[kind]
    mapping = {"time": "time", **{c: c for c in required + optional}, **(columns or {})}
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise RawLogError(path, f"cannot read file ({exc.strerror})") from exc
    if not raw.strip():
        raise RawLogError(path, "empty file: expected a header line and data rows")
    header_line, header, numbers, body = _data_lines(path, raw)
    if not header:
        raise RawLogError(path, "empty file: only comments, no header line")
    delim = _delimiter(header)
    names = [h.strip() for h in header.split(delim)]
    lower = {n.lower(): k for k, n in enumerate(names)}
    index: dict[str, int] = {}
    for canon in ("time", *required, *optional):
        wanted = mapping.get(canon, canon)
        k = lower.get(wanted.lower())
        if k is None:
            if canon in optional:
                continue
            close = difflib.get_close_matches(wanted.lower(), list(lower), n=1)
            hint = [names[lower[close[0]]]] if close else []
            raise RawLogError(
                path,
                f"missing column {wanted!r} (header has {', '.join(names)})"
                + (f"; did you mean {hint[0]!r}? " if hint else "; ")
                + f"map it with --columns {canon}=NAME",
                line=header_line,
                field=wanted,
            )
        index[canon] = k
    present_optional = [c for c in optional if c in index]
    if 0 < len(present_optional) < len(optional):
        missing = [mapping[c] for c in optional if c not in index]
        raise RawLogError(
            path,
            f"columns {', '.join(missing)} missing: give all of {', '.join(optional)} or none",
            line=header_line,
            field=missing[0],
        )
    value_names = tuple(required) + tuple(present_optional)
    if not body.strip():
        raise RawLogError(path, "no data rows after the header", line=header_line)
    if numbers is None:
        n_rows = body.count(b"\n")
        numbers = np.arange(header_line + 1, header_line + 1 + n_rows, dtype=np.int64)
    ctx = _Ctx(path, names, numbers, index, delim, time_format, time_epoch)
    try:
        t_ns, values, digits = _fast_parse(ctx, body, value_names)
    except _FallbackError:
        _, _, ctx.numbers, body = _data_lines(path, raw, filtered=True)
        t_ns, values, digits = _slow_parse(ctx, _decode(path, body), value_names)
    numbers = ctx.numbers
    ts = TimeSeries(path, t_ns.view(NS), value_names, values, numbers, time_format, digits)
    ts.value_format = _value_format(body, ctx, value_names)
    _check_values(ts, ctx)
    if kind == "mag":
        unit = units or "nT"
        if unit not in MAG_UNITS:
            raise RawLogError(path, f"unknown units {unit!r}: expected one of nT, uT, G, T")
        ts.units = "nT"
        if MAG_UNITS[unit] != 1.0:
            ts.values = ts.values * MAG_UNITS[unit]
        _check_magnitude(ts, ctx, max_field_nt, unit)
    elif kind == "gyro":
        ts.units = "rad/s"
    _check_times(ts, ctx, sort, dedupe)
    return ts


_FORMATS = (
    (re.compile(r"^[+-]?\d+\.(\d+)$"), "f"),
    (re.compile(r"^[+-]?\d\.(\d+)e[+-]\d\d+$"), "e"),
)


def _value_format(body: bytes, ctx: _Ctx, value_names: tuple[str, ...]) -> str | None:
    """The common ``format`` spec of the value cells (``.3f``, ``.9e``), judged on the first
    1000 rows; None when they differ or are free-form."""
    found = set()
    cols = [ctx.index[c] for c in value_names]
    head = body[: 1 << 17]
    if len(head) < len(body):
        head = head[: head.rfind(b"\n")]
    for row in head.decode("utf-8", "replace").splitlines()[:1000]:
        cells = row.split(ctx.delim)
        for k in cols:
            cell = cells[k].strip() if k < len(cells) else ""
            spec = next(
                (f".{len(m.group(1))}{kind}" for rx, kind in _FORMATS if (m := rx.match(cell))),
                None,
            )
            found.add(spec)
            if spec is None or len(found) > 1:
                return None
    return found.pop() if found else None


class _FallbackError(Exception):
    """The vectorized parser could not handle the file; use the line-by-line one."""


@dataclass
class _Ctx:
    path: Path
    names: list[str]
    numbers: np.ndarray
    index: dict[str, int]
    delim: str
    time_format: str
    time_epoch: str | None

    def field_name(self, canon: str) -> str:
        return self.names[self.index[canon]]

    def epoch_ns(self) -> int:
        if self.time_format == "unix":
            return 0
        if self.time_format == "gps":
            return 0
        try:
            return int(parse_iso(self.time_epoch).astype("int64"))
        except ValueError as exc:
            raise RawLogError(self.path, f"--time-epoch: {exc}") from exc


def _finish_times(ctx: _Ctx, ns: np.ndarray) -> np.ndarray:
    if ctx.time_format == "gps":
        return gps_to_utc(ns).view("int64")
    return ns + ctx.epoch_ns()


def _fast_parse(
    ctx: _Ctx, body: bytes, value_names: tuple[str, ...]
) -> tuple[np.ndarray, np.ndarray, int | None]:
    cols = {ctx.names[ctx.index[c]]: c for c in ("time", *value_names)}
    if len(cols) != 1 + len(value_names) or len(set(ctx.names)) != len(ctx.names):
        raise _FallbackError
    types = {name: pa.float64() for name, c in cols.items() if c != "time"}
    types[ctx.field_name("time")] = pa.string()
    try:
        table = pacsv.read_csv(
            io.BytesIO(body),
            read_options=pacsv.ReadOptions(column_names=ctx.names, block_size=1 << 24),
            parse_options=pacsv.ParseOptions(delimiter=ctx.delim),
            convert_options=pacsv.ConvertOptions(
                column_types=types,
                include_columns=list(cols),
                null_values=[],
                strings_can_be_null=False,
            ),
        )
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        raise _FallbackError from exc
    if table.num_rows != len(ctx.numbers):
        raise _FallbackError
    tcol = table.column(ctx.field_name("time")).combine_chunks()
    digits = None
    if ctx.time_format == "iso":
        ts = None
        for unit in (pa.timestamp("ns", tz="UTC"), pa.timestamp("ns")):
            try:
                ts = pc.cast(tcol, unit)
                break
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
                continue
        if ts is None:
            raise _FallbackError
        t_ns = _numpy(ts.view(pa.int64()), np.int64)
        digits = _iso_digits(tcol)
    else:
        ns = _seconds_column_ns(tcol)
        if ns is None:
            raise _FallbackError
        t_ns = _finish_times(ctx, ns)
    values = np.column_stack(
        [_numpy(table.column(ctx.field_name(c)).combine_chunks(), float) for c in value_names]
    ).astype(float)
    return t_ns, values, digits


def _numpy(arr: pa.Array, dtype) -> np.ndarray:
    """A null-free fixed-width arrow array as numpy, without going through pandas."""
    if arr.null_count:
        raise _FallbackError
    dtype = np.dtype(dtype)
    return np.frombuffer(
        arr.buffers()[1], dtype=dtype, count=len(arr), offset=arr.offset * dtype.itemsize
    )


_FRACTION = re.compile(r"T\d\d:\d\d:\d\d(?:\.(\d*))?")


def _iso_digits(tcol: pa.Array) -> int:
    """Most sub-second digits among the ISO strings (one string per (length, '.' position))."""
    lengths = _numpy(pc.utf8_length(tcol), np.int32)
    dots = _numpy(pc.find_substring(tcol, "."), np.int32)
    _, first = np.unique(lengths.astype(np.int64) * 1024 + dots + 1, return_index=True)
    digits = 0
    for k in first.tolist():
        m = _FRACTION.search(tcol[k].as_py())
        digits = max(digits, len(m.group(1) or "") if m else 0)
    return digits


def _slow_parse(
    ctx: _Ctx, body: str, value_names: tuple[str, ...]
) -> tuple[np.ndarray, np.ndarray, int | None]:
    rows = body.split("\n")
    if rows and rows[-1] == "":
        rows.pop()
    n = len(rows)
    t_ns = np.empty(n, np.int64)
    values = np.empty((n, len(value_names)))
    width = len(ctx.names)
    it = ctx.index["time"]
    vidx = [ctx.index[c] for c in value_names]
    digits = 0
    for k, row in enumerate(rows):
        line = int(ctx.numbers[k])
        cells = row.rstrip("\r").split(ctx.delim)
        if len(cells) != width:
            raise RawLogError(
                ctx.path,
                f"expected {width} fields ({', '.join(ctx.names)}), got {len(cells)}",
                line,
            )
        cell = cells[it].strip()
        try:
            if ctx.time_format == "iso":
                t_ns[k] = int(parse_iso(cell).astype("int64"))
                m = re.search(r"T\d\d:\d\d:\d\d\.(\d*)", cell)
                digits = max(digits, len(m.group(1)) if m else 0)
            else:
                t_ns[k] = _decimal_ns(cell)
        except (ValueError, InvalidOperation):
            expected = (
                "an ISO-8601 time such as 2007-03-21T12:00:02.500Z"
                if ctx.time_format == "iso"
                else f"a number of seconds ({ctx.time_format} time)"
            )
            raise RawLogError(
                ctx.path, f"expected {expected}, got {cell!r}", line, ctx.field_name("time")
            ) from None
        for j, (c, vi) in enumerate(zip(value_names, vidx, strict=True)):
            cell = cells[vi].strip()
            try:
                values[k, j] = float(cell)
            except ValueError:
                raise RawLogError(
                    ctx.path, f"expected a number, got {cell!r}", line, ctx.field_name(c)
                ) from None
    if ctx.time_format != "iso":
        t_ns = _finish_times(ctx, t_ns)
    return t_ns, values, digits if ctx.time_format == "iso" else None


def _check_values(ts: TimeSeries, ctx: _Ctx) -> None:
    bad = ~np.isfinite(ts.values)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise RawLogError(
            ts.path,
            f"expected a finite number, got {ts.values[k, j]!r}",
            int(ts.lines[k]),
            ctx.field_name(ts.names[j]),
        )


def _check_magnitude(ts: TimeSeries, ctx: _Ctx, limit: float, unit: str) -> None:
    norm = np.linalg.norm(ts.values, axis=1)
    big = np.flatnonzero(norm > limit)
    if len(big):
        k = int(big[0])
        raise RawLogError(
            ts.path,
            f"|B| = {norm[k]:.1f} nT exceeds {limit:.0f} nT ({len(big)} samples); "
            f"the file was read as {unit}: wrong --units? (or raise --max-field)",
            int(ts.lines[k]),
            "|B|",
        )


def _check_times(ts: TimeSeries, ctx: _Ctx, sort: bool, dedupe: bool) -> None:
    ns = ts.t.view("int64")
    name = ctx.field_name("time")
    back = np.flatnonzero(np.diff(ns) < 0)
    if len(back):
        if not sort:
            k = int(back[0]) + 1
            raise RawLogError(
                ts.path,
                f"time goes backwards: {iso_text(ts.t[k])} after "
                f"{iso_text(ts.t[k - 1])} (line {ts.lines[k - 1]}); "
                f"{len(back)} such steps (use --sort)",
                int(ts.lines[k]),
                name,
            )
        order = np.argsort(ns, kind="stable")
        ts.sorted_count = int(np.count_nonzero(order != np.arange(len(order))))
        ts.t, ts.values, ts.lines = ts.t[order], ts.values[order], ts.lines[order]
        ns = ts.t.view("int64")
        ts.notes.append(f"{ts.path.name}: sorted by time, {ts.sorted_count} samples moved")
    dup = np.flatnonzero(np.diff(ns) == 0)
    if len(dup):
        if not dedupe:
            k = int(dup[0]) + 1
            raise RawLogError(
                ts.path,
                f"duplicated time {iso_text(ts.t[k])} (also on line "
                f"{ts.lines[k - 1]}); {len(dup)} duplicates (use --dedupe)",
                int(ts.lines[k]),
                name,
            )
        keep = np.ones(len(ns), bool)
        keep[dup + 1] = False
        differ = int(np.count_nonzero(np.any(ts.values[dup + 1] != ts.values[dup], axis=1)))
        ts.t, ts.values, ts.lines = ts.t[keep], ts.values[keep], ts.lines[keep]
        ts.duplicates_removed = len(dup)
        ts.notes.append(
            f"{ts.path.name}: {len(dup)} duplicated time stamps removed (first kept"
            + (f"; {differ} had different values)" if differ else ")")
        )


# --------------------------------------------------------------------------------------
# Orbit files
# --------------------------------------------------------------------------------------


@dataclass
class OrbitInput:
    """A parsed orbit file: ``orbit.state(t)`` → Greenwich r (m), Earth-relative v (m/s)."""

    path: Path
    kind: str  # "tle", "ephemeris" or "oem"
    orbit: Any
    epochs: np.ndarray  # TLE epochs, or the first and last ephemeris instants
    frame: str = "GREENWICH"
    notes: list[str] = field(default_factory=list)


def read_tle(path: str | Path) -> OrbitInput:
    """A TLE file (2- or 3-line sets, several allowed); checksum errors name the line."""
    path = Path(path)
    text = _read_text(path)
    try:
        tles = orbit_mod.parse_tle_text(text)
    except ValueError as exc:
        m = re.match(r"TLE line (\d+): (.*)", str(exc))
        if m:
            raise RawLogError(path, m.group(2), int(m.group(1))) from None
        raise RawLogError(path, str(exc)) from None
    if not tles:
        raise RawLogError(path, "no TLE found (expected lines starting '1 ' and '2 ')")
    try:
        orb = orbit_mod.TleOrbit(tles)
    except ValueError as exc:
        raise RawLogError(path, str(exc)) from None
    return OrbitInput(path, "tle", orb, orb.epochs, "TEME")


def read_ephemeris_csv(path: str | Path, columns: dict[str, str] | None = None) -> OrbitInput:
    """Ephemeris CSV ``time,x,y,z[,vx,vy,vz]`` (km, km/s, Greenwich frame)."""
    ts = read_timeseries(path, "ephemeris", columns=columns)
    if len(ts) < 2:
        raise RawLogError(ts.path, "an ephemeris needs at least 2 rows")
    r = ts.values[:, :3] * 1e3
    v = ts.values[:, 3:6] * 1e3 if ts.values.shape[1] == 6 else None
    orb = orbit_mod.EphemerisOrbit(ts.t, r, v)
    return OrbitInput(ts.path, "ephemeris", orb, ts.t[[0, -1]])


_OEM_TIME_SYSTEMS = ("UTC", "TAI", "GPS", "TT")
_CELESTIAL = ("EME2000", "GCRF", "ICRF", "J2000")


def read_oem(path: str | Path) -> OrbitInput:
    """CCSDS OEM 2.0, KVN form. ``REF_FRAME`` ITRF/ITRF-xx/ITRFxxxx (= Greenwich, polar
    motion neglected), TEME (rotated by GMST), EME2000/GCRF/ICRF (IAU 2006/2000A via pyerfa,
    UT1 = UTC, no polar motion). ``TIME_SYSTEM`` UTC, TAI, GPS or TT."""
    path = Path(path)
    lines = _read_text(path).splitlines()
    segments: list[dict[str, Any]] = []
    meta: dict[str, str] | None = None
    seg: dict[str, Any] | None = None
    in_cov = False
    for number, raw_line in enumerate(lines, 1):
        line = raw_line.strip()
        if not line or line.startswith("COMMENT"):
            continue
        if line == "META_START":
            meta, seg = {"_line": str(number)}, None
            continue
        if line == "META_STOP":
            if meta is None:
                raise RawLogError(path, "META_STOP without META_START", number)
            seg = {"meta": meta, "t": [], "rv": [], "lines": []}
            segments.append(seg)
            meta = None
            continue
        if line == "COVARIANCE_START":
            in_cov = True
            continue
        if line == "COVARIANCE_STOP":
            in_cov = False
            continue
        if in_cov:
            continue
        if meta is not None:
            key, eq, value = line.partition("=")
            if not eq:
                raise RawLogError(
                    path, f"expected KEY = VALUE in the metadata, got {line!r}", number
                )
            meta[key.strip()] = value.strip()
            meta[f"_line {key.strip()}"] = str(number)
            continue
        if "=" in line:
            if seg is None:
                continue  # header keywords (CCSDS_OEM_VERS, CREATION_DATE, ORIGINATOR)
            raise RawLogError(path, f"unexpected keyword line {line!r} in a data block", number)
        if seg is None:
            raise RawLogError(path, "ephemeris data line before any META_START/META_STOP", number)
        cells = line.split()
        if len(cells) not in (7, 10):
            raise RawLogError(
                path,
                f"expected EPOCH X Y Z X_DOT Y_DOT Z_DOT [accelerations], got {line!r}",
                number,
            )
        try:
            seg["t"].append(_ccsds_epoch_ns(cells[0]))
        except ValueError:
            raise RawLogError(path, f"bad epoch {cells[0]!r}", number, "EPOCH") from None
        row = []
        for name, cell in zip(("X", "Y", "Z", "X_DOT", "Y_DOT", "Z_DOT"), cells[1:7], strict=True):
            try:
                value = float(cell)
            except ValueError:
                raise RawLogError(path, f"expected a number, got {cell!r}", number, name) from None
            if not np.isfinite(value):
                raise RawLogError(path, f"expected a finite number, got {cell!r}", number, name)
            row.append(value)
        seg["rv"].append(row)
        seg["lines"].append(number)
    if meta is not None:
        raise RawLogError(path, "META_START without META_STOP", int(meta["_line"]))
    if not any(s["t"] for s in segments):
        raise RawLogError(path, "no ephemeris data lines (is this a CCSDS OEM in KVN form?)")
    ts, rs, vs, frames = [], [], [], []
    for s in segments:
        if not s["t"]:
            continue
        m = s["meta"]
        mline = int(m["_line"])
        for key in ("REF_FRAME", "TIME_SYSTEM", "CENTER_NAME"):
            if key not in m:
                raise RawLogError(path, f"missing {key} in the metadata block", mline, key)
        if m["CENTER_NAME"].upper() != "EARTH":
            raise RawLogError(
                path,
                f"CENTER_NAME {m['CENTER_NAME']!r}: only EARTH is supported",
                int(m["_line CENTER_NAME"]),
                "CENTER_NAME",
            )
        system = m["TIME_SYSTEM"].upper()
        if system not in _OEM_TIME_SYSTEMS:
            raise RawLogError(
                path,
                f"TIME_SYSTEM {system!r} not supported: expected {', '.join(_OEM_TIME_SYSTEMS)}",
                int(m["_line TIME_SYSTEM"]),
                "TIME_SYSTEM",
            )
        t = _to_utc(np.array(s["t"], dtype=np.int64), system)
        rv = np.array(s["rv"]) * 1e3
        frame = m["REF_FRAME"].upper()
        r, v = _to_greenwich(path, int(m["_line REF_FRAME"]), frame, t, rv[:, :3], rv[:, 3:])
        ts.append(t)
        rs.append(r)
        vs.append(v)
        frames.append(frame)
    t = np.concatenate(ts)
    step = np.diff(t.view("int64"))
    if np.any(step <= 0):
        k = int(np.flatnonzero(step <= 0)[0]) + 1
        line = [n for s in segments for n in s["lines"]][k]
        raise RawLogError(path, "epochs must increase (segments must not overlap)", line, "EPOCH")
    orb = orbit_mod.EphemerisOrbit(t, np.concatenate(rs), np.concatenate(vs))
    return OrbitInput(path, "oem", orb, t[[0, -1]], "/".join(dict.fromkeys(frames)))


def _ccsds_epoch_ns(text: str) -> int:
    """CCSDS epoch ``YYYY-MM-DDThh:mm:ss[.d]`` or day-of-year ``YYYY-DDDThh:mm:ss[.d]`` → ns."""
    m = re.fullmatch(r"(\d{4})-(\d{3})(T.*)?", text)
    if m:
        year, doy = np.datetime64(m.group(1), "D"), int(m.group(2))
        days_in_year = int((np.datetime64(int(m.group(1)) + 1 - 1970, "Y") - year).astype(int))
        if not 1 <= doy <= days_in_year:
            raise ValueError(f"day of year {doy} out of range in {text!r}")
        text = str(year + np.timedelta64(doy - 1, "D")) + (m.group(3) or "")
    return int(parse_iso(text).astype("int64"))


def _to_utc(ns: np.ndarray, system: str) -> np.ndarray:
    if system == "UTC":
        return ns.view(NS)
    if system == "GPS":
        return gps_to_utc(ns - GPS_EPOCH.astype("int64"))
    tai = ns - (32_184_000_000 if system == "TT" else 0)
    # TAI − UTC = GPS − UTC + 19 s (valid from 1981-07-01 on)
    return gps_to_utc(tai - 19 * _SEC - GPS_EPOCH.astype("int64"))


def _to_greenwich(
    path: Path, line: int, frame: str, t: np.ndarray, r: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    if re.fullmatch(r"ITRF(-?\d{2,4})?|ITRS|PEF", frame):
        return r, v
    if frame == "TEME":
        return teme_to_greenwich(t, r, v)
    if frame in _CELESTIAL:
        return celestial_to_greenwich(t, r, v, frame)
    raise RawLogError(
        path,
        f"REF_FRAME {frame!r} not supported: expected ITRF (ITRF-93, ITRF2014, ...), TEME, "
        "EME2000, GCRF or ICRF",
        line,
        "REF_FRAME",
    )


def celestial_to_greenwich(t, r, v, frame: str = "GCRF") -> tuple[np.ndarray, np.ndarray]:
    """GCRF/ICRF (or EME2000 via the IAU 2006 frame bias) to Greenwich: IAU 2006/2000A
    celestial-to-terrestrial matrix (pyerfa ``c2t06a``), UT1 = UTC, no polar motion;
    the velocity is made Earth-relative with ωe (as :func:`teme_to_greenwich`)."""
    import erfa

    from estimator.astro.constants import OMEGA_EARTH
    from estimator.astro.timescale import julian_date

    whole, frac = julian_date(t)
    tai_utc = gps_minus_utc(t) + 19
    tt_frac = frac + (tai_utc + 32.184) / 86400.0
    m = erfa.c2t06a(whole, tt_frac, whole, frac, 0.0, 0.0)
    if frame in ("EME2000", "J2000"):
        rb, _, _ = erfa.bp06(whole, tt_frac)  # rb: GCRS → mean J2000 (frame bias)
        m = m @ np.swapaxes(rb, -1, -2)
    r_g = np.einsum("...ij,...j->...i", m, r)
    v_g = np.einsum("...ij,...j->...i", m, v) - np.cross([0.0, 0.0, OMEGA_EARTH], r_g)
    return r_g, v_g


def read_orbit(path: str | Path) -> OrbitInput:
    """A TLE file, an OEM (KVN) or an ephemeris CSV, recognised from the content."""
    path = Path(path)
    text = _read_text(path)
    if re.search(r"^\s*CCSDS_OEM_VERS\s*=", text, flags=re.M):
        return read_oem(path)
    first = [s for s in text.splitlines() if s.strip() and not s.lstrip().startswith("#")]
    if not first:
        raise RawLogError(path, "empty orbit file: expected a TLE, an OEM or an ephemeris CSV")
    if any(re.match(r"[12] [0-9A-Z ]{5}", s) for s in first[:3]):  # a TLE line 1 or 2
        return read_tle(path)
    return read_ephemeris_csv(path)


def _read_text(path: Path) -> str:
    try:
        return path.read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise RawLogError(path, f"cannot read file ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise RawLogError(path, f"not UTF-8 text (byte {exc.start})") from exc


def tle_epoch_warnings(orbit: OrbitInput, start, end, days: float = 7.0) -> list[str]:
    """Warnings for a TLE whose nearest epoch is more than ``days`` from the data span."""
    if orbit.kind != "tle":
        return []
    out = []
    limit = np.timedelta64(int(days * 86400), "s")
    for t, label in ((np.datetime64(start, "ns"), "start"), (np.datetime64(end, "ns"), "end")):
        gap = np.min(np.abs(orbit.epochs - t))
        if gap > limit:
            out.append(
                f"{orbit.path}: the nearest TLE epoch is {gap / np.timedelta64(1, 'D'):.1f} days "
                f"from the data {label} ({iso_text(t)}); SGP4 errors grow quickly"
            )
    return out


# --------------------------------------------------------------------------------------
# spacecraft.toml
# --------------------------------------------------------------------------------------

TOML_KEYS: dict[str, tuple[str, ...]] = {
    "spacecraft": ("name", "lambda", "mu", "inertia", "ballistic_coefficient"),
    "mode": ("type", "xi", "nominal"),
    "atmosphere": ("f107", "f107a", "ap"),
    "points": ("name", "d"),
    "magnetometer": ("sensor_to_body", "units"),
}
MODE_TYPES = tuple(m.value for m in FlightMode)


@dataclass
class SpacecraftConfig:
    """``spacecraft.toml``: the text, the raw TOML dict and the parsed :class:`Spacecraft`."""

    source: str
    text: str
    raw: dict[str, Any]
    spacecraft: Spacecraft

    def metadata(self) -> dict[str, str]:
        """The MCAP ``spacecraft`` metadata: the TOML text and the parsed fields (SI)."""
        sc = self.spacecraft
        out = {
            "toml": self.text,
            "name": sc.name,
            "lambda": repr(sc.lam),
            "mu": repr(sc.mu),
            "ballistic_coefficient": repr(sc.ballistic_coefficient),
            "mode.type": sc.mode.type,
            "mode.xi": "" if sc.mode.xi is None else repr(sc.mode.xi),
            "mode.nominal": ",".join(sc.mode.nominal),
            "atmosphere.f107": repr(sc.atmosphere.f107),
            "atmosphere.f107a": repr(sc.atmosphere.f107a),
            "atmosphere.ap": repr(sc.atmosphere.ap),
            "points": ";".join(f"{p.name}={','.join(map(repr, p.d.tolist()))}" for p in sc.points),
            "magnetometer.sensor_to_body": ",".join(map(repr, sc.sensor_to_body.ravel().tolist())),
            "magnetometer.units": sc.mag_units,
        }
        if sc.inertia is not None:
            out["inertia"] = ",".join(map(repr, np.asarray(sc.inertia).tolist()))
        return out


def _key_line(text: str, table: str | None, key: str, nth: int = 0) -> int | None:
    """Line number of ``key = ...`` inside ``[table]`` (the ``nth`` array-of-tables entry)."""
    current, seen = None, -1
    for number, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        m = re.match(r"^\[\[?\s*([^\]\s]+)\s*\]\]?", s)
        if m:
            current = m.group(1)
            if current == table:
                seen += 1
            continue
        if current == table and (table != "points" or seen == nth or key is None):
            if re.match(rf"^{re.escape(key)}\s*=", s) or re.match(rf'^"{re.escape(key)}"\s*=', s):
                return number
    return None


def _table_line(text: str, table: str) -> int | None:
    for number, line in enumerate(text.splitlines(), 1):
        if re.match(rf"^\s*\[\[?\s*{re.escape(table)}\s*\]\]?", line):
            return number
    return None


def parse_spacecraft_toml(text: str, source: str = "spacecraft.toml") -> SpacecraftConfig:
    """Parse ``spacecraft.toml`` text into a :class:`SpacecraftConfig`.

    Unknown tables or keys are errors suggesting the nearest valid name; missing required
    keys, wrong types and unphysical values are errors naming the line and the key.
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise RawLogError(
            source, f"not valid TOML: {exc}", int(m.group(1)) if m else None
        ) from None

    def err(message: str, table: str | None, key: str | None, nth: int = 0) -> RawLogError:
        line = None
        if key is not None and table is None:
            line = _table_line(text, key)
        elif key is not None:
            line = _key_line(text, table, key, nth)
        if line is None and table is not None:
            line = _table_line(text, table)
        field_name = f"{table}.{key}" if table and key else (key or table)
        return RawLogError(source, message, line, field_name)

    for table, content in raw.items():
        if table not in TOML_KEYS:
            hint = difflib.get_close_matches(table, TOML_KEYS, n=1, cutoff=0.5)
            raise err(
                f"unknown table [{table}]"
                + (f"; did you mean [{hint[0]}]?" if hint else "")
                + f" (valid tables: {', '.join(TOML_KEYS)})",
                None,
                table,
            )
        entries = content if table == "points" else [content]
        if table == "points" and not isinstance(content, list):
            raise err("expected [[points]] entries (an array of tables)", table, None)
        if table != "points" and not isinstance(content, dict):
            raise err(f"expected a [{table}] table", None, table)
        for nth, entry in enumerate(entries):
            for key in entry:
                if key in TOML_KEYS[table]:
                    continue
                hint = difflib.get_close_matches(key, TOML_KEYS[table], n=1, cutoff=0.5)
                elsewhere = [t for t, keys in TOML_KEYS.items() if key in keys and t != table]
                if hint:
                    suggestion = f"; did you mean {hint[0]!r}?"
                elif elsewhere:
                    suggestion = f"; {key!r} belongs in [{elsewhere[0]}]"
                else:
                    suggestion = ""
                raise err(
                    f"unknown key {key!r} in [{table}]{suggestion} "
                    f"(valid keys: {', '.join(TOML_KEYS[table])})",
                    table,
                    key,
                    nth,
                )

    def number(table: str, d: dict, key: str, positive: bool = False, nth: int = 0) -> float:
        value = d[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise err(f"expected a number, got {value!r}", table, key, nth)
        if not np.isfinite(value) or (positive and value <= 0):
            raise err(
                f"expected a {'positive ' if positive else ''}finite number, got {value!r}",
                table,
                key,
                nth,
            )
        return float(value)

    def vector(table: str, d: dict, key: str, n: int, nth: int = 0) -> np.ndarray:
        value = d[key]
        ok = isinstance(value, list) and len(value) == n
        ok = ok and all(isinstance(x, int | float) and not isinstance(x, bool) for x in value)
        if not ok or not np.all(np.isfinite(value)):
            raise err(f"expected an array of {n} numbers, got {value!r}", table, key, nth)
        return np.array(value, dtype=float)

    def require(table: str, d: dict, key: str) -> None:
        if key not in d:
            raise err(f"missing required key {key!r} in [{table}]", table, None)

    if "spacecraft" not in raw:
        raise RawLogError(source, "missing required table [spacecraft]", None, "spacecraft")
    s = raw["spacecraft"]
    require("spacecraft", s, "name")
    if not isinstance(s["name"], str) or not s["name"].strip():
        raise err("expected a non-empty string", "spacecraft", "name")
    require("spacecraft", s, "ballistic_coefficient")
    c = number("spacecraft", s, "ballistic_coefficient")
    if c < 0:
        raise err(f"expected a number ≥ 0, got {c!r}", "spacecraft", "ballistic_coefficient")
    inertia = None
    if "inertia" in s:
        inertia = vector("spacecraft", s, "inertia", 3)
        if np.any(inertia <= 0):
            raise err(
                f"principal moments must be positive, got {s['inertia']}", "spacecraft", "inertia"
            )
        if np.any(2 * inertia > inertia.sum()):
            raise err("principal moments violate the triangle inequality", "spacecraft", "inertia")
        lam, mu = inertia_ratios(inertia)
        for key, derived in (("lambda", lam), ("mu", mu)):
            if key in s and not np.isclose(number("spacecraft", s, key), derived, rtol=1e-6):
                raise err(
                    f"{key} = {s[key]} contradicts inertia (which gives {derived:.6g})",
                    "spacecraft",
                    key,
                )
    else:
        if "lambda" not in s and "mu" not in s:
            raise err(
                "missing required key 'lambda' and 'mu' in [spacecraft] (or give inertia)",
                "spacecraft",
                None,
            )
        for key in ("lambda", "mu"):
            if key not in s:
                raise err(
                    f"missing required key {key!r} in [spacecraft] (or give inertia)",
                    "spacecraft",
                    None,
                )
        lam = number("spacecraft", s, "lambda", positive=True)
        mu = number("spacecraft", s, "mu")
        if abs(mu) >= 1:
            raise err(f"expected |mu| < 1 for a rigid body, got {mu!r}", "spacecraft", "mu")

    m = raw.get("mode", {})
    if "mode" in raw:
        require("mode", m, "type")
    mode_type = m.get("type", "uncontrolled")
    if mode_type not in MODE_TYPES:
        hint = difflib.get_close_matches(str(mode_type), MODE_TYPES, n=1)
        raise err(
            f"expected one of {', '.join(MODE_TYPES)}, got {mode_type!r}"
            + (f"; did you mean {hint[0]!r}?" if hint else ""),
            "mode",
            "type",
        )
    xi = None
    if mode_type in ("orbital", "solar"):
        if "xi" not in m:
            raise err(f"missing required key 'xi' in [mode] (type {mode_type!r})", "mode", None)
    if "xi" in m:
        xi = number("mode", m, "xi", positive=True)
    nominal = Mode().nominal
    if "nominal" in m:
        value = m["nominal"]
        if mode_type != "orbital":
            raise err("nominal is only used with type = 'orbital'", "mode", "nominal")
        if not (
            isinstance(value, list) and len(value) == 3 and all(isinstance(x, str) for x in value)
        ):
            raise err(
                f"expected 3 strings such as ['+X1', '-X2', '-X3'], got {value!r}",
                "mode",
                "nominal",
            )
        try:
            nominal_matrix(value)
        except ValueError as exc:
            raise err(str(exc), "mode", "nominal") from None
        nominal = tuple(x.strip().upper() for x in value)
    mode = Mode(type=FlightMode(mode_type), xi=xi, nominal=nominal)

    a = raw.get("atmosphere", {})
    defaults = AtmosphereIndices()
    atmosphere = AtmosphereIndices(
        **{
            k: number("atmosphere", a, k, positive=k != "ap") if k in a else getattr(defaults, k)
            for k in TOML_KEYS["atmosphere"]
        }
    )

    points = []
    for nth, p in enumerate(raw.get("points", [])):
        for key in ("name", "d"):
            if key not in p:
                raise RawLogError(
                    source,
                    f"missing required key {key!r} in [[points]] entry {nth + 1}",
                    _nth_table_line(text, "points", nth),
                    f"points.{key}",
                )
        if not isinstance(p["name"], str) or not p["name"]:
            raise err("expected a non-empty string", "points", "name", nth)
        points.append(Point(name=p["name"], d=vector("points", p, "d", 3, nth)))
    names = [p.name for p in points]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise err(f"duplicate point name {dup!r}", "points", "name", names.index(dup) + 1)

    g = raw.get("magnetometer", {})
    sensor_to_body = np.eye(3)
    if "sensor_to_body" in g:
        value = g["sensor_to_body"]
        if isinstance(value, list) and len(value) == 4:
            q = vector("magnetometer", g, "sensor_to_body", 4)
            if abs(np.linalg.norm(q) - 1) > 1e-6:
                raise err(
                    f"quaternion norm {np.linalg.norm(q):.9g} is not 1",
                    "magnetometer",
                    "sensor_to_body",
                )
            sensor_to_body = quat_to_matrix(q)
        elif (
            isinstance(value, list) and len(value) == 3 and all(isinstance(r, list) for r in value)
        ):
            try:
                mat = np.array(value, dtype=float)
            except (TypeError, ValueError):
                mat = np.full((1,), np.nan)
            if mat.shape != (3, 3) or not np.all(np.isfinite(mat)):
                raise err(f"expected a 3×3 matrix, got {value!r}", "magnetometer", "sensor_to_body")
            if np.abs(mat @ mat.T - np.eye(3)).max() > 1e-6 or np.linalg.det(mat) < 0:
                raise err(
                    "the matrix is not a rotation (orthonormal, det +1)",
                    "magnetometer",
                    "sensor_to_body",
                )
            sensor_to_body = mat
        else:
            raise err(
                f"expected a quaternion [w, x, y, z] or a 3×3 matrix, got {value!r}",
                "magnetometer",
                "sensor_to_body",
            )
    units = g.get("units", "nT")
    if units not in MAG_UNITS:
        raise err(f"expected one of nT, uT, G, T, got {units!r}", "magnetometer", "units")

    sc = Spacecraft(
        name=s["name"],
        lam=lam,
        mu=mu,
        ballistic_coefficient=c,
        mode=mode,
        atmosphere=atmosphere,
        points=tuple(points),
        inertia=inertia,
        sensor_to_body=sensor_to_body,
        mag_units=units,
    )
    return SpacecraftConfig(source, text, raw, sc)


def _nth_table_line(text: str, table: str, nth: int) -> int | None:
    seen = -1
    for number, line in enumerate(text.splitlines(), 1):
        if re.match(rf"^\s*\[\[\s*{re.escape(table)}\s*\]\]", line):
            seen += 1
            if seen == nth:
                return number
    return None


def read_spacecraft(path: str | Path) -> SpacecraftConfig:
    """Read and parse a ``spacecraft.toml`` file."""
    path = Path(path)
    return parse_spacecraft_toml(_read_text(path), str(path))


# --------------------------------------------------------------------------------------
# Writers
# --------------------------------------------------------------------------------------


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
