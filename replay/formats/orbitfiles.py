"""Orbit files: TLE sets, ephemeris CSV and CCSDS OEM (KVN) → an orbit in the Greenwich frame."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from estimator.astro.frames import teme_to_greenwich
from estimator.astro.timescale import NS, parse_iso
from estimator.environment import orbit as orbit_mod
from replay.formats.errors import RawLogError, read_text
from replay.formats.times import GPS_EPOCH, TAI_MINUS_GPS, gps_minus_utc, gps_to_utc, iso_text
from replay.formats.timeseries import read_timeseries

_SEC = 10**9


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
    text = read_text(path)
    try:
        tles = orbit_mod.parse_tle_text(text)
    except ValueError as exc:
        m = re.match(r"TLE line (\d+): (.*)", str(exc))
        if m:
            raise RawLogError(path, m.group(2), int(m.group(1))) from None
        raise RawLogError(path, str(exc)) from None
    if not tles:
        raise RawLogError(path, "no TLE found (expected lines starting '1 ' and '2 ')")
    numbers = {line.rstrip(): k for k, line in reversed(list(enumerate(text.splitlines(), 1)))}
    for pair in tles:
        for line in pair:
            _check_tle_fields(path, line, numbers.get(line))
    for l1, l2 in tles:
        _check_propagates(path, l1, l2, numbers.get(l2))
    try:
        orb = orbit_mod.TleOrbit(tles)
    except ValueError as exc:
        raise RawLogError(path, str(exc)) from None
    return OrbitInput(path, "tle", orb, orb.epochs, "TEME")


#: SGP4's error codes in words about the file (its own texts speak of its internals)
_SGP4_PLAIN = {
    1: "its eccentricity is outside 0 ≤ e < 1",
    2: "its mean motion falls below zero",
    3: "its eccentricity leaves 0 ≤ e ≤ 1 once perturbed",
    4: "its elements do not form an orbit",
    6: "the orbit it describes has decayed into the Earth",
}


def _check_propagates(path: Path, l1: str, l2: str, number: int | None) -> None:
    """SGP4 must propagate a TLE at its own epoch; else :class:`RawLogError` naming the line
    and saying why in words (check the mean motion, eccentricity and B*)."""
    from sgp4.api import Satrec

    sat = Satrec.twoline2rv(l1, l2)
    code = sat.error or sat.sgp4(sat.jdsatepoch, sat.jdsatepochF)[0]
    if code:
        why = _SGP4_PLAIN.get(code, f"SGP4 error {code}")
        raise RawLogError(
            path,
            f"this TLE does not describe an Earth orbit SGP4 can follow: {why}; check its "
            "mean motion, eccentricity and B*",
            number,
        )


#: TLE fields checked by :func:`_check_tle_fields`: (line, name, 1-based first and last
#: column, pattern, what is expected) after the NORAD format (CelesTrak, "TLE format")
_TLE_FIELDS = (
    ("1", "catalogue number", 3, 7, r"[0-9A-Z ][0-9]{4}", "5 digits (Alpha-5: a letter first)"),
    ("1", "epoch", 19, 32, r"[0-9 ]{2}[0-9 ]{3}\.[0-9 ]{8}", "YYDDD.DDDDDDDD"),
    ("1", "mean motion derivative", 34, 43, r"[ +-]\.[0-9 ]{8}", "±.NNNNNNNN"),
    ("1", "second derivative", 45, 52, r"[ +-][0-9 ]{5}[ +-][0-9]", "±NNNNN±N"),
    ("1", "B*", 54, 61, r"[ +-][0-9 ]{5}[ +-][0-9]", "±NNNNN±N"),
    ("2", "inclination", 9, 16, r" *[0-9]+\.[0-9]*", "degrees 0–180"),
    ("2", "right ascension", 18, 25, r" *[0-9]+\.[0-9]*", "degrees 0–360"),
    ("2", "eccentricity", 27, 33, r"[0-9]{7}", "7 digits (a leading decimal point assumed)"),
    ("2", "argument of perigee", 35, 42, r" *[0-9]+\.[0-9]*", "degrees 0–360"),
    ("2", "mean anomaly", 44, 51, r" *[0-9]+\.[0-9]*", "degrees 0–360"),
    ("2", "mean motion", 53, 63, r" *[0-9]+\.[0-9]*", "revolutions a day, 0 < n ≤ 17"),
)
#: largest |B*| (per Earth radius) accepted: decaying objects reach ~0.1
MAX_BSTAR = 1.0
#: largest mean motion (revolutions a day): 17 is an orbit at the surface
MAX_MEAN_MOTION = 17.0


def _check_tle_fields(path: Path, line: str, number: int | None) -> None:
    """Each numeric field of a TLE line in its format and range (SGP4 reads a negative mean
    motion or a malformed B* without complaint and then returns NaN), naming the line and
    the field: ASCII only, no ``_``, the patterns of :data:`_TLE_FIELDS`, 0 < n ≤ 17 rev/day,
    |B*| < 1, inclination ≤ 180°, angles < 360°."""
    bad = next((k for k, c in enumerate(line, 1) if not c.isascii() or c == "_"), None)
    if bad is not None:
        raise RawLogError(
            path, f"character {line[bad - 1]!r} at column {bad}: a TLE is ASCII digits", number
        )
    for which, name, first, last, pattern, expected in _TLE_FIELDS:
        if line[0] != which:
            continue
        cell = line[first - 1 : last]
        if not re.fullmatch(pattern, cell):
            raise RawLogError(path, f"{cell!r}: expected {expected}", number, name)
        value = _tle_value(cell) if name in ("B*", "second derivative") else None
        if name == "B*" and value is not None and abs(value) >= MAX_BSTAR:
            raise RawLogError(path, f"{cell!r} = {value:g}: expected |B*| < 1", number, name)
        if name in ("inclination", "right ascension", "argument of perigee", "mean anomaly"):
            limit = 180.0 if name == "inclination" else 360.0
            if float(cell) > limit or (limit == 360.0 and float(cell) == 360.0):
                raise RawLogError(path, f"{cell.strip()}: expected {expected}", number, name)
        if name == "mean motion" and not 0 < float(cell) <= MAX_MEAN_MOTION:
            raise RawLogError(path, f"{cell.strip()}: expected {expected}", number, name)


def _tle_value(cell: str) -> float:
    """A TLE ``±NNNNN±N`` field: ±0.NNNNN × 10^±N."""
    mantissa = float(f"{cell[0].strip()}0.{cell[1:6].replace(' ', '0')}")
    return mantissa * 10.0 ** int(cell[6:8].replace(" ", "+"))


def read_ephemeris_csv(path: str | Path, columns: dict[str, str] | None = None) -> OrbitInput:
    """Ephemeris CSV ``time,x,y,z[,vx,vy,vz]`` (km, km/s, Greenwich frame)."""
    ts = read_timeseries(path, "ephemeris", columns=columns)
    if len(ts) < 2:
        raise RawLogError(ts.path, "an ephemeris needs at least 2 rows")
    r = ts.values[:, :3] * 1e3
    v = ts.values[:, 3:6] * 1e3 if ts.values.shape[1] == 6 else None
    check_gaps(ts.path, ts.t, r, ts.lines)
    orb = orbit_mod.EphemerisOrbit(ts.t, r, v)
    return OrbitInput(ts.path, "ephemeris", orb, ts.t[[0, -1]])


#: largest position error (m) the ephemeris interpolation may make between two rows
MAX_INTERPOLATION_ERROR_M = 1000.0
_MU_EARTH = 3.986004418e14  # m³/s² (WGS 84)


def interpolation_error_bound(t: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Bound (m) on the position error of :class:`~estimator.environment.orbit.EphemerisOrbit`
    at the middle of each interval between rows: the Lagrange remainder
    |f⁽ʷ⁾| / w! · Π|t − tⱼ| over the w (≤ 8) nodes the interpolation uses there, with
    |f⁽ʷ⁾| ≤ ωʷ |r| for orbital motion at the mean motion ω = √(μ/r³) of the lowest row."""
    n = len(t)
    w = min(orbit_mod.EphemerisOrbit.WINDOW, n)
    s = (t.view("int64") - t.view("int64")[0]) / 1e9
    mid = (s[:-1] + s[1:]) / 2
    first = np.clip(np.arange(n - 1) + 1 - w // 2, 0, n - w)
    nodes = s[first[:, None] + np.arange(w)]
    norm = np.linalg.norm(r, axis=1)
    omega = np.sqrt(_MU_EARTH / max(float(norm.min()), 6.0e6) ** 3)
    return np.prod(omega * np.abs(mid[:, None] - nodes), axis=1) * norm.max() / math.factorial(w)


def check_gaps(path: Path, t: np.ndarray, r: np.ndarray, lines: np.ndarray) -> None:
    """Refuse an ephemeris with a gap (or a step) its interpolation cannot bridge to within
    :data:`MAX_INTERPOLATION_ERROR_M` (:func:`interpolation_error_bound`), naming the rows
    on either side: a 1 h hole in a 60 s table put the orbit 52 km off, silently."""
    if len(t) < 3:
        return
    bound = interpolation_error_bound(np.asarray(t, dtype=NS), r)
    worst = int(np.argmax(bound))
    if bound[worst] > MAX_INTERPOLATION_ERROR_M:
        gap = (t[worst + 1] - t[worst]) / np.timedelta64(1, "s")
        raise RawLogError(
            path,
            f"a gap of {gap:,.0f} s between {iso_text(t[worst])} and {iso_text(t[worst + 1])} "
            f"(lines {lines[worst]} and {lines[worst + 1]}): interpolating across it may put "
            f"the orbit ~{bound[worst] / 1e3:,.3g} km off (more than "
            f"{MAX_INTERPOLATION_ERROR_M / 1e3:g} km); fill the gap or use a TLE",
            int(lines[worst + 1]),
        )


_OEM_TIME_SYSTEMS = ("UTC", "TAI", "GPS", "TT")
_CELESTIAL = ("EME2000", "GCRF", "ICRF", "J2000")


def read_oem(path: str | Path) -> OrbitInput:
    """CCSDS OEM 2.0, KVN form. ``REF_FRAME`` ITRF/ITRF-xx/ITRFxxxx (= Greenwich, polar
    motion neglected), TEME (rotated by GMST), EME2000/GCRF/ICRF (IAU 2006/2000A via pyerfa,
    UT1 = UTC, no polar motion). ``TIME_SYSTEM`` UTC, TAI, GPS or TT."""
    path = Path(path)
    lines = read_text(path).splitlines()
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
                x = float(cell)
            except ValueError:
                raise RawLogError(path, f"expected a number, got {cell!r}", number, name) from None
            if not np.isfinite(x):
                raise RawLogError(path, f"expected a finite number, got {cell!r}", number, name)
            row.append(x)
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
    check_gaps(path, t, np.concatenate(rs), np.array([n for s in segments for n in s["lines"]]))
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
    return gps_to_utc(tai - TAI_MINUS_GPS * _SEC - GPS_EPOCH.astype("int64"))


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


def celestial_to_greenwich(
    t: npt.ArrayLike, r: np.ndarray, v: np.ndarray, frame: str = "GCRF"
) -> tuple[np.ndarray, np.ndarray]:
    """GCRF/ICRF (or EME2000 via the IAU 2006 frame bias) to Greenwich: IAU 2006/2000A
    celestial-to-terrestrial matrix (pyerfa ``c2t06a``), UT1 = UTC, no polar motion;
    the velocity is made Earth-relative with ωe (as :func:`teme_to_greenwich`)."""
    import erfa

    from estimator.astro.constants import OMEGA_EARTH
    from estimator.astro.timescale import julian_date

    whole, frac = julian_date(t)
    tai_utc = gps_minus_utc(t) + TAI_MINUS_GPS
    tt_frac = frac + (tai_utc + 32.184) / 86400.0
    m = erfa.c2t06a(whole, tt_frac, whole, frac, 0.0, 0.0)
    if frame in ("EME2000", "J2000"):
        rb, _, _ = erfa.bp06(whole, tt_frac)  # rb: GCRS → mean J2000 (frame bias)
        m = m @ np.swapaxes(rb, -1, -2)
    r_G = np.einsum("...ij,...j->...i", m, r)
    v_G = np.einsum("...ij,...j->...i", m, v) - np.cross([0.0, 0.0, OMEGA_EARTH], r_G)
    return r_G, v_G


def read_orbit(path: str | Path) -> OrbitInput:
    """A TLE file, an OEM (KVN) or an ephemeris CSV, recognised from the content."""
    path = Path(path)
    text = read_text(path)
    if re.search(r"^\s*CCSDS_OEM_VERS\s*=", text, flags=re.M):
        return read_oem(path)
    first = [s for s in text.splitlines() if s.strip() and not s.lstrip().startswith("#")]
    if not first:
        raise RawLogError(path, "empty orbit file: expected a TLE, an OEM or an ephemeris CSV")
    if any(re.match(r"[12] .{5}[A-Z ] ", s) and len(s) >= 60 for s in first[:3]):  # a TLE line
        return read_tle(path)
    return read_ephemeris_csv(path)


def tle_epoch_warnings(
    orbit: OrbitInput, start: npt.ArrayLike, end: npt.ArrayLike, days: float = 7.0
) -> list[str]:
    """Warnings for a TLE whose nearest epoch is more than ``days`` from the data span."""
    if orbit.kind != "tle":
        return []
    out = []
    limit = np.timedelta64(int(days * 86400), "s")
    for t, label in ((np.asarray(start, NS), "start"), (np.asarray(end, NS), "end")):
        gap = np.min(np.abs(orbit.epochs - t))
        if gap > limit:
            out.append(
                f"{orbit.path}: the nearest TLE epoch is {gap / np.timedelta64(1, 'D'):.1f} days "
                f"from the data {label} ({iso_text(t)}); SGP4 errors grow quickly"
            )
    return out
