"""The reuse checks of a rerun cut each segment's slice from the archive read once
(``tasks.cut_slice``); its input digest must be the one of the slice the reader reads with a
time window (``tasks._read_slice``, what a worker hashes), for spans inside, across and
beyond the data, with /torquer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from replay.batch import tasks
from replay.batch.segments import Segment
from replay.commands.convert import run_convert

SAMPLE = Path(__file__).resolve().parent.parent / "samples" / "platform-orbital"


@pytest.fixture(scope="module")
def archive(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("archive") / "flight.mcap"
    run_convert(
        SAMPLE / "mag.csv",
        SAMPLE / "orbit.tle",
        SAMPLE / "spacecraft.toml",
        out,
        torquer=SAMPLE / "torquer.csv",
    )
    return out


def test_cut_slice_digest_against_windowed_read(archive):
    whole = tasks.read_archive(str(archive))
    assert whole is not None and whole.tables.get(tasks.TORQUER) is not None
    t = whole.mag.t.view("int64")
    hour = 3_600_000_000_000
    spans = [
        (t[0], t[0] + hour),  # from the first sample
        (t[0] + hour // 3, t[0] + 2 * hour + 12_345),  # inside, bounds between samples
        (int(t[10]), int(t[500])),  # bounds on samples (inclusive)
        (t[-1] - hour, t[-1] + hour),  # past the end
    ]
    for k, (start, end) in enumerate(spans):
        seg = Segment(k, str(archive), 0, int(start), int(end), int(start), int(end))
        cut = tasks.cut_slice(whole, seg)
        read = tasks._read_slice(seg)
        assert tasks.input_hash(cut) == tasks.input_hash(read), k
        np.testing.assert_array_equal(cut.mag.t, read.mag.t)
        np.testing.assert_array_equal(cut.orbit.t, read.orbit.t)
        np.testing.assert_array_equal(cut.tables[tasks.TORQUER].t, read.tables[tasks.TORQUER].t)


def test_an_archive_too_large_is_not_read_whole(archive, monkeypatch):
    monkeypatch.setattr(tasks, "WHOLE_ARCHIVE_BYTES", archive.stat().st_size - 1)
    assert tasks.read_archive(str(archive)) is None
