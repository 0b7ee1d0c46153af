"""The least squares (7) from no prior attitude on a drawn uncontrolled flight whose first coarse
search lands in a wrong minimum (seed 1018 of the robustness tuning seeds, 2 h, 405 nT noise):
the wider search that ``lsq.solve`` runs on a σ above WRONG_MINIMUM_ANGLE finds the attitude
of the truth (within the drawn mounting error, 0.98°, which this fit does not estimate)."""

import numpy as np
import pytest

from estimator.astro import frames
from estimator.astro.timescale import seconds_since
from estimator.dynamics import models
from estimator.environment.grid import build_environment
from estimator.estimation import lsq
from estimator.estimation.pipeline import Options, _check_options, _pseudo
from replay.commands.simulate import orbit_file
from simulator.population import draw_flight, scenario_of
from simulator.simulate import greenwich_attitude, run

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def case():
    drawn = draw_flight(1018, "uncontrolled", 2.0)
    scenario = scenario_of(drawn)
    _, _, orbit = orbit_file(scenario, drawn.hours * 3600.0)
    truth = run(scenario, orbit, drawn.hours * 3600.0, drawn.seed)
    spacecraft = scenario.spacecraft()
    options = _check_options(Options())
    pm = _pseudo(spacecraft, truth.mag_t, truth.mag, options)
    t_grid = seconds_since(pm.t, pm.t[0])
    env = build_environment(orbit, pm.t[0], t_grid[-1], options.step_s / 6.0, spacecraft)
    g_true = greenwich_attitude(truth.history, truth.t0, seconds_since(pm.t, truth.t0))
    model = models.model_for(spacecraft, models.ModelKind.GYROSTAT)
    return model, env, t_grid, pm, g_true, drawn.mounting_error_deg


def _solve(case):
    model, env, t_grid, pm, g_true, _ = case
    res = lsq.solve(model, env, t_grid, pm.h, h_dot0=pm.fit(pm.t[:1], derivative=1)[0])
    d = frames.matrix_to_rotvec(np.einsum("kji,kjl->kil", res.g, g_true))
    angle = res.sigma / float(np.median(np.linalg.norm(pm.h, axis=1)))
    return angle, float(np.degrees(np.sqrt(np.mean(np.sum(d**2, axis=1)))))


def test_the_first_search_alone_lands_in_a_wrong_minimum(case, monkeypatch):
    threshold = lsq.WRONG_MINIMUM_ANGLE
    monkeypatch.setattr(lsq, "WRONG_MINIMUM_ANGLE", np.inf)  # no second search
    angle, error_deg = _solve(case)
    assert angle > threshold and error_deg > 30.0


def test_the_wider_search_finds_the_truth(case):
    angle, error_deg = _solve(case)
    assert angle < np.radians(0.5)
    assert error_deg < case[-1] + 0.5  # the mounting error is not fitted here
