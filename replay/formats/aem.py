"""CCSDS Attitude Ephemeris Message (AEM, CCSDS 504.0-B-1), KVN form: write and read.

Written: ``CCSDS_AEM_VERS = 1.0``, one segment, ``ATTITUDE_TYPE = QUATERNION/RATE``,
``QUATERNION_TYPE = FIRST``, ``ATTITUDE_DIR = A2B`` from ``REF_FRAME_A = ITRF-93`` (the
project's Greenwich frame, see below) to ``REF_FRAME_B = SC_BODY_1`` (the body axes
x1 x2 x3), ``TIME_SYSTEM = UTC``, epochs with 9 decimals (ns). The quaternion is the project's
[w, x, y, z] unchanged: CCSDS's A2B quaternion gives the attitude matrix A (frame A components
→ frame B components), which is gᵀ, so its components are those of g (docs/method.md §3). The
rates (deg/s, ``RATE_FRAME = REF_FRAME_B``) are the angular velocity of the body relative to
frame A, in body axes: ω − gᵀ(0, 0, ωe), ω the absolute angular velocity of the estimate.

The Greenwich frame (TEME turned by GMST, IAU-82) is written as ITRF with polar motion
neglected and UT1 = UTC (docs/api.md): it differs from a true ITRF by the polar motion
(≲ 0.5″) and by UT1 − UTC (< 0.9 s, < 0.004° about the pole).

Read: versions 1.0 and 2.0, every segment; ``QUATERNION``, ``QUATERNION/RATE`` (1.0) and
``QUATERNION/ANGVEL`` (2.0); ``QUATERNION_TYPE`` FIRST or LAST; either direction; the rates
in frame A or B; reference frames ITRF (any realization), GTOD (= Greenwich) and TEME (turned
by GMST); time systems UTC, TAI, GPS, TT.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from estimator.astro.constants import OMEGA_EARTH
from estimator.astro.frames import matrix_to_quat, quat_to_matrix, rotation_z
from estimator.astro.timescale import NS, gmst
from replay.formats.errors import RawLogError, read_text
from replay.formats.times import gps_minus_utc

#: header keywords in the standard's order (mandatory ones)
HEADER_KEYS = ("CCSDS_AEM_VERS", "CREATION_DATE", "ORIGINATOR")
#: metadata keywords in the standard's order; the optional ones are marked False
METADATA_KEYS: tuple[tuple[str, bool], ...] = (
    ("OBJECT_NAME", True),
    ("OBJECT_ID", True),
    ("CENTER_NAME", False),
    ("REF_FRAME_A", True),
    ("REF_FRAME_B", True),
    ("ATTITUDE_DIR", True),
    ("TIME_SYSTEM", True),
    ("START_TIME", True),
    ("USEABLE_START_TIME", False),
    ("USEABLE_STOP_TIME", False),
    ("STOP_TIME", True),
    ("ATTITUDE_TYPE", True),
    ("QUATERNION_TYPE", False),  # mandatory for the quaternion types
    ("EULER_ROT_SEQ", False),
    ("RATE_FRAME", False),  # for QUATERNION/RATE and EULER_ANGLE/RATE
    ("INTERPOLATION_METHOD", False),
    ("INTERPOLATION_DEGREE", False),
)
GREENWICH_NAME = "ITRF-93"
BODY_NAME = "SC_BODY_1"
_TYPES = {"QUATERNION": 0, "QUATERNION/RATE": 3, "QUATERNION/ANGVEL": 3}
_TIME_SYSTEMS = ("UTC", "TAI", "GPS", "TT")
_KEY = re.compile(r"^\s*([A-Z0-9_]+)\s*=\s*(.*?)\s*$")
_EPOCH = re.compile(r"^(\d{4})-(?:(\d{2})-(\d{2})|(\d{3}))T(\d{2}):(\d{2}):(\d{2})(?:\.(\d+))?Z?$")


@dataclass
class Attitude:
    """An attitude history: q body → Greenwich (scalar first, the project's g), the absolute
    angular velocity ω (rad/s, body axes) when the message has rates."""

    t: np.ndarray
    q: np.ndarray
    omega: np.ndarray | None = None
    object_name: str = ""
    object_id: str = ""
    comments: list[str] = field(default_factory=list)


def _earth_rate_body(q: np.ndarray) -> np.ndarray:
    """gᵀ (0, 0, ωe): the Earth's rotation rate in body axes."""
    return OMEGA_EARTH * quat_to_matrix(q)[:, 2, :]


def format_epoch(t: np.ndarray) -> list[str]:
    """CCSDS ASCII time code A, ``YYYY-MM-DDThh:mm:ss.fffffffff`` (UTC, ns)."""
    return [str(x) for x in np.datetime_as_string(np.asarray(t, NS), unit="ns")]


def parse_epoch(text: str) -> np.int64:
    """``YYYY-MM-DDThh:mm:ss[.f]`` or ``YYYY-DDDThh:mm:ss[.f]`` → ns since 1970 (no rounding
    beyond the ns)."""
    m = _EPOCH.match(text.strip())
    if not m:
        raise ValueError(f"bad epoch {text!r} (expected YYYY-MM-DDThh:mm:ss.fff)")
    year, month, day, doy, hh, mm, ss, frac = m.groups()
    if doy is not None:
        date = np.datetime64(f"{year}-01-01", "D") + np.timedelta64(int(doy) - 1, "D")
    else:
        try:
            date = np.datetime64(f"{year}-{month}-{day}", "D")
        except ValueError:
            raise ValueError(f"bad epoch {text!r} (no such date)") from None
    ns = (int(hh) * 3600 + int(mm) * 60 + int(ss)) * 10**9
    if frac:
        ns += int((frac + "0" * 9)[:9])
    return date.astype(NS).astype(np.int64) + np.int64(ns)


def aem_text(
    t: np.ndarray,
    q: np.ndarray,
    omega: np.ndarray,
    object_name: str,
    object_id: str,
    creation_date: np.datetime64,
    originator: str = "FLIGHT-REPLAY",
    comments: tuple[str, ...] = (),
) -> str:
    """The AEM (KVN) of an attitude history on the times ``t`` (see the module docstring)."""
    t = np.asarray(t, NS)
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    rate = np.degrees(np.asarray(omega, float) - _earth_rate_body(q))
    epochs = format_epoch(t)
    name = object_name.strip() or "UNKNOWN"
    created = format_epoch(np.asarray([creation_date], NS))[0][:23]
    lines = [
        "CCSDS_AEM_VERS = 1.0",
        *(f"COMMENT {c}" for c in comments),
        f"CREATION_DATE = {created}",
        f"ORIGINATOR = {originator}",
        "",
        "META_START",
        "COMMENT Greenwich frame of flight-replay written as ITRF: TEME turned by GMST (IAU-82),",
        "COMMENT polar motion neglected, UT1 = UTC. Rates: body relative to REF_FRAME_A.",
        f"OBJECT_NAME = {name}",
        f"OBJECT_ID = {object_id.strip() or 'UNKNOWN'}",
        "CENTER_NAME = EARTH",
        f"REF_FRAME_A = {GREENWICH_NAME}",
        f"REF_FRAME_B = {BODY_NAME}",
        "ATTITUDE_DIR = A2B",
        "TIME_SYSTEM = UTC",
        f"START_TIME = {epochs[0]}",
        f"USEABLE_START_TIME = {epochs[0]}",
        f"USEABLE_STOP_TIME = {epochs[-1]}",
        f"STOP_TIME = {epochs[-1]}",
        "ATTITUDE_TYPE = QUATERNION/RATE",
        "QUATERNION_TYPE = FIRST",
        "RATE_FRAME = REF_FRAME_B",
        "INTERPOLATION_METHOD = LINEAR",
        "INTERPOLATION_DEGREE = 1",
        "META_STOP",
        "",
        "DATA_START",
    ]
    for k, epoch in enumerate(epochs):
        values = " ".join(f"{x:.16e}" for x in (*q[k], *rate[k]))
        lines.append(f"{epoch} {values}")
    lines += ["DATA_STOP", ""]
    return "\n".join(lines)


def _frame_to_greenwich(path: Path, line: int, frame: str, t: np.ndarray) -> np.ndarray | None:
    """The rotation (N,3,3) from frame components to Greenwich ones; None for Greenwich."""
    f = frame.upper()
    if f.startswith("ITRF") or f == "GTOD":
        return None
    if f == "TEME":
        return rotation_z(gmst(t))
    raise RawLogError(
        path,
        f"frame {frame!r} not supported: expected ITRF (any realization), GTOD or TEME",
        line,
        "REF_FRAME_A",
    )


def _to_utc(ns: np.ndarray, system: str) -> np.ndarray:
    t = ns.view(NS)
    if system == "UTC":
        return t
    offset_s = {"TAI": 19.0, "TT": 19.0 + 32.184, "GPS": 0.0}[system]
    first = t - (np.round(offset_s * 1e9).astype(np.int64)).astype("timedelta64[ns]")
    utc = first - (gps_minus_utc(first) * 10**9).astype("timedelta64[ns]")
    return utc.astype(NS)


def read_aem(path: str | Path) -> Attitude:
    """Read a CCSDS AEM (KVN); errors name the file, the line and the keyword."""
    path = Path(path)
    text = read_text(path)
    header: dict[str, str] = {}
    segments: list[dict] = []
    meta: dict[str, str] | None = None
    data: list | None = None
    comments: list[str] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("COMMENT"):
            comments.append(line[7:].strip())
            continue
        if line == "META_START":
            meta = {"_line": str(number)}
            continue
        if line == "META_STOP":
            if meta is None:
                raise RawLogError(path, "META_STOP without META_START", number)
            segments.append({"meta": meta, "rows": [], "lines": []})
            meta = None
            continue
        if line == "DATA_START":
            if not segments or meta is not None:
                raise RawLogError(path, "DATA_START before a metadata block", number)
            data = segments[-1]["rows"]
            continue
        if line == "DATA_STOP":
            data = None
            continue
        if data is not None:
            segments[-1]["lines"].append(number)
            data.append((number, line.split()))
            continue
        m = _KEY.match(line)
        if not m:
            raise RawLogError(path, f"expected KEYWORD = value, got {line[:40]!r}", number)
        key, value = m.groups()
        if meta is not None:
            meta[key] = value
            meta[f"_line {key}"] = str(number)
        else:
            header[key] = value
            header[f"_line {key}"] = str(number)
    if "CCSDS_AEM_VERS" not in header:
        raise RawLogError(path, "missing CCSDS_AEM_VERS (is this a CCSDS AEM in KVN form?)", 1)
    version = header["CCSDS_AEM_VERS"]
    if version not in ("1.0", "2.0"):
        at = int(header["_line CCSDS_AEM_VERS"])
        message = f"version {version!r} not supported: expected 1.0 or 2.0"
        raise RawLogError(path, message, at, "CCSDS_AEM_VERS")
    if meta is not None:
        raise RawLogError(path, "META_START without META_STOP", int(meta["_line"]))
    if not any(s["rows"] for s in segments):
        raise RawLogError(path, "no attitude data lines between DATA_START and DATA_STOP")
    ts, qs, ws = [], [], []
    name = object_id = ""
    for s in segments:
        if not s["rows"]:
            continue
        t, q, w = _segment(path, s["meta"], s["rows"])
        ts.append(t)
        qs.append(q)
        ws.append(w)
        name, object_id = s["meta"].get("OBJECT_NAME", ""), s["meta"].get("OBJECT_ID", "")
    t = np.concatenate(ts)
    if np.any(np.diff(t.astype(np.int64)) <= 0):
        k = int(np.argmax(np.diff(t.astype(np.int64)) <= 0)) + 1
        line = [n for s in segments for n in s["lines"]][k]
        raise RawLogError(path, "epochs must increase (segments must not overlap)", line, "EPOCH")
    omega = None if any(w is None for w in ws) else np.concatenate(ws)
    return Attitude(t, np.concatenate(qs), omega, name, object_id, comments)


def _segment(path: Path, m: dict[str, str], rows: list) -> tuple:
    mline = int(m["_line"])
    for key, mandatory in METADATA_KEYS:
        if mandatory and key not in m:
            raise RawLogError(path, f"missing {key} in the metadata block", mline, key)

    def where(key: str) -> int:
        return int(m.get(f"_line {key}", mline))

    kind = m["ATTITUDE_TYPE"].upper()
    if kind not in _TYPES:
        raise RawLogError(
            path,
            f"ATTITUDE_TYPE {m['ATTITUDE_TYPE']!r} not supported: expected {', '.join(_TYPES)}",
            where("ATTITUDE_TYPE"),
            "ATTITUDE_TYPE",
        )
    qtype = m.get("QUATERNION_TYPE", "").upper()
    if qtype not in ("FIRST", "LAST"):
        raise RawLogError(
            path,
            "QUATERNION_TYPE: expected FIRST or LAST",
            where("QUATERNION_TYPE"),
            "QUATERNION_TYPE",
        )
    system = m["TIME_SYSTEM"].upper()
    if system not in _TIME_SYSTEMS:
        raise RawLogError(
            path,
            f"TIME_SYSTEM {system!r} not supported: expected {', '.join(_TIME_SYSTEMS)}",
            where("TIME_SYSTEM"),
            "TIME_SYSTEM",
        )
    direction = m["ATTITUDE_DIR"].upper()
    if direction not in ("A2B", "B2A"):
        raise RawLogError(
            path, "ATTITUDE_DIR: expected A2B or B2A", where("ATTITUDE_DIR"), "ATTITUDE_DIR"
        )
    frame_a, frame_b = m["REF_FRAME_A"].upper(), m["REF_FRAME_B"].upper()
    body_is_b = not frame_a.startswith("SC_BODY")
    reference = frame_a if body_is_b else frame_b
    if not (frame_b if body_is_b else frame_a).startswith("SC_BODY"):
        raise RawLogError(
            path,
            f"REF_FRAME_A {frame_a!r}, REF_FRAME_B {frame_b!r}: expected one SC_BODY_n frame",
            where("REF_FRAME_B"),
            "REF_FRAME_B",
        )
    n_values = 4 + _TYPES[kind]
    ns = np.empty(len(rows), np.int64)
    values = np.empty((len(rows), n_values))
    for i, (number, cells) in enumerate(rows):
        if len(cells) != 1 + n_values:
            raise RawLogError(
                path,
                f"expected an epoch and {n_values} numbers for {kind}, got {len(cells)} fields",
                number,
            )
        try:
            ns[i] = parse_epoch(cells[0])
        except ValueError as exc:
            raise RawLogError(path, str(exc), number, "EPOCH") from None
        for j, cell in enumerate(cells[1:]):
            try:
                values[i, j] = float(cell)
            except ValueError:
                raise RawLogError(path, f"expected a number, got {cell!r}", number) from None
        if not np.all(np.isfinite(values[i])):
            raise RawLogError(path, "expected finite numbers", number)
    span = []
    for key in ("START_TIME", "STOP_TIME"):
        try:
            span.append(parse_epoch(m[key]))
        except ValueError as exc:
            raise RawLogError(path, str(exc), where(key), key) from None
    slack = 10**6  # 1 ms: START_TIME/STOP_TIME may be written to fewer digits than the epochs
    outside = (ns < span[0] - slack) | (ns > span[1] + slack)
    if outside.any():
        message = f"outside START_TIME .. STOP_TIME ({m['START_TIME']} .. {m['STOP_TIME']})"
        raise RawLogError(path, message, rows[int(np.argmax(outside))][0], "EPOCH")
    t = _to_utc(ns, system)
    q = values[:, 0:4] if qtype == "FIRST" else np.roll(values[:, 0:4], 1, axis=1)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    if np.any(norm == 0):
        raise RawLogError(path, "a zero quaternion", rows[int(np.argmax(norm[:, 0] == 0))][0])
    q = q / norm
    # A2B with A the reference: the attitude matrix A→B is gᵀ, q's components are those of g.
    if (direction == "A2B") != body_is_b:
        q = q * np.array([1.0, -1.0, -1.0, -1.0])
    to_g = _frame_to_greenwich(path, where("REF_FRAME_A"), reference, t)
    if to_g is not None:
        q = matrix_to_quat(to_g @ quat_to_matrix(q))
    omega = None
    if _TYPES[kind]:
        rate = np.radians(values[:, 4:7])
        rate_frame = m.get("RATE_FRAME", "REF_FRAME_B" if body_is_b else "REF_FRAME_A").upper()
        in_body = rate_frame == ("REF_FRAME_B" if body_is_b else "REF_FRAME_A")
        g = quat_to_matrix(q)
        if not in_body:  # reference components → Greenwich → body
            if to_g is not None:
                rate = np.einsum("nij,nj->ni", to_g, rate)
            rate = np.einsum("nji,nj->ni", g, rate)
        # relative to the reference frame → absolute: add that frame's rotation rate
        frame_rate = OMEGA_EARTH if to_g is None else 0.0  # TEME is taken as inertial
        omega = rate + frame_rate * g[:, 2, :]
    return t, q, omega
