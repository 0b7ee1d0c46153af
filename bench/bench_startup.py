"""Benchmark: start-up of the ``replay`` command, whole process, against the code before the
lazy-import CLI (a ``git worktree`` of that commit, run with the same interpreter) in the same
run. Median of 5 runs each:

* ``replay --version`` (target ≤ 0.3 s)
* ``replay estimate --help`` (≤ 0.5 s)
* ``replay estimate`` on the 3 h solar-flywheel sample, warm (≤ 0.3 s)
* the first ``replay estimate`` after an install: an empty ``NUMBA_CACHE_DIR`` (≤ 10 s)

With the kernels' ahead-of-time build (``make``; ``python -m replay.aot``) both estimates
run it; the two just-in-time rows (``FLIGHT_REPLAY_JIT=1``: numba at run time, as without a
C compiler at install) show the fallback, warm and on an empty numba cache, and the build's
own time (once, into a temporary directory) is printed beside them.

Wall and CPU (user + system) seconds of the process; CPU is what a loaded machine leaves
meaningful. Run: ``.venv/bin/python -m bench.bench_startup [--runs N] [--before REV|none]``
(or ``make bench``); a "before" revision that no longer runs with the installed packages is
left out with a note. The runs of the two trees alternate (a change of load hits both).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from bench.record import record

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "samples" / "solar-flywheel"
#: models.JIT_ENV (not imported: the "before" tree may not have it; there it changes nothing).
JIT = "FLIGHT_REPLAY_JIT"
TARGETS_S = {
    "version": 0.3,
    "estimate --help": 0.5,
    "estimate (warm)": 0.3,  # issue 23
    "estimate (cold)": 10.0,
    "JIT warm": 1.0,
    "JIT cold": 10.0,
}


def _base_commit() -> str:
    """The commit before the one that added replay/console.py (the lazy-import CLI)."""
    first = subprocess.run(
        ["git", "log", "--diff-filter=A", "--format=%H", "--", "replay/console.py"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()[-1]
    return f"{first}^"


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _timed(
    code_dir: Path, args: list[str], env: dict[str, str] | None = None
) -> tuple[float, float]:
    """(wall, CPU) seconds of one whole ``replay`` process."""
    path = os.pathsep.join([str(code_dir), os.environ.get("PYTHONPATH", "")])  # kernels too
    environment = {**os.environ, "PYTHONPATH": path, **(env or {})}
    cpu, start = _cpu(), time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "replay", *args],
        cwd=code_dir,
        env=environment,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        check=False,
    )
    return time.perf_counter() - start, _cpu() - cpu


def _convert(code_dir: Path, out: Path) -> Path:
    flight = out / "flight.mcap"
    args = ["convert", "--mag", str(SAMPLE / "mag.csv"), "--orbit", str(SAMPLE / "orbit.csv")]
    args += ["--spacecraft", str(SAMPLE / "spacecraft.toml"), "-o", str(flight), "--force"]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(code_dir), os.environ.get("PYTHONPATH", "")]),
    }
    subprocess.run(
        [sys.executable, "-m", "replay", *args], cwd=code_dir, env=env, check=True,
        capture_output=True,
    )  # fmt: skip
    return flight


Case = Callable[[], tuple[float, float]]


def cases(code_dir: Path, work: Path) -> dict[str, Case]:
    """The cases for the code in ``code_dir`` (its flight converted, its cache warmed)."""
    work.mkdir(parents=True, exist_ok=True)
    flight = _convert(code_dir, work)
    estimate = ["estimate", str(flight), "-o", str(work / "estimate.mcap"), "--force"]
    cache = work / "numba-cache"
    warm_env = {"NUMBA_CACHE_DIR": str(cache)}
    _timed(code_dir, estimate, warm_env)  # fill the cache
    _timed(code_dir, estimate, {**warm_env, JIT: "1"})
    return {
        "version": lambda: _timed(code_dir, ["--version"]),
        "estimate --help": lambda: _timed(code_dir, ["estimate", "--help"]),
        "estimate (warm)": lambda: _timed(code_dir, estimate, warm_env),
        "estimate (cold)": lambda: _timed(
            code_dir, estimate, {"NUMBA_CACHE_DIR": tempfile.mkdtemp(dir=work)}
        ),
        "JIT warm": lambda: _timed(code_dir, estimate, {**warm_env, JIT: "1"}),
        "JIT cold": lambda: _timed(
            code_dir, estimate, {"NUMBA_CACHE_DIR": tempfile.mkdtemp(dir=work), JIT: "1"}
        ),
    }


def measure(trees: list[dict[str, Case]], runs: int) -> list[dict[str, tuple[float, float]]]:
    """Median whole-process (wall, CPU) seconds of each case of each tree; the trees' runs
    alternate, so that a change of the machine's load hits them alike."""
    samples: list[dict[str, list[tuple[float, float]]]] = [{} for _ in trees]
    for name in TARGETS_S:
        for _ in range(runs):
            for tree, out in zip(trees, samples, strict=True):
                out.setdefault(name, []).append(tree[name]())
    return [
        {
            name: (statistics.median(w for w, _ in got), statistics.median(c for _, c in got))
            for name, got in out.items()
        }
        for out in samples
    ]


def _before_cases(rev: str, tmp: Path) -> dict[str, Case] | None:
    """The cases for the code at ``rev`` (a ``git worktree`` in ``tmp``), or None (with a
    note) when that code does not run with this environment's packages (the lock moved on)."""
    tree = tmp / "before"
    subprocess.run(
        ["git", "worktree", "add", "--detach", str(tree), rev],
        cwd=ROOT, check=True, capture_output=True,
    )  # fmt: skip
    try:
        return cases(tree, tmp / "work-before")
    except subprocess.CalledProcessError as exc:
        last = (exc.stderr or b"").decode(errors="replace").strip().splitlines()[-1:]
        print(f"before = {rev} does not run here ({' '.join(last) or exc}): after only")
        return None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="runs per case (median)")
    parser.add_argument(
        "--before",
        default=None,
        help="git revision to compare with (default: the commit before the lazy-import CLI; "
        "'none': only the current code)",
    )
    args = parser.parse_args(argv)
    rev = _base_commit() if args.before is None else args.before
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        try:
            old = None if rev == "none" else _before_cases(rev, Path(tmp))
            trees = [cases(ROOT, Path(tmp) / "work-after")] + ([old] if old else [])
            after, *rest = measure(trees, args.runs)
            build_s = _aot_build_seconds(Path(tmp) / "aot")
        finally:
            if rev != "none":
                subprocess.run(
                    ["git", "worktree", "remove", "--force", str(Path(tmp) / "before")],
                    cwd=ROOT, check=False, capture_output=True,
                )  # fmt: skip
    before = rest[0] if rest else None
    load = os.getloadavg()[0]
    print(f"replay start-up, whole process, median of {args.runs} (before = {rev})")
    print(f"load average {load:.1f} on {os.cpu_count()} CPUs (wall time suffers when it is high)")
    print(
        f"{'case':<18} {'before s':>9} {'after s':>9} {'ratio':>7} {'CPU before':>11} "
        f"{'CPU after':>10} {'target s':>9}  met (wall, CPU)"
    )
    for name, target in TARGETS_S.items():
        a, ac = after[name]
        b, bc = before[name] if before else (float("nan"), float("nan"))
        print(
            f"{name:<18} {b:9.2f} {a:9.2f} {b / a:6.1f}x {bc:11.2f} {ac:10.2f} {target:9.1f}  "
            f"{a <= target}, {ac <= target}"
        )
        if name == "estimate (warm)":
            record(
                "startup.estimate_warm",
                f"`replay estimate`, 3 h sample, warm, whole process (median of {args.runs})",
                f"{a:.2f} s wall ({ac:.2f} s CPU)",
                baseline=f"the code at {rev}, {b:.2f} s wall" if before else "",
                ratio=f"×{b / a:.1f}" if before else "",
                target=f"≤ {target:g} s",
                met=a <= target,
            )
    print(
        f"ahead-of-time build: {'used' if _ahead_of_time() else 'ABSENT'} by the estimate rows; "
        f"building it (at install) took {build_s:.1f} s"
    )


def _ahead_of_time() -> bool:
    """Whether the current tree's kernels run from the ahead-of-time build."""
    probe = "from estimator.dynamics import models; print(models.AHEAD_OF_TIME)"
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, check=True
    )
    return out.stdout.strip() == "True"


def _aot_build_seconds(out: Path) -> float:
    """Wall seconds of ``python -m replay.aot`` into ``out`` (a fresh directory), NaN if it
    failed."""
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "replay.aot", "--output-dir", str(out)],
        cwd=ROOT,
        capture_output=True,
        check=False,
    )
    return time.perf_counter() - start if done.returncode == 0 else float("nan")


if __name__ == "__main__":
    main()
