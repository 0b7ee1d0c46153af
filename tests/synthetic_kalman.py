"""Synthetic truth for the filter tests: the discrete model (11) itself, drawn with process noise.

x_n = F_n(x_{n−1}) ⊕ η_n with η_n from the same L_n the filter uses, h_n = g_nᵀ H_n + Δ_n +
N(0, 200 nT), and the prior drawn from P0 — a correct filter/smoother must be accurate *and*
statistically consistent with it ((11)–(13), docs/method.md §7). Plain functions; the cases
the tests share are built once per session in ``conftest.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator.astro.frames import matrix_to_rotvec, rotvec_to_matrix
from estimator.dynamics.models import MotionModel, flow
from estimator.estimation.kalman import KalmanResult, NoiseSettings, Prior, ekf_smoother
from simulator.analytic import circular_environment

T0 = np.datetime64("2007-03-21T12:00:00", "ns")
SIGMA_H = 200.0  # nT, noise on the pseudo-measurements
NOISE = NoiseSettings(
    sigma_meas=SIGMA_H, q_attitude=1e-10, q_omega=1e-14, q_params=(1e-14,) * 3, q_bias=1.0
)
P0_DIAG = np.array([0.03**2] * 3 + [(1e-4) ** 2] * 3 + [(1e-4) ** 2] * 3 + [200.0**2] * 3)


@dataclass
class Case:
    model: MotionModel
    env: object
    t: np.ndarray
    h: np.ndarray
    g: np.ndarray
    omega: np.ndarray
    params: np.ndarray
    bias: np.ndarray
    prior: tuple
    noise: NoiseSettings


def synthetic_case(
    seed: int,
    hours: float = 2.0,
    step: float = 30.0,
    g_init=None,
    omega_init=(1e-3, -2e-3, 1.5e-3),
    noise: NoiseSettings = NOISE,
    p0_diag: np.ndarray = P0_DIAG,
) -> Case:
    """Uncontrolled model (3), 400 km circular orbit, dipole field; truth with process noise."""
    rng = np.random.default_rng(seed)
    env = circular_environment(T0, hours * 3600.0, step / 2, rho=5e-12)
    model = MotionModel("uncontrolled", lam=0.8, mu=-0.3)
    t = np.arange(round(hours * 3600 / step) + 1) * step
    k = len(t)
    q_sd = np.sqrt(np.diag(noise.process_noise()))
    g = np.empty((k, 3, 3))
    x = np.empty((k, 9))  # ω, p, Δ
    g[0] = rotvec_to_matrix([0.3, -0.2, 1.0]) if g_init is None else g_init
    x[0] = np.concatenate([omega_init, [1e-4, -2e-4, 1e-4], [300.0, -150.0, 80.0]])
    for n in range(1, k):
        g1, w1, _ = flow(model, env, t[n - 1], t[n], g[n - 1], x[n - 1, 0:3], x[n - 1, 3:6], False)
        eta = rng.normal(0.0, q_sd)
        g[n] = g1 @ rotvec_to_matrix(eta[0:3])
        x[n] = np.concatenate([w1, x[n - 1, 3:9]]) + eta[3:]
    field = env.field[np.rint(t / env.dt).astype(int)]  # H at the nodes, not the code under test
    h = np.einsum("kji,kj->ki", g, field) + x[:, 6:9]
    h += rng.normal(0.0, SIGMA_H, h.shape)
    e0 = rng.normal(0.0, np.sqrt(p0_diag))
    prior = (
        g[0] @ rotvec_to_matrix(-e0[0:3]),  # g_true = ĝ0 exp(e0)
        x[0, 0:3] - e0[3:6],
        x[0, 3:6] - e0[6:9],
        x[0, 6:9] - e0[9:12],
        np.diag(p0_diag),
    )
    return Case(model, env, t, h, g, x[:, 0:3], x[:, 3:6], x[:, 6:9], prior, noise)


def run(case: Case) -> tuple[KalmanResult, KalmanResult]:
    return ekf_smoother(case.model, case.env, case.t, case.h, Prior(*case.prior), case.noise)


def attitude_error(res: KalmanResult, case: Case) -> np.ndarray:
    """Body-frame error vectors e with g_true = ĝ exp(e), (K, 3) rad."""
    return matrix_to_rotvec(np.einsum("kji,kjl->kil", res.g, case.g))


def tangent_error(res: KalmanResult, case: Case) -> np.ndarray:
    return np.concatenate(
        [
            attitude_error(res, case),
            case.omega - res.omega,
            case.params - res.params,
            case.bias - res.bias,
        ],
        axis=1,
    )


def min_scaled_eigenvalue(cov: np.ndarray) -> float:
    """Smallest eigenvalue of the correlation matrices (positive ⟺ cov positive definite)."""
    d = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    corr = cov / (d[:, :, None] * d[:, None, :])
    return float(np.linalg.eigvalsh(corr).min())


def controlled_truth(model: MotionModel, env, g_nom, w_nom, noise: NoiseSettings, seed: int):
    """A 3 h controlled truth at 60 s: the discrete model with process noise of ``noise`` from
    a small offset of the nominal (g_nom, w_nom), ε = (1, 3, −1)·10⁻⁸ s⁻², Δ = (50, −40, 20) nT.
    Returns (t, g, h without measurement noise, rng to draw that noise from)."""
    rng = np.random.default_rng(seed)
    t = np.arange(181) * 60.0
    q_sd = np.sqrt(np.diag(noise.process_noise()))
    g = np.empty((len(t), 3, 3))
    g[0] = g_nom @ rotvec_to_matrix([0.01, -0.01, 0.01])
    w, eps = np.array(w_nom, dtype=float), np.array([1e-8, 3e-8, -1e-8])
    for n in range(1, len(t)):
        g1, w, _ = flow(model, env, t[n - 1], t[n], g[n - 1], w, eps, False)
        eta = rng.normal(0.0, q_sd)
        g[n] = g1 @ rotvec_to_matrix(eta[0:3])
        w, eps = w + eta[3:6], eps + eta[6:9]
    bias = np.array([50.0, -40.0, 20.0])
    field = env.field[np.rint(t / env.dt).astype(int)]  # H at the nodes, not the code under test
    return t, g, np.einsum("kji,kj->ki", g, field) + bias, rng
