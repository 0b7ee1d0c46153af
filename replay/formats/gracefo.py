"""GRACE-FO Level-1B ASCII products (RL04): MAG1B, SCA1B and GNV1B, recognised by their header.

Each file opens with a YAML header ending ``# End of YAML header`` whose
``global_attributes.title`` names the product (``GRACE-FO Level-1B Magnetometer and Torque Rod
Data``, ``... Star Camera Data``, ``... GPS Navigation Data``); whitespace-separated records
follow, one per line, in the order of the header's ``variables`` (docs/ingest.md). Times are
GPS seconds past 2000-01-01 12:00:00 GPS, turned into UTC with the leap-second table.

* **MAG1B** (``replay convert --mag``): the platform magnetometer ``MfvX/Y/Z_RAW`` in µT
  (read as nT) and the six magnetorquer currents ``torque1A … torque3B`` in mA (read as A).
  The field is sampled at 1 Hz on 2 Hz tags: each value is repeated exactly on the next tag,
  and only the first tag carrying a value is kept. ``time_frac`` is declared in nanoseconds
  but holds microseconds in RL04; the unit is taken from the header's
  ``start_time_epoch_secs``, which carries the first record's time.
* **SCA1B** (``--attitude``): the quaternion (scalar first) of the star-camera attitude, SRF →
  inertial (v_I = R(q) v_SRF); turned into body (SRF) → Greenwich with the IAU
  2006/2000A celestial-to-terrestrial matrix (pyerfa ``c2t06a``, UT1 = UTC, no polar motion,
  as :func:`replay.formats.orbitfiles.celestial_to_greenwich`).
* **GNV1B** (``--orbit``): precise-orbit positions (m) and Earth-relative velocities (m/s) in
  ITRF (``coord_ref`` E), taken as the Greenwich frame with polar motion neglected, as an
  ITRF OEM is (:func:`replay.formats.orbitfiles.read_oem`).
"""

from __future__ import annotations

import os
import re
import stat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from estimator.astro.frames import matrix_to_quat, quat_conjugate, quat_multiply, quat_to_matrix
from estimator.astro.timescale import NS
from estimator.environment.orbit import EphemerisOrbit
from replay.formats.errors import RawLogError, read_text
from replay.formats.orbitfiles import OrbitInput
from replay.formats.times import GPS_EPOCH, gps_minus_utc, gps_to_utc, iso_text

#: the header's end marker
HEADER_END = "# End of YAML header"
#: product → the header title (``global_attributes.title``)
TITLES = {
    "MAG1B": "GRACE-FO Level-1B Magnetometer and Torque Rod Data",
    "SCA1B": "GRACE-FO Level-1B Star Camera Data",
    "GNV1B": "GRACE-FO Level-1B GPS Navigation Data",
}
#: the variables each product's records hold, in order (the header's ``variables``)
VARIABLES = {
    "MAG1B": (
        "time_intg time_frac GRACEFO_id time_ref MfvX_RAW MfvY_RAW MfvZ_RAW torque1A torque2A "
        "torque3A torque1B torque2B torque3B MF_BCalX MF_BCalY MF_BCalZ torque_cal qualflg"
    ).split(),
    "SCA1B": (
        "gps_time GRACEFO_id sca_id quatangle quaticoeff quatjcoeff quatkcoeff qual_rss qualflg"
    ).split(),
    "GNV1B": (
        "gps_time GRACEFO_id coord_ref xpos ypos zpos xpos_err ypos_err zpos_err xvel yvel zvel "
        "xvel_err yvel_err zvel_err qualflg"
    ).split(),
}
#: the six magnetorquer current columns of MAG1B (mA in the file)
TORQUER_COILS = ("torque1A", "torque2A", "torque3A", "torque1B", "torque2B", "torque3B")
#: 2000-01-01 12:00:00 GPS, the products' epoch, in GPS ns since the GPS epoch (1980-01-06)
EPOCH_GPS_NS = int((np.datetime64("2000-01-01T12:00:00", "ns") - GPS_EPOCH).astype("int64"))
_TITLE = re.compile(r"^\s*title:\s*(.*?)\s*$", re.M)
_SEC = 10**9
_PEEK_CHARS = 65_536


@dataclass
class Level1B:
    """A parsed product: the header lines, the variable names and the records as text cells."""

    path: Path
    product: str
    header: str
    names: list[str]
    cells: list[list[str]]
    first_line: int  # line number of the first record


@dataclass
class Mag1B:
    """MAG1B: the distinct field samples ``b_nt`` (UTC ``t``, nT, sensor frame) and every tag's
    coil currents ``current_a`` (UTC ``torquer_t``, A, one column per name in ``coils``)."""

    path: Path
    t: np.ndarray
    b_nt: np.ndarray
    torquer_t: np.ndarray
    current_a: np.ndarray
    coils: tuple[str, ...] = TORQUER_COILS
    records: int = 0
    notes: list[str] = field(default_factory=list)


@dataclass
class Sca1B:
    """SCA1B: the attitude q body (SRF) → Greenwich, scalar first, and the absolute ω (body)."""

    t: np.ndarray
    q: np.ndarray
    omega: np.ndarray


def product(path: str | Path) -> str | None:
    """``MAG1B``, ``SCA1B`` or ``GNV1B`` when ``path`` opens with that product's header (its
    ``title``), else None (also for an unreadable file or one that is not a regular file — a
    FIFO would block the peek —: the reader that follows says why)."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return None
        with open(path, encoding="utf-8", errors="replace") as f:
            head = f.read(_PEEK_CHARS)
    except OSError:
        return None
    if not head.startswith("header:"):
        return None
    end = head.find(HEADER_END)
    m = _TITLE.search(head if end < 0 else head[:end])
    if m is None:
        return None
    return next((p for p, title in TITLES.items() if m.group(1) == title), None)


def read_level1b(path: str | Path, expected: str) -> Level1B:
    """The header and records of a Level-1B product ``expected``; errors name the line."""
    path = Path(path)
    text = read_text(path)
    lines = text.splitlines()
    end = next((k for k, s in enumerate(lines) if s.strip() == HEADER_END), None)
    if end is None:
        raise RawLogError(path, f"no {HEADER_END!r} line: not a GRACE-FO Level-1B ASCII file")
    header = "\n".join(lines[:end])
    m = _TITLE.search(header)
    if m is None or m.group(1) != TITLES[expected]:
        found = "none" if m is None else repr(m.group(1))
        raise RawLogError(path, f"header title {found}: expected {TITLES[expected]!r}")
    names = _variables(header)
    if names != VARIABLES[expected]:
        raise RawLogError(
            path,
            f"header variables {' '.join(names)}: expected {' '.join(VARIABLES[expected])}",
            field="variables",
        )
    cells = [s.split() for s in lines[end + 1 :]]
    for k, row in enumerate(cells):
        if len(row) != len(names):
            raise RawLogError(
                path,
                f"expected {len(names)} fields ({' '.join(names)}), got {len(row)}",
                end + 2 + k,
            )
    if not cells:
        raise RawLogError(path, "no records after the header", end + 1)
    m = re.search(r"^\s*num_records:\s*(\d+)\s*$", header, re.M)
    if m is not None and int(m.group(1)) != len(cells):
        raise RawLogError(
            path, f"num_records {m.group(1)} but {len(cells)} records follow", field="num_records"
        )
    return Level1B(path, expected, header, names, cells, end + 2)


def _variables(header: str) -> list[str]:
    """The names under ``variables:`` (entries ``    - name:``)."""
    tail = header.split("\n  variables:", 1)
    if len(tail) < 2:
        return []
    return re.findall(r"^    - ([A-Za-z0-9_]+):\s*$", tail[1], re.M)


def _numbers(doc: Level1B, column: str) -> np.ndarray:
    k = doc.names.index(column)
    try:
        x = np.array([row[k] for row in doc.cells], dtype=float)
    except ValueError:
        bad = next(n for n, row in enumerate(doc.cells) if not _is_float(row[k]))
        raise RawLogError(
            doc.path,
            f"expected a number, got {doc.cells[bad][k]!r}",
            doc.first_line + bad,
            column,
        ) from None
    if not np.all(np.isfinite(x)):
        bad = int(np.flatnonzero(~np.isfinite(x))[0])
        raise RawLogError(
            doc.path, f"expected a finite number, got {doc.cells[bad][k]!r}", doc.first_line + bad
        )
    return x


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _integers(doc: Level1B, column: str) -> np.ndarray:
    k = doc.names.index(column)
    for n, row in enumerate(doc.cells):
        if not row[k].isdigit():
            raise RawLogError(
                doc.path, f"expected a whole number ≥ 0, got {row[k]!r}", doc.first_line + n, column
            )
    return np.array([int(row[k]) for row in doc.cells], dtype=np.int64)


def _constant(doc: Level1B, column: str, allowed: str) -> None:
    k = doc.names.index(column)
    for n, row in enumerate(doc.cells):
        if row[k] not in allowed:
            raise RawLogError(
                doc.path,
                f"{row[k]!r}: only {' or '.join(allowed)} is supported",
                doc.first_line + n,
                column,
            )


def _utc(doc: Level1B, gps_ns_since_2000: np.ndarray) -> np.ndarray:
    """GPS ns past the products' epoch → UTC ``datetime64[ns]``, strictly increasing."""
    t = gps_to_utc(gps_ns_since_2000 + EPOCH_GPS_NS)
    step = np.diff(t.view("int64"))
    if np.any(step <= 0):
        n = int(np.flatnonzero(step <= 0)[0]) + 1
        raise RawLogError(doc.path, "time tags must increase", doc.first_line + n, doc.names[0])
    return t


def _frac_scale(doc: Level1B, intg: np.ndarray, frac: np.ndarray) -> int:
    """ns per ``time_frac`` unit: 1000 (µs, as RL04 writes it) or 1 (ns, as declared), chosen by
    the header's ``start_time_epoch_secs`` (the first record's time)."""
    m = re.search(r"^\s*start_time_epoch_secs:\s*([0-9.]+)\s*$", doc.header, re.M)
    if m is not None:
        start = float(m.group(1))
        for scale in (1000, 1):
            if abs(intg[0] + frac[0] * scale * 1e-9 - start) < 5e-7:
                return scale
    if np.all(frac < 1_000_000):
        return 1000
    return 1


def read_mag1b(path: str | Path) -> Mag1B:
    """MAG1B: the field where it changes (first tag of each value; µT → nT) and every tag's
    coil currents (mA → A), both on UTC."""
    doc = read_level1b(path, "MAG1B")
    _constant(doc, "time_ref", "G")
    intg, frac = _integers(doc, "time_intg"), _integers(doc, "time_frac")
    scale = _frac_scale(doc, intg, frac)
    t_all = _utc(doc, intg * _SEC + frac * scale)
    b_all = np.column_stack([_numbers(doc, f"Mfv{a}_RAW") for a in "XYZ"]) * 1e3
    currents = np.column_stack([_numbers(doc, c) for c in TORQUER_COILS]) * 1e-3
    new = np.ones(len(b_all), bool)
    new[1:] = np.any(b_all[1:] != b_all[:-1], axis=1)
    unit = "µs" if scale == 1000 else "ns"
    notes = [
        f"{doc.path}: GRACE-FO MAG1B, {len(doc.cells)} records on GPS time: "
        f"{int(new.sum())} distinct field samples kept (a value repeated on the next tag is "
        f"dropped), time_frac read in {unit}, µT → nT, six coil currents mA → A"
    ]
    return Mag1B(
        doc.path, t_all[new], b_all[new], t_all, currents, records=len(doc.cells), notes=notes
    )


def read_sca1b(path: str | Path) -> Sca1B:
    """SCA1B: q body (SRF) → Greenwich and the absolute angular velocity in body axes (rad/s,
    from the quaternion's central differences, ω = 2 vec(q̄ ⊗ q̇) of the inertial attitude)."""
    doc = read_level1b(path, "SCA1B")
    t = _utc(doc, _integers(doc, "gps_time") * _SEC)
    q_I = np.column_stack(
        [_numbers(doc, c) for c in ("quatangle", "quaticoeff", "quatjcoeff", "quatkcoeff")]
    )
    norm = np.linalg.norm(q_I, axis=1)
    if np.any(np.abs(norm - 1) > 1e-3):
        n = int(np.flatnonzero(np.abs(norm - 1) > 1e-3)[0])
        raise RawLogError(
            doc.path, f"quaternion norm {norm[n]:.6g} is not 1", doc.first_line + n, "quatangle"
        )
    q_I = q_I / norm[:, None]
    flip = np.einsum("ij,ij->i", q_I[1:], q_I[:-1]) < 0  # one hemisphere
    q_I *= np.where(np.concatenate([[False], np.logical_xor.accumulate(flip)]), -1, 1)[:, None]
    g = gcrs_to_greenwich(t) @ quat_to_matrix(q_I)
    s = (t - t[0]) / np.timedelta64(1, "s")
    if len(t) > 1:
        q_dot = np.gradient(q_I, s, axis=0)
        omega = 2 * quat_multiply(quat_conjugate(q_I), q_dot)[:, 1:]
    else:
        omega = np.zeros((1, 3))
    return Sca1B(t, matrix_to_quat(g), omega)


def gcrs_to_greenwich(t: np.ndarray) -> np.ndarray:
    """The GCRS → Greenwich matrices (N, 3, 3) at UTC ``t``: IAU 2006/2000A ``c2t06a``,
    UT1 = UTC, no polar motion."""
    import erfa

    from estimator.astro.timescale import julian_date

    whole, frac = julian_date(np.asarray(t, NS))
    tt_frac = frac + (gps_minus_utc(t) + 19 + 32.184) / 86400.0
    return np.asarray(erfa.c2t06a(whole, tt_frac, whole, frac, 0.0, 0.0))


def read_gnv1b(path: str | Path) -> OrbitInput:
    """GNV1B: the precise orbit (ITRF = Greenwich, m, m/s) as an :class:`OrbitInput`."""
    doc = read_level1b(path, "GNV1B")
    _constant(doc, "coord_ref", "E")
    t = _utc(doc, _integers(doc, "gps_time") * _SEC)
    if len(t) < 2:
        raise RawLogError(doc.path, "an ephemeris needs at least 2 records")
    r = np.column_stack([_numbers(doc, f"{a}pos") for a in "xyz"])
    v = np.column_stack([_numbers(doc, f"{a}vel") for a in "xyz"])
    note = (
        f"{doc.path}: GRACE-FO GNV1B, {len(t)} ITRF states {iso_text(t[0])} .. "
        f"{iso_text(t[-1])} UTC (polar motion neglected)"
    )
    orb = EphemerisOrbit(t, r, v)
    return OrbitInput(doc.path, "gnv1b", orb, t[[0, -1]], "ITRF", [note])
