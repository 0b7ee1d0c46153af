"""The batch driver: archives → segments → Dask → catalogue → timeline (docs/batch.md).

The driver reads only the archives' summaries and /mag time stamps (a day at a time); the
workers read their slices. With no scheduler address a ``LocalCluster`` of worker processes
(one thread each) is started on 127.0.0.1; a script that calls :func:`run_batch` that way
needs the ``if __name__ == "__main__":`` guard (the workers are spawned).
"""

from __future__ import annotations

import glob
import itertools
import logging
import os
import re
import shutil
import socket
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from replay.batch import catalogue
from replay.batch.segments import Segment, archive_span, plan_segments, scan_runs
from replay.batch.stitch import stitch
from replay.batch.tasks import (
    EstimateSettings,
    SegmentTask,
    read_archive,
    reused_segment,
    run_segment,
)

if TYPE_CHECKING:
    from estimator.estimation.summary import EstimateSummary
    from replay.mcapfile.flight import Flight

CATALOGUE = "segments.parquet"
SEAMS = "seams.parquet"
TIMELINE = "timeline.mcap"
SEGMENT_DIR = "segments"
#: the local Dask workers' scratch space, inside the output directory, removed at the end
SCRATCH = ".dask-scratch"
#: a run between gaps shorter than this is not estimated (listed as skipped)
MIN_LENGTH_S = 3600.0


@dataclass
class BatchResult:
    """What a batch wrote: catalogue rows, seams, the timeline (None if nothing to stitch)."""

    rows: list[dict[str, Any]]
    seams: list[dict[str, Any]]
    timeline: Path | None
    summary: EstimateSummary | None = None  # the timeline's (None without one)
    dashboard: str | None = None
    wall_s: float = 0.0
    #: seconds spent planning (the /mag scan), starting the cluster, on the tasks, stitching
    stages_s: dict[str, float] = field(default_factory=dict)


def find_archives(spec: str) -> list[Path]:
    """ARCHIVE as given: one MCAP file, a directory of ``*.mcap``, or a glob pattern."""
    path = Path(spec)
    if path.is_file():
        return [path]
    if path.is_dir():
        found = sorted(p for p in path.glob("*.mcap") if not p.name.startswith("."))
    else:
        found = sorted(Path(p) for p in glob.glob(spec) if Path(p).is_file())
    if not found:
        raise FileNotFoundError(f"ARCHIVE {spec!r}: no such MCAP file, directory or glob match")
    return found


def plan(
    archives: list[Path],
    segment_s: float,
    overlap_s: float,
    settings: EstimateSettings,
    min_length_s: float = MIN_LENGTH_S,
) -> list[Segment]:
    """Segments of every archive, in time order; archives must not overlap in time."""
    spans = sorted((archive_span(a), a) for a in archives)
    for (s0, a0), (s1, a1) in itertools.pairwise(spans):
        if s1[0] <= s0[1]:
            raise ValueError(f"ARCHIVE: {a1} overlaps {a0} in time (expected one span each)")
    out: list[Segment] = []
    for _, archive in spans:
        runs = scan_runs(archive, settings.max_gap_s)
        out += plan_segments(
            str(archive.resolve()),
            runs,
            segment_s,
            overlap_s,
            settings.step_s,
            min_length_s,
            first_index=len(out),
        )
    return out


#: seconds to connect to a --scheduler and to receive its handshake
SCHEDULER_TIMEOUT_S = 10.0
#: largest first frame a Dask scheduler's handshake can plausibly be (bytes)
_HANDSHAKE_BYTES = 2**26


def probe_scheduler(address: str, timeout: float = SCHEDULER_TIMEOUT_S) -> None:
    """Refuse a ``tcp://HOST:PORT`` (or ``HOST:PORT``) ``--scheduler`` that is not a Dask
    scheduler before ``dask.distributed`` talks to it (:class:`ConnectionError`): nothing
    listening, a listener that sends nothing within ``timeout`` (Dask would wait forever),
    or one whose first 8 bytes are not the length of a plausible handshake frame (Dask
    would try to allocate it). A scheduler sends its handshake as soon as a client
    connects, framed by an 8-byte little-endian length (``distributed.comm.tcp``). Other
    protocols (``tls://``, ``ws://``) are left to Dask's own timeout."""
    m = re.fullmatch(r"(?:tcp://)?\[?([^\[\]/]+?)\]?:(\d+)", address)
    if m is None:
        return
    host, port = m[1], int(m[2])
    try:
        conn = socket.create_connection((host, port), timeout=timeout)
    except OSError as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
        raise ConnectionError(f"--scheduler {address}: cannot connect ({reason})") from None
    head = b""
    with conn:
        try:
            while len(head) < 8:
                part = conn.recv(8 - len(head))
                if not part:
                    break
                head += part
        except OSError:
            pass
    if not head:
        raise ConnectionError(
            f"--scheduler {address}: a program listens at {host}:{port} but sent no Dask "
            f"handshake within {timeout:g} s: not a Dask scheduler"
        )
    size = struct.unpack("<Q", head)[0] if len(head) == 8 else 0
    if not 0 < size <= _HANDSHAKE_BYTES:
        raise ConnectionError(
            f"--scheduler {address}: the program at {host}:{port} answered with bytes that "
            "are not a Dask handshake: not a Dask scheduler"
        )


#: memory a local worker is given room for (an estimate of a 3 h segment peaks near 0.5 GiB)
WORKER_MEMORY = 2**30


def local_workers(requested: int | None) -> int:
    """Workers of the local cluster: ``requested`` (default: one per core), at most one per
    core and one per :data:`WORKER_MEMORY` of the memory available (``--workers 1000``
    started 257 workers on a 2-core machine)."""
    cores = os.cpu_count() or 1
    available = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    available = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    by_memory = cores if available is None else max(1, available // WORKER_MEMORY)
    return max(1, min(requested or cores, cores, by_memory))


def _client(
    scheduler: str | None, workers: int | None, scratch: Path | None = None
) -> tuple[Any, Any]:
    """(client, cluster or None): a LocalCluster of processes (at most
    :func:`local_workers`, their scratch space in ``scratch``), or the given scheduler."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        probe_scheduler(scheduler)
        try:
            return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S:g}s"), None
        except (OSError, TimeoutError, ValueError, MemoryError) as exc:
            raise ConnectionError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    import dask

    settings = {} if scratch is None else {"temporary-directory": str(scratch)}
    with dask.config.set(settings):  # the nannies' and workers' scratch space: inside -o
        cluster = LocalCluster(
            n_workers=local_workers(workers),
            local_directory=None if scratch is None else str(scratch),
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",
            silence_logs=logging.ERROR,
        )
    return Client(cluster), cluster


def _row(seg: Segment, outdir: Path, result: dict[str, Any] | None) -> dict[str, Any]:
    row: dict[str, Any] = {
        "segment": seg.index,
        "archive": seg.archive,
        "run": seg.run,
        "start": seg.start,
        "end": seg.end,
        "core_start": seg.core_start,
        "core_end": seg.core_end,
        "in_timeline": False,
    }
    if result is None:
        return row | {"status": "skipped", "reused": False, "error": seg.skip}
    row |= result
    for key in ("started_at", "finished_at"):
        if row.get(key) is not None:
            row[key] = round(row[key] * 1e9)
    output = outdir / SEGMENT_DIR / f"{seg.name}.mcap"
    row["output"] = str(output.relative_to(outdir)) if row["status"] == "done" else None
    return row


def run_batch(
    archives: list[Path],
    outdir: Path,
    settings: EstimateSettings,
    segment_s: float = 3 * 3600.0,
    overlap_s: float = 1200.0,
    min_length_s: float = MIN_LENGTH_S,
    scheduler: str | None = None,
    workers: int | None = None,
    force: bool = False,
    on_start: Callable[[list[Segment], str | None], None] | None = None,
    on_progress: Callable[[int, int, int, int], None] | None = None,
) -> BatchResult:
    """Plan, estimate every segment on Dask, write the catalogue, the seams and the timeline.

    The segments the previous catalogue lists as done with the same options are checked in
    this process first (:func:`~replay.batch.tasks.reused_segment`); a cluster is started (or
    ``scheduler`` connected) only when some segment is left to run.
    ``on_start(segments, dashboard link or None)`` is called once the cluster is up (or when
    none is needed); ``on_progress(done, running, failed, total)`` as segments finish
    (skipped count as done).
    """
    import time

    began = time.perf_counter()
    _check_outside_archives(archives, outdir)
    if overlap_s < 0 or segment_s <= 0 or segment_s < min_length_s:
        raise ValueError(
            f"expected --segment ≥ --min-length ({min_length_s:g} s) and --overlap ≥ 0, got "
            f"{segment_s:g} s and {overlap_s:g} s"
        )
    segments = plan(archives, segment_s, overlap_s, settings, min_length_s)
    stages = {"plan": time.perf_counter() - began}
    todo = [s for s in segments if s.skip is None]
    tasks = [
        SegmentTask(s, str((outdir / SEGMENT_DIR / f"{s.name}.mcap").resolve()), settings, force)
        for s in todo
    ]
    mark = time.perf_counter()
    results = {} if force else _reused_before_cluster(tasks, outdir / CATALOGUE)
    stages["reuse"] = time.perf_counter() - mark
    left = [t for t in tasks if t.segment.index not in results]
    dashboard = None
    if left:
        done_before = len(segments) - len(left)
        dashboard = _run_on_dask(
            left,
            outdir,
            scheduler,
            workers,
            results,
            stages,
            segments,
            done_before,
            on_start,
            on_progress,
        )
    else:  # every segment reused: no cluster
        stages["cluster"] = stages["tasks"] = 0.0
        if on_start is not None:
            on_start(segments, None)
        if on_progress is not None:
            on_progress(len(segments), 0, 0, len(segments))
    mark = time.perf_counter()
    rows = [_row(s, outdir, results.get(s.index)) for s in segments]
    _keep_run_times(rows, outdir / CATALOGUE)
    if not left and (unchanged := _unchanged(rows, outdir)) is not None:
        stages["stitch"] = time.perf_counter() - mark  # nothing written: the outputs match
        seams, summary = unchanged
        wall = time.perf_counter() - began
        return BatchResult(rows, seams, outdir / TIMELINE, summary, None, wall, stages)
    if not any(r["status"] == "done" for r in rows) and (outdir / TIMELINE).is_file():
        # nothing estimated (every segment failed): the previous catalogue and timeline stay,
        # a pair that matches, rather than a catalogue of failures without its timeline
        stages["stitch"] = 0.0
        return BatchResult(rows, [], None, None, dashboard, time.perf_counter() - began, stages)
    # the timeline first: a stitching that fails leaves the previous catalogue with it
    timeline, seam_rows, summary = _stitch(archives, outdir, rows, settings.step_s)
    catalogue.write_table(rows, catalogue.SEGMENT_COLUMNS, outdir / CATALOGUE)
    catalogue.write_table(seam_rows, catalogue.SEAM_COLUMNS, outdir / SEAMS)
    stages["stitch"] = time.perf_counter() - mark
    wall = time.perf_counter() - began
    return BatchResult(rows, seam_rows, timeline, summary, dashboard, wall, stages)


def _reused_before_cluster(tasks: list[SegmentTask], previous: Path) -> dict[int, dict[str, Any]]:
    """Rows of the segments that the catalogue ``previous`` lists as done with this output
    and options hash and that pass the reuse checks here (slice hashed, output read whole);
    the others are left to the workers (they check again: a catalogue that is missing or
    stale only costs the cluster)."""
    if not previous.is_file():
        return {}
    try:
        listed = {
            (r["output"], r["options_hash"])
            for r in catalogue.read_rows(previous)
            if r.get("status") == "done"
        }
    except (OSError, ValueError, KeyError):
        return {}  # unreadable or foreign: the workers decide
    out: dict[int, dict[str, Any]] = {}
    wholes: dict[str, Flight | None] = {}  # each archive read once for all its segments
    for task in tasks:
        output = f"{SEGMENT_DIR}/{Path(task.output).name}"
        if (output, task.settings.digest(task.segment)) in listed:
            archive = task.segment.archive
            if archive not in wholes:
                wholes[archive] = read_archive(archive)
            row = reused_segment(task, wholes[archive])
            if row is not None:
                out[task.segment.index] = row
    return out


def _run_on_dask(
    tasks: list[SegmentTask],
    outdir: Path,
    scheduler: str | None,
    workers: int | None,
    results: dict[int, dict[str, Any]],
    stages: dict[str, float],
    segments: list[Segment],
    done_before: int,
    on_start: Callable[[list[Segment], str | None], None] | None,
    on_progress: Callable[[int, int, int, int], None] | None,
) -> str | None:
    """Run ``tasks`` on a local cluster or ``scheduler``; their rows into ``results``, the
    cluster's and the tasks' seconds into ``stages``; returns the dashboard link."""
    import time

    from dask.distributed import wait

    mark = time.perf_counter()
    scratch = outdir / SCRATCH
    client, cluster = _client(scheduler, workers, scratch)
    stages["cluster"] = time.perf_counter() - mark
    mark = time.perf_counter()
    try:
        (outdir / SEGMENT_DIR).mkdir(parents=True, exist_ok=True)  # once the cluster is up
        dashboard = client.dashboard_link
        if on_start is not None:
            on_start(segments, dashboard)
        futures = client.map(run_segment, tasks, pure=False)
        index_of = {f.key: t.segment.index for f, t in zip(futures, tasks, strict=True)}
        pending = set(futures)
        failed = 0
        while pending:
            try:
                done, pending = wait(pending, timeout=0.5, return_when="FIRST_COMPLETED")
            except TimeoutError:  # nothing finished in that time: only refresh the progress
                done = set()
            for f in done:
                if f.status == "finished":
                    row = f.result()
                else:  # the worker died or the task could not run
                    exc = f.exception()
                    row = {"status": "failed", "reused": False}
                    row["error"] = f"{type(exc).__name__}: {exc}"
                results[index_of[f.key]] = row
                failed += row["status"] == "failed"
            if on_progress is not None:
                processing = client.processing()
                running = min(len(pending), sum(len(v) for v in processing.values()))
                finished = done_before + len(tasks) - len(pending)
                on_progress(finished - failed, running, failed, len(segments))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
        shutil.rmtree(scratch, ignore_errors=True)
    stages["tasks"] = time.perf_counter() - mark
    return dashboard


def _check_outside_archives(archives: list[Path], outdir: Path) -> None:
    """``ValueError`` if an archive lies in the output directory (``batch DIR -o DIR``): the
    segment estimates and the timeline written there would be read as archives next time."""
    out = Path(os.path.realpath(outdir))
    for archive in archives:
        real = Path(os.path.realpath(archive))
        if out == real.parent or out in real.parents:
            raise ValueError(
                f"-o {outdir}: holds the archive {archive}; the segment estimates and the "
                "timeline written there would be read as archives by the next run: choose an "
                "output directory outside the archives"
            )


#: the cost columns a reused segment keeps from the run that estimated it
COST_COLUMNS = ("run_time_s", "cpu_s", "started_at", "finished_at", "worker", "peak_rss_mb")


def _keep_run_times(rows: list[dict[str, Any]], previous: Path) -> None:
    """Reused segments keep the cost (:data:`COST_COLUMNS`) of the run that estimated them
    (previous catalogue), so a rerun that reuses everything writes the same catalogue."""
    if not previous.is_file():
        return
    try:
        old = {(r["output"], r["input_hash"]): r for r in catalogue.read_rows(previous)}
    except (OSError, ValueError, KeyError):
        return  # an unreadable or foreign catalogue: the run times stay unknown
    for row in rows:
        if row.get("reused"):
            before = old.get((row["output"], row.get("input_hash")))
            if before is None:
                row["run_time_s"] = None  # the run that estimated it is not known
            else:
                row.update({k: before[k] for k in COST_COLUMNS})


#: catalogue columns the stitching fills in, and ``reused`` (of the run that wrote the file)
_STITCHED = ("in_timeline", "seam_jump_deg", "seam_sigma_deg")
_NOT_COMPARED = (*_STITCHED, "reused")


def _unchanged(
    rows: list[dict[str, Any]], outdir: Path
) -> tuple[list[dict[str, Any]], EstimateSummary | None] | None:
    """(seams, timeline summary) when a rerun that reused every segment would write what
    OUTDIR holds: the catalogue has these rows (``reused`` aside: the file stays that of the
    run that wrote it), the timeline and the seams exist, the
    timeline reads whole (every chunk's CRC) and is newer than every segment it is made
    of. Else None (the timeline is stitched again). The stitched columns of ``rows`` are
    filled in from the catalogue."""
    from replay.commands.estimate import summary_from_metadata
    from replay.mcapfile.reader import read_flight
    from replay.mcapfile.schema import SUMMARY_METADATA

    timeline = outdir / TIMELINE
    try:
        before = catalogue.read_rows(outdir / CATALOGUE)
        seams = catalogue.read_rows(outdir / SEAMS)
        if len(before) != len(rows) or not timeline.is_file():
            return None
        for new, old in zip(rows, before, strict=True):
            if any(
                new.get(k) != old[k] for k in catalogue.SEGMENT_COLUMNS if k not in _NOT_COMPARED
            ):
                return None
        made = timeline.stat().st_mtime_ns
        if any((outdir / r["output"]).stat().st_mtime_ns > made for r in before if r["output"]):
            return None
        meta = read_flight(timeline).metadata  # every chunk and attachment, with their CRCs
        summary = summary_from_metadata(meta[SUMMARY_METADATA], str(timeline))
    except (OSError, ValueError, KeyError):
        return None
    for new, old in zip(rows, before, strict=True):
        new.update({k: old[k] for k in _STITCHED})
    return seams, summary


def _stitch(
    archives: list[Path], outdir: Path, rows: list[dict[str, Any]], step_s: float
) -> tuple[Path | None, list[dict[str, Any]], EstimateSummary | None]:
    """The timeline from the done segments (an unreliable one only where no other segment has
    the instant); marks the rows."""
    used = [r | {"output": str(outdir / r["output"])} for r in rows if r["status"] == "done"]
    path = outdir / TIMELINE
    if not used:
        path.unlink(missing_ok=True)  # an earlier run's timeline would not match the catalogue
        return None, [], None
    spans = sorted(archives, key=lambda a: archive_span(a)[0])
    seam_rows, summary, owners = stitch(spans, used, step_s, path)
    by_index = {r["segment"]: r for r in rows}
    for s in seam_rows:
        after = by_index[s["segment_after"]]
        after["seam_jump_deg"], after["seam_sigma_deg"] = s["jump_deg"], s["sigma_deg"]
    for index in owners:
        by_index[index]["in_timeline"] = True
    return path, seam_rows, summary
