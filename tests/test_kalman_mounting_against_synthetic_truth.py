"""The magnetometer mounting μ in the filter's state, against a synthetic truth whose sensor is
turned by a known μ: the discrete model (11) with process noise (``synthetic_kalman``), the
pseudo-measurements h = R(μ)ᵀ gᵀH + Δ + noise (docs/kalman.md, *The mounting in the state*)."""

import numpy as np
from synthetic_kalman import attitude_error, synthetic_case

from estimator.astro.frames import rotvec_to_matrix
from estimator.estimation.kalman import Prior, ekf, smooth

MU_TRUE = np.radians([2.0, -1.5, 1.0])  # body axes
PRIOR_SD = np.radians(3.0)


def _mounted_case():
    case = synthetic_case(11, hours=3.0, step=60.0)
    h_body = case.h - case.bias  # gᵀH + noise (isotropic: turning it keeps its law)
    case.h = h_body @ rotvec_to_matrix(MU_TRUE) + case.bias  # rows: (R(μ)ᵀ v)ᵀ = vᵀ R(μ)
    return case


def test_mounting_in_the_state_is_recovered_within_its_sigma():
    case = _mounted_case()
    prior_cov = PRIOR_SD**2 * np.eye(3)
    prior = Prior(*case.prior, mounting_cov=prior_cov)
    filt = ekf(case.model, case.env, case.t, case.h, prior, case.noise)
    sm = smooth(case.model, case.env, filt, case.noise)
    assert sm.mounting is not None and sm.cov.shape[1:] == (15, 15)
    mu_sd = np.sqrt(np.diag(sm.cov[0])[-3:])
    z = (sm.mounting[0] - MU_TRUE) / mu_sd
    assert np.all(np.abs(z) < 3.5), z
    assert np.all(mu_sd < 0.3 * PRIOR_SD), np.degrees(mu_sd)  # the data determine μ here
    e = attitude_error(sm, case)
    sd = np.sqrt(np.einsum("kii->ki", sm.cov[:, :3, :3]))
    assert np.mean(np.abs(e) < 3 * sd) > 0.95
    assert np.degrees(np.sqrt(np.mean(np.sum(e**2, axis=1)))) < 0.3


def test_without_the_mounting_in_the_state_the_error_is_the_mounting():
    case = _mounted_case()
    sm = smooth(
        case.model,
        case.env,
        ekf(case.model, case.env, case.t, case.h, Prior(*case.prior), case.noise),
        case.noise,
    )
    rms = np.degrees(np.sqrt(np.mean(np.sum(attitude_error(sm, case) ** 2, axis=1))))
    assert rms > 1.0  # what the test above removes
