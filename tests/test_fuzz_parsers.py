"""Fuzzing the input parsers with hypothesis (docs/reliability.md, "Fuzzing"): telemetry CSV,
TLE, CCSDS OEM, spacecraft.toml and MCAP reading, on inputs built from valid files by
mutation and on arbitrary text and bytes. The reference is the parsers' contract: an input is
either accepted — and then what comes out obeys the documented invariants (finite values,
strictly increasing times, an orbit that answers inside its span) — or refused with the
project's own error type (``RawLogError``, ``McapFileError``) naming the file; never another
exception, never a hang (hypothesis' deadline), and ``replay convert`` leaves no output file
when it refuses.

``make test`` runs a few examples per parser (profile ``ci``); ``make fuzz`` runs the profile
``fuzz`` (``HYPOTHESIS_PROFILE=fuzz``: about ten minutes) and prints how many examples each
test tried (``--hypothesis-show-statistics``).
"""

from __future__ import annotations

import os
import shutil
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
from replay.formats.orbitfiles import read_oem, read_tle
from replay.formats.spacecraft_toml import parse_spacecraft_toml
from replay.formats.timeseries import read_timeseries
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


@given(mutated_bytes() | st.binary(max_size=200), st.booleans())
def test_mcap_reading(data, recover):
    with _file(data, "flight.mcap") as path:
        try:
            flight = read_flight(path, recover=recover)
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
