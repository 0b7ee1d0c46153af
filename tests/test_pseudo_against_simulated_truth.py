"""Pseudo-measurements (6) against the noise-free body-frame field of a simulated flight.

The reference is the simulator's: IGRF-14 at the orbit position rotated into the body frame by
the true attitude (``simulator.simulate``), at the grid instants t_n. The magnetometer has
200 nT noise and no bias, so the pseudo-measurements should differ from it only by the
smoothing error of a least-squares fit: σ·sqrt(leverage) at each grid point (≈ σ·sqrt(dof/n)
inside the interval, about three times that at the two ends).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from estimator.astro.frames import quat_to_matrix
from estimator.astro.timescale import seconds_since
from estimator.estimation.pseudo import pseudo_measurements
from replay.commands.simulate import orbit_file
from simulator import scenarios
from simulator.simulate import field_at, greenwich_attitude, run

SIGMA = 200.0


def _simulated(name: str, hours: float, seed: int = 3):
    """(sample times, body-frame samples, orbit, truth) of ``name`` with zero sensor bias."""
    sc = scenarios.get(name)
    sc = dataclasses.replace(sc, magnetometer=dataclasses.replace(sc.magnetometer, bias=(0, 0, 0)))
    _, _, orbit = orbit_file(sc, hours * 3600.0)
    truth = run(sc, orbit, hours * 3600.0, seed)
    to_body = quat_to_matrix(np.asarray(sc.magnetometer.sensor_to_body, dtype=float))
    return truth.mag_t, truth.mag @ to_body.T, orbit, truth


def _true_field(orbit, truth, t) -> np.ndarray:
    g = greenwich_attitude(truth.history, truth.t0, seconds_since(t, truth.t0))
    return np.einsum("nji,nj->ni", g, field_at(orbit, t))


def _leverage_sd(tau_samples, tau_grid, degree, harmonics) -> np.ndarray:
    """σ·sqrt(x_nᵀ (AᵀA)⁻¹ x_n) of the model (degree, harmonics), basis built here."""

    def basis(tau):
        k = np.arange(1, harmonics + 1)
        phase = 2 * np.pi * np.outer(tau, k)
        legendre = np.polynomial.legendre.legvander(2 * tau - 1, degree)
        return np.hstack([legendre, np.cos(phase), np.sin(phase)])

    r = np.linalg.qr(basis(tau_samples), mode="r")
    w = np.linalg.solve(r.T, basis(tau_grid).T)
    return SIGMA * np.sqrt(np.sum(w**2, axis=0))


@pytest.mark.parametrize("name", ["foton-uncontrolled", "foton-gyrostat", "solar-flywheel"])
def test_pseudo_measurements_match_the_true_field_to_the_smoothing_error(name):
    t, h, orbit, truth = _simulated(name, 3.0)
    pm = pseudo_measurements(t, h)
    err = pm.h - _true_field(orbit, truth, pm.t)
    tau = seconds_since(t, pm.fit.t0) / pm.fit.period_s
    tau = tau[(tau >= 0) & (tau <= 1)]
    tau_grid = seconds_since(pm.t, pm.fit.t0) / pm.fit.period_s
    for i in range(3):
        d, k = int(pm.fit.degrees[i]), int(pm.fit.harmonics[i])
        sd = _leverage_sd(tau, tau_grid, d, k)
        expected = SIGMA * np.sqrt((d + 1 + 2 * k) / tau.size)
        assert np.sqrt(np.mean(err[1:-1, i] ** 2)) < 1.4 * expected  # measured 1.0–1.3
        assert np.max(np.abs(err[:, i]) / sd) < 6.0  # no isolated bad point; measured ≤ 4.7


def test_a_fast_spin_gets_its_harmonics():
    """The simulated orbit's field seen from a body spinning at 2°/s about a fixed axis for 3 h:
    the two components across the axis have no content below ~50 harmonics (spin 60 ± orbital
    sidebands), which a harmonic cap that stops growing whenever the best K at 32 harmonics is
    small fits by the trend alone (K = 0, RMS error 21,000 nT; so from 1.5°/s over 3 h and
    2°/s over 24 h)."""
    rate = np.radians(2.0)
    t, _, orbit, _ = _simulated("foton-uncontrolled", 3.0)

    def spun(h_g, s):  # body axes turned by rate·s about the Greenwich z axis
        c, sn = np.cos(rate * s), np.sin(rate * s)
        return np.column_stack(
            [c * h_g[:, 0] + sn * h_g[:, 1], c * h_g[:, 1] - sn * h_g[:, 0], h_g[:, 2]]
        )

    rng = np.random.default_rng(5)
    h = spun(field_at(orbit, t), seconds_since(t, t[0])) + rng.normal(0.0, SIGMA, (t.size, 3))
    pm = pseudo_measurements(t, h)
    err = pm.h - spun(field_at(orbit, pm.t), seconds_since(pm.t, t[0]))
    assert np.all(pm.fit.harmonics[:2] > 60)
    assert np.all(np.abs(pm.rms / SIGMA - 1) < 0.05)
    dof = pm.fit.degrees + 1 + 2 * pm.fit.harmonics
    expected = SIGMA * np.sqrt(dof / pm.fit.n_used)
    assert np.all(np.sqrt(np.mean(err[1:-1] ** 2, axis=0)) < 1.4 * expected)
