"""Segmentation of an archive (docs/batch.md, "Segments").

A *run* is a stretch of /mag samples with no gap longer than the pseudo-measurement limit
(``max_gap_s`` of (6), docs/method.md §5). A run is split into ``n = round(L / segment)``
equal *cores* (L its length); a segment is its core widened by ``overlap`` on each side,
clipped to the run. Every boundary is a whole multiple of the pseudo-measurement step since
1970, so all segments share one grid t_n and the seams fall on it. Runs shorter than
``min_length`` are kept as skipped segments with the reason.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from estimator.astro.timescale import format_iso, from_unix_ns
from replay.mcapfile.flight import McapFileError
from replay.mcapfile.reader import read_flight

_DURATION = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*([smhd]?)\s*$")
_UNIT_S = {"": 1.0, "s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0}
#: /mag is scanned for gaps in windows of this length, so the driver never holds the archive.
SCAN_WINDOW_S = 86400.0


def parse_duration(text: str, option: str) -> float:
    """``"3h"``, ``"20m"``, ``"90s"``, ``"1.5d"`` or plain seconds → seconds.

    Raises ``ValueError`` naming ``option`` and what was expected."""
    match = _DURATION.match(str(text))
    if match is None:
        raise ValueError(
            f"{option} {text!r}: expected a duration such as 3h, 20m, 90s or 1d (number + s|m|h|d)"
        )
    return float(match.group(1)) * _UNIT_S[match.group(2)]


def format_duration(seconds: float) -> str:
    """Seconds as the shortest of ``1d``, ``3h``, ``20m``, ``90s``."""
    for unit, size in (("d", 86400.0), ("h", 3600.0), ("m", 60.0)):
        if seconds >= size and float(seconds / size).is_integer():
            return f"{int(seconds // size)}{unit}"
    return f"{seconds:g}s"


@dataclass(frozen=True)
class Segment:
    """One estimation span of an archive, times in ns since the UNIX epoch (UTC).

    [start, end] is estimated; [core_start, core_end] is the part it is cut for (the timeline
    takes each instant from the segment in which it lies farthest from an edge, which is the
    core when neighbours overlap equally). ``skip`` says why a segment is not estimated."""

    index: int
    archive: str
    run: int
    start: int
    end: int
    core_start: int
    core_end: int
    skip: str | None = None

    @property
    def name(self) -> str:
        """File stem of the segment's estimate MCAP."""
        stamp = str(np.datetime_as_string(from_unix_ns(self.start), unit="s")).replace(":", "")
        return f"{Path(self.archive).stem}-{stamp}Z"

    @property
    def duration_s(self) -> float:
        return (self.end - self.start) * 1e-9


def data_runs(t_ns: np.ndarray, max_gap_s: float) -> list[tuple[int, int]]:
    """(first, last) sample times (ns) of the stretches of ``t_ns`` with no gap > max_gap_s."""
    t = np.asarray(t_ns, dtype=np.int64)
    if t.size == 0:
        return []
    cut = np.flatnonzero(np.diff(t) > round(max_gap_s * 1e9))
    firsts = np.r_[0, cut + 1]
    lasts = np.r_[cut, t.size - 1]
    return [(int(t[a]), int(t[b])) for a, b in zip(firsts, lasts, strict=True)]


def archive_span(path: Path) -> tuple[int, int]:
    """(first, last) message time (ns) from the MCAP summary statistics."""
    try:
        with open(path, "rb") as f:
            stats = make_reader(f).get_summary()
    except FileNotFoundError:
        raise McapFileError(f"{path}: no such file") from None
    except Exception as exc:  # the official reader's errors (truncated, not an MCAP file)
        raise McapFileError(f"{path}: not a readable MCAP file ({exc})") from None
    if stats is None or stats.statistics is None:
        raise McapFileError(f"{path}: no summary statistics (write it with `replay convert`)")
    return int(stats.statistics.message_start_time), int(stats.statistics.message_end_time)


def scan_runs(
    path: Path, max_gap_s: float, window_s: float = SCAN_WINDOW_S
) -> list[tuple[int, int]]:
    """The data runs of an archive's /mag, read ``window_s`` at a time (bounded memory)."""
    first, last = archive_span(path)
    window = round(window_s * 1e9)
    runs: list[tuple[int, int]] = []
    previous: int | None = None
    for lo in range(first, last + 1, window):
        hi = min(lo + window - 1, last)
        flight = read_flight(
            path, ["/mag"], np.datetime64(lo, "ns"), np.datetime64(hi, "ns"), attachments=False
        )
        if flight.mag is None:
            raise McapFileError(f"{path}: no /mag topic (a file written by `replay convert`)")
        t = flight.mag.t.view("int64")
        if t.size == 0:
            continue
        if previous is not None:
            t = np.r_[previous, t]
        for a, b in data_runs(t, max_gap_s):
            if runs and a == runs[-1][1]:  # the run continues from the previous window
                runs[-1] = (runs[-1][0], b)
            else:
                runs.append((a, b))
        previous = int(t[-1])
    return runs


def plan_segments(
    archive: str,
    runs: list[tuple[int, int]],
    segment_s: float,
    overlap_s: float,
    step_s: float,
    min_length_s: float,
    first_index: int = 0,
) -> list[Segment]:
    """Segments of each run (module docstring), numbered from ``first_index``."""
    step = round(step_s * 1e9)
    overlap = round(overlap_s / step_s) * step
    out: list[Segment] = []
    for k, (first, last) in enumerate(runs):
        a = -(-first // step) * step  # first grid time at or after the first sample
        b = last // step * step
        length = b - a
        if length < min_length_s * 1e9:
            span = f"{format_iso(from_unix_ns(first), 's')} – {format_iso(from_unix_ns(last), 's')}"
            reason = (
                f"run {span} between gaps lasts {format_duration(max(length, 0) * 1e-9)}, "
                f"shorter than --min-length {format_duration(min_length_s)}"
            )
            index = first_index + len(out)
            out.append(Segment(index, archive, k, first, last, first, last, reason))
            continue
        n = max(1, round(length / (segment_s * 1e9)))
        edges = [a + round(i * length / n / step) * step for i in range(n + 1)]
        for lo, hi in itertools.pairwise(edges):
            start, end = max(a, lo - overlap), min(b, hi + overlap)
            out.append(Segment(first_index + len(out), archive, k, start, end, lo, hi))
    return out
