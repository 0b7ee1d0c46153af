"""Attachments checked as they are read (``read_flight(attachments="verify")``, what
``replay estimate`` does) against tracemalloc (the bytes Python holds at the peak: a few MiB for
a 50 MB attachment, not the attachment) and against hashlib and the official ``mcap`` writer's
CRC (the same verdicts and digest as reading the attachment whole).

The file is written by the official ``mcap`` writer (its CRC-32 over the record's fields) with
the provenance sha256 from ``hashlib``, as ``replay convert`` records it.
"""

from __future__ import annotations

import hashlib
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from replay.mcapfile.flight import McapFileError
from replay.mcapfile.reader import ATTACHMENT_PIECE, Source, read_flight

SIZE = 50 * 2**20
NAME = "mag/mag.csv"


def _flight(path: Path, data: bytes, digest: str) -> Path:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("provenance", {"mag.sha256": digest})
        w.add_attachment(7, 11, NAME, "text/csv", data)
        w.finish()
    return path


@pytest.fixture(scope="module")
def big(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bytes]:
    data = np.random.default_rng(0).integers(0, 256, SIZE, dtype=np.uint8).tobytes()
    path = tmp_path_factory.mktemp("attach") / "flight.mcap"
    return _flight(path, data, hashlib.sha256(data).hexdigest()), data


def _peak(fn) -> tuple[object, int]:
    tracemalloc.start()
    try:
        result = fn()
        return result, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_verify_holds_a_few_mib_not_the_attachment(big):
    path, data = big
    flight, peak = _peak(lambda: read_flight(path, topics=[], attachments="verify"))
    assert peak < 2 * ATTACHMENT_PIECE + 4 * 2**20 < SIZE / 2, peak
    (a,) = flight.attachments
    assert a.data is None and a.crc_ok
    assert a.sha256 == hashlib.sha256(data).hexdigest()
    assert (a.name, a.media_type, a.log_time_ns) == (NAME, "text/csv", 11)
    # the bound means something: reading it whole holds it (once, not three times)
    whole, peak_whole = _peak(lambda: read_flight(path, topics=[]))
    assert SIZE <= peak_whole < 1.5 * SIZE, peak_whole
    assert whole.attachments[0].data == data


def test_streamed_and_whole_reads_agree_on_every_field(big):
    path, _ = big
    streamed = Source(path).attachments(keep=False)
    whole = Source(path).attachments()
    assert [(a.name, a.media_type, a.log_time_ns, a.crc_ok, a.sha256) for a in streamed] == [
        (a.name, a.media_type, a.log_time_ns, a.crc_ok, a.sha256) for a in whole
    ]


@pytest.mark.parametrize("keep", ["verify", True])
def test_a_flipped_byte_deep_inside_is_caught(big, tmp_path, keep):
    path, data = big
    damaged = bytearray(path.read_bytes())
    at = damaged.find(data[:64]) + 3 * ATTACHMENT_PIECE + 5  # in the fourth piece read
    damaged[at] ^= 0x01
    bad = tmp_path / "damaged.mcap"
    bad.write_bytes(bytes(damaged))
    with pytest.raises(McapFileError, match=r"attachment 'mag/mag\.csv': CRC mismatch"):
        read_flight(bad, topics=[], attachments=keep)


def test_a_changed_file_with_a_fresh_crc_fails_its_sha256(tmp_path):
    """Bytes replaced and the record's CRC recomputed (the official writer): only the sha256
    recorded at conversion tells."""
    original = b"time,bx,by,bz\n" + b"2007-09-14T15:00:00Z,1,2,3\n" * 1000
    changed = original.replace(b"3\n", b"4\n", 1)
    path = _flight(tmp_path / "f.mcap", changed, hashlib.sha256(original).hexdigest())
    with pytest.raises(McapFileError, match="sha256 differs"):
        read_flight(path, topics=[], attachments="verify")
    flight = read_flight(path, topics=[], attachments="verify", recover=True)
    assert flight.attachments == [] and "sha256 differs" in flight.warnings[0]
