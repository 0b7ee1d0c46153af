"""The 15-state EKF (12) + smoother (13) on the gyrostat model (2) against a synthetic truth.

Truth: the discrete model (11) itself, x_n = F_n(x_{n−1}) ⊕ η_n with F_n from ``models.flow``
(model (2), known q), η_n drawn from the filter's L_n (15 × 15), h_n = g_nᵀ H_n + Δ_n +
N(0, 200 nT), prior drawn from P0. References besides the truth: central finite differences of
the step map and of G_n on the 15-state, the 12-state filter of model (3) (which the gyrostat
filter must reproduce when q = 0 is known exactly), and filterpy's UKF on the same case.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from synthetic_kalman import SIGMA_H, min_scaled_eigenvalue

from estimator.astro.frames import matrix_to_rotvec, rotation_angle_between, rotvec_to_matrix
from estimator.dynamics.models import MotionModel, flow
from estimator.estimation.kalman import (
    NoiseSettings,
    Prior,
    _block_jacobian,
    ekf_smoother,
    measurement_jacobian,
    tangent_size,
)
from estimator.estimation.layout import StateLayout
from estimator.estimation.ukf import ukf_smoother
from simulator.analytic import circular_environment

T0 = np.datetime64("2007-09-22T06:00:00", "ns")
GYRO = MotionModel("gyrostat", lam=0.8, mu=-0.3)
Q_TRUE = np.array([0.179, 0.222, -0.108]) * 1e-3  # the paper's Foton M-3 q, s⁻¹
P_TRUE = np.array([1e-4, -2e-4, 1e-4])  # m/kg
NOISE = NoiseSettings(
    sigma_meas=SIGMA_H,
    q_attitude=1e-10,
    q_omega=1e-14,
    q_params=(1e-14,) * 3,
    q_gyrostat=(1e-16,) * 3,
    q_bias=1.0,
)
P0_DIAG = np.array(
    [0.02**2] * 3 + [(5e-5) ** 2] * 3 + [(1e-4) ** 2] * 3 + [(2e-5) ** 2] * 3 + [200.0**2] * 3
)


@dataclasses.dataclass
class Case:
    env: object
    t: np.ndarray
    h: np.ndarray
    g: np.ndarray
    x: np.ndarray  # (K, 12): ω, p, q, Δ
    prior: tuple


def synthetic_case(
    seed: int, hours: float = 2.0, step: float = 30.0, p0_scale: float = 1.0
) -> Case:
    """Model (2), 400 km circular orbit, dipole field; truth with process noise, prior from
    P0 = p0_scale · diag(P0_DIAG)."""
    rng = np.random.default_rng(seed)
    env = circular_environment(T0, hours * 3600.0, step / 2, rho=5e-12)
    t = np.arange(round(hours * 3600 / step) + 1) * step
    k = len(t)
    q_sd = np.sqrt(np.diag(NOISE.process_noise(6)))
    g = np.empty((k, 3, 3))
    x = np.empty((k, 12))
    g[0] = rotvec_to_matrix([0.3, -0.2, 1.0])
    x[0] = np.concatenate([[1e-3, -2e-3, 1.5e-3], P_TRUE, Q_TRUE, [300.0, -150.0, 80.0]])
    for n in range(1, k):
        g1, w1, _ = flow(GYRO, env, t[n - 1], t[n], g[n - 1], x[n - 1, 0:3], x[n - 1, 3:9], False)
        eta = rng.normal(0.0, q_sd)
        g[n] = g1 @ rotvec_to_matrix(eta[0:3])
        x[n] = np.concatenate([w1, x[n - 1, 3:]]) + eta[3:]
    field = env.field[np.rint(t / env.dt).astype(int)]
    h = np.einsum("kji,kj->ki", g, field) + x[:, 9:12] + rng.normal(0.0, SIGMA_H, (k, 3))
    p0_diag = p0_scale * P0_DIAG
    e0 = rng.normal(0.0, np.sqrt(p0_diag))
    prior = (
        g[0] @ rotvec_to_matrix(-e0[0:3]),
        x[0, 0:3] - e0[3:6],
        x[0, 3:9] - e0[6:12],
        x[0, 9:12] - e0[12:15],
        np.diag(p0_diag),
    )
    return Case(env, t, h, g, x, prior)


@pytest.fixture(scope="module")
def gyrostat_runs():
    """Two synthetic gyrostat cases (seeds 21, 22) with their (filtered, smoothed) runs."""
    cases = [synthetic_case(seed) for seed in (21, 22)]
    return [(c, ekf_smoother(GYRO, c.env, c.t, c.h, Prior(*c.prior), NOISE)) for c in cases]


def tangent_error(res, case: Case) -> np.ndarray:
    dtheta = matrix_to_rotvec(np.einsum("kji,kjl->kil", res.g, case.g))
    est = np.concatenate([res.omega, res.params, res.bias], axis=1)
    return np.concatenate([dtheta, case.x - est], axis=1)


def test_fifteen_state_layout_and_jacobians_match_finite_differences(gyrostat_runs):
    assert tangent_size(GYRO) == 15 and NOISE.process_noise(6).shape == (15, 15)
    np.testing.assert_array_equal(np.diag(NOISE.process_noise(6))[9:12], NOISE.q_gyrostat)
    case = gyrostat_runs[0][0]
    g0, w0, prm0, _, _ = case.prior
    t0, t1 = case.t[3], case.t[4]
    _, _, phi = flow(GYRO, case.env, t0, t1, g0, w0, prm0)
    a = _block_jacobian(phi)

    def step(dx: np.ndarray) -> np.ndarray:
        """F_n(x ⊕ δx) on the tangent state about F_n(x) (δθ, ω, p, q; Δ carried)."""
        g1, w1, _ = flow(GYRO, case.env, t0, t1, g0 @ rotvec_to_matrix(dx[0:3]), w0 + dx[3:6],
                         prm0 + dx[6:12], False)  # fmt: skip
        return np.concatenate([matrix_to_rotvec(g_ref.T @ g1), w1, prm0 + dx[6:12], dx[12:15]])

    g_ref, _, _ = flow(GYRO, case.env, t0, t1, g0, w0, prm0, False)
    eps = np.array([1e-6] * 3 + [1e-8] * 3 + [1e-6] * 3 + [1e-8] * 3 + [1.0] * 3)
    fd = np.empty((15, 15))
    for i in range(15):
        d = np.zeros(15)
        d[i] = eps[i]
        fd[:, i] = (step(d) - step(-d)) / (2 * eps[i])
    scale = np.outer(1.0 / eps, eps)  # compare in step-normalized units
    np.testing.assert_allclose(a * scale, fd * scale, atol=1e-6)
    # measurement: B = [[ĥ]×, 0 (ω, p, q), I3]
    field = case.env.field[10]
    h_model, b = measurement_jacobian(g0, field, StateLayout(6))
    np.testing.assert_allclose(h_model, g0.T @ field)
    for i in range(15):
        d = np.zeros(15)
        d[i] = eps[i]

        def meas(dx):
            return (g0 @ rotvec_to_matrix(dx[0:3])).T @ field + dx[12:15]

        fd_i = (meas(d) - meas(-d)) / (2 * eps[i])
        np.testing.assert_allclose(b[:, i], fd_i, atol=1e-6 * np.linalg.norm(field))


def test_smoothed_state_is_accurate_and_q_is_recovered(gyrostat_runs):
    for case, (filtered, smoothed) in gyrostat_runs:
        # one measurement resolves the attitude (across the field) to about σ_h / |H| rad;
        # three more unknowns (q, correlated with the attitude) than model (3): < ½ of it
        level = SIGMA_H / np.linalg.norm(case.env.field, axis=1).mean()
        err = rotation_angle_between(smoothed.g, case.g)
        assert np.sqrt(np.mean(err**2)) < level / 2
        err_f = rotation_angle_between(filtered.g, case.g)
        assert np.sqrt(np.mean(err**2)) < 0.5 * np.sqrt(np.mean(err_f**2))
        w_err = np.linalg.norm(smoothed.omega - case.x[:, 0:3], axis=1)
        assert np.sqrt(np.mean(w_err**2)) < 1e-5
        q_err = smoothed.params[:, 3:6] - case.x[:, 6:9]
        q_sig = smoothed.sigma[:, 9:12]
        assert np.all(np.abs(q_err) < 3 * q_sig)
        # the data determine q far better than the prior (σ 2e-5 s⁻¹) did
        assert np.all(q_sig < 0.2 * np.sqrt(P0_DIAG[9:12]))
        assert filtered.n_rejected == 0


def test_fifteen_state_covariance_is_honest_and_positive_definite(gyrostat_runs):
    nees_means = []
    for case, (filtered, smoothed) in gyrostat_runs:
        e = tangent_error(smoothed, case)
        z = np.abs(e[:, 0:3]) / smoothed.sigma[:, 0:3]
        assert np.mean(np.all(z < 3.0, axis=1)) >= 0.95
        nees_means.append(np.mean(np.einsum("ki,kij,kj->k", e, np.linalg.inv(smoothed.cov), e)))
        assert 3 * 0.8 < np.nanmean(filtered.nis) < 3 * 1.25
        for cov in (filtered.cov, filtered.cov_pred, smoothed.cov):
            np.testing.assert_array_equal(cov, np.swapaxes(cov, 1, 2))
            assert min_scaled_eigenvalue(cov) > 0
    assert all(15 / 2.5 < m < 15 * 2 for m in nees_means), nees_means


def test_with_q_known_to_be_zero_the_gyrostat_filter_is_the_filter_of_model_3(gyrostat_runs):
    case = gyrostat_runs[0][0]
    g0, w0, prm0, d0, p0 = case.prior
    uncontrolled = MotionModel("uncontrolled", lam=GYRO.lam, mu=GYRO.mu)
    keep = np.r_[0:9, 12:15]
    f3, s3 = ekf_smoother(uncontrolled, case.env, case.t, case.h,
                          Prior(g0, w0, prm0[:3], d0, p0[np.ix_(keep, keep)]), NOISE)  # fmt: skip
    p0_known = p0.copy()
    p0_known[9:12, 9:12] = np.eye(3) * 1e-30  # q = 0 known to 1e-15 s⁻¹
    exact = dataclasses.replace(NOISE, q_gyrostat=(0.0,) * 3)
    prm_zero_q = np.concatenate([prm0[:3], np.zeros(3)])
    f6, s6 = ekf_smoother(
        GYRO, case.env, case.t, case.h, Prior(g0, w0, prm_zero_q, d0, p0_known), exact
    )
    for r3, r6 in ((f3, f6), (s3, s6)):
        assert rotation_angle_between(r3.g, r6.g).max() < 1e-9
        np.testing.assert_allclose(r6.omega, r3.omega, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r6.params[:, :3], r3.params, rtol=0, atol=1e-10)
        np.testing.assert_allclose(r6.sigma[:, keep], r3.sigma, rtol=1e-6)


def test_ukf_agrees_with_the_ekf_on_the_gyrostat():
    """From a tight prior (as tests/test_ukf_against_ekf.py) the smoothed states agree."""
    case = synthetic_case(23, hours=1.0, step=60.0, p0_scale=0.1)
    _, ekf_s = ekf_smoother(GYRO, case.env, case.t, case.h, Prior(*case.prior), NOISE)
    _, ukf_s = ukf_smoother(GYRO, case.env, case.t, case.h, Prior(*case.prior), NOISE)
    sig = ekf_s.sigma
    assert np.all(rotation_angle_between(ukf_s.g, ekf_s.g) < 0.2 * sig[:, 0:3].min(axis=1))
    assert np.all(np.abs(ukf_s.params - ekf_s.params) < 0.2 * sig[:, 6:12])
    np.testing.assert_allclose(ukf_s.sigma, sig, rtol=0.15)
    assert ukf_s.params.shape == (len(case.t), 6) and ukf_s.cov.shape[1:] == (15, 15)
