"""IGRF-14 synthesis speed: the vectorized ``igrf_greenwich`` against ppigrf's ``igrf_gc``.

Both evaluate the same 20,000 positions at one date; ppigrf re-reads its coefficient file on
each call and takes one date per call, so the baseline is one call with all the positions
(its best case). Median of 5; ``python -m bench.bench_fields``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
import ppigrf

from bench.record import record
from estimator.astro.timescale import parse_iso
from estimator.environment.geomag import igrf_greenwich

N = 20_000


def _median_time(fn, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    rng = np.random.default_rng(0)
    radius = 6371.2e3 + rng.uniform(250e3, 1000e3, N)
    colat = np.arccos(rng.uniform(-1.0, 1.0, N))
    lon = rng.uniform(-np.pi, np.pi, N)
    r = radius[:, None] * np.stack(
        [np.sin(colat) * np.cos(lon), np.sin(colat) * np.sin(lon), np.cos(colat)], axis=1
    )
    t = np.full(N, parse_iso("2007-03-21T12:00:00Z"))
    igrf_greenwich(t[:10], r[:10])  # warm-up
    ours = _median_time(lambda: igrf_greenwich(t, r))
    date = t[0].astype("datetime64[us]").item()
    base = _median_time(
        lambda: ppigrf.igrf_gc(radius / 1e3, np.degrees(colat), np.degrees(lon), date)
    )
    print(
        f"IGRF-14, {N} points: ours {ours * 1e3:.1f} ms, ppigrf.igrf_gc {base * 1e3:.1f} ms, "
        f"ratio ×{base / ours:.1f}"
    )
    record(
        "fields.igrf",
        f"IGRF-14 field, {N:,} points",
        f"{ours * 1e3:.0f} ms",
        baseline=f"ppigrf `igrf_gc`, {base * 1e3:.0f} ms",
        ratio=f"×{base / ours:.1f}",
    )


if __name__ == "__main__":
    main()
