"""Benchmark: convert and read back 1,000,000 magnetometer samples (target ≥ 300,000 samples/s
each way, one core), against the naive per-message path in the same run.

* convert: ``replay convert`` end to end (CSV parse, checks, TLE orbit sampling, MCAP write);
  also the MCAP write alone (``FlightWriter.add_vectors``).
* read: ``read_flight(path, topics=["/mag"])`` into numpy arrays.
* baselines on a 100,000-sample subset, extrapolated per sample: mcap-protobuf-support's
  ``Writer.write_message`` with one protobuf object per sample, and mcap's pure-Python
  ``iter_messages`` + protobuf decoding per message.

Run: ``.venv/bin/python -m bench.bench_ingest`` (or ``make bench``).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from mcap.reader import make_reader
from mcap_protobuf.writer import Writer as ProtobufWriter

from bench.record import record
from replay.commands.convert import run_convert
from replay.formats.csvwrite import write_csv
from replay.mcapfile.codec import message_class
from replay.mcapfile.reader import read_flight
from replay.mcapfile.writer import FlightWriter

SAMPLES = 1_000_000
BASELINE = 100_000
TARGET = 300_000
TLE = (
    "ISS (ZARYA)\n"
    "1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927\n"
    "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537\n"
)
SPACECRAFT = """[spacecraft]
name = "bench"
lambda = 0.16
mu = -0.45
ballistic_coefficient = 0.01
"""


def _inputs(d: Path, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1)
    # one sample per 0.5 s on average (1–12 s in the flight data; denser here to stay
    # within a few days of the TLE epoch), millisecond time stamps
    t = np.datetime64("2008-09-20T00:00:00", "ns") + np.cumsum(
        rng.integers(1, 1000, n) * 1_000_000
    ).astype("timedelta64[ns]")
    u = rng.normal(size=(n, 3))
    xyz = u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(20_000, 60_000, (n, 1))
    write_csv(d / "mag.csv", t, dict(zip(("bx", "by", "bz"), xyz.T, strict=True)), 3)
    (d / "orbit.tle").write_text(TLE)
    (d / "spacecraft.toml").write_text(SPACECRAFT)
    return t, xyz


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t, xyz = _inputs(d, SAMPLES)
        out = d / "flight.mcap"
        convert_s = _timed(
            lambda: run_convert(d / "mag.csv", d / "orbit.tle", d / "spacecraft.toml", out)
        )
        size = out.stat().st_size
        csv_size = (d / "mag.csv").stat().st_size

        def write_only() -> None:
            with FlightWriter(d / "w.mcap") as w:
                w.add_vectors("/mag", t, xyz)

        write_s = _timed(write_only)
        flight = None

        def read() -> None:
            nonlocal flight
            flight = read_flight(out, topics=["/mag"])

        read_s = _timed(read)
        assert flight is not None and flight.mag is not None
        assert np.array_equal(flight.mag.t, t) and np.array_equal(flight.mag.xyz, xyz)
        read_all_s = _timed(lambda: read_flight(out))

        # baselines on a subset
        m = BASELINE

        def naive_write() -> None:
            ns = t[:m].astype("int64").tolist()
            with open(d / "naive.mcap", "wb") as f:
                w = ProtobufWriter(f)
                for k, (x, y, z) in enumerate(xyz[:m].tolist()):
                    msg = Vector3(x=x, y=y, z=z)
                    w.write_message("/mag", msg, log_time=ns[k], publish_time=ns[k])
                w.finish()

        naive_write_s = _timed(naive_write)

        def naive_read() -> None:
            with open(d / "naive.mcap", "rb") as f:
                reader = make_reader(f)
                cls = None
                ts, vs = [], []
                for schema, _, msg in reader.iter_messages(topics=["/mag"]):
                    if cls is None:
                        cls = message_class(schema.name, schema.data)
                    v = cls.FromString(msg.data)
                    ts.append(msg.log_time)
                    vs.append((v.x, v.y, v.z))
                np.array(ts), np.array(vs)

        naive_read_s = _timed(naive_read)

    rates = {
        "convert_samples_per_s": SAMPLES / convert_s,
        "write_samples_per_s": SAMPLES / write_s,
        "read_samples_per_s": SAMPLES / read_s,
        "read_all_s": read_all_s,
        "naive_write_samples_per_s": m / naive_write_s,
        "naive_read_samples_per_s": m / naive_read_s,
        "file_bytes": float(size),
        "csv_bytes": float(csv_size),
    }
    print(f"{SAMPLES:,} magnetometer samples (target ≥ {TARGET:,} samples/s each way)")
    print(
        f"  replay convert (CSV → MCAP, end to end): {convert_s:6.2f} s  "
        f"{rates['convert_samples_per_s']:>12,.0f} samples/s"
    )
    print(
        f"  MCAP write alone (FlightWriter):         {write_s:6.2f} s  "
        f"{rates['write_samples_per_s']:>12,.0f} samples/s  "
        f"({rates['write_samples_per_s'] / rates['naive_write_samples_per_s']:.0f}× "
        "mcap-protobuf-support per message)"
    )
    print(
        f"  read_flight(/mag) → numpy:               {read_s:6.2f} s  "
        f"{rates['read_samples_per_s']:>12,.0f} samples/s  "
        f"({rates['read_samples_per_s'] / rates['naive_read_samples_per_s']:.0f}× "
        "mcap pure-Python iter_messages)"
    )
    print(f"  read_flight(everything, attachments too): {read_all_s:6.2f} s")
    print(
        f"  baselines ({m:,}-sample subset): per-message write "
        f"{rates['naive_write_samples_per_s']:,.0f} samples/s, per-message read "
        f"{rates['naive_read_samples_per_s']:,.0f} samples/s"
    )
    print(
        f"  file size: {size / 1e6:.1f} MB, of which mag.csv {csv_size / 1e6:.1f} MB kept as an "
        f"attachment; messages {(size - csv_size) / SAMPLES:.1f} bytes/sample"
    )
    ok = rates["convert_samples_per_s"] >= TARGET and rates["read_samples_per_s"] >= TARGET
    print(f"  target met: {'yes' if ok else 'NO'}")
    record(
        "ingest.convert_1m",
        f"`replay convert`, {SAMPLES:,} mag samples, CSV → MCAP end to end",
        f"{rates['convert_samples_per_s'] / 1e3:,.0f}k samples/s",
        target=f"≥ {TARGET / 1e3:,.0f}k/s",
        met=rates["convert_samples_per_s"] >= TARGET,
    )
    record(
        "ingest.mcap_write_read",
        f"MCAP write / read of {SAMPLES:,} `/mag` samples (CRC and sha256 verified on read)",
        f"{rates['write_samples_per_s'] / 1e6:.2f}M / {rates['read_samples_per_s'] / 1e6:.2f}M "
        "samples/s",
        baseline=f"per-message mcap-protobuf-support writer "
        f"{rates['naive_write_samples_per_s'] / 1e3:,.0f}k/s, mcap pure-Python reader "
        f"{rates['naive_read_samples_per_s'] / 1e3:,.0f}k/s",
        ratio=f"×{rates['write_samples_per_s'] / rates['naive_write_samples_per_s']:.0f} / "
        f"×{rates['read_samples_per_s'] / rates['naive_read_samples_per_s']:.0f}",
    )
    return rates


if __name__ == "__main__":
    main()
