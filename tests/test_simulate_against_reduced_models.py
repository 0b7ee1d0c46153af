"""The truth simulator against the project's reduced models (estimator.dynamics.models, another
code).

* uncontrolled: a rigid body with a body-fixed centre of pressure and constant rotor momentum is
  exactly the gyrostat model (2) with p = m c r_cp / I1 and q = h / I1, so the two codes must
  agree closely over the whole 3 h (this checks every convention: g, ω, torque signs, units);
* solar orientation: model (5) with ε = 0 is only the reduced form of the wheel controller
  (no wheel gyroscopic terms, no saturation), so it stays near, but not on, the truth.
"""

import dataclasses

import numpy as np

from estimator.astro.frames import quat_to_matrix, rotation_angle_between
from estimator.dynamics import models
from estimator.environment.grid import build_environment
from estimator.environment.orbit import EphemerisOrbit, TleOrbit
from simulator import scenarios
from simulator.simulate import run


def compare(sc, orbit, duration, start, span, params, kind=None):
    truth = run(sc, orbit, duration, seed=0)
    spacecraft = sc.spacecraft()
    env = build_environment(orbit, truth.t0, duration, 1.0, spacecraft)
    grid = np.arange(start, start + span + 1, 60.0)
    k = grid.astype(int)
    g, w, _ = models.propagate(
        models.model_for(spacecraft, kind), env, grid, quat_to_matrix(truth.history.q[start]),
        truth.history.omega[start], params,
    )  # fmt: skip
    angle = np.degrees(rotation_angle_between(g, quat_to_matrix(truth.history.q[k])))
    return angle, np.abs(w - truth.history.omega[k])


def test_uncontrolled_truth_is_the_gyrostat_model():
    sc = scenarios.get("foton-uncontrolled")
    # internal rotors of the size found for Foton M-3 (q ≈ (0.18, 0.22, −0.11)·10⁻³ s⁻¹)
    body = dataclasses.replace(sc.body, rotor_momentum=np.array([0.5, 0.6, -0.3]))
    sc = dataclasses.replace(sc, body=body)
    p = body.mass * body.ballistic_coefficient * body.cp_offset / body.inertia[0]
    q = body.rotor_momentum / body.inertia[0]
    angle, dw = compare(
        sc, TleOrbit([scenarios.tle_lines(sc)]), 3 * 3600.0, 0, 3 * 3600, np.r_[p, q], "gyrostat"
    )
    assert np.max(angle) < 0.01
    assert np.max(dw) < 1e-7
    # and q matters: without it the model leaves the truth
    angle_q0, _ = compare(
        sc, TleOrbit([scenarios.tle_lines(sc)]), 3600.0, 0, 3600, np.r_[p, 0, 0, 0], "gyrostat"
    )
    assert np.max(angle_q0) > 1.0


def test_solar_truth_stays_near_model_5():
    sc = scenarios.get("solar-flywheel")
    duration = 3600.0
    orbit = EphemerisOrbit(*scenarios.section7_ephemeris(sc, duration))
    angle, dw = compare(sc, orbit, duration, 1800, 1800, np.zeros(3))
    assert np.max(angle) < 0.3
    assert np.max(dw) < 2e-5
    assert np.max(angle) > 0.005  # a real model mismatch, not the same equations
