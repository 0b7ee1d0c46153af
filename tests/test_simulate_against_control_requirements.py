"""The simulated controllers against what they must do, with the frames built here by hand.

* orbital orientation (foton-orbital): after settling the attitude error against the Foton
  nominal (Ox1, Ox2, Ox3 along OX1, OX3, −OX2) stays below 1°;
* without disturbances the closed loop is the critically damped oscillator of the reduced model
  (4): an initial error decays as θ0 (1 + ξt) e^(−ξt);
* solar orientation (solar-flywheel): Ox2 · s > 0.999 after settling, s from the Sun formula;
* drawn controlled flights (simulator.population) stay within 5° of their target.
"""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estimator.astro.constants import OMEGA_EARTH
from estimator.environment.orbit import EphemerisOrbit, TleOrbit
from estimator.environment.sun import sun_direction_greenwich
from simulator import scenarios
from simulator.population import draw_flight, scenario_of
from simulator.simulate import flight_environment, initial_attitude, integrate_attitude, run

HOURS = 0.3


def unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def orbital_axes(r, v):
    """X1, X2, X3 (Greenwich components) from r and the inertial velocity v + ωe × r."""
    v_in = v + np.cross([0.0, 0.0, OMEGA_EARTH], r)
    x3 = unit(r)
    x2 = unit(np.cross(r, v_in))
    return np.cross(x2, x3), x2, x3


def nominal_error_deg(truth, orbit):
    g = Rotation.from_quat(truth.history.q[:, [1, 2, 3, 0]]).as_matrix()
    r, v = orbit.state(truth.tick_times)
    x1, x2, x3 = orbital_axes(r, v)
    target = np.stack([x1, x3, -x2], axis=-1)  # columns: body axes in Greenwich components
    rel = Rotation.from_matrix(np.einsum("nji,njk->nik", target, g))
    return np.degrees(np.linalg.norm(rel.as_rotvec(), axis=1))


def test_orbital_orientation_is_held_within_one_degree():
    sc = scenarios.get("foton-orbital")
    orbit = TleOrbit([scenarios.tle_lines(sc)])
    truth = run(sc, orbit, HOURS * 3600, seed=0)
    err = nominal_error_deg(truth, orbit)
    assert err[0] > 2.5  # the scenario starts off nominal
    assert np.max(err[600:]) < 1.0
    assert np.max(np.abs(truth.history.wheel_torque)) <= sc.wheels.torque_limit + 1e-15


def test_closed_loop_decay_matches_xi():
    sc = scenarios.get("foton-orbital")
    orbit = TleOrbit([scenarios.tle_lines(sc)])
    env = flight_environment(orbit, scenarios.start_time(sc), 600.0, sc.atmosphere)
    theta0 = np.array([0.02, -0.03, 0.01])
    q0 = initial_attitude(env, "orbital", theta0)
    r0, v0 = orbit.state(scenarios.start_time(sc)[None])
    g0 = (
        Rotation.from_euler("z", -env.theta[0]).as_matrix()
        @ Rotation.from_quat(q0[[1, 2, 3, 0]]).as_matrix()
    )
    # start at the orbital-frame rate so that only the attitude error is excited
    rate_g = np.cross(r0[0], v0[0] + np.cross([0, 0, OMEGA_EARTH], r0[0])) / (r0[0] @ r0[0])
    hist = integrate_attitude(
        env, q0, g0.T @ rate_g, sc.body, sc.controller, sc.wheels,
        gravity_gradient=False, aerodynamics=False,
    )  # fmt: skip
    truth = dataclasses.replace(run(sc, orbit, 600.0, 0), history=hist)
    err = nominal_error_deg(truth, orbit)
    xi = sc.controller.xi
    t = np.arange(len(err))
    expected = np.degrees(np.linalg.norm(theta0)) * (1 + xi * t) * np.exp(-xi * t)
    assert np.max(np.abs(err - expected)[:400]) < 0.03 * expected[0]


def test_solar_orientation_points_ox2_to_the_sun():
    sc = scenarios.get("solar-flywheel")
    t, r, v = scenarios.section7_ephemeris(sc, HOURS * 3600)
    truth = run(sc, EphemerisOrbit(t, r, v), HOURS * 3600, seed=0)
    g = Rotation.from_quat(truth.history.q[:, [1, 2, 3, 0]]).as_matrix()
    s = sun_direction_greenwich(truth.tick_times)
    cos = np.einsum("ni,ni->n", g[:, :, 1], s)
    assert cos[0] < 0.9995  # starts about 2.5° off
    assert np.min(cos[600:]) > 0.999
    # loose about the Sun line: no attitude control there, only rate damping
    assert np.max(np.abs(truth.history.omega[600:, 1])) > 1e-6


@pytest.mark.parametrize("seed", [2000, 2001, 2005, 3000, 3004, 3007])
def test_drawn_controlled_flights_hold_their_mode(seed):
    """The population's controllers (per-axis gains, loose axes, wheel momentum) keep the
    flight in its mode: within 5° of the orbital target / Ox2 within 5° of the Sun after
    10 min (the drawn initial error is ≤ 3° per axis)."""
    flight = draw_flight(seed, "orbital" if seed < 3000 else "solar", 1.0)
    sc = scenario_of(flight)
    orbit = TleOrbit([scenarios.tle_lines(sc)])
    truth = run(sc, orbit, 3600.0, seed)
    g = Rotation.from_quat(truth.history.q[:, [1, 2, 3, 0]]).as_matrix()
    settled = truth.tick_times >= truth.tick_times[0] + np.timedelta64(600, "s")
    if flight.mode == "orbital":
        r, v = orbit.state(truth.tick_times)
        axes = dict(zip(("X1", "X2", "X3"), orbital_axes(r, v), strict=True))
        target = np.stack([float(f"{n[0]}1") * axes[n[1:]] for n in flight.nominal], axis=-1)
        rel = Rotation.from_matrix(np.einsum("nji,njk->nik", target, g))
        err = np.degrees(np.linalg.norm(rel.as_rotvec(), axis=1))
    else:
        s = sun_direction_greenwich(truth.tick_times)
        err = np.degrees(np.arccos(np.clip(np.einsum("ni,ni->n", g[:, :, 1], s), -1, 1)))
    assert np.max(err[settled]) < 5.0, np.max(err[settled])
    limit = flight.torque_limit + 1e-15
    assert np.max(np.abs(truth.history.wheel_torque)) <= limit


def test_a_length_not_a_whole_number_of_control_periods_is_covered():
    """A drawn segment length is rarely a multiple of the control period: the integrated span
    covers it, so that the last samples (up to the length) have a truth (drawn solar flight
    3000, 13.4 h at a 2 s period, failed at its last samples)."""
    sc = scenarios.get("foton-orbital")
    orbit = TleOrbit([scenarios.tle_lines(sc)])
    for duration in (600.0, 600.9, 601.9):
        env = flight_environment(
            orbit, scenarios.start_time(sc), duration, sc.atmosphere, tick_s=2.0
        )
        span = (len(env.theta) - 1) * env.step_s
        assert duration <= span < duration + 2.0
