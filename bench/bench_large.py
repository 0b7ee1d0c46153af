"""Benchmark: ``replay convert`` and ``replay estimate`` of a flight with many magnetometer rows;
target for 10⁷ rows: the estimate within 2 min and 2 GiB of peak resident memory
(docs/reliability.md, *Scale*).

The flight is the foton-uncontrolled scenario (3 h, seed 1: its TLE, spacecraft.toml and
truth.csv) simulated with a noise-free magnetometer sampled every 0.9–1.1 s, resampled to
``--rows`` uniform times over the same span (10⁷ rows: 926 Hz) by a cubic spline through that
field, plus white noise of 10 nT per axis (seed 0), written as a CSV with microsecond times (by
a child process). (A spline through a noisy field would put the noise's 5 s wiggles into the
signal, which no magnetometer measures.) The estimate must be ``good`` (exit 0) and is scored
against the truth (``replay score``). Each command runs in its own process,
started by a small launcher (``bench.bench_memory.measure``: Linux counts the resident set of
the process that forks in the child's ru_maxrss). Wall time, CPU time (user + system) and peak
resident set size come from ``os.wait4``; the load average before each stage is printed beside
them (two cores shared with other jobs stretch the wall time, not the CPU time).

Run: ``.venv/bin/python -m bench.bench_large`` (10⁷ rows, the target's size; part of
``make bench``, about 4 min and 3.5 GB of temporary files); ``--rows 1000000`` for a quick
run (the limits are checked at any size). Prints one line per stage.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.bench_memory import measure, stage_commands
from bench.record import record

SCENARIO, SEED, HOURS = "foton-uncontrolled", 1, 3.0
ROWS = 10_000_000  # the target's size
LIMIT_S = 120.0
LIMIT_GIB = 2.0
NOISE_NT = 10.0


def _mag_csv(out: Path, rows: int) -> None:
    """Write the resampled magnetometer CSV to ``out``, the simulation's other files beside it."""
    import dataclasses

    import numpy as np
    import pyarrow as pa
    import pyarrow.csv as pacsv
    from scipy.interpolate import CubicSpline

    from estimator.astro.timescale import NS, format_iso, parse_iso, seconds_since
    from replay.commands.simulate import simulation_files
    from simulator import scenarios

    base = scenarios.get(SCENARIO)
    clean = dataclasses.replace(
        base.magnetometer, noise=0.0, gap_min=0.9, gap_max=1.1, gap_mean=1.0
    )
    files = simulation_files(dataclasses.replace(base, magnetometer=clean), SEED, HOURS)
    for name, text in files.items():
        (out.parent / ("clean-mag.csv" if name == "mag.csv" else name)).write_text(text)
    table = pacsv.read_csv(out.parent / "clean-mag.csv")
    t = parse_iso(np.asarray(table["time"].to_pylist()))
    s = seconds_since(t, t[0])
    b = np.column_stack([table[c].to_numpy() for c in ("bx", "by", "bz")])
    s_new = np.linspace(0.0, s[-1], rows)
    rng = np.random.default_rng(0)
    b_new = CubicSpline(s, b)(s_new) + rng.normal(0.0, NOISE_NT, (rows, 3))
    t_new = t[0] + np.round(s_new * 1e6).astype("m8[us]").astype("m8[ns]")
    columns = {"time": format_iso(t_new.astype(NS), "us").astype(object)}
    columns |= {name: b_new[:, i] for i, name in enumerate(("bx", "by", "bz"))}
    options = pacsv.WriteOptions(include_header=False, quoting_style="none")
    with pa.OSFile(str(out), "wb") as f:
        f.write(b"time,bx,by,bz\n")  # pyarrow quotes the names of a header it writes
        pacsv.write_csv(pa.table(columns), f, write_options=options)


def main(rows: int = ROWS) -> None:
    replay = str(Path(sys.executable).with_name("replay"))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        here = Path(__file__).resolve().parent.parent
        subprocess.run(
            [
                sys.executable,
                "-m",
                "bench.bench_large",
                "--csv",
                str(d / "mag.csv"),
                "--rows",
                str(rows),
            ],
            check=True,
            cwd=here,
        )
        print(
            f"{rows:,} magnetometer rows over {HOURS:g} h of {SCENARIO} "
            f"({(d / 'mag.csv').stat().st_size / 2**20:.0f} MiB CSV, "
            f"{time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
        stages = stage_commands(replay, d)
        failed = []
        for stage, args in stages.items():
            load = os.getloadavg()[0]
            run = measure(args, ok_codes=(0,))  # the estimate must be good, not unreliable
            ok = run.code == 0 and (
                stage != "estimate" or (run.wall_s <= LIMIT_S and run.peak_gib <= LIMIT_GIB)
            )
            print(
                f"{stage:9s} {run.wall_s:7.1f} s (CPU {run.cpu_s:6.1f} s, load {load:4.1f})  "
                f"peak RSS {run.peak_gib:5.2f} GiB  exit {run.code}  {'ok' if ok else 'FAIL'}"
                + (f" (limit {LIMIT_S:g} s, {LIMIT_GIB:g} GiB)" if stage == "estimate" else ""),
                flush=True,
            )
            if not ok:
                failed.append(stage)
            if stage == "estimate":
                record(
                    "large.estimate_1e7" if rows == ROWS else f"large.estimate_{rows}",
                    f"`replay estimate`, {rows:,} magnetometer rows over {HOURS:g} h, whole "
                    "process",
                    f"{run.wall_s:.0f} s wall ({run.cpu_s:.0f} s CPU), {run.peak_gib:.2f} GiB "
                    "peak RSS",
                    target=f"≤ {LIMIT_S:g} s, ≤ {LIMIT_GIB:g} GiB",
                    met=ok,
                )
        if "estimate" not in failed:
            scored = subprocess.run(
                [replay, "score", str(d / "est.mcap"), "--truth", str(d / "truth.csv"), "--json"],
                capture_output=True,
                text=True,
                check=True,
            )
            figures = json.loads(scored.stdout)
            print(
                f"score     attitude error RMS {figures['attitude_error_rms_deg']:.3f}°, "
                f"p90 {figures['attitude_error_p90_deg']:.3f}° against truth.csv",
                flush=True,
            )
        if failed:
            raise RuntimeError(f"over the limit or failed: {', '.join(failed)}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=ROWS, help=f"default: {ROWS:,}")
    parser.add_argument("--csv", type=Path, help=argparse.SUPPRESS)  # the child's output
    options = parser.parse_args()
    if options.csv is not None:
        _mag_csv(options.csv, options.rows)
    else:
        main(options.rows)
