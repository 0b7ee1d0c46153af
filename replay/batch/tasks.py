"""One segment on a Dask worker (docs/batch.md, "Tasks").

A task reads only its slice of the archive (/mag, /gyro between the segment's ends, /orbit with a
margin; the reader decompresses only the chunks that overlap), hashes it,
and either reuses an existing estimate MCAP whose recorded input hash and options hash match,
or writes the slice to a hidden file next to the output and runs ``replay estimate``'s
:func:`~replay.commands.estimate.run_estimate` on it (the output is renamed into place when
complete). Every error is caught and returned in the row: one segment never stops the batch.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import socket
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from estimator.astro.timescale import parse_iso, unix_ns
from replay.atomic import temp_prefix
from replay.batch.segments import Segment
from replay.commands.estimate import summary_from_metadata
from replay.formats.spacecraft_toml import spacecraft_from_toml
from replay.mcapfile.flight import Flight, OrbitSamples, Table, Vectors
from replay.mcapfile.reader import read_flight
from replay.mcapfile.schema import CALIBRATION_METADATA, ORBIT_TOPICS, SUMMARY_METADATA, TORQUER
from replay.mcapfile.writer import FlightWriter

if TYPE_CHECKING:
    from estimator.estimation.summary import EstimateSummary

#: metadata record of a segment estimate MCAP with the hashes a rerun compares
BATCH_RECORD = "batch_segment"
#: /orbit is read this much beyond the segment's ends (the ephemeris is interpolated)
ORBIT_MARGIN_S = 600.0
#: Largest archive the driver reads whole, once, for its reuse checks (:func:`read_archive`);
#: a larger one is read a segment's slice at a time.
WHOLE_ARCHIVE_BYTES = 256 * 2**20
_INPUT_TOPICS = ["/mag", "/gyro", *ORBIT_TOPICS, TORQUER]


@dataclass(frozen=True)
class EstimateSettings:
    """The ``replay estimate`` options a batch passes to every segment (pipeline Options)."""

    method: str = "ekf"
    model: str = "auto"
    step_s: float = 60.0
    max_gap_s: float = 600.0

    def digest(self, segment: Segment) -> str:
        """sha256 of these options, the segment's span and the software version."""
        from replay import __version__

        text = json.dumps(
            {**asdict(self), "start": segment.start, "end": segment.end, "version": __version__},
            sort_keys=True,
        )
        return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class SegmentTask:
    """Everything a worker needs for one segment (picklable, paths absolute)."""

    segment: Segment
    output: str
    settings: EstimateSettings
    force: bool = False


def input_hash(flight: Flight) -> str:
    """sha256 of the slice the estimate reads: times and values of /mag, /orbit, /torquer,
    the toml and the magnetometer calibration."""
    h = hashlib.sha256()
    for series in (flight.mag, flight.orbit):
        if series is not None:
            h.update(np.ascontiguousarray(series.t.view("int64")).tobytes())
            for values in [series.xyz] if hasattr(series, "xyz") else [series.r, series.v]:
                h.update(np.ascontiguousarray(values, dtype="<f8").tobytes())
    torquer = flight.tables.get(TORQUER)
    if torquer is not None:
        h.update(np.ascontiguousarray(torquer.t.view("int64")).tobytes())
        h.update(np.ascontiguousarray(torquer.array(), dtype="<f8").tobytes())
    h.update((flight.spacecraft_toml or "").encode())
    h.update(flight.metadata.get(CALIBRATION_METADATA, {}).get("toml", "").encode())
    return h.hexdigest()


def _peak_rss_mb() -> float:
    """Peak resident memory of this worker process so far, MB: VmHWM of /proc/self/status
    (Linux; ``ru_maxrss`` would include the parent's peak, inherited across fork and exec)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024.0


def _summary_fields(summary: EstimateSummary) -> dict[str, Any]:
    """The catalogue's columns from an estimate summary."""
    return {
        "method": summary.method,
        "model": summary.model,
        "verdict": summary.verdict.level,
        "grid_start": summary.start_utc,
        "grid_end": summary.end_utc,
        "sigma_nT": summary.residual_sigma_nT,
        "nis_mean": summary.nis_mean,
        "nis_p95": summary.nis_p95,
        "attitude_sigma_max_deg": summary.attitude_sigma_body_max_deg,
    }


def _reuse(task: SegmentTask, digest: str, options_digest: str) -> dict[str, Any] | None:
    """The row of an existing output that matches the input and the options, else None."""
    output = Path(task.output)
    if task.force or not output.is_file():
        return None
    try:
        meta = read_flight(output, topics=[], attachments=False).metadata
    except ValueError:
        return None  # unreadable: redo it
    record = meta.get(BATCH_RECORD, {})
    if record.get("input_hash") != digest or record.get("options_hash") != options_digest:
        return None
    try:  # every chunk and attachment, with their CRCs: a damaged output is estimated again
        read_flight(output)
    except ValueError:
        return None
    if SUMMARY_METADATA not in meta:
        return None
    try:
        summary = summary_from_metadata(meta[SUMMARY_METADATA], str(output))
    except ValueError:
        return None  # written by another version: redo it
    return {
        **_summary_fields(summary),
        "status": "done",
        "reused": True,
        "run_time_s": None,  # the driver keeps the run time of the run that wrote it
    }


def _trim(flight: Flight, seg: Segment) -> None:
    """/mag and /gyro to the segment's span (the estimate checks the orbit at every sample)."""
    for name in ("mag", "gyro"):
        series = getattr(flight, name)
        if series is not None:
            ns = series.t.view("int64")
            keep = (ns >= seg.start) & (ns <= seg.end)
            setattr(flight, name, type(series)(series.t[keep], series.xyz[keep]))


def _write_slice(flight: Flight, path: Path, record: dict[str, str]) -> None:
    """The slice as a flight MCAP (/mag, /gyro, /orbit, the archive's metadata + ``record``)."""
    assert flight.mag is not None and flight.orbit is not None  # checked by run_segment
    with FlightWriter(path, force=True) as w:
        w.add_vectors("/mag", flight.mag.t, flight.mag.xyz)
        if flight.gyro is not None and len(flight.gyro):
            w.add_vectors("/gyro", flight.gyro.t, flight.gyro.xyz)
        w.add_orbit(flight.orbit)
        torquer = flight.tables.get(TORQUER)
        if torquer is not None and len(torquer):
            w.add_table(TORQUER, torquer.t, torquer.columns)
        for name, data in flight.metadata.items():
            if name not in (SUMMARY_METADATA, BATCH_RECORD):
                w.add_metadata(name, data)
        w.add_metadata(BATCH_RECORD, record)


def _read_slice(seg: Segment) -> Flight:
    """The segment's slice of its archive: /mag and /gyro on its span, /orbit with a margin."""
    margin = round(ORBIT_MARGIN_S * 1e9)
    flight = read_flight(
        seg.archive,
        topics=_INPUT_TOPICS,
        start=np.datetime64(seg.start - margin, "ns"),
        end=np.datetime64(seg.end + margin, "ns"),
        parse_spacecraft=spacecraft_from_toml,
        attachments=False,  # the archive's original input files: not needed, maybe GBs
    )
    if flight.mag is None or flight.orbit is None or flight.spacecraft is None:
        raise ValueError(
            f"{seg.archive}: needs /mag, /orbit and the spacecraft metadata "
            "(a file written by `replay convert`)"
        )
    _trim(flight, seg)
    return flight


def read_archive(archive: str) -> Flight | None:
    """The archive read once, whole (its input topics, not its attachments), for the reuse
    checks of all its segments (:func:`cut_slice`); None when it is larger than
    ``WHOLE_ARCHIVE_BYTES`` or does not read (each segment's slice is then read on its own)."""
    try:
        if os.path.getsize(archive) > WHOLE_ARCHIVE_BYTES:
            return None
        return read_flight(
            archive,
            topics=_INPUT_TOPICS,
            parse_spacecraft=spacecraft_from_toml,
            attachments=False,
        )
    except Exception:  # a damaged archive: the slices (and the tasks) say where
        return None


def cut_slice(whole: Flight, seg: Segment) -> Flight:
    """The slice :func:`_read_slice` reads, cut from the archive read whole: /mag and /gyro on
    the segment's span, /orbit and /torquer with ``ORBIT_MARGIN_S`` (the reader's bounds are
    inclusive; the orbit is pointwise in time), so :func:`input_hash` is the same."""
    margin = round(ORBIT_MARGIN_S * 1e9)

    def inside(t: np.ndarray, lo: int, hi: int) -> np.ndarray:
        ns = t.view("int64")
        return (ns >= lo) & (ns <= hi)

    out = replace(whole, tables=dict(whole.tables))
    for name in ("mag", "gyro"):
        series = getattr(whole, name)
        if series is not None:
            k = inside(series.t, seg.start, seg.end)
            setattr(out, name, Vectors(series.t[k], series.xyz[k]))
    if whole.orbit is not None:
        k = inside(whole.orbit.t, seg.start - margin, seg.end + margin)
        out.orbit = OrbitSamples(whole.orbit.t[k], whole.orbit.r[k], whole.orbit.v[k])
    torquer = whole.tables.get(TORQUER)
    if torquer is not None:
        k = inside(torquer.t, seg.start - margin, seg.end + margin)
        out.tables[TORQUER] = Table(torquer.t[k], {n: c[k] for n, c in torquer.columns.items()})
    return out


def _finish(row: dict[str, Any], cpu: float) -> dict[str, Any]:
    """The row's end time, peak memory, CPU time and grid times (int ns)."""
    row["finished_at"] = time.time()
    row["peak_rss_mb"] = _peak_rss_mb()
    row["cpu_s"] = time.process_time() - cpu
    if row["status"] == "done" and row.get("grid_start"):
        row["grid_start"] = int(unix_ns(parse_iso(row["grid_start"])))
        row["grid_end"] = int(unix_ns(parse_iso(row["grid_end"])))
    return row


def _start_row(task: SegmentTask) -> dict[str, Any]:
    return {
        "segment": task.segment.index,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "started_at": time.time(),
        "reused": False,
        "error": None,
        "options_hash": task.settings.digest(task.segment),
    }


def reused_segment(task: SegmentTask, whole: Flight | None = None) -> dict[str, Any] | None:
    """The catalogue row of a segment whose existing output can be reused (the same checks as
    :func:`run_segment`: the slice read and hashed, the output's record compared and the
    output read whole), else None (also on any error: the task then runs and reports it).
    The driver calls it before it starts a cluster (docs/batch.md, "Reruns"), with the
    archive read ``whole`` once (:func:`read_archive`) where it has it."""
    if task.force:
        return None
    cpu = time.process_time()
    row = _start_row(task)
    try:
        if whole is not None and whole.mag is not None and whole.orbit is not None:
            digest = input_hash(cut_slice(whole, task.segment))
        else:
            digest = input_hash(_read_slice(task.segment))
        reused = _reuse(task, digest, row["options_hash"])
    except Exception:  # the task reports it
        return None
    if reused is None:
        return None
    return _finish(row | {"input_hash": digest} | reused, cpu)


def run_segment(task: SegmentTask) -> dict[str, Any]:
    """Estimate one segment (module docstring); returns its catalogue row (never raises)."""
    seg = task.segment
    began, cpu = time.time(), time.process_time()
    row = _start_row(task)
    options_digest = row["options_hash"]
    output = Path(task.output)
    tmp = output.with_name(f"{temp_prefix(output.name)}input.mcap")  # swept if the worker dies
    try:
        flight = _read_slice(seg)
        digest = input_hash(flight)
        row["input_hash"] = digest
        reused = _reuse(task, digest, options_digest)
        if reused is not None:
            row.update(reused)
        else:  # the estimator loads only when a segment is estimated
            from estimator.estimation.pipeline import Options
            from replay.commands.estimate import run_estimate

            s = task.settings
            options = Options(
                method=s.method,  # type: ignore[arg-type]  # checked by the command
                model=s.model,  # type: ignore[arg-type]
                start=np.datetime64(seg.start, "ns"),
                end=np.datetime64(seg.end, "ns"),
                step_s=s.step_s,
                max_gap_s=s.max_gap_s,
            )
            record = {"input_hash": digest, "options_hash": options_digest, "segment": seg.name}
            _write_slice(flight, tmp, record)
            del flight
            rec = run_estimate(tmp, output, options, force=True)
            row.update(_summary_fields(rec.summary), status="done")
            row["run_time_s"] = time.time() - began
    except Exception as exc:  # one failed segment must not stop the batch
        text = str(exc).replace(str(tmp), f"{seg.archive} (segment {seg.name})")
        row.update(status="failed", error=f"{type(exc).__name__}: {text}")
        row.setdefault("run_time_s", time.time() - began)
    finally:
        tmp.unlink(missing_ok=True)
    return _finish(row, cpu)
