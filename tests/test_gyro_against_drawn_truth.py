"""The rate gyro in the filter (docs/kalman.md, *The gyro*): its node values and their variance
against a Monte Carlo of the same sampling, its white-noise σ against the σ drawn, and the
estimate of a drawn orbital flight with and without the gyro against the flight's truth."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.astro import frames
from estimator.astro.timescale import seconds_since
from estimator.estimation import gyro
from estimator.estimation.pipeline import Options, reconstruct
from replay.commands.simulate import orbit_file
from simulator.population import apparent_rotation, draw_flight, scenario_of
from simulator.simulate import greenwich_attitude, run

STEP_S = 60.0
MARGIN_S = 600.0


def _tumbling_rate(t: np.ndarray) -> np.ndarray:
    """ω (rad/s) of a body nutating with a 10-min period around 10⁻² rad/s: its curvature over
    one 60 s cell (~10⁻⁴ rad/s) is far beyond the gyro's noise."""
    phase = 2 * np.pi * t / 600.0
    return np.stack([1e-2 + 3e-3 * np.cos(phase), 3e-3 * np.sin(phase), 1e-3 + 0 * t], axis=1)


def _sampling(rng: np.random.Generator) -> np.ndarray:
    """Every 4 s with ±1 s of jitter over 2 h, a 130 s outage in the middle of a cell."""
    t = np.arange(0.0, 7200.0, 4.0) + rng.uniform(-1.0, 1.0, 1800)
    return t[(t < 3000.0) | (t > 3130.0)]


def test_white_noise_sigma_against_the_drawn_sigma():
    rng = np.random.default_rng(7)
    t = np.sort(_sampling(rng))
    for sigma in (1e-6, 2e-5):
        w = _tumbling_rate(t) + rng.normal(0.0, sigma, (len(t), 3))
        assert np.allclose(gyro.white_noise_sigma(t, w), sigma, rtol=0.07)


def test_node_values_and_variance_against_monte_carlo():
    """The node values are unbiased for a curved ω to a fraction of their σ (a mean of the cell
    would be off by tens of σ) and their stated variance is the spread of 400 noise draws."""
    rng = np.random.default_rng(11)
    t = _sampling(rng)
    t_grid = np.arange(0.0, 7200.0 + 1e-9, STEP_S)
    sigma = 5e-6
    truth = _tumbling_rate(t_grid)
    draws = []
    for _ in range(400):
        w = _tumbling_rate(t) + rng.normal(0.0, sigma, (len(t), 3))
        on = gyro.on_grid(t_grid, t, w, STEP_S, sigma=sigma)
        assert on is not None
        draws.append(on.omega)
    values = np.array(draws)  # (400, K, 3)
    ok = np.all(np.isfinite(values[0]), axis=1)
    assert np.count_nonzero(~ok) <= 2  # the outage empties at most two cells
    err = values[:, ok] - truth[ok]
    stated = on.variance[ok]
    bias = np.abs(np.mean(err, axis=0)) / np.sqrt(stated)  # in units of the stated σ
    assert float(np.max(bias)) < 0.5 and float(np.median(bias)) < 0.1  # the curvature is fitted
    ratio = np.var(err, axis=0) / stated
    assert 0.9 < float(np.mean(ratio)) < 1.1
    assert np.all((ratio > 0.6) & (ratio < 1.6))
    # the fit's variance is no σ²/m: the curved cells need the quadratic
    cell_mean = np.array([
        np.mean(_tumbling_rate(t[np.abs(t - tn) < STEP_S / 2]), axis=0) if ok[i] else truth[i]
        for i, tn in enumerate(t_grid)
    ])  # fmt: skip
    assert np.max(np.abs(cell_mean - truth)) > 10 * np.sqrt(np.max(stated))


def test_too_few_samples_is_no_gyro():
    grid = np.arange(0.0, 600.0, STEP_S)
    t = np.arange(0.0, 36.0, 4.0)
    assert gyro.on_grid(grid, t, np.zeros((len(t), 3)), STEP_S) is None
    twice = np.repeat([10.0, 20.0], 5)  # ten samples at two times: no white-noise estimate
    assert gyro.on_grid(grid, twice, np.ones((10, 3)), STEP_S) is None


def test_repeated_time_stamps_count_as_their_mean():
    """A sample repeated at its time stamp (a logger's double write) neither shrinks nor
    shifts the node values: its 5 copies count as one sample."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 3600.0, 4.0)
    w = _tumbling_rate(t) + rng.normal(0.0, 5e-6, (len(t), 3))
    grid = np.arange(0.0, 3600.0 + 1e-9, STEP_S)
    once = gyro.on_grid(grid, t, w, STEP_S)
    doubled = np.sort(np.concatenate([np.arange(len(t)), np.repeat(np.arange(0, len(t), 7), 4)]))
    again = gyro.on_grid(grid, t[doubled], w[doubled], STEP_S)
    assert once is not None and again is not None
    truth = _tumbling_rate(grid)
    ok = np.all(np.isfinite(once.omega), axis=1)
    for on in (once, again):
        z = (on.omega[ok] - truth[ok]) / np.sqrt(on.variance[ok])
        assert float(np.mean(z**2)) < 2.0
    assert np.allclose(again.omega[ok], once.omega[ok]) and np.allclose(again.sigma, once.sigma)


def _sensor_frame_error_deg(rec, truth, drawn) -> float:
    """RMS of the estimate turned by its estimated mounting against the truth turned by the
    drawn one (what the magnetometer determines), margins trimmed."""
    t_rel = seconds_since(rec.t, truth.t0)
    g_true = greenwich_attitude(truth.history, truth.t0, t_rel) @ apparent_rotation(drawn)
    s = seconds_since(rec.t, rec.t[0])
    keep = (s >= MARGIN_S) & (s <= s[-1] - MARGIN_S)
    turn = frames.rotvec_to_matrix(np.radians(rec.summary.mounting_rotvec_deg or [0, 0, 0]))
    d = frames.matrix_to_rotvec(
        np.einsum("kji,kjl->kil", rec.smoothed.g[keep] @ turn, g_true[keep])
    )
    return float(np.degrees(np.sqrt(np.mean(np.sum(d**2, axis=1)))))


@pytest.fixture(scope="module")
def gyro_flight():
    """Drawn orbital flight 2034 (tuning seed, a gyro every 4 s, σ 1.5·10⁻⁶ rad/s) cut to 2 h."""
    drawn = draw_flight(2034, "orbital", 2.0)
    assert drawn.gyro
    scenario = scenario_of(drawn)
    _, _, orbit = orbit_file(scenario, drawn.hours * 3600.0)
    truth = run(scenario, orbit, drawn.hours * 3600.0, drawn.seed)
    return drawn, scenario.spacecraft(), orbit, truth


@pytest.mark.slow
def test_gyro_sharpens_the_orbital_estimate(gyro_flight):
    """Measured: sensor-frame error 0.193° without the gyro, 0.066° with it."""
    drawn, spacecraft, orbit, truth = gyro_flight
    without = reconstruct(spacecraft, orbit, truth.mag_t, truth.mag, Options())
    with_gyro = reconstruct(
        spacecraft, orbit, truth.mag_t, truth.mag, Options(), t_gyro=truth.gyro_t,
        gyro_B=truth.gyro,
    )  # fmt: skip
    assert without.summary.gyro is None
    assert with_gyro.summary.gyro == "used"
    assert np.allclose(with_gyro.summary.gyro_sigma_rad_s, drawn.gyro_noise, rtol=0.1)
    e_without = _sensor_frame_error_deg(without, truth, drawn)
    e_with = _sensor_frame_error_deg(with_gyro, truth, drawn)
    print(f"\nsensor frame: {e_without:.3f}° without the gyro, {e_with:.3f}° with it")
    assert e_with < 0.6 * e_without
    assert e_with < 0.12
    assert with_gyro.summary.verdict.level != "unreliable"
    ignored = reconstruct(
        spacecraft, orbit, truth.mag_t, truth.mag, Options(use_gyro=False),
        t_gyro=truth.gyro_t, gyro_B=truth.gyro,
    )  # fmt: skip
    assert str(ignored.summary.gyro).startswith("not used")
    assert _sensor_frame_error_deg(ignored, truth, drawn) == pytest.approx(e_without)


@pytest.mark.slow
def test_gyro_in_degrees_per_second_is_unreliable(gyro_flight):
    _, spacecraft, orbit, truth = gyro_flight
    rec = reconstruct(
        spacecraft, orbit, truth.mag_t, truth.mag, Options(), t_gyro=truth.gyro_t,
        gyro_B=np.degrees(truth.gyro),
    )  # fmt: skip
    assert rec.summary.verdict.level == "unreliable"
    reasons = rec.summary.verdict.reasons
    assert any(r.code == "gyro_nis_diverged" and "rad/s expected" in r.text for r in reasons)


def test_rate_slope_against_the_derivative():
    """The slope over ±200 s of a quadratic ω is its derivative at the window's centre (exact
    for the inner nodes, whose windows are symmetric), and its variance factor is 1/Σ(t − t̄)²
    of the window."""
    t = np.arange(0.0, 3600.0 + 1e-9, STEP_S)
    a, b = np.array([1e-3, -2e-3, 5e-4]), np.array([3e-7, 1e-7, -2e-7])
    w = 1e-3 + np.outer(t, a) * 1e-3 + np.outer(t**2, b) * 1e-3
    slope, factor = gyro.rate_slope(t, w)
    inner = (t >= 200.0) & (t <= t[-1] - 200.0)
    exact = (a + 2 * np.outer(t, b)) * 1e-3
    assert np.allclose(slope[inner], exact[inner], rtol=1e-9, atol=1e-18)
    offsets = np.arange(-180.0, 181.0, STEP_S)
    assert np.allclose(factor[inner], 1.0 / np.sum(offsets**2))


@pytest.mark.slow
def test_gyro_with_swapped_axes_is_suspect(gyro_flight):
    """In a held attitude the bias state absorbs a gyro read with x and y swapped (the
    attitude falls back to the magnetometer's, 0.19°), and the verdict says so."""
    _, spacecraft, orbit, truth = gyro_flight
    rec = reconstruct(
        spacecraft, orbit, truth.mag_t, truth.mag, Options(), t_gyro=truth.gyro_t,
        gyro_B=truth.gyro[:, [1, 0, 2]],
    )  # fmt: skip
    assert rec.summary.verdict.level != "good"
    assert any(r.code == "gyro_bias_large" for r in rec.summary.verdict.reasons)
    honest = reconstruct(
        spacecraft, orbit, truth.mag_t, truth.mag, Options(), t_gyro=truth.gyro_t,
        gyro_B=truth.gyro,
    )  # fmt: skip
    assert not any("gyro" in r.code for r in honest.summary.verdict.reasons)


def _omega_error_rms(rec, truth) -> float:
    """RMS |ω − ω_true| (rad/s) of the smoothed estimate against the truth at the ticks,
    margins trimmed."""
    ticks = np.round(seconds_since(rec.t, truth.t0) / truth.history.tick_s).astype(int)
    idx = np.clip(ticks, 0, len(truth.history.omega) - 1)
    s = seconds_since(rec.t, rec.t[0])
    keep = (s >= MARGIN_S) & (s <= s[-1] - MARGIN_S)
    err = rec.smoothed.omega[keep] - truth.history.omega[idx][keep]
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


@pytest.mark.slow
def test_gyro_on_an_uncontrolled_flight_keeps_euler_s_equations():
    """Drawn uncontrolled flight 1003 with a gyro forced on (the population flies none), 2 h:
    the filter of (3) keeps its tuned ω noise (no control law couples ω̇ to the attitude), and
    the gyro sharpens both the attitude and ω (sensor frame 0.140° → 0.103°; with the
    controlled flights' raised ω noise, ω would not gain: 3.1e-6 against 3.2e-6 rad/s)."""
    drawn = draw_flight(1003, "uncontrolled", 2.0, gyro=True)
    scenario = scenario_of(drawn)
    _, _, orbit = orbit_file(scenario, drawn.hours * 3600.0)
    truth = run(scenario, orbit, drawn.hours * 3600.0, drawn.seed)
    spacecraft = scenario.spacecraft()
    without = reconstruct(spacecraft, orbit, truth.mag_t, truth.mag, Options())
    with_gyro = reconstruct(
        spacecraft, orbit, truth.mag_t, truth.mag, Options(), t_gyro=truth.gyro_t,
        gyro_B=truth.gyro,
    )  # fmt: skip
    assert with_gyro.summary.gyro_omega_noise_factor == 1.0
    w_with, w_without = _omega_error_rms(with_gyro, truth), _omega_error_rms(without, truth)
    print(f"\n|ω err| RMS {w_without:.3g} without the gyro, {w_with:.3g} with it")
    assert w_with < 0.7 * w_without  # measured 1.79e-6 against 3.21e-6; × 10^3.5: 3.1e-6
    assert _sensor_frame_error_deg(with_gyro, truth, drawn) < _sensor_frame_error_deg(
        without, truth, drawn
    )
