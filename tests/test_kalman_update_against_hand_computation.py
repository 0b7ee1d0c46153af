"""One measurement update of the multiplicative EKF (12) against a computation done here by hand.

The filter's tangent state is (δθ, ω, params, Δ) with the body-frame right perturbation
g_true = ĝ exp([δθ]×) (docs/method.md §11). After the update the reference attitude moves,
ĝ⁺ = ĝ exp([δθ̂]×), and the covariance must be re-expressed about it: δθ⁺ = log(exp(−δθ̂) exp(δθ)),
whose Jacobian at δθ = δθ̂ is computed here by finite differences of scipy rotations (not the
filter's ``I − ½[δθ̂]×``). The measurement Jacobian is a finite difference of (ĝ exp(δθ))ᵀ H.
From a wide prior (0.25 rad) the reset changes the attitude covariance by tens of percent, so a
filter that dropped it — or used a wrong sign — fails here, while its first-order form stays
within the O(|δθ̂|²) tolerance.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from estimator.dynamics.models import MotionModel
from estimator.estimation.kalman import NoiseSettings, Prior, ekf
from simulator.analytic import circular_environment

T0 = np.datetime64("2007-03-21T12:00:00", "ns")


def _exp(v: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(v).as_matrix()


def _log(m: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(m).as_rotvec()


def _hand_update(g0, x0, p0, field, h, r):
    """Joseph-form update with finite-difference Jacobians and the exact reset, 12 states."""
    n = len(x0) + 3
    bias = x0[6:9]

    def model_h(dtheta):
        return (g0 @ _exp(dtheta)).T @ field

    b = np.zeros((3, n))
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1e-7
        b[:, i] = (model_h(e) - model_h(-e)) / 2e-7
    b[:, n - 3 :] = np.eye(3)
    nu = h - model_h(np.zeros(3)) - bias
    s = b @ p0 @ b.T + r
    k = p0 @ b.T @ np.linalg.inv(s)
    dx = k @ nu
    ikb = np.eye(n) - k @ b
    p_post = ikb @ p0 @ ikb.T + k @ r @ k.T
    a = dx[0:3]
    jac = np.eye(n)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1e-6
        plus = _log(_exp(-a) @ _exp(a + e))
        minus = _log(_exp(-a) @ _exp(a - e))
        jac[0:3, i] = (plus - minus) / 2e-6
    return g0 @ _exp(a), jac @ p_post @ jac.T, p_post, a


def test_update_and_attitude_reset_match_the_hand_computation():
    env = circular_environment(T0, 600.0, 10.0)
    model = MotionModel("uncontrolled", lam=0.8, mu=-0.3)
    rng = np.random.default_rng(7)
    g0 = _exp(rng.normal(0.0, 1.0, 3))
    omega0 = np.array([1e-3, -5e-4, 2e-4])
    params0 = np.zeros(3)
    bias0 = np.array([50.0, -20.0, 10.0])
    sig = np.r_[[0.25] * 3, [1e-4] * 3, [1e-4] * 3, [30.0] * 3]
    corr = np.eye(12)
    corr[0, 1] = corr[1, 0] = 0.3
    corr[2, 9] = corr[9, 2] = -0.2
    p0 = corr * np.outer(sig, sig)
    noise = NoiseSettings(sigma_meas=20.0, nis_gate=np.inf)
    field = env.field[0]
    g_true = g0 @ _exp(np.array([0.2, -0.15, 0.12]))
    h = np.full((2, 3), np.nan)
    h[0] = g_true.T @ field + bias0
    t_grid = np.array([0.0, 20.0])

    res = ekf(model, env, t_grid, h, Prior(g0, omega0, params0, bias0, p0), noise)

    x0 = np.r_[omega0, params0, bias0]
    r = noise.measurement_noise()
    g_hand, p_hand, p_no_reset, a = _hand_update(g0, x0, p0, field, h[0], r)
    assert np.linalg.norm(a) > 0.15  # a large correction: the reset matters
    np.testing.assert_allclose(res.g[0], g_hand, atol=1e-5)
    att = slice(0, 3)
    scale = np.linalg.norm(p_hand[att, att])
    err = np.linalg.norm(res.cov[0][att, att] - p_hand[att, att]) / scale
    without = np.linalg.norm(p_no_reset[att, att] - p_hand[att, att]) / scale
    # the exact reset vs none: O(|a|/2) apart; the filter's first-order form is within O(|a|²)
    assert without > 0.08
    assert err < 0.4 * without, (err, without)
    # and it is exactly the documented first-order form I − ½[δθ̂]× applied to the Joseph update
    first_order = np.eye(3) - 0.5 * np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    expected = first_order @ p_no_reset[att, att] @ first_order.T
    np.testing.assert_allclose(res.cov[0][att, att], expected, rtol=1e-4, atol=1e-4 * scale)
    # the rest of the covariance (ω, params, Δ blocks) is the plain Joseph update
    rest = slice(3, 12)
    np.testing.assert_allclose(res.cov[0][rest, rest], p_hand[rest, rest], rtol=1e-6, atol=1e-20)
