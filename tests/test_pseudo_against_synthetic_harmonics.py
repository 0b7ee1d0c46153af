"""Pseudo-measurements (6) against synthetic signals whose exact values are known."""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from estimator.astro.timescale import add_seconds, format_iso, seconds_since
from estimator.estimation import pseudo
from estimator.estimation.pseudo import DataGapError, contiguous_segments, pseudo_measurements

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


def _bic(tau, y, degree, harmonics):
    """BIC of the model (degree, harmonics) from a direct numpy least-squares fit, and the
    coefficients."""
    a = _lstsq_basis(tau, degree, harmonics)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    rss = np.sum((y - a @ coef) ** 2)
    n = y.size
    return n * np.log(rss / n) + a.shape[1] * np.log(n), coef


def _lstsq_basis(tau, degree, harmonics):
    """[P0..P_degree (x = 2τ − 1) | cos 2πkτ, sin 2πkτ for k = 1..harmonics], built here."""
    legendre = np.polynomial.legendre.legvander(2 * tau - 1, degree)
    k = np.arange(1, harmonics + 1)
    cs = np.stack([np.cos(2 * np.pi * np.outer(tau, k)), np.sin(2 * np.pi * np.outer(tau, k))], 2)
    return np.hstack([legendre, cs.reshape(tau.size, -1)])


def test_orders_and_values_match_a_direct_lstsq_fit():
    """The chosen (degree, K) minimizes BIC among its neighbours (every degree 2..8, K ± 2),
    each fitted by numpy.linalg.lstsq on the kept samples, and the pseudo-measurements are
    that fit's values on the grid."""
    rng = np.random.default_rng(21)
    s = _times(rng)
    h = _harmonic_truth(s) + rng.normal(0.0, SIGMA, (s.size, 3))
    spikes = rng.choice(np.arange(50, s.size - 50), size=4, replace=False)
    h[spikes, 0] -= 4000.0
    t = add_seconds(T0, s)
    pm = pseudo_measurements(t, h, end=add_seconds(T0, PERIOD))
    keep = np.all(np.abs(h - pm.fit(t)) <= 5.0 * pm.rms, axis=1)  # the fit's final clip
    assert keep.sum() == pm.fit.n_used and not keep[spikes].any()
    tau, tau_grid = s[keep] / PERIOD, seconds_since(pm.t, T0) / PERIOD
    for i in range(3):
        d, k = int(pm.fit.degrees[i]), int(pm.fit.harmonics[i])
        chosen, coef = _bic(tau, h[keep, i], d, k)
        others = [
            _bic(tau, h[keep, i], dd, kk)[0]
            for dd in range(2, 9)
            for kk in range(max(0, k - 2), k + 3)
            if (dd, kk) != (d, k)
        ]
        assert chosen < min(others)
        reference = _lstsq_basis(tau_grid, d, k) @ coef
        assert np.max(np.abs(pm.h[:, i] - reference)) < 1e-6
        resid = h[keep, i] - _lstsq_basis(tau, d, k) @ coef
        assert abs(pm.rms[i] - np.sqrt(resid @ resid / (keep.sum() - coef.size))) < 1e-6


def test_the_blockwise_qr_matches_direct_lstsq_fits():
    """The design's QR extended by three blocks (harmonic caps 32 → 64 → 90, each block with
    the earlier blocks' reflectors applied) has RᵀR = AᵀA and gives, for models on both sides
    of the block boundaries, the residual sums of squares of direct numpy.linalg.lstsq fits;
    also on a subset of the samples (the factorization started over). Trend degrees 2 and 3
    only: with degree 8 and 90 harmonics the design's condition number is ~5e15, and lstsq's
    singular-value cutoff then finds other residuals (1e-2 relative) than any QR."""
    rng = np.random.default_rng(8)
    s = _times(rng)
    w = 2 * np.pi * s / PERIOD
    h = _harmonic_truth(s) + rng.normal(0.0, SIGMA, (s.size, 3))
    h[:, 0] += 3000 * np.sin(40 * w + 0.2) + 2500 * np.cos(75 * w)
    tau = s / PERIOD
    with threadpool_limits(limits=1, user_api="blas"):  # one BLAS thread, as fit_fourier runs
        design = pseudo._Design(tau, h)
        for keep in (np.ones(s.size, dtype=bool), rng.uniform(size=s.size) > 0.1):
            for cap in (32, 64, 90):
                r, z = design.factor(keep, cap)
            assert len(design.blocks) == 3
            a = _lstsq_basis(tau[keep], pseudo.MAX_DEGREE, 90)  # the design's column order
            gram = a.T @ a
            assert np.max(np.abs(r.T @ r - gram)) < 1e-12 * np.max(np.abs(gram))
            for degree in (2, 3):
                _, rss, _, _ = pseudo._nested(r, z, degree, 90, "bic")
                for k in (0, 31, 33, 63, 65, 90):
                    b = _lstsq_basis(tau[keep], degree, k)
                    coef, *_ = np.linalg.lstsq(b, h[keep], rcond=None)
                    reference = np.sum((h[keep] - b @ coef) ** 2, axis=0)
                    assert np.all(np.abs(rss[k] - reference) < 1e-11 * reference)
