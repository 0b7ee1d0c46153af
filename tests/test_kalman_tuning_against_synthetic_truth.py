"""Noise self-tuning (estimator.estimation.tuning) against a synthetic truth of known noise.

Truth: the discrete solar model (5) itself (``models.flow``) with a random-walk ε whose
variance per step is 100 × the paper's (× EPS_FACTOR) preset and white measurement noise of
150 nT on h, 3 h at a 60 s grid. The tuning starts from the preset (σ1 = 224 nT, factor 1)
and must find both: σ1 and the ε factor. Also the innovation log-likelihood against a direct
evaluation.
"""

import dataclasses

import numpy as np
from synthetic_kalman import T0, controlled_truth

from estimator.dynamics.models import MotionModel
from estimator.estimation import kalman, tuning
from estimator.estimation.choices import EPS_FACTOR
from estimator.estimation.kalman import NoiseSettings
from simulator.analytic import circular_environment

SUN = np.array([0.3, 0.9, 0.3]) / np.linalg.norm([0.3, 0.9, 0.3])
SIGMA_TRUE = 150.0
EPS_TRUE_FACTOR = 100.0


def _base() -> NoiseSettings:
    base = NoiseSettings.paper_solar()
    return dataclasses.replace(base, q_params=tuple(np.asarray(base.q_params) * EPS_FACTOR))


def _env():
    return circular_environment(
        T0, 3 * 3600.0, 30.0, rho=5e-12, sun_G=SUN, inclination_rad=np.radians(99)
    )


def _case(model: MotionModel, env, g_nom, w_nom, seed: int = 4):
    truth = tuning.scaled_noise(_base(), model.kind, EPS_TRUE_FACTOR, 1.0)
    t, g, h, rng = controlled_truth(model, env, g_nom, w_nom, truth, seed)
    h = h + rng.normal(0.0, SIGMA_TRUE, (len(t), 3))
    p0 = np.diag(np.r_[np.full(3, 0.02**2), np.full(3, 1e-4**2), np.full(3, 1e-6**2),
                       np.full(3, 500.0**2)])  # fmt: skip
    prior = kalman.Prior(g0=g[0], omega0=w_nom, params0=np.zeros(3), bias0=np.zeros(3), p0=p0)
    return t, h, prior


def _solar_nominal():
    e2 = SUN
    e1 = np.cross(e2, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=1)


def test_tuning_finds_the_measurement_sigma_and_the_eps_factor():
    model = MotionModel("solar", lam=0.16, mu=-0.45, xi=0.01)
    env = _env()
    t, h, prior = _case(model, env, _solar_nominal(), np.zeros(3))
    tuned = tuning.tune_noise(model, env, t, h, prior, _base(), k=1)
    assert abs(tuned.noise.sigma_meas / SIGMA_TRUE - 1.0) < 0.15
    assert abs(np.log10(tuned.factor / EPS_TRUE_FACTOR)) < 1.0  # within a decade
    assert tuned.runs <= tuning.MAX_TUNING_RUNS
    # the likelihood at the tuned noise beats the preset's by a wide margin
    paper = kalman.ekf(model, env, t, h, prior, _base())
    assert tuned.filtered.loglik() > paper.loglik() + 50.0


def test_loglik_against_direct_evaluation():
    model = MotionModel("solar", lam=0.16, mu=-0.45, xi=0.01)
    env = _env()
    t, h, prior = _case(model, env, _solar_nominal(), np.zeros(3))
    noise = tuning.scaled_noise(_base(), model.kind, 30.0, 0.5)
    res = kalman.ekf(model, env, t, h, prior, noise)
    # S_n rebuilt from the stored innovation ν_n and NIS: ln det S_n is what the filter used;
    # check ℓ(scale) against the closed form and the best scale against a scan
    ok = np.isfinite(res.nis)
    for scale in (0.3, 1.0, 4.0):
        direct = -0.5 * np.sum(res.logdet_s[ok] + 3 * np.log(scale) + res.nis[ok] / scale
                               + 3 * np.log(2 * np.pi))  # fmt: skip
        assert np.isclose(res.loglik(scale), direct, rtol=1e-12)
    scan = np.exp(np.linspace(-3, 3, 2001)) * res.best_scale()
    best = scan[int(np.argmax([res.loglik(c) for c in scan]))]
    assert np.isclose(best, res.best_scale(), rtol=5e-3)
    # a scale that is no variance factor (a run whose S_n lost definiteness) has no likelihood
    for scale in (0.0, -1.0, float("nan")):
        assert res.loglik(scale) == -np.inf
