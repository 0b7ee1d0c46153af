"""The reader's gathering of a channel's chunks into blocks (``MERGE_BYTES``: a few large
arrays instead of one per chunk) against the official ``mcap`` reader and the Foxglove
``Vector3`` protobuf class: the same times and values, bit for bit, whether the chunks are
gathered after every chunk, after a few or never, and for a time window."""

from __future__ import annotations

import numpy as np
import pytest
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from mcap.reader import make_reader

from replay.mcapfile import reader
from replay.mcapfile.writer import FlightWriter

N = 60_000  # about 4 chunks of 1 MiB (58-byte records)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory):
    rng = np.random.default_rng(3)
    t = np.datetime64("2007-09-14T15:00:00", "ns") + np.cumsum(rng.integers(1, 10**8, N))
    xyz = rng.normal(0.0, 3e4, (N, 3))
    path = tmp_path_factory.mktemp("blocks") / "flight.mcap"
    with FlightWriter(path) as w:
        w.add_vectors("/mag", t, xyz)
        w.add_vectors("/other", t[::7], xyz[::7] * 2)  # a second channel between the chunks
    assert len(reader.Source(path).chunk_indexes) >= 4
    return path


def _official(path, start=None, end=None):
    with open(path, "rb") as f:
        found = make_reader(f).iter_messages(topics=["/mag"], starting_at=start, ending_at=end)
        msgs = list(found)
    t = np.array([m.log_time for _, _, m in msgs], np.int64)
    xyz = []
    for _, _, m in msgs:
        v = Vector3.FromString(m.data)
        xyz.append((v.x, v.y, v.z))
    return t, np.array(xyz)


@pytest.mark.parametrize("merge_bytes", [1, 2**20, 2**40])
def test_blocks_read_as_the_official_reader(flight, monkeypatch, merge_bytes):
    monkeypatch.setattr(reader, "MERGE_BYTES", merge_bytes)
    t_ref, xyz_ref = _official(flight)
    mag = reader.read_flight(flight, topics=["/mag", "/other"]).mag
    assert np.array_equal(mag.t.view(np.int64), t_ref)
    assert np.array_equal(mag.xyz, xyz_ref)
    lo, hi = int(t_ref[N // 5]), int(t_ref[4 * N // 5])
    t_ref, xyz_ref = _official(flight, lo, hi)
    window = reader.read_flight(
        flight, topics=["/mag"], start=np.datetime64(lo, "ns"), end=np.datetime64(hi, "ns")
    ).mag
    assert np.array_equal(window.t.view(np.int64), t_ref)
    assert np.array_equal(window.xyz, xyz_ref)
