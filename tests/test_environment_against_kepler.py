"""estimator.environment.grid against Keplerian orbit geometry and the models it samples."""

import numpy as np
import pytest

from estimator.astro.constants import MU_EARTH, R_EARTH, WGS84_A
from estimator.astro.frames import inertial_velocity
from estimator.astro.timescale import add_seconds
from estimator.dynamics.models import MotionModel, flow, model_for
from estimator.environment import geomag, orbit
from estimator.environment.atmosphere import AtmosphereIndices
from estimator.environment.grid import build_environment, mean_motion
from estimator.spacecraft import Mode, Spacecraft
from simulator.analytic import circular_environment


def test_mean_motion_of_an_analytic_circular_orbit():
    env = circular_environment("2010-01-01T00:00:00", 7200.0, 10.0, altitude_m=500e3)
    expected = np.sqrt(MU_EARTH / (R_EARTH + 500e3) ** 3)
    assert abs(env.omega0 - expected) < 1e-12 * expected
    assert abs(mean_motion(env.r, env.v) - expected) < 1e-12 * expected


def test_build_environment_on_the_section7_orbit():
    t0, r0, v0 = orbit.section7_orbit()
    indices = AtmosphereIndices(150.0, 150.0, 12.0)
    eph = orbit.propagate(
        t0, r0, v0, add_seconds(t0, np.arange(0, 3 * 3600 + 1, 60.0)), 0.0, indices
    )
    craft = Spacecraft("sim", 0.16, -0.45, 0.005, mode=Mode("solar", xi=0.01), atmosphere=indices)
    env = build_environment(eph, t0, 3 * 3600.0, 30.0, craft)
    assert env.n_nodes == 361
    np.testing.assert_array_equal(env.times(), add_seconds(t0, np.arange(361) * 30.0))
    # perigee 800 km, apogee 1000 km: a = WGS84_A + 900 km; J2 moves the energy mean by ~1e-3
    n_kepler = np.sqrt(MU_EARTH / (WGS84_A + 900e3) ** 3)
    assert abs(env.omega0 / n_kepler - 1) < 3e-3
    rhat = env.r / np.linalg.norm(env.r, axis=1, keepdims=True)
    np.testing.assert_allclose(env.orbital[:, 2], rhat, atol=1e-15)
    vi = inertial_velocity(env.r, env.v)
    assert np.abs(np.einsum("ki,ki->k", env.orbital[:, 1], vi)).max() < 1e-9 * 7500
    assert np.einsum("ki,ki->k", env.orbital[:, 0], vi).min() > 7000  # X1 ≈ along the velocity
    np.testing.assert_allclose(np.linalg.norm(env.sun, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(env.field[100], geomag.igrf_greenwich(env.times()[100], env.r[100]))
    assert np.all((env.rho > 1e-16) & (env.rho < 1e-12))
    # the models run on it
    model = model_for(craft)
    assert model.kind == "solar" and model.xi == 0.01
    *_, phi = flow(model, env, 0.0, 600.0, np.eye(3), [0.0, 1e-3, 0.0], np.zeros(3))
    assert phi.shape == (9, 9) and np.all(np.isfinite(phi))
    with pytest.raises(ValueError, match=r"multiple of env\.dt"):
        flow(model, env, 0.0, 45.0, np.eye(3), [0.0, 1e-3, 0.0], np.zeros(3))
    with pytest.raises(ValueError, match="outside the grid"):
        flow(model, env, 0.0, 3 * 3600.0 + 60, np.eye(3), [0.0, 1e-3, 0.0], np.zeros(3))


def test_model_for_refuses_a_controlled_mode_without_xi():
    craft = Spacecraft("x", 0.16, -0.45, 0.005, mode=Mode("orbital"))
    with pytest.raises(ValueError, match=r"mode\.xi"):
        model_for(craft)
    assert model_for(craft, "uncontrolled").n_params == 3
    assert MotionModel("gyrostat", 0.16, -0.45).n_params == 6
