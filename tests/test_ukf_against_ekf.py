"""filterpy's UKF + unscented RTS smoother and the EKF (12) + smoother (13) on the same case."""

import dataclasses

import numpy as np
import pytest
from synthetic_kalman import P0_DIAG, attitude_error, run, synthetic_case

from estimator.astro.frames import rotation_angle_between
from estimator.estimation.kalman import Prior
from estimator.estimation.ukf import ukf_smoother


def run_ukf(case):
    return ukf_smoother(case.model, case.env, case.t, case.h, Prior(*case.prior), case.noise)


@pytest.fixture(scope="module")
def case():
    return synthetic_case(11, hours=1.0, step=60.0, p0_diag=P0_DIAG * 0.1)


@pytest.fixture(scope="module")
def ukf_run(case):
    return run_ukf(case)


def test_ukf_and_ekf_agree_on_the_synthetic_case(case, ukf_run):
    ekf_f, ekf_s = run(case)
    ukf_f, ukf_s = ukf_run
    sig = ekf_s.sigma
    # smoothed states agree far inside the error bars
    assert np.all(rotation_angle_between(ukf_s.g, ekf_s.g) < 0.15 * sig[:, 0:3].min(axis=1))
    assert np.all(np.abs(ukf_s.omega - ekf_s.omega) < 0.15 * sig[:, 3:6])
    assert np.all(np.abs(ukf_s.params - ekf_s.params) < 0.15 * sig[:, 6:9])
    assert np.all(np.abs(ukf_s.bias - ekf_s.bias) < 0.15 * sig[:, 9:12])
    # and so do the standard deviations, filtered and smoothed
    np.testing.assert_allclose(ukf_s.sigma, ekf_s.sigma, rtol=0.1)
    np.testing.assert_allclose(ukf_f.sigma, ekf_f.sigma, rtol=0.1)
    # the UKF is as honest as the EKF against the truth
    z = np.abs(attitude_error(ukf_s, case)) / ukf_s.sigma[:, 0:3]
    assert np.mean(np.all(z < 3.0, axis=1)) >= 0.95


def test_ukf_and_ekf_are_equally_accurate_from_a_wide_prior():
    case = synthetic_case(12, hours=1.0, step=60.0)
    (_, ekf_s), (_, ukf_s) = run(case), run_ukf(case)
    rms = [np.sqrt(np.mean(rotation_angle_between(r.g, case.g) ** 2)) for r in (ekf_s, ukf_s)]
    assert abs(rms[1] / rms[0] - 1) < 0.2


def test_ukf_rejects_a_spike(case, ukf_run):
    spiked = dataclasses.replace(case, h=case.h.copy())
    spiked.h[30, 0] -= 5000.0
    ukf_f, ukf_s = run_ukf(spiked)
    assert ukf_f.n_rejected == 1 and ukf_f.rejected[30] and ukf_s.n_rejected == 1
    assert ukf_run[0].n_rejected == 0


def test_ukf_refuses_a_prior_with_blocks_it_does_not_estimate():
    case = synthetic_case(3, hours=0.5)
    prior = Prior(*case.prior, mounting_cov=1e-4 * np.eye(3))
    with pytest.raises(ValueError, match="no mounting"):
        ukf_smoother(case.model, case.env, case.t, case.h, prior, case.noise)
