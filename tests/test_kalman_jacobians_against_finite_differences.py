"""Measurement Jacobian B of (12), the attitude-reset Jacobian and the noise defaults."""

import numpy as np
import pytest
from scipy.stats import chi2

from estimator.astro.frames import matrix_to_rotvec, rotvec_to_matrix
from estimator.estimation.kalman import (
    N_STATE,
    NoiseSettings,
    _reset_jacobian,
    measurement_jacobian,
    mounted_measurement_jacobian,
)
from estimator.estimation.layout import StateLayout

RNG = np.random.default_rng(7)
G = rotvec_to_matrix(RNG.normal(size=3))
H = np.array([21000.0, -8000.0, 35000.0])  # Greenwich field, nT


def measurement(dx: np.ndarray) -> np.ndarray:
    """G(x̂ ⊕ δx) = (ĝ exp(δθ))ᵀ H + Δ̂ + δΔ (Δ̂ = 0 here)."""
    return (G @ rotvec_to_matrix(dx[0:3])).T @ H + dx[9:12]


def test_measurement_jacobian_matches_central_differences():
    h_model, b = measurement_jacobian(G, H)
    np.testing.assert_allclose(h_model, G.T @ H)
    fd = np.empty((3, N_STATE))
    for i, eps in enumerate([1e-6] * 3 + [1.0] * 9):
        d = np.zeros(N_STATE)
        d[i] = eps
        fd[:, i] = (measurement(d) - measurement(-d)) / (2 * eps)
    np.testing.assert_allclose(b, fd, rtol=0, atol=1e-6 * np.linalg.norm(H))


def test_reset_jacobian_matches_the_error_after_the_reset():
    # error after ĝ ← ĝ exp(a): e⁺(e) = log(exp(−a) exp(e)); its derivative at e = a
    a = np.array([0.01, -0.02, 0.015])
    fd = np.empty((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = 1e-7
        ep = matrix_to_rotvec(rotvec_to_matrix(-a) @ rotvec_to_matrix(a + d))
        em = matrix_to_rotvec(rotvec_to_matrix(-a) @ rotvec_to_matrix(a - d))
        fd[:, i] = (ep - em) / 2e-7
    r = _reset_jacobian(a)
    np.testing.assert_allclose(r[0:3, 0:3], fd, atol=np.dot(a, a))  # first order in |a|
    np.testing.assert_array_equal(r[3:, 3:], np.eye(N_STATE - 3))


def test_paper_noise_converted_from_integration_units():
    # §2: [ω] = 10⁻³ s⁻¹, [p] = cm/kg with E = 10¹⁰ and v in km/s (= 10⁻² m/kg),
    # [ε] = 10⁻⁶ s⁻²; the paper's L_n diagonal (10⁻⁵ or 10⁻⁶) is in their squares.
    unc = NoiseSettings.paper_uncontrolled()
    assert unc.sigma_meas == 224.0
    np.testing.assert_allclose(
        np.diag(unc.process_noise()),
        [1e-5] * 3 + [1e-5 * (1e-3) ** 2] * 3 + [1e-5 * (1e-2) ** 2] * 3 + [11.0**2] * 3,
    )
    orb = NoiseSettings.paper_orbital()
    np.testing.assert_allclose(
        np.diag(orb.process_noise()),
        [1e-6] * 3 + [1e-6 * (1e-3) ** 2] * 3 + [1e-6 * (1e-6) ** 2] * 3 + [5.0**2] * 3,
    )
    assert NoiseSettings.paper_solar() == orb
    np.testing.assert_allclose(NoiseSettings.paper_yes2().q_attitude, 4e-6)
    np.testing.assert_allclose(unc.measurement_noise(), 224.0**2 * np.eye(3))
    assert unc.nis_gate == pytest.approx(chi2.ppf(0.9999, 3), rel=1e-6)


def test_bad_noise_settings_are_refused():
    with pytest.raises(ValueError, match="≥ 0"):
        NoiseSettings(q_params=(1.0, -1.0, 1.0)).process_noise()
    with pytest.raises(ValueError, match="sigma_meas"):
        NoiseSettings(sigma_meas=0.0).measurement_noise()


def test_mounted_measurement_jacobian_matches_central_differences():
    # G(x) = R(μ)ᵀ (g exp(δθ))ᵀ H + Δ with the mounting μ last in the state, μ additive
    mu = np.radians([2.0, -1.5, 2.5])
    n = N_STATE + 3

    def mounted(dx: np.ndarray) -> np.ndarray:
        h_body = (G @ rotvec_to_matrix(dx[0:3])).T @ H
        return rotvec_to_matrix(mu + dx[12:15]).T @ h_body + dx[9:12]

    h_model, b = mounted_measurement_jacobian(G, H, mu, StateLayout(3, has_mounting=True))
    np.testing.assert_allclose(h_model, mounted(np.zeros(n)), rtol=1e-12)
    fd = np.empty((3, n))
    for i, eps in enumerate([1e-6] * 3 + [1.0] * 9 + [1e-6] * 3):
        d = np.zeros(n)
        d[i] = eps
        fd[:, i] = (mounted(d) - mounted(-d)) / (2 * eps)
    np.testing.assert_allclose(b, fd, rtol=0, atol=1e-6 * np.linalg.norm(H))
