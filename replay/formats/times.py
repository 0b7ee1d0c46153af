"""Time stamps of raw inputs: GPS ↔ UTC (leap seconds) and ISO-8601 text of time stamps."""

from __future__ import annotations

import erfa
import numpy as np
import numpy.typing as npt

from estimator.astro.timescale import NS

GPS_EPOCH = np.datetime64("1980-01-06T00:00:00", "ns")

#: TAI − GPS (s), fixed since the GPS epoch
TAI_MINUS_GPS = 19


def _leap_table() -> tuple[np.ndarray, np.ndarray]:
    """(UTC instants in ns, GPS − UTC in s from each on): erfa's leap-second table, the one
    ``erfa.dat`` reads, from the first leap second after the GPS epoch (1981-07-01) on.

    Looked up with ``searchsorted`` rather than by calling ``erfa.dat`` per sample: 0.05 s
    against 0.36 s for 10⁶ time stamps, and the same table gives the inverse (GPS → UTC)."""
    table = erfa.leap_seconds.get()
    table = table[table["tai_utc"] > TAI_MINUS_GPS]
    dates = [np.datetime64(f"{y:04d}-{m:02d}-01", "ns") for y, m in table[["year", "month"]]]
    utc_ns = np.array(dates).view("int64")
    return utc_ns, np.rint(table["tai_utc"]).astype(np.int64) - TAI_MINUS_GPS


_LEAP_UTC_NS, _LEAP_VALUE = _leap_table()
_SEC = 10**9


def gps_minus_utc(t: npt.ArrayLike) -> np.ndarray:
    """GPS − UTC in whole seconds at UTC instants ``t`` (0 before 1981-07-01)."""
    ns = np.asarray(t, dtype=NS).view("int64")
    k = np.searchsorted(_LEAP_UTC_NS, ns, side="right")
    return np.where(k > 0, _LEAP_VALUE[np.maximum(k - 1, 0)], 0)


def gps_to_utc(gps_ns: npt.ArrayLike) -> np.ndarray:
    """GPS time (ns since 1980-01-06, no leap seconds) to UTC ``datetime64[ns]``."""
    gps_ns = np.asarray(gps_ns, dtype=np.int64)
    continuous = GPS_EPOCH.astype("int64") + gps_ns  # UTC + (GPS − UTC)
    thresholds = _LEAP_UTC_NS + _LEAP_VALUE * _SEC  # each leap date on the GPS scale
    k = np.searchsorted(thresholds, continuous, side="right")
    offset = np.where(k > 0, _LEAP_VALUE[np.maximum(k - 1, 0)], 0)
    return (continuous - offset * _SEC).view(NS)


def utc_to_gps(t: npt.ArrayLike) -> np.ndarray:
    """UTC ``datetime64[ns]`` to GPS ns since 1980-01-06 (inverse of :func:`gps_to_utc`)."""
    ns = np.asarray(t, dtype=NS).view("int64")
    return ns - GPS_EPOCH.astype("int64") + gps_minus_utc(t) * _SEC


def format_times(t: npt.ArrayLike, digits: int | None = None) -> np.ndarray:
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


def iso_text(t: npt.ArrayLike) -> str:
    """One time stamp as ISO-8601 ``...Z`` with just the sub-second digits it needs."""
    return str(format_times(np.atleast_1d(t))[0])
