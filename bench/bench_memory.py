"""Benchmark: peak memory of ``replay convert`` and ``replay estimate`` on a 55 h flight sampled
at 10 Hz (≈ 2 million magnetometer samples); target: each within 4 GiB (docs/reliability.md).

The flight is the truth simulator's foton-uncontrolled scenario with the magnetometer sampled
every 0.09–0.12 s (0.1 s on average; its noise, bias and gaps as in the scenario). Each command
runs in its own process, started by a small launcher (:func:`measure`), and its peak resident
set size is read from ``os.wait4`` (the kernel's ru_maxrss).

Run: ``.venv/bin/python -m bench.bench_memory`` (or ``make bench``); ``--hours H`` for another
length. Prints one line per stage: wall time, CPU time and peak RSS.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from replay.commands.simulate import simulation_files
from simulator import scenarios

HOURS = 55.0
PERIOD_S = 0.1
LIMIT_GIB = 4.0


def _flight(out: Path, hours: float) -> int:
    """Write the 10 Hz simulated flight to ``out``; returns the number of samples."""
    base = scenarios.get("foton-uncontrolled")
    mag = dataclasses.replace(
        base.magnetometer, gap_min=0.9 * PERIOD_S, gap_mean=PERIOD_S, gap_max=1.2 * PERIOD_S
    )
    files = simulation_files(dataclasses.replace(base, magnetometer=mag), 1, hours)
    for name, text in files.items():
        if name != "truth.csv":
            (out / name).write_text(text)
    return files["mag.csv"].count("\n") - 1


@dataclasses.dataclass(frozen=True)
class Run:
    """One command's wall time, CPU time (user + system, all its threads) and peak resident
    set size, and its exit status."""

    wall_s: float
    cpu_s: float
    peak_gib: float
    code: int


#: The command's launcher: a small Python process (no imports beyond the standard library's
#: few) that starts the command and reports its ``os.wait4`` figures as JSON. Linux counts
#: the resident set of the process that forks in the child's ru_maxrss (kept through exec),
#: so the command must not be forked from this benchmark's own, larger process.
_LAUNCHER = """
import json, os, subprocess, sys, time
t0 = time.perf_counter()
proc = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL)
_, status, usage = os.wait4(proc.pid, 0)
wall = time.perf_counter() - t0
cpu = usage.ru_utime + usage.ru_stime
print(json.dumps([wall, cpu, usage.ru_maxrss, os.waitstatus_to_exitcode(status)]))
"""


def measure(args: list[str], ok_codes: tuple[int, ...] = (0,)) -> Run:
    """One command run by a small launcher process (:data:`_LAUNCHER`): its own peak and
    CPU time, neither this process's nor the launcher's; its stderr is printed when the
    status is not in ``ok_codes``."""
    proc = subprocess.run(
        [sys.executable, "-c", _LAUNCHER, *args], capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"the launcher failed: {proc.stderr.strip()[-2000:]}")
    wall, cpu, maxrss_kib, code = json.loads(proc.stdout)
    if code not in ok_codes:
        print(proc.stderr.strip()[-2000:])
    return Run(wall, cpu, maxrss_kib / 2**20, code)  # ru_maxrss is in KiB on Linux


def stage_commands(replay: str, d: Path) -> dict[str, list[str]]:
    """The ``replay convert`` and ``replay estimate`` command lines on the files in ``d``
    (mag.csv, orbit.tle, spacecraft.toml → flight.mcap → est.mcap)."""
    convert = [replay, "convert", "--mag", str(d / "mag.csv"), "--orbit", str(d / "orbit.tle")]
    convert += ["--spacecraft", str(d / "spacecraft.toml"), "-o", str(d / "flight.mcap")]
    return {
        "convert": convert,
        "estimate": [replay, "estimate", str(d / "flight.mcap"), "-o", str(d / "est.mcap")],
    }


def main(hours: float = HOURS) -> None:
    replay = str(Path(sys.executable).with_name("replay"))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        n = _flight(d, hours)
        print(
            f"simulated {hours:g} h at {1 / PERIOD_S:g} Hz: {n:,} samples "
            f"({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
        stages = stage_commands(replay, d)
        failed = []
        for stage, args in stages.items():
            run = measure(args)
            ok = run.code == 0 and run.peak_gib <= LIMIT_GIB
            print(
                f"{stage:9s} {run.wall_s:7.1f} s (CPU {run.cpu_s:6.1f} s)  "
                f"peak RSS {run.peak_gib:5.2f} GiB  exit {run.code}  "
                f"{'ok' if ok else 'FAIL'} (limit {LIMIT_GIB:g} GiB)",
                flush=True,
            )
            if not ok:
                failed.append(stage)
        if failed:
            raise RuntimeError(f"over the limit or failed: {', '.join(failed)}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=HOURS)
    main(parser.parse_args().hours)
