"""The headline figures of ``make bench``, each with its baseline and the commit it was measured at.

Every benchmark module calls :func:`record` for its headline rows; the rows go to
``out/bench/records.json`` (one entry per key, replaced when measured again), each stamped with
the commit of the checkout (``+dirty`` when its source differs from the commit), the UTC time
and the machine. ``python -m bench.results --section benchmarks`` renders them into
docs/results.md and the README's speed table, so a figure never appears without its baseline
and its commit.

A baseline is another implementation (or the code before a change) measured *in the same run*,
or a stated target; ``ratio`` is measured / baseline as the benchmark computed it.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RECORDS = ROOT / "out" / "bench" / "records.json"


def git(*args: str) -> str:
    """``git ARGS`` in the checkout, its stdout stripped ('' where git fails)."""
    try:
        return subprocess.run(
            ["git", *args], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def commit() -> str:
    """The checkout's short commit, with ``+dirty`` when tracked source outside docs/ differs."""
    head = git("rev-parse", "--short=10", "HEAD") or "unknown"
    dirty = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":!docs", ":!*.md")
    return head + ("+dirty" if dirty else "")


def machine() -> str:
    """CPU model and core count."""
    cpu = "unknown CPU"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next(x.split(":", 1)[1].strip() for x in f if x.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} cores"


def load(path: Path = RECORDS) -> dict[str, dict[str, Any]]:
    """The recorded rows by key ({} when none were recorded)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def record(
    key: str,
    what: str,
    measured: str,
    *,
    baseline: str = "",
    ratio: str = "",
    target: str = "",
    met: bool | None = None,
    path: Path = RECORDS,
) -> None:
    """Record one headline row under ``key`` (replacing an earlier one).

    Parameters
    ----------
    key : stable identifier of the row (``"estimator.ekf_24h_10s"``)
    what : what was measured, as the table shows it
    measured : the figure with its unit
    baseline : what it was compared with in the same run, with its own figure
    ratio : measured against the baseline (``"×4.2"``)
    target : the target, where the project states one
    met : whether the target is met (None: no target)
    """
    rows = load(path)
    rows[key] = {
        "what": what,
        "measured": measured,
        "baseline": baseline,
        "ratio": ratio,
        "target": target,
        "met": met,
        "commit": commit(),
        "measured_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M"),
        "machine": machine(),
        "load_average": round(os.getloadavg()[0], 1),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(rows, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)
