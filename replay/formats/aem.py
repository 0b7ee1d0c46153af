"""CCSDS Attitude Ephemeris Message (AEM): KVN versions 2.0 and 1.0, and XML (NDM/XML), written
and read.

Written (one segment, every epoch of the attitude history):

* **2.0** (CCSDS 504.0-B-2, the default): ``REF_FRAME_A = ITRF`` (the project's Greenwich
  frame, see below), ``REF_FRAME_B = SC_BODY_1`` (the body axes x1 x2 x3), ``TIME_SYSTEM =
  UTC``, ``ATTITUDE_TYPE = QUATERNION/ANGVEL``, ``ANGVEL_FRAME = SC_BODY_1``; data lines
  ``EPOCH Q1 Q2 Q3 QC ANGVEL_X ANGVEL_Y ANGVEL_Z``. 504.0-B-2 fixes the quaternion order
  (scalar QC last) and the direction (from frame A to frame B): it has no ``QUATERNION_TYPE``
  and no ``ATTITUDE_DIR``.
* **1.0** (504.0-B-1, ``version="1.0"``): ``REF_FRAME_A = ITRF-93`` (B-1's name),
  ``ATTITUDE_DIR = A2B``, ``ATTITUDE_TYPE = QUATERNION/RATE``, ``QUATERNION_TYPE = FIRST``,
  ``EULER_ROT_SEQ = 321``; data lines ``EPOCH QC Q1 Q2 Q3 Z_RATE Y_RATE X_RATE``: the rates
  are the time derivatives of the 3-2-1 Euler angles of the rotation A → B (:func:`euler_rates`;
  Orekit reads B-1's QUATERNION/RATE so), which are singular where the second angle is ±90°.
  Version 2.0's angular velocity has no such singularity.
* **XML** (:func:`aem_xml`): the 2.0 message in NDM/XML, ``<aem id="CCSDS_AEM_VERS"
  version="2.0">`` with ``quaternionAngVel`` attitude states.

Epochs are written with 9 decimals (ns), rates in deg/s. The rotation A → B has the
attitude matrix gᵀ (frame A components → frame B components), the standard's
A(q) = (QC² − |q|²) I + 2 q qᵀ − 2 QC [q×], so its quaternion has the components of the
project's g (docs/method.md §3): [w, x, y, z] = [QC, Q1, Q2, Q3]. The angular velocity is
that of the body relative to frame A, in body axes: ω − gᵀ(0, 0, ωe), ω the absolute angular
velocity of the estimate.

The Greenwich frame (TEME turned by GMST, IAU-82) is written as ITRF with polar motion
neglected and UT1 = UTC (docs/api.md): it differs from a true ITRF by the polar motion
(≲ 0.5″) and by UT1 − UTC (< 0.9 s, < 0.004° about the pole).

Read: KVN 1.0 and 2.0 and XML 2.0, every segment; ``QUATERNION`` (both versions),
``QUATERNION/RATE`` (1.0: with ``EULER_ROT_SEQ`` the Euler angle rates of that sequence,
without it the angular velocity components in ``RATE_FRAME``), ``QUATERNION/ANGVEL`` (2.0,
the angular velocity of frame B relative to frame A in ``ANGVEL_FRAME``); either direction and
either quaternion order where the version has them; reference frames ITRF (any realization),
GTOD (= Greenwich) and TEME (turned by GMST); time systems UTC, TAI, GPS, TT.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np
from scipy.spatial.transform import Rotation

from estimator.astro.constants import OMEGA_EARTH
from estimator.astro.frames import matrix_to_quat, quat_to_matrix, rotation_z
from estimator.astro.timescale import NS, gmst
from replay.formats.errors import RawLogError, read_text
from replay.formats.times import gps_minus_utc

VERSIONS = ("2.0", "1.0")
#: header keywords in the standard's order (mandatory ones)
HEADER_KEYS = ("CCSDS_AEM_VERS", "CREATION_DATE", "ORIGINATOR")
#: metadata keywords of each version in the standard's order; True = mandatory
METADATA_KEYS: dict[str, tuple[tuple[str, bool], ...]] = {
    "1.0": (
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
        ("RATE_FRAME", False),
        ("INTERPOLATION_METHOD", False),
        ("INTERPOLATION_DEGREE", False),
    ),
    "2.0": (
        ("OBJECT_NAME", True),
        ("OBJECT_ID", True),
        ("CENTER_NAME", False),
        ("REF_FRAME_A", True),
        ("REF_FRAME_B", True),
        ("TIME_SYSTEM", True),
        ("START_TIME", True),
        ("USEABLE_START_TIME", False),
        ("USEABLE_STOP_TIME", False),
        ("STOP_TIME", True),
        ("ATTITUDE_TYPE", True),
        ("EULER_ROT_SEQ", False),
        ("ANGVEL_FRAME", False),  # mandatory for QUATERNION/ANGVEL
        ("INTERPOLATION_METHOD", False),
        ("INTERPOLATION_DEGREE", False),
    ),
}
#: the name written for the Greenwich frame: B-1's annex value, the SANA registry's for B-2
GREENWICH_NAME = {"1.0": "ITRF-93", "2.0": "ITRF"}
BODY_NAME = "SC_BODY_1"
#: the Euler sequence of the 1.0 rates
EULER_SEQUENCE = "321"
#: attitude types read, and the numbers after the epoch on a data line
_TYPES = {
    "1.0": {"QUATERNION": 4, "QUATERNION/RATE": 7},
    "2.0": {"QUATERNION": 4, "QUATERNION/ANGVEL": 7},
}
_TIME_SYSTEMS = ("UTC", "TAI", "GPS", "TT")
_KEY = re.compile(r"^\s*([A-Z0-9_]+)\s*=\s*(.*?)\s*$")
_EPOCH = re.compile(r"^(\d{4})-(?:(\d{2})-(\d{2})|(\d{3}))T(\d{2}):(\d{2}):(\d{2})(?:\.(\d+))?Z?$")
_COMMENTS = (
    "Greenwich frame of flight-replay written as ITRF: TEME turned by GMST (IAU-82),",
    "polar motion neglected, UT1 = UTC. Rates: body relative to REF_FRAME_A.",
)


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
    version: str = ""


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


# --------------------------------------------------------------------------------------
# Euler angle rates (version 1.0)
# --------------------------------------------------------------------------------------


def _axes(sequence: str) -> str:
    """``"321"`` → ``"ZYX"`` (scipy's intrinsic axes)."""
    return "".join("XYZ"[int(c) - 1] for c in sequence)


def _euler_rate_matrix(m_ab: np.ndarray, sequence: str) -> tuple[np.ndarray, np.ndarray]:
    """Euler angles θ (N, 3) of the rotation with attitude matrix ``m_ab`` (frame A → frame B
    components, m_ab = M_a3(θ3) M_a2(θ2) M_a1(θ1), M_a the frame rotation about axis a) and
    the matrix K (N, 3, 3) with ω = K θ̇, ω the angular velocity of B relative to A in B axes:
    ω = M_a3 M_a2 e_a1 θ̇1 + M_a3 e_a2 θ̇2 + e_a3 θ̇3."""
    axes = _axes(sequence)
    theta = Rotation.from_matrix(np.transpose(m_ab, (0, 2, 1))).as_euler(axes)
    e = np.eye(3)
    a1, a2, a3 = (int(c) - 1 for c in sequence)
    m2 = Rotation.from_euler(axes[1], theta[:, 1:2]).as_matrix().transpose(0, 2, 1)
    m3 = Rotation.from_euler(axes[2], theta[:, 2:3]).as_matrix().transpose(0, 2, 1)
    k = np.empty(m_ab.shape)
    k[:, :, 0] = np.einsum("nij,njk,k->ni", m3, m2, e[a1])
    k[:, :, 1] = m3[:, :, a2]
    k[:, :, 2] = e[a3]
    return theta, k


def euler_rates(q: np.ndarray, omega_rel: np.ndarray, sequence: str = EULER_SEQUENCE) -> np.ndarray:
    """θ̇ (N, 3, rad/s, in sequence order) of the Euler angles of the rotation Greenwich → body
    (attitude matrix gᵀ, g = quat_to_matrix(q)), ω_rel (N, 3) the body's angular velocity
    relative to Greenwich in body axes; θ̇ = K⁻¹ ω_rel (:func:`_euler_rate_matrix`)."""
    _, k = _euler_rate_matrix(np.transpose(quat_to_matrix(q), (0, 2, 1)), sequence)
    return np.linalg.solve(k, omega_rel[..., None])[..., 0]


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------


def _prepare(
    t: np.ndarray, q: np.ndarray, omega: np.ndarray
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Epochs, unit quaternions and the angular velocity relative to Greenwich (rad/s)."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return format_epoch(np.asarray(t, NS)), q, np.asarray(omega, float) - _earth_rate_body(q)


def _metadata(
    version: str, epochs: list[str], object_name: str, object_id: str
) -> list[tuple[str, str]]:
    """(keyword, value) of the metadata block in the standard's order."""
    items = [
        ("OBJECT_NAME", object_name.strip() or "UNKNOWN"),
        ("OBJECT_ID", object_id.strip() or "UNKNOWN"),
        ("CENTER_NAME", "EARTH"),
        ("REF_FRAME_A", GREENWICH_NAME[version]),
        ("REF_FRAME_B", BODY_NAME),
    ]
    if version == "1.0":
        items.append(("ATTITUDE_DIR", "A2B"))
    items += [
        ("TIME_SYSTEM", "UTC"),
        ("START_TIME", epochs[0]),
        ("USEABLE_START_TIME", epochs[0]),
        ("USEABLE_STOP_TIME", epochs[-1]),
        ("STOP_TIME", epochs[-1]),
    ]
    if version == "1.0":
        items += [
            ("ATTITUDE_TYPE", "QUATERNION/RATE"),
            ("QUATERNION_TYPE", "FIRST"),
            ("EULER_ROT_SEQ", EULER_SEQUENCE),
        ]
    else:
        items += [("ATTITUDE_TYPE", "QUATERNION/ANGVEL"), ("ANGVEL_FRAME", BODY_NAME)]
    return items + [("INTERPOLATION_METHOD", "LINEAR"), ("INTERPOLATION_DEGREE", "1")]


def aem_text(
    t: np.ndarray,
    q: np.ndarray,
    omega: np.ndarray,
    object_name: str,
    object_id: str,
    creation_date: np.datetime64,
    originator: str = "FLIGHT-REPLAY",
    comments: tuple[str, ...] = (),
    version: str = "2.0",
) -> str:
    """The AEM (KVN, ``version`` 2.0 or 1.0) of an attitude history on the times ``t``: q body
    → Greenwich (N, 4), ω absolute (N, 3, rad/s, body axes); see the module docstring."""
    if version not in VERSIONS:
        raise ValueError(f"AEM version {version!r}: expected 2.0 or 1.0")
    epochs, q, omega_rel = _prepare(t, q, omega)
    if version == "1.0":
        values = np.hstack([q, np.degrees(euler_rates(q, omega_rel))])
    else:
        values = np.hstack([np.roll(q, -1, axis=1), np.degrees(omega_rel)])
    created = format_epoch(np.asarray([creation_date], NS))[0][:23]
    lines = [
        f"CCSDS_AEM_VERS = {version}",
        *(f"COMMENT {c}" for c in comments),
        f"CREATION_DATE = {created}",
        f"ORIGINATOR = {originator}",
        "",
        "META_START",
        *(f"COMMENT {c}" for c in _COMMENTS),
        *(f"{k} = {v}" for k, v in _metadata(version, epochs, object_name, object_id)),
        "META_STOP",
        "",
        "DATA_START",
    ]
    for epoch, row in zip(epochs, values.tolist(), strict=True):
        lines.append(f"{epoch} " + " ".join(f"{x:.16e}" for x in row))
    lines += ["DATA_STOP", ""]
    return "\n".join(lines)


def aem_xml(
    t: np.ndarray,
    q: np.ndarray,
    omega: np.ndarray,
    object_name: str,
    object_id: str,
    creation_date: np.datetime64,
    originator: str = "FLIGHT-REPLAY",
    comments: tuple[str, ...] = (),
) -> str:
    """The AEM 2.0 in NDM/XML (``quaternionAngVel`` states) of the history :func:`aem_text`
    writes."""
    epochs, q, omega_rel = _prepare(t, q, omega)
    rate = np.degrees(omega_rel)
    created = format_epoch(np.asarray([creation_date], NS))[0][:23]

    def element(name: str, value: str) -> str:
        return f"<{name}>{escape(value)}</{name}>"

    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<aem id="CCSDS_AEM_VERS" version="2.0">',
        "  <header>",
        *(f"    {element('COMMENT', c)}" for c in comments),
        f"    {element('CREATION_DATE', created)}",
        f"    {element('ORIGINATOR', originator)}",
        "  </header>",
        "  <body>",
        "    <segment>",
        "      <metadata>",
        *(f"        {element('COMMENT', c)}" for c in _COMMENTS),
        *(f"        {element(k, v)}" for k, v in _metadata("2.0", epochs, object_name, object_id)),
        "      </metadata>",
        "      <data>",
    ]
    for epoch, (w, x, y, z), (rx, ry, rz) in zip(epochs, q.tolist(), rate.tolist(), strict=True):
        out.append(
            f"        <attitudeState><quaternionAngVel><EPOCH>{epoch}</EPOCH><quaternion>"
            f"<Q1>{x!r}</Q1><Q2>{y!r}</Q2><Q3>{z!r}</Q3><QC>{w!r}</QC></quaternion><angVel>"
            f"<ANGVEL_X>{rx!r}</ANGVEL_X><ANGVEL_Y>{ry!r}</ANGVEL_Y><ANGVEL_Z>{rz!r}</ANGVEL_Z>"
            "</angVel></quaternionAngVel></attitudeState>"
        )
    out += ["      </data>", "    </segment>", "  </body>", "</aem>", ""]
    return "\n".join(out)


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------

#: one data line: (line number or None, the cells, where it is when there is no line number)
Row = tuple[int | None, list[str], str | None]


def _frame_to_greenwich(
    path: Path, line: int | None, frame: str, t: np.ndarray
) -> np.ndarray | None:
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
    """Read a CCSDS AEM (KVN 1.0 or 2.0, or XML 2.0); errors name the file, the line (KVN) or
    the element (XML) and the keyword."""
    path = Path(path)
    text = read_text(path)
    if text.lstrip().startswith("<"):
        header, segments = _parse_xml(path, text)
    else:
        header, segments = _parse_kvn(path, text)
    version = header.get("CCSDS_AEM_VERS", "")
    at = _int_or_none(header.get("_line CCSDS_AEM_VERS"))
    if version not in VERSIONS:
        message = f"version {version!r} not supported: expected 1.0 or 2.0"
        raise RawLogError(path, message, at, "CCSDS_AEM_VERS")
    if not any(s["rows"] for s in segments):
        raise RawLogError(path, "no attitude data lines between DATA_START and DATA_STOP")
    ts, qs, ws = [], [], []
    name = object_id = ""
    for s in segments:
        if not s["rows"]:
            continue
        t, q, w = _segment(path, version, s["meta"], s["rows"])
        ts.append(t)
        qs.append(q)
        ws.append(w)
        name, object_id = s["meta"].get("OBJECT_NAME", ""), s["meta"].get("OBJECT_ID", "")
    t = np.concatenate(ts)
    if np.any(np.diff(t.astype(np.int64)) <= 0):
        k = int(np.argmax(np.diff(t.astype(np.int64)) <= 0)) + 1
        line, _, label = [r for s in segments for r in s["rows"]][k]
        message = "epochs must increase (segments must not overlap)"
        raise RawLogError(path, message, line, "EPOCH" if label is None else f"{label} EPOCH")
    omega = None if any(w is None for w in ws) else np.concatenate(ws)
    comments = header.get("_comments", [])
    return Attitude(t, np.concatenate(qs), omega, name, object_id, comments, version)


def _int_or_none(value: object) -> int | None:
    return int(str(value)) if value is not None else None


def _parse_kvn(path: Path, text: str) -> tuple[dict, list[dict]]:
    """The header keywords and the segments (metadata, data rows) of a KVN message."""
    header: dict = {}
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
            segments.append({"meta": meta, "rows": []})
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
            data.append((number, line.split(), None))
            continue
        m = _KEY.match(line)
        if not m:
            raise RawLogError(path, f"expected KEYWORD = value, got {line[:40]!r}", number)
        key, value = m.groups()
        target = meta if meta is not None else header
        target[key] = value
        target[f"_line {key}"] = str(number)
    if "CCSDS_AEM_VERS" not in header:
        raise RawLogError(path, "missing CCSDS_AEM_VERS (is this a CCSDS AEM in KVN form?)", 1)
    if meta is not None:
        raise RawLogError(path, "META_START without META_STOP", int(meta["_line"]))
    header["_comments"] = comments
    return header, segments


def _local(tag: str) -> str:
    """An element name without its namespace."""
    return tag.rsplit("}", 1)[-1]


#: the XML attitude states read, and the child elements holding their numbers in order
_XML_STATES = {
    "quaternionEphemeris": ("QUATERNION", ("quaternion",)),
    "quaternionAngVel": ("QUATERNION/ANGVEL", ("quaternion", "angVel")),
}


def _parse_xml(path: Path, text: str) -> tuple[dict, list[dict]]:
    """The header and segments of an NDM/XML AEM (version 2.0), shaped as :func:`_parse_kvn`
    gives them; data cells in the 2.0 KVN order (EPOCH Q1 Q2 Q3 QC ANGVEL_X..Z)."""
    if re.search(r"<!(DOCTYPE|ENTITY)", text):
        raise RawLogError(
            path, "XML with a DOCTYPE or ENTITY declaration refused (NDM/XML has none)"
        )
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as exc:
        raise RawLogError(path, f"not well-formed XML ({exc})", exc.position[0]) from None
    aem = (
        root
        if _local(root.tag) == "aem"
        else next((e for e in root.iter() if _local(e.tag) == "aem"), None)
    )
    if aem is None:
        raise RawLogError(path, "no <aem> element (is this a CCSDS AEM in XML?)")
    version = aem.get("version", "")
    if version != "2.0":
        message = f"XML AEM version {version!r} not supported: expected 2.0 (KVN reads 1.0)"
        raise RawLogError(path, message, None, "version")

    def children(parent: ElementTree.Element | None, name: str) -> list[ElementTree.Element]:
        return [] if parent is None else [e for e in parent if _local(e.tag) == name]

    def fields(parent: ElementTree.Element | None) -> dict:
        out: dict = {}
        for e in [] if parent is None else list(parent):
            if _local(e.tag) != "COMMENT":
                out[_local(e.tag)] = (e.text or "").strip()
        return out

    head = children(aem, "header")
    header = fields(head[0] if head else None)
    header["CCSDS_AEM_VERS"] = version
    comments = [(c.text or "").strip() for h in head for c in children(h, "COMMENT")]
    segments = []
    body = children(aem, "body")
    for s in children(body[0] if body else None, "segment"):
        metadata = children(s, "metadata")
        meta = fields(metadata[0] if metadata else None)
        comments += [(c.text or "").strip() for m in metadata for c in children(m, "COMMENT")]
        rows: list[Row] = []
        for k, state in enumerate(
            e for d in children(s, "data") for e in children(d, "attitudeState")
        ):
            label = f"attitudeState {k + 1}"
            inner = list(state)
            kind = _local(inner[0].tag) if inner else ""
            if kind not in _XML_STATES:
                expected = ", ".join(_XML_STATES)
                raise RawLogError(path, f"<{kind}> not supported: expected {expected}", None, label)
            cells = [(inner[0].findtext("EPOCH") or "").strip()]
            for group in _XML_STATES[kind][1]:
                for part in children(inner[0], group):
                    cells += [(e.text or "").strip() for e in part]
            rows.append((None, cells, label))
        segments.append({"meta": meta, "rows": rows})
    header["_comments"] = comments
    return header, segments


def _segment(path: Path, version: str, m: dict[str, str], rows: list[Row]) -> tuple:
    """(t UTC, q body → Greenwich, ω absolute in body axes or None) of one segment."""
    mline = _int_or_none(m.get("_line"))
    for key, mandatory in METADATA_KEYS[version]:
        if mandatory and key not in m:
            raise RawLogError(path, f"missing {key} in the metadata block", mline, key)

    def where(key: str) -> int | None:
        return _int_or_none(m.get(f"_line {key}", m.get("_line")))

    def bad(key: str, message: str) -> RawLogError:
        return RawLogError(path, message, where(key), key)

    kind = m["ATTITUDE_TYPE"].upper()
    types = _TYPES[version]
    if kind not in types:
        message = (
            f"ATTITUDE_TYPE {m['ATTITUDE_TYPE']!r} not supported in version {version}: "
            f"expected {', '.join(types)}"
        )
        raise bad("ATTITUDE_TYPE", message)
    if kind == "QUATERNION/ANGVEL" and "ANGVEL_FRAME" not in m:
        raise bad("ANGVEL_FRAME", "missing ANGVEL_FRAME (the frame of the angular velocity)")
    default_order = "FIRST" if version == "1.0" else "LAST"
    if version == "1.0" and "QUATERNION_TYPE" not in m:
        raise bad("QUATERNION_TYPE", "missing QUATERNION_TYPE (FIRST or LAST) in version 1.0")
    qtype = m.get("QUATERNION_TYPE", default_order).upper()
    if qtype not in ("FIRST", "LAST"):
        raise bad("QUATERNION_TYPE", "QUATERNION_TYPE: expected FIRST or LAST")
    system = m["TIME_SYSTEM"].upper()
    if system not in _TIME_SYSTEMS:
        raise bad(
            "TIME_SYSTEM",
            f"TIME_SYSTEM {system!r} not supported: expected {', '.join(_TIME_SYSTEMS)}",
        )
    direction = m.get("ATTITUDE_DIR", "A2B").upper()
    if direction not in ("A2B", "B2A"):
        raise bad("ATTITUDE_DIR", "ATTITUDE_DIR: expected A2B or B2A")
    frame_a, frame_b = m["REF_FRAME_A"].upper(), m["REF_FRAME_B"].upper()
    body_is_b = not frame_a.startswith("SC_BODY")
    reference = frame_a if body_is_b else frame_b
    if not (frame_b if body_is_b else frame_a).startswith("SC_BODY"):
        raise bad(
            "REF_FRAME_B",
            f"REF_FRAME_A {frame_a!r}, REF_FRAME_B {frame_b!r}: expected one SC_BODY_n frame",
        )
    n_values = types[kind]
    ns = np.empty(len(rows), np.int64)
    values = np.empty((len(rows), n_values))
    for i, (number, cells, label) in enumerate(rows):
        if len(cells) != 1 + n_values:
            raise RawLogError(
                path,
                f"expected an epoch and {n_values} numbers for {kind}, got {len(cells)} fields",
                number,
                label,
            )
        try:
            ns[i] = parse_epoch(cells[0])
        except ValueError as exc:
            raise RawLogError(path, str(exc), number, label or "EPOCH") from None
        for j, cell in enumerate(cells[1:]):
            try:
                values[i, j] = float(cell)
            except ValueError:
                raise RawLogError(path, f"expected a number, got {cell!r}", number, label) from None
        if not np.all(np.isfinite(values[i])):
            raise RawLogError(path, "expected finite numbers", number, label)
    span = []
    for key in ("START_TIME", "STOP_TIME"):
        try:
            span.append(parse_epoch(m[key]))
        except ValueError as exc:
            raise bad(key, str(exc)) from None
    slack = 10**6  # 1 ms: START_TIME/STOP_TIME may be written to fewer digits than the epochs
    outside = (ns < span[0] - slack) | (ns > span[1] + slack)
    if outside.any():
        k = int(np.argmax(outside))
        message = f"outside START_TIME .. STOP_TIME ({m['START_TIME']} .. {m['STOP_TIME']})"
        raise RawLogError(path, message, rows[k][0], rows[k][2] or "EPOCH")
    t = _to_utc(ns, system)
    q_file = values[:, 0:4] if qtype == "FIRST" else np.roll(values[:, 0:4], 1, axis=1)
    norm = np.linalg.norm(q_file, axis=1, keepdims=True)
    if np.any(norm == 0):
        k = int(np.argmax(norm[:, 0] == 0))
        raise RawLogError(path, "a zero quaternion", rows[k][0], rows[k][2])
    q_file = q_file / norm
    # the rotation "from" → "to" has the attitude matrix quat_to_matrix(q_file)ᵀ
    to_body = (direction == "A2B") == body_is_b
    q = q_file if to_body else q_file * np.array([1.0, -1.0, -1.0, -1.0])
    g_ref = quat_to_matrix(q)  # body → reference frame components
    ref_to_G = _frame_to_greenwich(path, where("REF_FRAME_A"), reference, t)
    if ref_to_G is not None:
        q = matrix_to_quat(ref_to_G @ g_ref)
    if n_values == 4:
        return t, q, None
    rate = np.radians(values[:, 4:7])
    if kind == "QUATERNION/RATE" and "EULER_ROT_SEQ" in m:
        omega_B = _rates_from_euler(path, m, where("EULER_ROT_SEQ"), q_file, rate, to_body)
    else:
        key = "ANGVEL_FRAME" if kind == "QUATERNION/ANGVEL" else "RATE_FRAME"
        omega_B = _body_rates(path, m, kind, rate, g_ref, body_is_b, where(key))
    # relative to the reference frame → absolute: add that frame's rotation rate
    frame_rate = OMEGA_EARTH if ref_to_G is None else 0.0  # TEME is taken as inertial
    return t, q, omega_B + frame_rate * quat_to_matrix(q)[:, 2, :]


def _rates_from_euler(
    path: Path,
    m: dict[str, str],
    line: int | None,
    q_file: np.ndarray,
    rate: np.ndarray,
    to_body: bool,
) -> np.ndarray:
    """The body's angular velocity relative to the reference frame, body axes, from the Euler
    angle rates of EULER_ROT_SEQ (in sequence order) of the file's rotation "from" → "to"."""
    sequence = m["EULER_ROT_SEQ"].strip()
    if (
        not re.fullmatch(r"[123]{3}", sequence)
        or sequence[0] == sequence[1]
        or sequence[1] == sequence[2]
    ):
        message = (
            f"EULER_ROT_SEQ {sequence!r}: expected three axes 1-3, no two adjacent alike (321)"
        )
        raise RawLogError(path, message, line, "EULER_ROT_SEQ")
    m_q = np.transpose(quat_to_matrix(q_file), (0, 2, 1))  # "from" → "to" components
    _, k = _euler_rate_matrix(m_q, sequence)
    w_to = np.einsum("nij,nj->ni", k, rate)  # "to" relative to "from", "to" axes
    if to_body:
        return w_to
    return -np.einsum("nji,nj->ni", m_q, w_to)  # "from" = body: reversed, in body axes


def _body_rates(
    path: Path,
    m: dict[str, str],
    kind: str,
    rate: np.ndarray,
    g_ref: np.ndarray,
    body_is_b: bool,
    line: int | None,
) -> np.ndarray:
    """The body's angular velocity relative to the reference frame, body axes, from an angular
    velocity in RATE_FRAME (1.0) or ANGVEL_FRAME (2.0: frame B relative to frame A)."""
    frames = {"REF_FRAME_A": m["REF_FRAME_A"].upper(), "REF_FRAME_B": m["REF_FRAME_B"].upper()}
    key = "ANGVEL_FRAME" if kind == "QUATERNION/ANGVEL" else "RATE_FRAME"
    body = frames["REF_FRAME_B" if body_is_b else "REF_FRAME_A"]
    given = m.get(key, body).upper()
    frame = frames.get(given, given)
    if frame not in frames.values():
        message = f"{key} {m[key]!r}: expected REF_FRAME_A or REF_FRAME_B or their names"
        raise RawLogError(path, message, line, key)
    if kind == "QUATERNION/ANGVEL" and not body_is_b:
        rate = -rate  # frame B (the reference) relative to frame A (the body)
    if frame != body:  # reference components → body
        rate = np.einsum("nji,nj->ni", g_ref, rate)
    return rate
