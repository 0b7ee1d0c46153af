"""The momentum the wheels of a solar-oriented body store (``augment.stored_momentum_rate``,
docs/estimate.md, *The momentum the wheels store in solar orientation*) against the truth
simulator.

Drawn solar flights (3 h) are simulated; their wheel momentum in inertial axes (the frame
that is Greenwich at the start, as q0) ramps as the controller hands the gravity-gradient
torque's orbit mean to the wheels. The slope of a straight line through h/I1 after the
acquisition transient is compared with the rate predicted from the orbit normal, the inertia
ratios and the attitude at the start alone: within 30 % (measured 11–23 % on these flights;
the orbit mean leaves out the eccentricity, the attitude's swing about its target, the
aerodynamic torque and the part-orbit at the end of the interval).
"""

import numpy as np
import pytest

from estimator.astro.frames import quat_to_matrix, rotation_z
from estimator.dynamics.models import model_for
from estimator.environment.grid import build_environment
from estimator.estimation.augment import stored_momentum_rate
from replay.commands.simulate import orbit_file
from simulator.population import draw_flight, scenario_of
from simulator.simulate import run

HOURS = 3.0
TRANSIENT_S = 600.0


@pytest.mark.parametrize("seed", [3002, 3007, 3011])
def test_stored_momentum_rate_against_the_simulated_wheels(seed):
    drawn = draw_flight(seed, "solar", HOURS)
    scenario = scenario_of(drawn)
    duration = HOURS * 3600.0
    _, _, orbit = orbit_file(scenario, duration)
    truth = run(scenario, orbit, duration, drawn.seed)
    hist = truth.history
    axes = np.asarray(scenario.wheels.axes, dtype=float)
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    h_teme = np.einsum("kij,kj->ki", quat_to_matrix(hist.q_I), hist.wheel_momentum @ axes)
    h0 = h_teme @ rotation_z(hist.theta[0]).T  # TEME → Greenwich at the start
    seconds = hist.tick_s * np.arange(len(h0))
    after = seconds >= TRANSIENT_S
    slope = np.polyfit(seconds[after], h0[after], 1)[0] / drawn.inertia[0]

    spacecraft = scenario.spacecraft()
    env = build_environment(orbit, truth.t0, duration, 10.0, spacecraft)
    model = model_for(spacecraft, "solar")
    predicted = stored_momentum_rate(model, env, quat_to_matrix(hist.q[0]))
    # the ramp dominates the stored momentum: h/I1 grows by several times its start
    assert np.linalg.norm(slope) * duration > 3 * np.linalg.norm(h0[0]) / drawn.inertia[0]
    assert np.linalg.norm(predicted - slope) < 0.3 * np.linalg.norm(slope)
