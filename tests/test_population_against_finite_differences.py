"""The drawn population and the simulator's truth microacceleration against independent
computations.

* the truth b at P: its rotational part against second finite differences of the inertial
  position C(t)·d of the body-fixed point (quaternions of the integrated motion), its gravity
  part against the linearized tidal term μe/|r|³ (3(d·e)e − d) written out here, its drag part
  against −F/m with F from NRLMSIS density at the orbit;
* the field-model error: RMS over an orbit equals the drawn value (numerical mean over u);
* the draws stay inside the documented ranges over many seeds (triangle inequality, orbit
  heights, gains ξ/8…ξ), overrides change only what they pin, truth.toml round-trips, and
  spacecraft.toml carries only the nominal values.
"""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest

from estimator.astro.constants import MU_EARTH, OMEGA_EARTH
from estimator.astro.frames import quat_to_matrix, rotvec_to_matrix
from estimator.environment.atmosphere import density
from estimator.environment.orbit import TleOrbit
from replay.commands.simulate import random_files
from replay.formats.spacecraft_toml import parse_spacecraft_toml
from simulator import population, scenarios
from simulator.population import draw_flight, scenario_of
from simulator.simulate import FieldError, run


@pytest.fixture(scope="module")
def tumbling():
    """A drawn uncontrolled flight with rotors, 20 min."""
    flight = draw_flight(7, "uncontrolled", 1 / 3, rotor_momentum=(0.05, -0.04, 0.03))
    sc = scenario_of(flight)
    orbit = TleOrbit([scenarios.tle_lines(sc)])
    return sc, orbit, run(sc, orbit, flight.hours * 3600.0, flight.seed)


def test_rotational_part_against_finite_differences_of_the_point(tumbling):
    sc, _, truth = tumbling
    h, env = truth.history, truth.env
    d = sc.points[0].d
    c = quat_to_matrix(h.q_I)  # body → TEME
    p = c @ d  # the point relative to O, inertial
    dt = h.tick_s
    accel = (p[2:] - 2 * p[1:-1] + p[:-2]) / dt**2  # ä of P relative to O, inertial
    rel_body = np.einsum("nji,nj->ni", c[1:-1], accel)
    # the truth without its gravity and drag parts = −(ω̇ × d + ω × (ω × d))
    g = quat_to_matrix(h.q)
    idx = np.arange(len(h.omega)) * round(h.tick_s / env.step_s)
    r = env.r[idx]
    rn = np.linalg.norm(r, axis=1)[:, None]
    d_g = g @ d
    e = r / rn
    tidal_g = MU_EARTH / rn**3 * (3 * np.sum(d_g * e, axis=1)[:, None] * e - d_g)
    tidal = np.einsum("nji,nj->ni", g, tidal_g)
    v_b = np.einsum("nji,nj->ni", g, env.v[idx])
    drag = sc.body.ballistic_coefficient * env.rho[idx][:, None]
    drag = drag * np.linalg.norm(v_b, axis=1)[:, None] * v_b
    rotational = truth.microaccel[:, 0] - tidal - drag
    scale = np.max(np.abs(rel_body))
    assert scale > 1e-9  # the test sees the rotation at all
    err = np.abs(-rotational[1:-1] - rel_body)
    assert np.max(err) < 1e-4 * scale + 1e-13, (np.max(err), scale)


def test_gravity_and_drag_parts_by_hand(tumbling):
    sc, orbit, truth = tumbling
    h = truth.history
    rows = np.arange(0, len(h.omega), 60)
    t = truth.tick_times[rows]
    r, v = orbit.state(t)
    rho = density(t, r, sc.atmosphere)
    g = quat_to_matrix(h.q[rows])
    for k, point in enumerate(sc.points):
        d = point.d
        for j, row in enumerate(rows):
            rb, vb = g[j].T @ r[j], g[j].T @ v[j]
            rn = np.linalg.norm(rb)
            tidal = MU_EARTH / rn**3 * (3 * (d @ rb) * rb / rn**2 - d)
            force = -sc.body.mass * sc.body.ballistic_coefficient * rho[j]
            force = force * np.linalg.norm(vb) * vb  # drag force on the body, N
            w, wd = h.omega[row], h.omega_dot[row]
            rel = np.cross(wd, d) + np.cross(w, np.cross(w, d))
            expected = tidal - force / sc.body.mass - rel
            # the truth's exact gravity difference vs the linearization: ≲ 3e-13 m/s²
            np.testing.assert_allclose(truth.microaccel[row, k], expected, rtol=0, atol=1e-12)


def test_field_error_rms_matches_the_draw():
    flight = draw_flight(11, "orbital", 2.0)
    err = FieldError(np.asarray(flight.field_error_coefficients_nt))
    assert population.FIELD_ERROR_RANGE_NT[0] <= err.rms() <= population.FIELD_ERROR_RANGE_NT[1]
    assert err.rms() == pytest.approx(flight.field_error_rms_nt, rel=1e-12)
    # a circular orbit inclined 60°, sampled uniformly in u: the numerical RMS of |ΔH|
    u = np.linspace(0, 2 * np.pi, 3601)[:-1]
    tilt = rotvec_to_matrix(np.array([np.radians(60.0), 0.0, 0.0]))
    r = 7e6 * np.column_stack([np.cos(u), np.sin(u), np.zeros_like(u)]) @ tilt.T
    v = 7.5e3 * np.column_stack([-np.sin(u), np.cos(u), np.zeros_like(u)]) @ tilt.T
    v -= np.cross([0.0, 0.0, OMEGA_EARTH], r)  # Earth-relative, as the orbit sources give it
    dh = err.greenwich(r, v)
    assert np.sqrt(np.mean(np.sum(dh**2, axis=1))) == pytest.approx(err.rms(), rel=1e-3)


def test_draws_stay_in_the_documented_ranges():
    for seed in range(60):
        f = draw_flight(seed)
        i = sorted(f.inertia)
        assert i[0] + i[1] >= 1.02 * i[2] * 0.999
        assert population.HOURS_RANGE[0] <= f.hours <= population.HOURS_RANGE[1]
        lo, hi = population.HEIGHT_RANGE_KM
        assert lo - 1e-6 <= f.perigee_km <= f.apogee_km <= hi + 1e-6
        radius = 6378.135
        e = (f.apogee_km - f.perigee_km) / (2 * radius + f.perigee_km + f.apogee_km)
        assert e <= population.ECCENTRICITY_MAX + 1e-9
        assert 50 <= f.inclination_deg <= 100
        assert max(np.abs(f.mag_bias_nt)) <= 500 and 30 <= f.mag_noise_nt <= 500
        assert 1 <= f.sampling_s <= 30
        sd = f.mounting_sd_deg
        assert sd == population.MOUNTING_CALIBRATED_SD_DEG or 0.2 <= sd <= 2.0
        assert f.mounting_error_deg <= 6.0 * sd  # |N(0, σ² I3)| beyond 6σ: p < 1e-7
        assert 10 <= f.field_error_rms_nt <= 60
        if f.mode == "uncontrolled":
            assert f.xi_nominal == 0 and f.wheel_layout == "none"
        else:
            assert all(f.xi_nominal / 8 <= x <= f.xi_nominal * (1 + 1e-12) for x in f.xi_axes)
            assert np.linalg.norm(f.wheel_momentum) <= 5.0
            assert f.control_period_s in (0.5, 1.0, 2.0)
        starts = [s for s, _ in f.outages]
        assert starts == sorted(starts)
        for (s0, l0), (s1, _) in zip(f.outages, f.outages[1:], strict=False):
            assert s0 + l0 + population.OUTAGE_SEPARATION_S <= s1


def test_overrides_pin_one_field_and_errors_name_it():
    a = draw_flight(5, "orbital", 3.0)
    b = draw_flight(5, "orbital", 3.0, xi_factors=(1.0, 1.0, 0.25), mag_noise_nt=200.0)
    assert dataclasses.replace(b, xi_factors=a.xi_factors, mag_noise_nt=a.mag_noise_nt) == a
    with pytest.raises(ValueError, match="unknown flight parameter"):
        draw_flight(5, bogus=1)
    with pytest.raises(ValueError, match="triangle"):
        draw_flight(5, inertia=(1.0, 1.0, 3.0))
    with pytest.raises(ValueError, match="mode 'generic'"):
        draw_flight(5, "generic")
    with pytest.raises(ValueError, match="cannot fit 3 gaps"):
        draw_flight(5, hours=1.0, gaps=3)
    long = draw_flight(5, hours=168.0, gaps=6)
    assert sum(1 for _, length in long.outages if length >= 15 * 60) >= 6


def test_files_say_only_what_an_operator_knows():
    flight = draw_flight(3, "solar", 0.1, xi_factors=(0.3, 1.0, 0.6))
    files = random_files(flight)
    assert set(files) == {"mag.csv", "orbit.tle", "spacecraft.toml", "truth.csv", "truth.toml"} | (
        {"gyro.csv"} if flight.gyro else set()
    )
    sc = parse_spacecraft_toml(files["spacecraft.toml"]).spacecraft
    assert sc.mode.type == "solar" and sc.mode.xi == pytest.approx(flight.xi_nominal)
    nominal = quat_to_matrix(np.asarray(flight.mounting_nominal))
    np.testing.assert_allclose(sc.sensor_to_body, nominal, atol=1e-15)
    truth = tomllib.loads(files["truth.toml"])["flight"]
    assert truth["seed"] == 3 and truth["xi_factors"] == list(flight.xi_factors)
    assert truth["xi_axes"] == pytest.approx(list(flight.xi_axes))
    assert truth["inertia"] == list(flight.inertia)
    true_mount = nominal @ rotvec_to_matrix(np.asarray(truth["mounting_error_rotvec"]))
    angle = np.degrees(np.arccos((np.trace(nominal.T @ true_mount) - 1) / 2))
    assert angle == pytest.approx(truth["mounting_error_deg"], abs=1e-6)
    assert random_files(flight) == files  # deterministic
