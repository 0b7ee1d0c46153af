"""Time stamps of raw inputs: GPS ↔ UTC (leap seconds) and ISO-8601 text of time stamps."""

from __future__ import annotations

import numpy as np

from estimator.astro.timescale import NS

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


def format_times(t, digits: int | None = None) -> np.ndarray:
    """ISO-8601 ``...Z`` strings with ``digits`` sub-second digits (None: the fewest of
    0, 3, 6, 9 that represent every time stamp exactly); more digits are used if needed."""
    ns = np.asarray(t, dtype=NS).view("int64")
    rem = ns % _SEC
    exact = next(d for d in (0, 3, 6, 9) if not np.any(rem % 10 ** (9 - d)))
    if digits is not None:
        digits = min(max(int(digits), 0), 9)  # a value read from a file: at most ns digits
    if digits is None or np.any(rem % 10 ** (9 - digits)):
        digits = exact
    base = np.datetime_as_string(ns.view(NS), unit="ns")  # ...T12:00:02.500000000
    width = 19 + (digits + 1 if digits else 0)  # YYYY-MM-DDTHH:MM:SS[.fff...]
    return np.char.add(base.astype(f"U{width}"), "Z")


def iso_text(t) -> str:
    """One time stamp as ISO-8601 ``...Z`` with just the sub-second digits it needs."""
    return str(format_times(np.atleast_1d(t))[0])
