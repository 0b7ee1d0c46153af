"""The wheel-momentum term of the controlled models (``MotionModel(..., wheels=True)``,
docs/models.md) against central finite differences and against the truth simulator.

* the step Jacobian with the momentum q0 in the parameters (15-state filter), with and without
  a known growth rate of it, against central differences of the step map;
* on a drawn weak-pitch orbital flight with 3 N·m·s of uncompensated wheel momentum: the
  simulator's wheel momentum stays fixed in inertial space (while it turns once per orbit in
  body axes), and the model's angular acceleration along the truth, with the true gains and
  q0 = h/I1 taken from the simulator at the start, explains the truth's ω̇ where the model
  without it (ε = 0) does not.
"""

from dataclasses import replace

import numpy as np
import pytest
from finite_differences import flow_jacobians

from estimator.astro.frames import quat_to_matrix, rotvec_to_matrix
from estimator.astro.timescale import seconds_since
from estimator.dynamics.models import MotionModel, angular_acceleration, model_for
from estimator.environment.grid import build_environment
from replay.commands.simulate import orbit_file
from simulator.analytic import circular_environment
from simulator.population import WEAK_PITCH_ORBITAL, draw_flight, scenario_of
from simulator.simulate import greenwich_attitude, run

ENV = circular_environment("2007-03-21T12:00:00", 2 * 3600, 30.0, rho=1e-11)
G0 = rotvec_to_matrix(np.array([0.4, -1.1, 0.7]))
W0 = np.array([1.0e-4, -2.0e-4, 1.5e-4])
PARAMS = np.array([1e-7, 2e-8, -1e-7, 4e-4, -6e-4, 3e-4])  # ε (s⁻²), q0 (s⁻¹)


@pytest.mark.parametrize("rate", [(0.0, 0.0, 0.0), (3e-7, -5e-7, 2e-7)])
@pytest.mark.parametrize("span", [(600.0, 2400.0), (1320.0, 1200.0)])
@pytest.mark.parametrize("kind", ["orbital", "solar", "orbital-pd", "generic"])
def test_wheels_flow_jacobian(kind, span, rate):
    model = MotionModel(
        kind, lam=0.16, mu=-0.45, xi=(0.01, 0.004, 0.006), wheels=True, wheel_rate=rate
    )
    assert model.n_params == 6
    phi, numeric = flow_jacobians(model, ENV, span, G0, W0, PARAMS)
    err = np.linalg.norm(numeric - phi, axis=0) / np.linalg.norm(phi, axis=0)
    assert err.max() < 1e-5
    assert np.abs(phi[3:6, 9:12]).max() > 0  # q0 drives ω


def test_wheels_refused_by_the_uncontrolled_models():
    with pytest.raises(ValueError, match="wheel"):
        MotionModel("uncontrolled", lam=0.16, mu=-0.45, wheels=True)


def test_weak_pitch_wheel_momentum_is_inertial_and_explains_the_truth():
    drawn = draw_flight(1, "orbital", 3.0, **WEAK_PITCH_ORBITAL)
    scenario = scenario_of(drawn)
    _, _, orbit = orbit_file(scenario, drawn.hours * 3600.0)
    truth = run(scenario, orbit, drawn.hours * 3600.0, drawn.seed)
    hist = truth.history
    h_body = hist.wheel_momentum @ np.asarray(scenario.wheels.axes)
    h_inertial = np.einsum("kij,kj->ki", quat_to_matrix(hist.q_I), h_body)
    size = np.linalg.norm(h_body, axis=1).mean()
    assert size > 2.0
    after = hist.tick_s * np.arange(len(h_body)) >= 600.0  # the acquisition transient over
    assert np.ptp(h_body[after], axis=0).max() > size  # turns in body axes ...
    # ... but hardly in inertial space (11 %: the external torques it absorbs over 2.8 h)
    assert np.ptp(h_inertial[after], axis=0).max() < 0.15 * size

    spacecraft = scenario.spacecraft()
    t0 = truth.t0 + np.timedelta64(600, "s")
    env = build_environment(orbit, t0, 9000.0, 10.0, spacecraft)
    seconds = np.arange(0.0, 9000.0 + 1e-9, 10.0)
    ticks = np.round((seconds + 600.0) / hist.tick_s).astype(int)
    g = quat_to_matrix(hist.q[ticks])
    omega = hist.omega[ticks]
    inertia = np.asarray(drawn.inertia)
    g_start = greenwich_attitude(hist, truth.t0, np.array([seconds_since(t0, truth.t0)]))[0]
    q0 = g_start @ h_body[ticks[0]] / inertia[0]  # h/I1 in the frame that is Greenwich at t0
    model = replace(model_for(spacecraft, "orbital-pd"), xi=drawn.xi_axes, wheels=True)
    nodes = env.nodes(seconds, "t")
    with_q = angular_acceleration(model, env, nodes, g, omega, np.r_[0, 0, 0, q0])
    without = angular_acceleration(model, env, nodes, g, omega, np.zeros(6))
    truth_wdot = hist.omega_dot[ticks]
    rms = [float(np.sqrt(np.mean((truth_wdot - f) ** 2))) for f in (with_q, without)]
    assert rms[1] > 3e-7  # the gyroscopic torque of 3 N·m·s at the orbital rate
    assert rms[0] < 0.1 * rms[1]
