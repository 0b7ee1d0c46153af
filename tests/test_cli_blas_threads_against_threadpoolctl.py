"""A ``replay`` process runs OpenBLAS on one thread unless the user set ``OPENBLAS_NUM_THREADS``
(replay/cli.py, docs/cli.md), as threadpoolctl reads it from the loaded library."""

from __future__ import annotations

import os
import subprocess
import sys

from replay.cli import BLAS_THREADS_ENV

PROBE = """
import sys
from replay.cli import app
try:
    app(args=["--version"], prog_name="replay")
except SystemExit:
    pass
import numpy, threadpoolctl
print(max(i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"))
"""


def _blas_threads(**extra: str) -> int:
    env = {k: v for k, v in os.environ.items() if k not in (BLAS_THREADS_ENV, "OMP_NUM_THREADS")}
    run = subprocess.run(
        [sys.executable, "-c", PROBE],
        capture_output=True,
        text=True,
        env={**env, **extra},
        timeout=60,
        check=True,
    )
    return int(run.stdout.split()[-1])


def test_replay_runs_blas_on_one_thread() -> None:
    assert _blas_threads() == 1


def test_a_users_blas_thread_count_is_kept() -> None:
    assert _blas_threads(**{BLAS_THREADS_ENV: "2"}) == 2
