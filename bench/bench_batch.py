"""Benchmark: ``replay batch`` on a simulated 30-day flight, gaps, a TLE a day (docs/batch.md).

Archive: the foton-orbital scenario (simulator.scenarios; a magnetometer sample every 1–12 s,
5 s mean) with its orbit propagated numerically (EGM2008 16×16 + NRLMSIS drag) as the truth and
written as a TLE history, one set a day fitted to that truth over the day before its epoch
(``scenarios.with_tle_history``, simulator.tle_history), and its wheels unloaded magnetically
(``Wheels.unloading_s`` = 5,400 s: a month needs it); simulated for ``--days`` (30) with
seed 3 and magnetometer outages of 15–90 min about one a day at drawn places, and a 45 min run
between two of them (shorter than --min-length: skipped), converted to one flight MCAP (the
TLE file as --orbit: each instant uses the nearest epoch). It is cut into 3 h segments with
20 min overlap and estimated on a LocalCluster of the machine's cores (``--workers``).

Reported: the TLE history's position error against the orbit truth; wall time, the segments'
CPU (median, p90, sum), the first task of a worker (imports, numba cache) against the others,
the scheduler overhead (the idle time between one task's end and the next one's start on the
same worker, and (wall × workers − Σ task time) per segment), the driver's stages, the peak
resident memory per worker; accuracy against the simulator's truth.csv: the stitched timeline
and the segments on their own spans, per day of the flight, and the seams (jump against σ).
Last, the cost of one 3 h segment of 1 Hz data (the same scenario at 1 s sampling, 24 h),
the input of the year-scale arithmetic in docs/batch.md.

Run: ``make bench-batch`` or ``.venv/bin/python -m bench.bench_batch`` (≈ 11 min on 2 shared
cores, the 30-day simulation once: it is kept under out/bench_batch/); ``--days 2`` for a
short run, ``--no-1hz`` without the 1 Hz part.

``--rerun``: only the rerun of a finished archive (docs/batch.md, "Reruns"; target ≤ 0.1 × the
first run): ``replay batch`` of the same scenario for 24 h, whole processes, the first run on
an empty output directory against the median of three reruns, in the same run, at the
commit printed.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import multiprocessing
import os
import shutil
import statistics
import subprocess
import sys
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from bench.record import record
from estimator.astro.timescale import add_seconds, format_iso, from_unix_ns
from estimator.environment.orbit import TleOrbit, parse_tle_text
from replay.batch.run import run_batch
from replay.batch.tasks import EstimateSettings
from replay.commands.convert import run_convert
from replay.commands.simulate import orbit_file, simulation_files, write_directory
from replay.scoring import read_estimate, read_reference, score
from simulator import scenarios

WORK = Path(__file__).resolve().parent.parent / "out" / "bench_batch"
SCENARIO, SEED, DAYS = "foton-orbital", 3, 30
SEGMENT_S, OVERLAP_S = 3 * 3600.0, 1200.0
RERUN_TARGET = 0.1
YEAR_WORKERS, YEAR_TARGET_MIN = 16, 10.0
#: time constant of the wheels' magnetic unloading, s (without it the wheel momentum grows
#: with the secular aerodynamic torque until control is lost after a week: docs/batch.md)
UNLOADING_S = 5400.0
ROOT = Path(__file__).resolve().parent.parent


def _outages(hours: float, gaps: int) -> tuple[tuple[float, float], ...]:
    """``gaps`` magnetometer gaps of 15–90 min spread over the flight, and a 45 min run after
    the middle one (then another 20 min gap): (start s, length s) as the simulator takes them."""
    if gaps == 0:
        return ()
    rng = np.random.default_rng(SEED)
    slots = np.linspace(0.0, hours * 3600.0, gaps + 2)[1:-1]
    out = [(float(a + rng.uniform(-3600, 3600)), float(rng.uniform(900, 5400))) for a in slots]
    a, length = out[gaps // 2]
    out.insert(gaps // 2 + 1, (a + length + 2700.0, 1200.0))
    return tuple(out)


def _tle_error(scenario: scenarios.Scenario, hours: float) -> str:
    """The TLE history's position error against the orbit truth, every 60 s over the flight."""
    _, text, truth = orbit_file(scenario, hours * 3600.0)
    t0 = scenarios.start_time(scenario)
    t = add_seconds(t0, np.arange(0.0, hours * 3600.0 + 1.0, 60.0))
    history = TleOrbit(parse_tle_text(text))
    error = np.linalg.norm(history.state(t)[0] - truth.state(t)[0], axis=1)
    try:
        first = TleOrbit(parse_tle_text(text)[:1]).state(t)[0]
        single = f"max {np.linalg.norm(first - truth.state(t)[0], axis=1).max() / 1e3:.0f} km"
    except ValueError as exc:  # SGP4 gives up on one set over a month
        single = str(exc)
    return (
        f"TLE history: {len(history.epochs)} sets; position error against the orbit truth "
        f"RMS {np.sqrt(np.mean(error**2)) / 1e3:.2f} km, max {error.max() / 1e3:.2f} km "
        f"(the first set alone: {single})"
    )


def _simulate(name: str, hours: float, gaps: int, history: bool, magnetometer: dict) -> str:
    """Simulate and convert the archive ``name`` (in a child process: its memory is not the
    batch driver's); the TLE history's error against the orbit truth goes to ``NAME.txt``."""
    sim, mcap, note = WORK / name, WORK / f"{name}.mcap", WORK / f"{name}.txt"
    base = scenarios.get(SCENARIO)
    mag = dataclasses.replace(base.magnetometer, outages=_outages(hours, gaps), **magnetometer)
    wheels = dataclasses.replace(base.wheels, unloading_s=UNLOADING_S)
    scenario = dataclasses.replace(base, magnetometer=mag, wheels=wheels)
    if history:
        scenario = scenarios.with_tle_history(scenario)
    t0 = time.perf_counter()
    write_directory(sim, simulation_files(scenario, SEED, hours), force=True)
    simulated = time.perf_counter() - t0
    run_convert(sim / "mag.csv", sim / "orbit.tle", sim / "spacecraft.toml", mcap, force=True)
    converted = time.perf_counter() - t0 - simulated
    note.write_text((_tle_error(scenario, hours) if history else "single TLE") + "\n")
    from replay.batch.tasks import _peak_rss_mb

    return (
        f"simulated {name} in {simulated:.0f} s, converted in {converted:.0f} s (peak "
        f"{_peak_rss_mb():.0f} MB)"
    )


def _archive(
    name: str, hours: float, gaps: int, history: bool, **magnetometer
) -> tuple[Path, Path]:
    """(flight MCAP, truth.csv) of the scenario, simulated once and kept under out/."""
    if not (WORK / f"{name}.mcap").is_file():
        spawn = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(1, mp_context=spawn) as pool:
            print(pool.submit(_simulate, name, hours, gaps, history, magnetometer).result())
    note = WORK / f"{name}.txt"
    print(f"{name}: {note.read_text().strip()}" if note.is_file() else name)
    return WORK / f"{name}.mcap", WORK / name / "truth.csv"


def _run(mcap: Path, workers: int, tag: str):
    """(OUTDIR, result, the driver's CPU seconds) of one batch on a LocalCluster."""
    out = WORK / f"{tag}-w{workers}"
    shutil.rmtree(out, ignore_errors=True)
    cpu = time.process_time()
    result = run_batch([mcap], out, EstimateSettings(), SEGMENT_S, OVERLAP_S, workers=workers)
    return out, result, time.process_time() - cpu


def _timing(result, workers: int) -> dict[str, float]:
    done = [r for r in result.rows if r["status"] == "done"]
    by_worker = defaultdict(list)
    for r in done:
        by_worker[r["worker"]].append(r)
    idle, first, rest, peak = [], [], [], []
    for rows in by_worker.values():
        rows.sort(key=lambda r: r["started_at"])
        first.append(rows[0]["run_time_s"])
        rest += [r["run_time_s"] for r in rows[1:]]
        idle += [(b["started_at"] - a["finished_at"]) * 1e-9 for a, b in itertools.pairwise(rows)]
        peak.append(max(r["peak_rss_mb"] for r in rows))
    busy = sum(r["run_time_s"] for r in done)
    cpu = np.array([r["cpu_s"] for r in done])
    return {
        "segments": len(done),
        "failed": sum(r["status"] == "failed" for r in result.rows),
        "skipped": sum(r["status"] == "skipped" for r in result.rows),
        "wall_s": result.wall_s,
        "busy_s": busy,
        "cpu_s": float(np.median(cpu)),
        "cpu_p90_s": float(np.percentile(cpu, 90)),
        "cpu_sum_s": float(cpu.sum()),
        "idle_ms": 1e3 * float(np.median(idle)) if idle else float("nan"),
        "overhead_s": (result.wall_s * workers - busy) / max(len(done), 1),
        "first_s": float(np.median(first)),
        "rest_s": float(np.median(rest)) if rest else float("nan"),
        "peak_mb": max(peak),
        "peaks_mb": sorted(peak),
        "workers_seen": len(by_worker),
        **{f"{k}_s": v for k, v in result.stages_s.items()},
    }


def _error_at(out: Path, row: dict, t: np.ndarray, truth) -> float:
    """The attitude error (deg) of one segment's estimate at its grid point at or after t."""
    est = read_estimate(out / row["output"])
    k = int(np.searchsorted(est.t, t[0]))
    one = dataclasses.replace(
        est, t=est.t[k : k + 1], q=est.q[k : k + 1], omega=None, sig_theta=None, microaccel={}
    )
    return float(score(one, truth, trim_s=0.0).figures["attitude_error_max_deg"])


def _accuracy(out: Path, result, truth_csv: Path) -> float:
    """Prints the month's accuracy; returns the timeline's attitude error RMS (deg)."""
    truth = read_reference(truth_csv)
    whole = score(read_estimate(out / "timeline.mcap"), truth, trim_s=0.0)
    fig = whole.figures
    done = [r for r in result.rows if r["status"] == "done"]
    own = [score(read_estimate(out / r["output"]), truth, trim_s=0.0).figures for r in done]
    rms = np.array([f["attitude_error_rms_deg"] for f in own])
    print(
        f"attitude error vs truth: timeline RMS {fig['attitude_error_rms_deg']:.3f}°, "
        f"p90 {fig['attitude_error_p90_deg']:.3f}°, max {fig['attitude_error_max_deg']:.3f}°;"
        f" segments on their whole spans: RMS median {np.median(rms):.3f}°, "
        f"max {rms.max():.3f}°, pooled {np.sqrt(np.mean(rms**2)):.3f}°"
    )
    t = whole.series.column("time").to_numpy()
    err = whole.series.column("attitude_error").to_numpy(zero_copy_only=False)
    t0 = truth.t[0]
    day = ((t - t0) // np.timedelta64(86400, "s")).astype(int)
    seg_day = np.array([int((r["start"] - t0.astype("int64")) // 86_400_000_000_000) for r in done])
    print(
        f"{'day':>3} {'RMS°':>6} {'p90°':>6} {'max°':>6} {'seg RMS median°':>15} "
        f"{'seg RMS max°':>12}"
    )
    for d in np.unique(day):
        e = err[day == d]
        s = rms[seg_day == d] if np.any(seg_day == d) else np.array([np.nan])
        print(
            f"{d + 1:3d} {np.sqrt(np.mean(e**2)):6.3f} {np.percentile(e, 90):6.3f} "
            f"{e.max():6.3f} {np.median(s):15.3f} {np.max(s):12.3f}"
        )
    seams = [s for s in result.seams if s["jump_deg"] is not None]
    if not seams:
        return float(fig["attitude_error_rms_deg"])
    ratios = np.array([s["jump_deg"] / s["sigma_deg"] for s in seams])
    jumps = np.array([s["jump_deg"] for s in seams])
    print(
        f"seams: {len(ratios)}, jump ≤ σ at {np.sum(ratios <= 1)}, ≤ 2σ at {np.sum(ratios <= 2)}, "
        f"median jump/σ {np.median(ratios):.2f}; jumps median {np.median(jumps):.3f}°, "
        f"max {jumps.max():.3f}°"
    )
    segments = {r["segment"]: r for r in result.rows}
    print(
        f"{'largest jumps':>22} {'jump°':>7} {'σ°':>6} {'j/σ':>5} {'err before°':>11} "
        f"{'err after°':>10}"
    )
    for k in np.argsort(jumps)[::-1][:5]:
        s = seams[k]
        when = from_unix_ns(np.array([s["time"]]))
        before = _error_at(out, segments[s["segment_before"]], when, truth)
        after = _error_at(out, segments[s["segment_after"]], when, truth)
        print(
            f"{format_iso(when[0], 's'):>22} {s['jump_deg']:7.3f} {s['sigma_deg']:6.3f} "
            f"{ratios[k]:5.2f} {before:11.3f} {after:10.3f}"
        )
    return float(fig["attitude_error_rms_deg"])


def _year(t: dict[str, float], days: float) -> dict[str, float]:
    """A year of segments on YEAR_WORKERS workers from this run's figures (docs/batch.md): the
    tasks spread over the workers, the cluster start and a first task once, the planning
    scaled by days and the stitching (serial, in the driver) by segments."""
    n = 365.25 * 86400.0 / SEGMENT_S
    plan, stitch = t["plan_s"] * 365.25 / days, t["stitch_s"] * n / t["segments"]
    minutes = {}
    for label, per in (("CPU", t["cpu_s"]), ("wall", t["rest_s"])):
        tasks = n * (per + t["idle_ms"] / 1e3) / YEAR_WORKERS
        total = tasks + t["cluster_s"] + t["first_s"] + plan + stitch
        print(
            f"  a year on {YEAR_WORKERS} workers, {label} per segment: tasks {n:,.0f} × "
            f"({per:.2f} + {t['idle_ms'] / 1e3:.3f}) s / {YEAR_WORKERS} = {tasks:.0f} s + cluster "
            f"{t['cluster_s']:.1f} s + first task {t['first_s']:.1f} s + plan {plan:.0f} s + "
            f"stitch {stitch:.0f} s = {total / 60:.1f} min (target ≤ {YEAR_TARGET_MIN:g} min)"
        )
        minutes[label] = total / 60.0
    return minutes


def _commit() -> str:
    """The checked-out commit, ``+dirty`` when the tree differs from it."""
    git = ["git", "-C", str(ROOT)]
    head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(
        [*git, "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
    ).stdout.strip()
    return head.stdout.strip() + ("+dirty" if dirty else "")


def _cli_batch(mcap: Path, out: Path) -> float:
    """Wall seconds of one ``replay batch MCAP -o OUT -q`` process (exit 0 or 1)."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    began = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "replay", "batch", str(mcap), "-o", str(out), "-q"],
        capture_output=True,
        text=True,
        env=env,
    )
    wall = time.perf_counter() - began
    if proc.returncode not in (0, 1):
        raise SystemExit(f"replay batch failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return wall


def rerun() -> None:
    """The rerun of a finished 24 h archive against its first run (module docstring)."""
    WORK.mkdir(parents=True, exist_ok=True)
    mcap, _ = _archive("foton-24h", 24.0, 0, history=False)
    out = WORK / "rerun"
    shutil.rmtree(out, ignore_errors=True)
    print(f"commit {_commit()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    first = _cli_batch(mcap, out)
    again = [_cli_batch(mcap, out) for _ in range(3)]
    rerun_s = statistics.median(again)
    print(
        f"replay batch, 24 h: first run {first:.2f} s, rerun {rerun_s:.2f} s (runs "
        f"{', '.join(f'{a:.2f}' for a in again)}): {rerun_s / first:.3f} × the first run "
        f"(target ≤ {RERUN_TARGET:g})"
    )
    record(
        "batch.rerun",
        "`replay batch` rerun of a finished 24 h archive, whole process",
        f"{rerun_s:.2f} s",
        baseline=f"its first run, {first:.1f} s",
        ratio=f"×{rerun_s / first:.3f}",
        target=f"≤ {RERUN_TARGET:g} × the first run",
        met=rerun_s / first <= RERUN_TARGET,
    )


def main(days: float = DAYS, workers: int | None = None, one_hz: bool = True) -> None:
    """The month's batch (module docstring); ``workers`` None: one per core."""
    workers = workers or os.cpu_count() or 1
    WORK.mkdir(parents=True, exist_ok=True)
    hours = 24.0 * days
    name = f"foton-{days:g}d-tle"
    mcap, truth = _archive(name, hours, max(round(days) - 1, 0), history=True)
    print(
        f"commit {_commit()}, {os.cpu_count()} cores, {workers} workers, load average "
        f"{os.getloadavg()[0]:.1f} at the start"
    )
    out, result, driver_cpu = _run(mcap, workers, name)
    t = _timing(result, workers)
    print(
        f"{name}: {t['segments']} segments done, {t['failed']} failed, {t['skipped']} skipped; "
        f"wall {t['wall_s']:.1f} s; Σ task {t['busy_s']:.1f} s; segment CPU median "
        f"{t['cpu_s']:.2f} s, p90 {t['cpu_p90_s']:.2f} s, sum {t['cpu_sum_s']:.0f} s; task wall "
        f"median {t['rest_s']:.2f} s (first of a worker {t['first_s']:.2f} s); idle between "
        f"tasks {t['idle_ms']:.1f} ms; overhead {t['overhead_s']:.2f} s/segment"
    )
    print(
        f"stages: plan (scan /mag) {t['plan_s']:.1f} s, cluster start {t['cluster_s']:.1f} s, "
        f"tasks {t['tasks_s']:.1f} s, stitch {t['stitch_s']:.1f} s; peak resident memory per "
        f"worker {', '.join(f'{p:.0f}' for p in t['peaks_mb'])} MB; driver CPU "
        f"{driver_cpu:.1f} s"
    )
    for r in [r for r in result.rows if r["status"] == "failed"][:5]:
        print(f"failed segment {r['segment']}: {r['error'][:200]}")
    rms_deg = _accuracy(out, result, truth)
    year = _year(t, days)
    record(
        "batch.month",
        f"`replay batch`, simulated {days:g}-day flight with gaps and a TLE a day, "
        f"{workers} workers",
        f"{t['wall_s']:.0f} s wall, {t['segments']} segments, {t['cpu_s']:.2f} CPU s each, "
        f"{max(t['peaks_mb']):.0f} MB per worker; attitude RMS {rms_deg:.3f}°",
        baseline=f"1 worker would need Σ task {t['busy_s']:.0f} s",
        ratio=f"×{t['busy_s'] / t['wall_s']:.2f}",
    )
    record(
        "batch.year_16_workers",
        f"a year of 3 h segments on {YEAR_WORKERS} workers (extrapolated, docs/batch.md)",
        f"{year['CPU']:.1f} min (from CPU per segment), {year['wall']:.1f} min (loaded wall)",
        target=f"≤ {YEAR_TARGET_MIN:g} min",
        met=year["CPU"] <= YEAR_TARGET_MIN,
    )
    if one_hz:
        hz, _ = _archive(
            "foton-1hz-24h", 24.0, 0, history=False, gap_min=0.9, gap_mean=1.0, gap_max=1.1
        )
        _, result, driver_cpu = _run(hz, workers, "1hz")
        t = _timing(result, workers)
        print(
            f"1 Hz, 24 h, {workers} workers: {t['segments']} segments, wall {t['wall_s']:.1f} s, "
            f"task median {t['rest_s']:.2f} s (first {t['first_s']:.2f} s), CPU median "
            f"{t['cpu_s']:.2f} s, overhead {t['overhead_s']:.2f} s/segment, peak "
            f"{t['peak_mb']:.0f} MB per worker; plan {t['plan_s']:.1f} s, stitch "
            f"{t['stitch_s']:.1f} s, driver CPU {driver_cpu:.1f} s"
        )
        _year(t, 1.0)
    from replay.batch.tasks import _peak_rss_mb

    print(f"driver (this process) peak {_peak_rss_mb():.0f} MB")
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rerun", action="store_true", help="only the rerun of a 24 h archive")
    parser.add_argument("--days", type=float, default=DAYS, help="flight length (default 30)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="LocalCluster")
    parser.add_argument("--no-1hz", action="store_true", help="without the 1 Hz segment cost")
    args = parser.parse_args()
    if args.days <= 0 or args.workers < 1:
        parser.error(f"--days {args.days:g} --workers {args.workers}: expected > 0 and ≥ 1")
    rerun() if args.rerun else main(args.days, args.workers, not args.no_1hz)
