"""The shared decimated runs of the model choice (``tuning.Memo``) against the same searches
with every run made afresh: the same gains, noise and likelihoods, with fewer filter runs.

Truth: the discrete solar model (5) with ξ = 0.01 s⁻¹ (``synthetic_kalman.controlled_truth``);
the search starts from ξ = 0.02 s⁻¹, so that the coordinate ascent moves and makes its second
pass (which revisits the gains of the first).
"""

import dataclasses

import numpy as np
import pytest
from synthetic_kalman import T0, controlled_truth

from estimator.dynamics.models import MotionModel
from estimator.estimation import kalman, tuning
from estimator.estimation.choices import EPS_FACTOR
from estimator.estimation.kalman import NoiseSettings
from simulator.analytic import circular_environment

SUN = np.array([0.3, 0.9, 0.3]) / np.linalg.norm([0.3, 0.9, 0.3])
K = 6  # decimation of the tuning runs


def _case():
    env = circular_environment(
        T0, 3 * 3600.0, 30.0, rho=5e-12, sun_G=SUN, inclination_rad=np.radians(99)
    )
    base = NoiseSettings.paper_solar()
    base = dataclasses.replace(base, q_params=tuple(np.asarray(base.q_params) * EPS_FACTOR))
    e1 = np.cross(SUN, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    g_nom = np.stack([e1, SUN, np.cross(e1, SUN)], axis=1)
    truth = MotionModel("solar", lam=0.16, mu=-0.45, xi=0.01)
    t, g, h, rng = controlled_truth(truth, env, g_nom, np.zeros(3), base, seed=5)
    h = h + rng.normal(0.0, 150.0, h.shape)
    p0 = np.diag(np.r_[np.full(3, 0.02**2), np.full(3, 1e-4**2), np.full(3, 1e-6**2),
                       np.full(3, 500.0**2)])  # fmt: skip
    prior = kalman.Prior(g0=g[0], omega0=np.zeros(3), params0=np.zeros(3), bias0=np.zeros(3), p0=p0)
    return env, t, h, prior, base


@pytest.fixture(scope="module")
def case():
    env, t, h, prior, base = _case()
    model = MotionModel("solar", lam=0.16, mu=-0.45, xi=0.02)
    first = tuning.tune_noise(model, env, t, h, prior, base, k=K)
    return model, env, t, h, prior, first


def _counting(monkeypatch) -> list[int]:
    """Count the forward filters the tuning really runs."""
    calls = [0]
    ekf = kalman.ekf

    def counted(*args, **kwargs):
        calls[0] += 1
        return ekf(*args, **kwargs)

    monkeypatch.setattr(tuning.kalman, "ekf", counted)
    return calls


def _search(case, memo):
    model, env, t, h, prior, first = case
    gains, runs = tuning.best_gains(model, env, t, h, prior, first, 1, memo=memo)
    start = float(np.log10(first.factor))
    tuned = tuning.tune_noise(model, env, t, h, prior, first.base, start, K, first.scale, memo=memo)
    return gains, runs, tuned


def test_shared_runs_against_fresh_runs(case, monkeypatch):
    calls = _counting(monkeypatch)
    fresh_gains, fresh_runs, fresh = _search(case, None)
    fresh_calls = calls[0]
    calls[0] = 0
    gains, runs, tuned = _search(case, {})
    assert np.array_equal(gains.gains, fresh_gains.gains)
    assert not np.array_equal(gains.gains, case[0].gains)  # the search moved: two passes
    assert runs == fresh_runs  # the search's evaluations, whether run or remembered
    assert (tuned.factor, tuned.scale, tuned.loglik, tuned.runs) == (
        fresh.factor,
        fresh.scale,
        fresh.loglik,
        fresh.runs,
    )
    assert tuned.evaluations == fresh.evaluations
    assert np.array_equal(tuned.filtered.g, fresh.filtered.g)
    # the second pass of the gains and the start of the tuning are runs already made
    assert calls[0] < fresh_calls - 5


def test_memo_keys_tell_runs_apart(case):
    """A memo shared by different data or decimations never answers for the other."""
    model, env, t, h, prior, first = case
    memo: tuning.Memo = {}
    a = tuning.profile(tuning._Runner(model, env, t, h, prior, first.base, K, memo), 0.0, 1.0)
    h2 = h + 300.0
    b = tuning.profile(tuning._Runner(model, env, t, h2, prior, first.base, K, memo), 0.0, 1.0)
    c = tuning.profile(tuning._Runner(model, env, t, h, prior, first.base, 3, memo), 0.0, 1.0)
    assert len(memo) == 3 and a != b and a != c
    fresh = tuning.profile(tuning._Runner(model, env, t, h2, prior, first.base, K), 0.0, 1.0)
    assert b == fresh
