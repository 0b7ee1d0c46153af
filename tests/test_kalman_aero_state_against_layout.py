"""The aerodynamic p in the controlled filters' state (augment.with_aero): where its prior and
its random walk go in the 18-state tangent (δθ, ω, ε, q0, p, Δ), and its prior σ against the
Foton's drawn-population geometry (docs/estimate.md, *The aerodynamic moment*)."""

import numpy as np
import pytest

from estimator.dynamics.models import MotionModel
from estimator.estimation import augment, kalman
from estimator.estimation.kalman import NoiseSettings, Prior
from estimator.estimation.tuning import scaled_noise
from estimator.spacecraft import Spacecraft


def test_process_noise_places_the_aero_walk_after_q0():
    noise = NoiseSettings(q_gyrostat=(1.0, 2.0, 3.0), q_aero=(4.0, 5.0, 6.0), q_bias=7.0)
    q = np.diag(noise.process_noise(9))
    assert q.shape == (18,)
    np.testing.assert_array_equal(q[9:12], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(q[12:15], [4.0, 5.0, 6.0])
    np.testing.assert_array_equal(q[15:], [7.0] * 3)
    # the tuning's factor and common scale leave it alone, its decimation does not
    tuned = scaled_noise(noise, "orbital", factor=100.0, scale=50.0, l_mult=3.0)
    np.testing.assert_allclose(tuned.q_aero, [12.0, 15.0, 18.0])
    with pytest.raises(ValueError, match="3, 6 or 9"):
        noise.process_noise(12)


def test_with_aero_keeps_the_prior_and_adds_p():
    sc = Spacecraft("foton", lam=2700 / 4300, mu=(4100 - 4300) / 2700, ballistic_coefficient=0.0017)
    model = MotionModel("orbital", sc.lam, sc.mu, xi=0.01, wheels=True)
    n = kalman.tangent_size(model)
    rng = np.random.default_rng(3)
    a = rng.normal(size=(n, n))
    p0 = a @ a.T
    prior = Prior(np.eye(3), np.zeros(3), np.arange(6.0), np.zeros(3), p0)
    aero, out = augment.with_aero(model, prior, sc)
    assert aero.aero and aero.n_params == 9 and kalman.tangent_size(aero) == n + 3
    keep = np.r_[0:12, 15:18]
    np.testing.assert_array_equal(out.p0[np.ix_(keep, keep)], p0)
    np.testing.assert_array_equal(out.p0[12:15, keep], 0.0)
    np.testing.assert_array_equal(out.params0, np.r_[np.arange(6.0), np.zeros(3)])
    # σ_p = c r_cp / (λ r_g²): the Foton's p = m c r_cp / I1 = 6400·0.0017·0.07 / 2700
    sd = np.sqrt(out.p0[12, 12])
    assert sd == pytest.approx(augment.aero_prior_sd(sc, model))
    assert 6400 * 0.0017 * 0.07 / 2700 < sd < 3 * 6400 * 0.0017 * 0.07 / 2700
