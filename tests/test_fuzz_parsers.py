"""Fuzzing the input parsers with hypothesis (docs/reliability.md, "Fuzzing"): telemetry CSV,
TLE, CCSDS OEM, the orbit-file reader (TLE, OEM or ephemeris CSV recognised from the content),
spacecraft.toml and MCAP reading (mutated bytes, mutated chunk sizes and compression names, and
files of the official ``mcap`` writer with oversized payloads and every compression), on
inputs built from valid files by mutation and on arbitrary text and bytes. The reference is
the parsers' contract: an input is either accepted — and then what comes out obeys the
documented invariants (finite values, strictly increasing times, an orbit that answers inside
its span) — or refused with the project's own error type (``RawLogError``,
``McapFileError``) naming the file; never another exception, never a hang (hypothesis'
deadline), and ``replay convert`` leaves no output file when it refuses.

``make test`` runs a few examples per parser (profile ``ci``); ``make fuzz`` runs the profile
``fuzz`` (``HYPOTHESIS_PROFILE=fuzz``: about ten minutes) and prints how many examples each
test tried (``--hypothesis-show-statistics``).
"""

from __future__ import annotations

import io
import os
import shutil
import struct
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import timedelta
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from replay.cli import app
from replay.formats.errors import RawLogError
from replay.formats.orbitfiles import (
    MAX_INTERPOLATION_ERROR_M,
    interpolation_error_bound,
    read_oem,
    read_orbit,
    read_tle,
)
from replay.formats.spacecraft_toml import parse_spacecraft_toml
from replay.formats.timeseries import read_timeseries
from replay.mcapfile.codec import VECTOR3_SCHEMA
from replay.mcapfile.flight import McapFileError
from replay.mcapfile.reader import read_flight

_COMMON = {
    "deadline": timedelta(seconds=5),
    "suppress_health_check": [HealthCheck.too_slow, HealthCheck.data_too_large],
}
settings.register_profile("ci", max_examples=40, derandomize=True, **_COMMON)  # the same each run
settings.register_profile(
    "fuzz", max_examples=int(os.environ.get("FUZZ_EXAMPLES", "6000")), **_COMMON
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

SAMPLE = Path(__file__).resolve().parent.parent / "samples" / "foton-orbital"
MAG = (SAMPLE / "mag.csv").read_text().splitlines()[:40]
TLE = (SAMPLE / "orbit.tle").read_text()
TOML = (SAMPLE / "spacecraft.toml").read_text()
OEM = (
    "CCSDS_OEM_VERS = 2.0\nCREATION_DATE = 2007-09-14T00:00:00\nORIGINATOR = TEST\n\n"
    "META_START\nOBJECT_NAME = SAT\nOBJECT_ID = 2007-001A\nCENTER_NAME = EARTH\n"
    "REF_FRAME = GCRF\nTIME_SYSTEM = UTC\nSTART_TIME = 2007-09-14T15:00:00\n"
    "STOP_TIME = 2007-09-14T15:01:30\nMETA_STOP\n\nCOMMENT fuzz seed\n"
    + "".join(
        f"2007-09-14T15:{m:02d}:{s:02d} {6700 - k:.3f} {100.0 * k:.3f} {50.0 + k:.3f} "
        f"{-0.1 * k:.4f} {7.5:.4f} {0.02 * k:.4f}\n"
        for k, (m, s) in enumerate([(0, 0), (0, 30), (1, 0), (1, 30)])
    )
)
runner = CliRunner()

# ------------------------------------------------------------------------- strategies
_TOKENS = [",", ";", "\t", "\n", "\r\n", "#", '"', " ", "e", "-", ".", "nan", "inf", "1e308"]
_TOKENS += ["0", "9", "Z", "T", ":", "\x00", "\ufeff", "time", "bx", "by", "bz", "x" * 300]


@st.composite
def mutated(draw, text: str) -> str:
    """``text`` with a few random edits: a token inserted, a span deleted or duplicated, a
    character replaced, the text cut."""
    for _ in range(draw(st.integers(1, 6))):
        if not text:
            break
        k = draw(st.integers(0, len(text) - 1))
        op = draw(st.sampled_from(["insert", "delete", "duplicate", "replace", "cut"]))
        if op == "insert":
            token = draw(st.sampled_from(_TOKENS) | st.text(max_size=5))
            text = text[:k] + token + text[k:]
        elif op == "delete":
            text = text[:k] + text[k + draw(st.integers(1, 40)) :]
        elif op == "duplicate":
            span = text[k : k + draw(st.integers(1, 80))]
            text = text[:k] + span + text[k:]
        elif op == "replace":
            text = text[:k] + draw(st.characters()) + text[k + 1 :]
        else:
            text = text[:k]
    return text


def inputs(seed: str) -> st.SearchStrategy[bytes]:
    """Mutations of a valid file, arbitrary text, arbitrary bytes."""
    text = mutated(seed) | st.text(max_size=400)
    return text.map(lambda s: s.encode("utf-8", "surrogatepass")) | st.binary(max_size=400)


@contextmanager
def _file(data: bytes, name: str) -> Iterator[Path]:
    """``data`` as the file ``name`` in a fresh directory, removed afterwards."""
    folder = Path(tempfile.mkdtemp(prefix="fuzz-"))
    try:
        path = folder / name
        path.write_bytes(data)
        yield path
    finally:
        shutil.rmtree(folder)


# ------------------------------------------------------------------------------ tests
@given(inputs("\n".join(MAG) + "\n"), st.sampled_from(["mag", "gyro", "ephemeris"]))
def test_telemetry_csv(data, kind):
    if kind == "gyro":
        data = data.replace(b"bx", b"wx").replace(b"by", b"wy").replace(b"bz", b"wz")
    with _file(data, "data.csv") as path:
        try:
            ts = read_timeseries(path, kind)
        except RawLogError as exc:
            assert str(path) in str(exc) and len(str(exc)) < 2000
            return
    assert np.all(np.isfinite(ts.values)) and len(ts) >= 1
    assert np.all(np.diff(ts.t.view("int64")) > 0)  # strictly increasing without --sort/--dedupe


def _orbit_answers(orbit_input) -> None:
    """An accepted orbit gives finite states inside its own span (TLE: at its epoch)."""
    orbit = orbit_input.orbit
    start = getattr(orbit, "start", None)
    if start is None:
        return
    try:
        r, v = orbit.state(np.atleast_1d(start))
    except ValueError:
        return  # a TLE that SGP4 cannot propagate says so with a ValueError
    assert np.all(np.isfinite(r)) and np.all(np.isfinite(v))


@given(inputs(TLE))
def test_tle(data):
    with _file(data, "orbit.tle") as path:
        try:
            _orbit_answers(read_tle(path))
        except RawLogError as exc:
            assert str(path) in str(exc)


@given(inputs(OEM))
def test_oem(data):
    with _file(data, "orbit.oem") as path:
        try:
            _orbit_answers(read_oem(path))
        except RawLogError as exc:
            assert str(path) in str(exc)


def _ephemeris_seed() -> str:
    """12 rows at 60 s of the sample TLE as an ephemeris CSV (Greenwich, km, km/s)."""
    t = np.datetime64("2007-09-14T15:00:00", "ns") + np.arange(12) * np.timedelta64(60, "s")
    r, v = read_tle(SAMPLE / "orbit.tle").orbit.state(t)
    rows = [
        f"{str(ti)[:19]}Z," + ",".join(f"{x:.6f}" for x in (*ri, *vi))
        for ti, ri, vi in zip(t, r / 1e3, v / 1e3, strict=True)
    ]
    return "time,x,y,z,vx,vy,vz\n" + "\n".join(rows) + "\n"


EPHEMERIS = _ephemeris_seed()


@given(st.sampled_from([TLE, OEM, EPHEMERIS]).flatmap(inputs))
def test_orbit_file(data):
    """read_orbit (the format recognised from the content, then the TLE field, ephemeris
    gap and OEM checks): accepted orbits answer inside their span, and an accepted table's
    interpolation error bound is within the limit."""
    with _file(data, "orbit.txt") as path:
        try:
            orbit_input = read_orbit(path)
        except RawLogError as exc:
            assert str(path) in str(exc)
            return
        _orbit_answers(orbit_input)
        if orbit_input.kind != "tle":
            t = orbit_input.orbit.times
            if len(t) >= 3:
                r, _ = orbit_input.orbit.state(t)
                assert interpolation_error_bound(t, r).max() <= MAX_INTERPOLATION_ERROR_M * 1.01


@given(inputs(TOML))
def test_spacecraft_toml(data):
    try:
        config = parse_spacecraft_toml(data.decode("utf-8", "replace"), "spacecraft.toml")
    except RawLogError as exc:
        assert "spacecraft.toml" in str(exc)
        return
    sc = config.spacecraft
    moments = np.array([sc.lam, 1 + sc.lam * sc.mu, 1.0])
    assert sc.lam > 0 and np.all(moments > 0) and np.all(2 * moments <= moments.sum() + 1e-12)
    assert np.isfinite(sc.ballistic_coefficient) and sc.ballistic_coefficient >= 0


def _valid_mcap() -> bytes:
    folder = Path(tempfile.mkdtemp(prefix="fuzz-seed-"))
    (folder / "mag.csv").write_text("\n".join(MAG) + "\n")
    out = folder / "flight.mcap"
    args = ["convert", "--mag", str(folder / "mag.csv"), "--orbit", str(SAMPLE / "orbit.tle")]
    args += ["--spacecraft", str(SAMPLE / "spacecraft.toml"), "-o", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    return out.read_bytes()


MCAP = _valid_mcap()


@st.composite
def mutated_bytes(draw) -> bytes:
    data = bytearray(MCAP)
    for _ in range(draw(st.integers(1, 8))):
        k = draw(st.integers(0, len(data) - 1))
        op = draw(st.sampled_from(["flip", "byte", "cut", "delete", "insert"]))
        if op == "flip":
            data[k] ^= 1 << draw(st.integers(0, 7))
        elif op == "byte":
            data[k] = draw(st.integers(0, 255))
        elif op == "cut":
            del data[k:]
        elif op == "delete":
            del data[k : k + draw(st.integers(1, 64))]
        else:
            data[k:k] = draw(st.binary(min_size=1, max_size=16))
        if not data:
            break
    return bytes(data)


def _chunk_offsets(data: bytes) -> list[int]:
    from mcap.reader import make_reader

    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    return [ci.chunk_start_offset for ci in summary.chunk_indexes]


_CHUNKS = _chunk_offsets(MCAP)


@st.composite
def mutated_chunks(draw) -> bytes:
    """The valid MCAP with chunk header fields changed: the declared uncompressed size (any
    u64, or off by a little), the compression name, the records' length."""
    data = bytearray(MCAP)
    for _ in range(draw(st.integers(1, 3))):
        at = draw(st.sampled_from(_CHUNKS)) + 9  # the chunk record's content
        field = draw(st.sampled_from(["usize", "compression", "records_length"]))
        if field == "usize":
            (usize,) = struct.unpack_from("<Q", data, at + 16)
            near = usize + draw(st.integers(-64, 64))
            value = draw(st.integers(0, 2**64 - 1)) if draw(st.booleans()) else near
            struct.pack_into("<Q", data, at + 16, min(max(value, 0), 2**64 - 1))
        elif field == "compression":
            name = draw(st.sampled_from([b"lz4\0", b"none", b"zst\0", b"\xff\xfe\xfd\xfc"]))
            data[at + 32 : at + 36] = name
        else:
            struct.pack_into("<Q", data, at + 36, draw(st.integers(0, 2**64 - 1)))
    return bytes(data)


def _vector3(x: float) -> bytes:
    return b"\x09" + struct.pack("<d", x) + b"\x11" + struct.pack("<d", 2e4) + b"\x19" + bytes(8)


@st.composite
def written_mcaps(draw) -> bytes:
    """A /mag MCAP from the official ``mcap`` writer: payloads valid, arbitrary or runs of
    zeros up to 70 kB (above the Vector3 bound), none/zstd/lz4 chunks of any size."""
    from mcap.writer import CompressionType, Writer

    payload = (
        st.floats(-6e4, 6e4).map(_vector3)
        | st.binary(max_size=300)
        | st.integers(0, 70_000).map(bytes)
    )
    payloads = draw(st.lists(payload, min_size=1, max_size=30))
    buf = io.BytesIO()
    writer = Writer(
        buf,
        chunk_size=draw(st.integers(64, 1 << 17)),
        compression=draw(st.sampled_from(list(CompressionType))),
    )
    writer.start()
    sid = writer.register_schema(VECTOR3_SCHEMA[0], "protobuf", VECTOR3_SCHEMA[1])
    cid = writer.register_channel("/mag", "protobuf", sid)
    for k, p in enumerate(payloads):
        t = 1_190_000_000 * 10**9 + k * 10**9
        writer.add_message(cid, log_time=t, data=p, publish_time=t)
    writer.finish()
    return buf.getvalue()


@given(
    mutated_bytes() | mutated_chunks() | written_mcaps() | st.binary(max_size=200),
    st.booleans(),
    st.sampled_from([True, "verify"]),  # attachments kept, or checked as read (estimate)
)
def test_mcap_reading(data, recover, attachments):
    with _file(data, "flight.mcap") as path:
        try:
            flight = read_flight(path, recover=recover, attachments=attachments)
        except McapFileError as exc:
            assert str(path) in str(exc)
            return
    for vectors in flight.vectors.values():
        assert np.all(np.isfinite(vectors.xyz))
    for table in flight.tables.values():
        assert all(np.all(np.isfinite(c)) for c in table.columns.values())


@settings(max_examples=max(5, settings.default.max_examples // 8))
@given(inputs("\n".join(MAG) + "\n"))
def test_convert_refuses_without_output(data):
    with _file(data, "mag.csv") as path:
        out = path.parent / "flight.mcap"
        args = ["convert", "--mag", str(path), "--orbit", str(SAMPLE / "orbit.tle")]
        args += ["--spacecraft", str(SAMPLE / "spacecraft.toml"), "-o", str(out)]
        result = runner.invoke(app, args)
        assert result.exit_code in (0, 2), result.output
        assert "Traceback" not in result.output and "internal error" not in result.output
        assert out.exists() == (result.exit_code == 0)
        others = [p.name for p in path.parent.iterdir() if p.name not in ("mag.csv", out.name)]
        assert others == []
