"""A drawn uncontrolled flight prepared for the least squares (7): simulated, its
pseudo-measurements (6) and environment on the default grid, and the body truth on that grid
(shared by the least-squares tests against drawn truth)."""

from dataclasses import dataclass

import numpy as np

from estimator.astro.timescale import seconds_since
from estimator.dynamics import models
from estimator.environment.grid import Environment, build_environment
from estimator.estimation.pipeline import Options, _check_options, _pseudo
from estimator.estimation.pseudo import PseudoMeasurements
from replay.commands.simulate import orbit_file
from simulator.population import DrawnFlight, draw_flight, scenario_of
from simulator.simulate import greenwich_attitude, run


@dataclass(frozen=True)
class DrawnLsqCase:
    """The model (2) of the flight, its environment, grid (s), pseudo-measurements, the body
    truth g (K,3,3) on the grid, the drawn flight and the spacecraft's mounting σ (rad)."""

    model: models.MotionModel
    env: Environment
    t_grid: np.ndarray
    pm: PseudoMeasurements
    g_true: np.ndarray
    drawn: DrawnFlight
    mounting_sd: float


def drawn_lsq_case(seed: int, hours: float | None = None) -> DrawnLsqCase:
    """Draw uncontrolled flight ``seed`` (``hours`` None: its drawn length) and prepare it."""
    drawn = draw_flight(seed, "uncontrolled", hours)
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
    return DrawnLsqCase(model, env, t_grid, pm, g_true, drawn, spacecraft.mounting_sd)
