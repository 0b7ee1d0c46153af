"""The noise policy (``Options.noise_policy``, docs/method.md §10.8): the paper's K_n, L_n of (12)
for the model, the preset for the augmented states, the innovation-likelihood tuning with the
model choice (``tuned``), and the field model's own error added to K_n (docs/estimate.md,
*The field-model floor*).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from estimator.dynamics import models
from estimator.dynamics.models import ModelKind
from estimator.environment.grid import Environment
from estimator.estimation import augment, kalman, lsq, tuning
from estimator.estimation.choices import EPS_FACTOR, FREE_AXIS_FACTOR, Options
from estimator.estimation.kalman import Prior
from estimator.estimation.model_choice import choice_text, choose_model, free_axis
from estimator.spacecraft import Spacecraft

#: Spread of the wheel momentum's random walk over the interval, × the predicted ramp
#: (``stored_momentum_rate``): the wheels also store the orbit mean of the aerodynamic torque,
#: which the rate leaves out (its centre of pressure is unknown), and the rate was 11–23 % off
#: the simulated wheels where the gravity gradient dominates, 40–45 % on a 415 km perigee
#: (tests/test_wheel_storage_against_simulator_truth.py).
RAMP_ERROR = 1.0


def default_noise(
    model: models.MotionModel,
    eps_factor: float = EPS_FACTOR,
    free_axis_factor: float = FREE_AXIS_FACTOR,
    sigma_meas: float | None = None,
) -> kalman.NoiseSettings:
    """The paper's K_n, L_n for the model (§5–§7); for (4), (5) and generic the ε variance
    × eps_factor, and × free_axis_factor more on the free axis of (4), (5)."""
    if model.kind.orbital or model.kind == ModelKind.GENERIC:
        noise = kalman.NoiseSettings.paper_orbital()
    elif model.kind == ModelKind.SOLAR:
        noise = kalman.NoiseSettings.paper_solar()
    else:
        noise = kalman.NoiseSettings.paper_uncontrolled()
    if sigma_meas is not None:
        noise = replace(noise, sigma_meas=float(sigma_meas))
    if not (model.kind.controlled or model.kind == ModelKind.GENERIC):
        return noise
    q = np.asarray(noise.q_params, dtype=float) * eps_factor
    if model.kind != ModelKind.GENERIC:
        q = q * (1.0 + (free_axis_factor - 1.0) * free_axis(model) ** 2)
    return replace(noise, q_params=(float(q[0]), float(q[1]), float(q[2])))


def uncontrolled_noise(
    spacecraft: Spacecraft,
    env: Environment,
    res: lsq.LsqResult,
    step_s: float,
    sigma_meas: float | None,
) -> kalman.NoiseSettings:
    """The paper's L_n for (3), with the ω variance raised to cover, per step, the gyrostatic
    acceleration that (3) leaves out: q_ω ≥ (max_n |ω̇_(2) − ω̇_(3)| · step)², evaluated along
    the least-squares solution of (2)."""
    base = default_noise(models.model_for(spacecraft, "uncontrolled"), sigma_meas=sigma_meas)
    nodes = env.nodes(res.t, "t_grid")
    full = models.angular_acceleration(
        models.model_for(spacecraft, "gyrostat"), env, nodes, res.g, res.omega, res.params
    )
    params_p = res.params[res.layout.in_params(res.layout.k)]  # p of (2) without its q
    reduced = models.angular_acceleration(
        models.model_for(spacecraft, "uncontrolled"), env, nodes, res.g, res.omega, params_p
    )
    missing = float(np.max(np.linalg.norm(full - reduced, axis=1)))
    return replace(base, q_omega=max(base.q_omega, (missing * step_s) ** 2))


def with_field_model_floor(noise: kalman.NoiseSettings, options: Options) -> kalman.NoiseSettings:
    """K_n with the field model's own error added (docs/estimate.md, *The field-model floor*):
    σ1² + σ_f² · max(1, τ / step), σ_f = ``field_model_sd_nt``, τ = ``field_model_correlation_s``:
    an error smooth along the orbit, which the innovations do not show and a white-noise
    likelihood therefore tunes away, counted once per correlation time."""
    per_node = field_model_variance(options)
    if not per_node > 0:
        return noise
    return replace(noise, sigma_meas=float(np.sqrt(noise.sigma_meas**2 + per_node)))


def field_model_variance(options: Options) -> float:
    """σ_f² · max(1, τ / step) (nT²): the field model's own error per grid node, counted once
    per correlation time (docs/estimate.md, *The field-model floor*)."""
    return options.field_model_sd_nt**2 * max(
        1.0, options.field_model_correlation_s / options.step_s
    )


def preset_noise(
    model: models.MotionModel,
    spacecraft: Spacecraft,
    env: Environment,
    t_grid: np.ndarray,
    fit: lsq.LsqResult | None,
    options: Options,
) -> kalman.NoiseSettings:
    """K_n, L_n of (12) before any tuning: the paper's for the model (:func:`default_noise`);
    the wheel momentum's random walk, RAMP_ERROR of the stored ramp over the interval; for
    (3) the ω variance covering the gyrostatic acceleration it leaves out
    (:func:`uncontrolled_noise`, along the least squares ``fit`` of (2)); p's random walk
    (:func:`augment.aero_walk`)."""
    base = default_noise(model, options.eps_factor, options.free_axis_factor, options.sigma_meas)
    if np.any(model.wheel_rate):
        # what the ramp leaves out: a random walk per axis spreading by RAMP_ERROR of it
        walk = (RAMP_ERROR * np.asarray(model.wheel_rate)) ** 2 * t_grid[-1] * options.step_s
        base = replace(base, q_gyrostat=(float(walk[0]), float(walk[1]), float(walk[2])))
    if model.kind == ModelKind.UNCONTROLLED:
        assert fit is not None  # (3) is always preceded by the least squares of (2)
        base = uncontrolled_noise(spacecraft, env, fit, options.step_s, options.sigma_meas)
    if model.aero:
        base = replace(base, q_aero=augment.aero_walk(spacecraft, model, options.step_s))
    return base


def tuned_noise(
    model: models.MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    prior: Prior,
    base: kalman.NoiseSettings,
    options: Options,
    max_harmonics: int,
    choose: bool,
    summary: dict[str, object],
) -> tuple[models.MotionModel, kalman.NoiseSettings, kalman.KalmanResult | None]:
    """The ``tuned`` policy: the factor and scale on ``base`` that maximize the innovation
    likelihood of (12) on the decimated grid (:func:`tuning.tune_noise`, docs/method.md §10.8);
    with ``choose`` the model by BIC (:func:`model_choice.choose_model`, §10.9); then the
    field-model floor (:func:`with_field_model_floor`), whose wider K_n needs a new forward
    pass. Returns (model, noise, the forward pass at that noise or None); ``base`` where the
    tuning diverged at every factor. The figures go into ``summary``."""
    began = time.perf_counter()
    k = tuning.decimation(t_grid[-1] - t_grid[0], options.step_s, max_harmonics)
    try:
        tuned = tuning.tune_noise(model, env, t_grid, h, prior, base, k=k)
    except np.linalg.LinAlgError:  # diverged at every factor: keep the preset
        summary["noise_policy"] = "paper (tuning diverged)"
        return model, base, None
    if choose:
        tuned, choice = choose_model(env, t_grid, h, prior, tuned)
        summary["model_choice"] = choice
        summary["model_choice_text"] = " | ".join(choice_text(r) for r in choice)
        model = tuned.model
    noise: kalman.NoiseSettings = tuned.noise
    filt: kalman.KalmanResult | None = tuned.filtered
    floored = with_field_model_floor(noise, options)
    if floored != noise:  # the gains change: the forward pass runs again
        noise, filt = floored, None
        summary["noise_field_model_floor_nT"] = float(
            np.sqrt(floored.sigma_meas**2 - tuned.noise.sigma_meas**2)
        )
    summary.update(
        {
            "noise_factor": tuned.factor,
            "noise_scale": tuned.scale,
            "tuning_loglik": tuned.loglik,
            "tuning_runs": tuned.runs,
            "tuning_decimation": tuned.decimation,
            "tuning_s": time.perf_counter() - began,
        }
    )
    return model, noise, filt


def choose_noise(
    model: models.MotionModel,
    spacecraft: Spacecraft,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    prior: Prior,
    fit: lsq.LsqResult | None,
    options: Options,
    max_harmonics: int,
    choose: bool,
    summary: dict[str, object],
) -> tuple[models.MotionModel, kalman.NoiseSettings, kalman.KalmanResult | None]:
    """K_n, L_n of (12) by the policy: ``Options.noise`` as given; ``paper``: the preset
    (:func:`preset_noise`); ``tuned``: :func:`tuned_noise` from the preset. Returns (model,
    noise, the forward pass at that noise or None: none ran); ``summary["noise_policy"]``."""
    if options.noise is not None:
        summary["noise_policy"] = "given"
        return model, options.noise, None
    base = preset_noise(model, spacecraft, env, t_grid, fit, options)
    summary["noise_policy"] = options.noise_policy
    if options.noise_policy == "paper":
        return model, base, None
    # "tuned" (pipeline._check_options allows no other)
    return tuned_noise(model, env, t_grid, h, prior, base, options, max_harmonics, choose, summary)
