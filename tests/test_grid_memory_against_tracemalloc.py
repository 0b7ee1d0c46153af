"""The memory an estimate's grid needs (``pseudo.grid_bytes``) against the memory the filter and
the smoother take per grid point (tracemalloc's peak over two grid lengths), and the refusal
that names the figures (``pseudo.check_grid_memory``)."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from synthetic_kalman import NOISE, synthetic_case

from estimator.estimation.kalman import Prior, ekf, smooth
from estimator.estimation.pseudo import (
    GridSizeError,
    check_grid_memory,
    fit_bytes,
    grid_bytes,
    interval,
    pseudo_measurements,
)


def _peak(hours: float) -> tuple[int, int]:
    """(grid points, tracemalloc's peak of the filter + smoother on them, bytes)."""
    case = synthetic_case(4, hours=hours)
    tracemalloc.start()
    filtered = ekf(case.model, case.env, case.t, case.h, Prior(*case.prior), NOISE)
    smooth(case.model, case.env, filtered, NOISE)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return len(case.t), peak


def test_bytes_per_point_cover_the_filter_and_smoother():
    """One candidate's filter + smoother (12 states) per point within the estimate for the
    same state, which also counts a second candidate and copies (at least twice as much)."""
    _peak(0.25)  # the first run's one-off allocations (lazy imports, caches)
    (n1, p1), (n2, p2) = _peak(0.5), _peak(1.5)
    per_point = (p2 - p1) / (n2 - n1)
    assert 3 * 12 * 12 * 8 <= per_point  # P_n, P'_n, Q_n at least
    assert 2 * per_point <= grid_bytes(1, n_state=12)


def test_a_day_at_10_s_fits_and_at_1_s_is_refused_naming_the_memory():
    check_grid_memory(8641, 86400.0, 1_000_000_000)
    need = grid_bytes(86401)
    with pytest.raises(GridSizeError) as err:
        check_grid_memory(86401, 86400.0, 1_000_000_000)
    text = str(err.value)
    assert f"{need / 1e9:.3g} GB of memory" in text and "1 GB available" in text
    fits = 1_000_000_000 // grid_bytes(1)
    assert f"at least {86400.0 / (fits - 1):.3g} s" in text


def test_the_interval_checks_the_memory_only_when_given():
    t = np.datetime64("2007-09-22T06:00:00", "ns") + np.arange(0, 86401, 5) * 10**9
    assert interval(t, step_s=1.0)[1] == 86400  # no limit passed: not checked
    with pytest.raises(GridSizeError, match="2007-09-22T06:00:00Z"):
        interval(t, step_s=1.0, memory_bytes=10**9)


def test_fit_bytes_cover_the_fit_of_the_series():
    """``fit_bytes`` bounds the fit of (6): tracemalloc's peak within it (the design reaches
    the harmonic limit it counts only when the residual's spectrum asks for it)."""
    rng = np.random.default_rng(5)
    n_samples, step = 1000, 10.0
    t_s = np.sort(rng.uniform(0.0, 4000.0, n_samples))
    t = np.datetime64("2007-09-22T06:00:00", "ns") + (t_s * 1e9).astype("timedelta64[ns]")
    h = np.stack([np.sin(t_s / 300.0), np.cos(t_s / 500.0), t_s / 4000.0], axis=1) * 3e4
    h += rng.normal(0.0, 100.0, h.shape)
    t0, n_steps = interval(t, step_s=step)
    n_inside = int(np.count_nonzero(t >= t0))
    pseudo_measurements(t[:50], h[:50], step_s=step)  # one-off allocations
    tracemalloc.start()
    pseudo_measurements(t, h, step_s=step)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    need = fit_bytes(n_inside, n_steps)
    assert peak <= need, (peak, need)
