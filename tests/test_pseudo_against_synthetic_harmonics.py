"""Pseudo-measurements (6) against synthetic signals whose exact values are known."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.pseudo import DataGapError, contiguous_segments, pseudo_measurements
from estimator.timescale import add_seconds, format_iso, seconds_since

T0 = np.datetime64("2007-03-21T12:00:00", "ns")
PERIOD = 3 * 3600.0
SIGMA = 200.0


def _times(rng, span=PERIOD):
    s = np.cumsum(rng.uniform(1.0, 9.0, size=int(span / 4)))  # 1–9 s apart, ~5 s on average
    s = np.concatenate([[0.0], s[s < span]])
    return s


def _harmonic_truth(s):
    """Integer harmonics of the base period plus a quadratic trend (exactly representable)."""
    tau = s / PERIOD
    w = 2 * np.pi * tau
    return np.column_stack(
        [
            30000 * np.cos(3 * w + 0.4) + 4000 * np.sin(11 * w) + 2000 * tau**2,
            -20000 + 15000 * np.sin(2 * w) + 3000 * np.cos(7 * w - 1.0) - 1000 * tau,
            25000 * np.cos(5 * w) * np.sin(w),
        ]
    )


def _rotating_truth(s):
    """A non-periodic signal: incommensurate rotation plus an exponential drift."""
    return np.column_stack(
        [
            30000 * np.cos(0.00558 * s + 0.3) + 5000 * np.exp(s / PERIOD),
            20000 * np.sin(0.0011 * s) + 100 * s / 60,
            25000 * np.cos(0.0031 * s) * np.sin(0.0004 * s),
        ]
    )


def test_recovers_known_harmonics_to_noise_over_sqrt_n():
    rng = np.random.default_rng(7)
    s = _times(rng)
    h = _harmonic_truth(s) + rng.normal(0.0, SIGMA, (s.size, 3))
    pm = pseudo_measurements(add_seconds(T0, s), h, end=add_seconds(T0, PERIOD), step_s=60.0)
    assert pm.t.size == 181 and pm.t[0] == T0 and pm.t[-1] == add_seconds(T0, PERIOD)
    # the order found covers the true harmonics (11, 7, 6)
    assert pm.fit.harmonics[0] >= 11 and pm.fit.harmonics[1] >= 7 and pm.fit.harmonics[2] >= 6
    assert np.all(np.abs(pm.rms / SIGMA - 1) < 0.05)
    err = pm.h - _harmonic_truth(seconds_since(pm.t, T0))
    n_params = pm.fit.degrees + 1 + 2 * pm.fit.harmonics
    expected = SIGMA * np.sqrt(n_params / s.size)  # RMS error of a least-squares fit
    assert np.all(np.sqrt(np.mean(err**2, axis=0)) < 1.5 * expected)


def test_no_ringing_at_the_interval_ends():
    rng = np.random.default_rng(3)
    s = _times(rng)
    h = _rotating_truth(s) + rng.normal(0.0, SIGMA, (s.size, 3))
    pm = pseudo_measurements(add_seconds(T0, s), h)
    assert np.all(pm.rms < SIGMA + 10.0)  # smoothing error ≈ noise, nothing left over
    err = pm.h - _rotating_truth(seconds_since(pm.t, T0))
    ends = np.concatenate([err[:5], err[-5:]])
    assert np.sqrt(np.mean(ends**2)) < 150.0  # a plain series rings at 1,000+ nT here
    assert np.sqrt(np.mean(err**2)) < 50.0


def test_derivative_matches_the_signal():
    rng = np.random.default_rng(11)
    s = _times(rng)
    h = _harmonic_truth(s) + rng.normal(0.0, SIGMA, (s.size, 3))
    pm = pseudo_measurements(add_seconds(T0, s), h)
    grid = seconds_since(pm.t, T0)[10:-10]
    fd = (_harmonic_truth(grid + 1.0) - _harmonic_truth(grid - 1.0)) / 2.0
    deriv = pm.fit(add_seconds(T0, grid), derivative=1)
    assert np.sqrt(np.mean((deriv - fd) ** 2)) < 0.05 * np.sqrt(np.mean(fd**2))


def test_gap_is_refused_with_its_times():
    rng = np.random.default_rng(5)
    s = _times(rng)
    s = s[(s < 3600.0) | (s > 3600.0 + 900.0)]  # a 15-minute hole
    t = add_seconds(T0, s)
    h = _harmonic_truth(s)
    with pytest.raises(DataGapError) as info:
        pseudo_measurements(t, h, max_gap_s=600.0)
    before = format_iso(t[s < 3600.0][-1], "s")
    assert before in str(info.value) and "gap of 15." in str(info.value)
    segments = contiguous_segments(t, max_gap_s=600.0)
    assert len(segments) == 2 and segments[0][1] == t[s < 3600.0][-1]
    # each contiguous segment is usable on its own
    pm = pseudo_measurements(t, h, start=segments[1][0], end=segments[1][1])
    assert pm.t[0] == segments[1][0]


def test_spikes_are_rejected():
    rng = np.random.default_rng(9)
    s = _times(rng)
    h = _harmonic_truth(s) + rng.normal(0.0, SIGMA, (s.size, 3))
    spikes = rng.choice(np.arange(50, s.size - 50), size=6, replace=False)
    h[spikes, 1] += 5000.0
    pm = pseudo_measurements(add_seconds(T0, s), h)
    assert pm.fit.n_rejected >= 6
    assert np.all(np.abs(pm.rms / SIGMA - 1) < 0.05)
    err = pm.h - _harmonic_truth(seconds_since(pm.t, T0))
    assert np.sqrt(np.mean(err**2)) < 40.0


def test_bad_input_is_named():
    t = add_seconds(T0, np.arange(100) * 5.0)
    h = np.zeros((100, 3))
    h[17, 2] = np.nan
    with pytest.raises(ValueError, match="sample 17"):
        pseudo_measurements(t, h)
    with pytest.raises(ValueError, match="strictly increasing"):
        pseudo_measurements(t[::-1], np.zeros((100, 3)))
