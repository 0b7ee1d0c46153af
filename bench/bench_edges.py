"""Benchmark: where a warm ``replay estimate`` of the 3 h solar-flywheel sample spends its time,
by part, in fresh processes (CPU seconds of the process, median of the runs):

* ``import replay.cli`` — typer and the command list;
* loading the command — ``replay.commands.estimate`` and typer's command object;
* the estimator's import — ``estimator.estimation.pipeline`` (numba, scipy, the models), which
  the command itself loads during the input checks (the orbit, the window of (6)) and after
  them; the probe imports it first, so that the other parts are each their own;
* the options — parsing and checking them, the output checked (``replay.atomic``);
* reading and checking the input — ``_read_checked`` with the modules it imports (the MCAP
  reader, the spacecraft parser) and the checks;
* the estimate — ``reconstruct`` and the verdict;
* writing — ``write_estimate`` (the copy, the /estimate/* topics, fsync, the read-back check);
* the end — the summary table or ``--json`` and the result line (none with ``-q``);
* the exit — the interpreter's teardown after the atexit functions (``replay.cli.end_process``
  skips it after an estimate).

Also the whole process (wall and CPU, interpreter start-up and exit included). The parts are
marked by wrapping functions of ``replay.commands.estimate`` in the probe, so the command runs
as typed. Run: ``.venv/bin/python -m bench.bench_edges [--runs N] [--loud] [--before DIR]``
(or ``make bench``); ``--loud`` drops ``-q`` (the summary table is rendered, into a pipe);
``--before DIR`` runs the same on the code in DIR (a checkout of another revision, e.g. by
``git worktree add``), the runs of the two alternating.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "samples" / "solar-flywheel"

#: the probe: runs ``replay ARGS`` in this process and prints the CPU time at each mark
PROBE = """
import atexit, json, sys, time
clock = time.process_time
marks = {"start": clock()}

@atexit.register  # the first registered, the last run: the command and its exit are done
def report():
    marks["end"] = clock()
    sys.stderr.write("MARKS " + json.dumps(marks) + "\\n")

import replay.cli as cli
marks["cli imported"] = clock()
cli.load("estimate")
marks["command loaded"] = clock()
import estimator.estimation.pipeline
marks["estimator imported"] = clock()
from replay.commands import estimate as E

def around(name, f):
    def g(*a, **k):
        marks.setdefault(name + " start", clock())
        try:
            return f(*a, **k)
        finally:
            marks[name + " end"] = clock()
    return g

E._read_checked = around("read", E._read_checked)
E.write_estimate = around("write", E.write_estimate)
sys.argv[0] = "replay"
cli.app(prog_name="replay")  # the process's own command line, as `replay ARGS` runs it
"""

#: (part, first mark, last mark)
PARTS = [
    ("interpreter start-up", "", "start"),
    ("import replay.cli", "start", "cli imported"),
    ("load the estimate command", "cli imported", "command loaded"),
    ("import the estimator", "command loaded", "estimator imported"),
    ("options, output check", "estimator imported", "read start"),
    ("read and check the input", "read start", "read end"),
    ("estimate, verdict", "read end", "write start"),
    ("write the estimate MCAP", "write start", "write end"),
    ("summary, result line", "write end", "end"),
]


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_once(code: Path, args: list[str]) -> dict[str, float]:
    """One fresh process of the code in ``code``: the CPU seconds of each part, and its whole
    wall and CPU time."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    cpu, start = _children_cpu(), time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", PROBE, *args], env=env, capture_output=True, text=True, check=False
    )
    wall, cpu = time.perf_counter() - start, _children_cpu() - cpu
    line = next(x for x in out.stderr.splitlines() if x.startswith("MARKS "))
    marks = json.loads(line.removeprefix("MARKS "))
    marks[""] = 0.0
    parts = {name: marks[b] - marks[a] for name, a, b in PARTS if a in marks and b in marks}
    parts["exit (teardown)"] = cpu - marks["end"]
    return {**parts, "whole process, CPU": cpu, "whole process, wall": wall}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="fresh processes (median)")
    parser.add_argument("--loud", action="store_true", help="without -q (the summary table)")
    parser.add_argument("--before", type=Path, help="a checkout of other code to compare with")
    args = parser.parse_args(argv)
    trees = {"after": ROOT} | ({"before": args.before.resolve()} if args.before else {})
    with tempfile.TemporaryDirectory(prefix="bench-edges-") as tmp:
        flight, output = Path(tmp) / "flight.mcap", Path(tmp) / "estimate.mcap"
        convert = ["convert", "--mag", str(SAMPLE / "mag.csv"), "-o", str(flight), "-q"]
        convert += ["--orbit", str(SAMPLE / "orbit.csv")]
        convert += ["--spacecraft", str(SAMPLE / "spacecraft.toml")]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        subprocess.run([sys.executable, "-m", "replay", *convert], env=env, check=True)
        estimate = ["estimate", str(flight), "-o", str(output), "--force"]
        estimate += [] if args.loud else ["-q"]
        runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
        for code in trees.values():
            run_once(code, estimate)  # the numba cache and the page cache warm
        for _ in range(args.runs):
            for name, code in trees.items():
                runs[name].append(run_once(code, estimate))
    shown = " ".join(["replay estimate FLIGHT -o OUT", *estimate[4:]])
    print(f"{shown} (3 h solar-flywheel sample): fresh processes, median of {args.runs},")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"{'part':<28} " + " ".join(f"{name:>8}" for name in reversed(trees)))
    for part in runs["after"][0]:
        unit = "ms wall" if part.endswith("wall") else "ms CPU"
        medians = [statistics.median(r.get(part, 0.0) for r in runs[n]) for n in reversed(trees)]
        print(f"{part:<28} " + " ".join(f"{1e3 * m:8.1f}" for m in medians) + f" {unit}")


if __name__ == "__main__":
    main()
