"""Simulated sensors and truth against direct computations done here.

* magnetometer (noise-free): Sᵀ gᵀ H_IGRF + bias, with g interpolated by scipy's Slerp between
  the 1 s states and the mounting S turned by scipy;
* sampling: gaps within 1–12 s, mean ≈ 5 s, nothing inside an outage;
* truth: formula (1) by hand from the truth quaternion, the orbit and the density model (the
  simulator computes the specific force its own way, see
  tests/test_population_against_finite_differences.py); ω̇ against finite differences of ω;
  the quaternion is g (body → Greenwich).
"""

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from estimator.astro.constants import MU_EARTH
from estimator.astro.frames import rotation_z
from estimator.astro.timescale import gmst, seconds_since
from estimator.environment.atmosphere import density
from estimator.environment.geomag import igrf_greenwich
from estimator.environment.orbit import TleOrbit
from simulator import scenarios
from simulator.simulate import run, sample_times

SC = scenarios.get("foton-orbital")
ORBIT = TleOrbit([scenarios.tle_lines(SC)])
DURATION = 600.0


def test_noise_free_magnetometer_is_rotated_igrf():
    mag = dataclasses.replace(SC.magnetometer, noise=0.0)
    truth = run(dataclasses.replace(SC, magnetometer=mag), ORBIT, DURATION, seed=3)
    ticks = seconds_since(truth.tick_times, truth.t0)
    slerp = Slerp(ticks, Rotation.from_quat(truth.history.q[:, [1, 2, 3, 0]]))
    g = slerp(seconds_since(truth.mag_t, truth.t0))
    r, _ = ORBIT.state(truth.mag_t)
    h_body = g.inv().apply(igrf_greenwich(truth.mag_t, r))
    mount = Rotation.from_quat(np.roll(mag.sensor_to_body, -1))
    expected = mount.inv().apply(h_body) + np.asarray(mag.bias)
    assert len(truth.mag) > 100
    np.testing.assert_allclose(truth.mag, expected, atol=0.5)  # nT, of ~40,000


def test_noise_level_and_bias():
    truth = run(SC, ORBIT, DURATION, seed=4)
    clean = run(dataclasses.replace(SC, magnetometer=dataclasses.replace(SC.magnetometer,
                noise=0.0)), ORBIT, DURATION, seed=4)  # fmt: skip
    noise = truth.mag - clean.mag
    assert abs(np.std(noise) - SC.magnetometer.noise) < 0.1 * SC.magnetometer.noise
    assert np.all(np.abs(np.mean(noise, axis=0)) < 40.0)


def test_sampling_statistics():
    rng = np.random.default_rng(7)
    s = sample_times(rng, 3 * 3600.0)
    gaps = np.diff(np.concatenate([[0.0], s]))
    assert gaps.min() >= 1.0 and gaps.max() <= 12.0
    assert abs(gaps.mean() - 5.0) < 0.2
    assert np.allclose(s * 1e3, np.rint(s * 1e3), atol=1e-6)  # whole milliseconds
    assert gaps.max() > 10.0 and gaps.min() < 1.5  # the whole range is used
    out = sample_times(np.random.default_rng(7), 3 * 3600.0, outages=((1000.0, 300.0),))
    assert not np.any((out >= 1000.0) & (out < 1300.0))
    assert np.max(np.diff(out)) >= 300.0


def test_truth_quaternion_microacceleration_and_omega_dot():
    truth = run(SC, ORBIT, DURATION, seed=0)
    h = truth.history
    # q is g = Rz(GMST) · C(q_I)
    g = Rotation.from_quat(h.q[:, [1, 2, 3, 0]]).as_matrix()
    c = Rotation.from_quat(h.q_I[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(g, rotation_z(gmst(truth.tick_times)) @ c, atol=1e-12)
    # ω̇ (just after each tick) against the forward difference over the tick
    fd = np.diff(h.omega, axis=0) / h.tick_s
    assert np.max(np.abs(fd - h.omega_dot[:-1])) < 0.01 * np.max(np.abs(h.omega_dot))
    # formula (1) by hand at rows every 10 s
    rows = np.arange(0, len(h.omega), 10)
    t = truth.tick_times[rows]
    r, v = ORBIT.state(t)
    rho = density(t, r, SC.atmosphere)
    for k, point in enumerate(SC.points):
        d = point.d
        for j, row in enumerate(rows):
            gk = g[row]
            rb, vb = gk.T @ r[j], gk.T @ v[j]
            w, wd = h.omega[row], h.omega_dot[row]
            rn = np.linalg.norm(rb)
            b = (
                np.cross(d, wd)
                + np.cross(np.cross(w, d), w)
                + MU_EARTH / rn**3 * (3 * (d @ rb) * rb / rn**2 - d)
                + SC.body.ballistic_coefficient * rho[j] * np.linalg.norm(vb) * vb
            )
            # the truth differences the point-mass gravity exactly, (1) linearizes it: they
            # differ by the second-order term ≈ 1.5 μe |d|²/|r|⁴ ≲ 3e-13 m/s² at |d| ≈ 1.2 m
            np.testing.assert_allclose(truth.microaccel[row, k], b, rtol=1e-9, atol=1e-12)
    # the 200 s moving mean: a centred average of the 1 s values
    mid = 300
    np.testing.assert_allclose(
        truth.microaccel_mean[mid], truth.microaccel[mid - 100 : mid + 101].mean(axis=0)
    )
