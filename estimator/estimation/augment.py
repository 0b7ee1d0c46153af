"""State augmentation of the controlled filters (beyond the paper): the uncompensated wheel
momentum q0 (docs/estimate.md, *Wheel momentum*), the momentum the wheels store in solar
orientation, and the aerodynamic moment's p (*The aerodynamic moment in the controlled
models*), each with its prior.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from estimator.dynamics import models
from estimator.dynamics.models import ModelKind
from estimator.environment.grid import Environment
from estimator.estimation import kalman
from estimator.estimation.choices import Options
from estimator.estimation.kalman import Prior
from estimator.estimation.layout import StateLayout
from estimator.estimation.tuning import PRIOR_EPS_SD
from estimator.spacecraft import Spacecraft


def with_wheels(
    model: models.MotionModel, prior: Prior, env: Environment
) -> tuple[models.MotionModel, Prior]:
    """The model with the uncompensated wheel momentum in its state (docs/estimate.md,
    *Wheel momentum*): q0 = h/I1, fixed in inertial space, prior 0 ± PRIOR_EPS_SD / ω0 per
    axis (the momentum whose gyroscopic acceleration at the orbital rate is the ε prior); in
    solar orientation growing at the rate the wheels store (``stored_momentum_rate`` at the
    prior attitude, the model's ``wheel_rate``)."""
    params0 = np.concatenate([prior.params0, np.zeros(3)])
    rate = np.zeros(3)
    if model.kind == ModelKind.SOLAR:
        rate = stored_momentum_rate(model, env, prior.g0)
    wheeled = replace(
        model, wheels=True, wheel_rate=(float(rate[0]), float(rate[1]), float(rate[2]))
    )
    new = kalman.layout_of(wheeled)
    p0 = _with_parameter_block(
        prior.p0, kalman.layout_of(model), new, new.momentum, (PRIOR_EPS_SD / env.omega0) ** 2
    )
    return wheeled, replace(prior, params0=params0, p0=p0)


def _with_parameter_block(
    p0: np.ndarray, old: StateLayout, new: StateLayout, block: slice, variance: float
) -> np.ndarray:
    """The prior covariance ``p0`` on ``old`` carried to ``new``, which has three parameters
    more (``block``, after the old ones): ``variance`` × I on them, uncorrelated."""
    if p0.shape != (old.size, old.size):
        raise ValueError(
            f"prior covariance: expected shape ({old.size}, {old.size}), got {p0.shape}"
        )
    before = np.arange(old.dynamics.stop)  # δθ, ω, the old parameters: the same places
    rows_old = np.r_[before, np.arange(old.bias.start, old.size)]
    rows_new = np.r_[before, np.arange(new.bias.start, new.size)]
    p = np.zeros((new.size, new.size))
    p[np.ix_(rows_new, rows_new)] = p0[np.ix_(rows_old, rows_old)]
    p[block, block] = np.eye(3) * variance
    return p


#: σ of the centre-of-pressure offset per body axis (m) and the radius of gyration (m) that set
#: the aerodynamic prior (:func:`aero_prior_sd`): the Foton's r_cp is (7, −3, 4) cm on a body of
#: about 0.8 m (docs/simulator.md); "tens of cm" off the centre of mass at most.
AERO_CP_SD = 0.1
AERO_GYRATION_RADIUS = 0.8
#: Spread of p's random walk over a day, × its prior σ: p is a constant of the body; the walk
#: only lets the filter follow the density model's day-to-day error (tens of per cent).
AERO_DRIFT_PER_DAY = 0.3


def aero_applies(spacecraft: Spacecraft) -> bool:
    """Whether the controlled filter carries the aerodynamic moment: in orbital orientation
    (the flight's mode), where the momentum the wheels store from it is modelled too
    (``models.stored_aero``); not in solar orientation, where on the drawn tuning flights it
    made the body attitude worse (p50 1.16° → 1.53°; docs/estimate.md, *The aerodynamic
    moment in the controlled models*)."""
    return ModelKind(spacecraft.mode.type).orbital


def aero_prior_sd(spacecraft: Spacecraft, model: models.MotionModel) -> float:
    """σ_p (m/kg) per axis of the aerodynamic p = m c r_cp / I1 (T_aero / I1 = κ v × p):
    with I1 = λ m r_g², p = c r_cp / (λ r_g²), r_cp ~ AERO_CP_SD, r_g = AERO_GYRATION_RADIUS,
    c the ballistic coefficient of spacecraft.toml."""
    c = float(spacecraft.ballistic_coefficient)
    return c * AERO_CP_SD / (model.lam * AERO_GYRATION_RADIUS**2)


def aero_walk(
    spacecraft: Spacecraft, model: models.MotionModel, step_s: float
) -> tuple[float, float, float]:
    """The random-walk variance of p per grid step, (m/kg)²: AERO_DRIFT_PER_DAY × σ_p a day."""
    q = (AERO_DRIFT_PER_DAY * aero_prior_sd(spacecraft, model)) ** 2 * step_s / 86400.0
    return (q, q, q)


def with_aero(
    model: models.MotionModel, prior: Prior, spacecraft: Spacecraft
) -> tuple[models.MotionModel, Prior]:
    """The wheeled model with the aerodynamic moment κ (v_B × p) of (2), (3) in its state too
    (docs/estimate.md, *The aerodynamic moment in the controlled models*): p after q0,
    prior 0 ± :func:`aero_prior_sd` per axis."""
    assert model.wheels  # p follows ε and q0
    aero = replace(model, aero=True)
    new = kalman.layout_of(aero)
    p0 = _with_parameter_block(
        prior.p0, kalman.layout_of(model), new, new.aero, aero_prior_sd(spacecraft, model) ** 2
    )
    params0 = np.concatenate([prior.params0, np.zeros(3)])
    return aero, replace(prior, params0=params0, p0=p0)


def stored_momentum_rate(model: models.MotionModel, env: Environment, g0: np.ndarray) -> np.ndarray:
    """The rate (s⁻², inertial axes that are Greenwich at env.t0, as q0) at which the wheels of
    a solar-oriented body store momentum, d(h/I1)/dt (docs/estimate.md, *The momentum the
    wheels store in solar orientation*): the controller holds the body fixed in inertial
    space, so the gravity-gradient torque's mean over an orbit, −(3/2) n² n̂ × I n̂ (n̂ the
    orbit normal in body axes at the attitude ``g0``, n the mean motion), does not average
    out, and the wheels take it up."""
    normal = g0.T @ env.orbital[0][1]
    ratios = np.array([1.0, model.mu + 1.0 / model.lam, 1.0 / model.lam])  # I / I1
    return g0 @ (-1.5 * env.omega0**2 * np.cross(normal, ratios * normal))


def augmented(
    model: models.MotionModel,
    prior: Prior,
    env: Environment,
    spacecraft: Spacecraft,
    options: Options,
) -> tuple[models.MotionModel, Prior]:
    """The filter's model and prior with the states beyond the paper's: on a controlled flight
    the wheel momentum q0 (:func:`with_wheels`) and, for the EKF in orbital orientation with
    ``estimate_aero``, the aerodynamic p (:func:`with_aero`; the UKF keeps its states)."""
    if model.kind.controlled:
        model, prior = with_wheels(model, prior, env)
        if options.estimate_aero and options.method == "ekf" and aero_applies(spacecraft):
            model, prior = with_aero(model, prior, spacecraft)
    return model, prior
