"""The filter's per-step shortcuts against the general routines they replace.

The EKF (12) inverts its 3 × 3 innovation covariance S_n by cofactors, builds [v]×, exp([φ]×)
and log of one vector or matrix on floats and refills its Jacobian buffers in place; here each
is compared with numpy's LU (``inv``, ``slogdet``), scipy's rotations and a fresh matrix, and
the whole filter with a plain loop of (12) on LU solves, scipy rotations and fresh matrices.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estimator.astro.frames import matrix_to_rotvec, skew
from estimator.dynamics.models import flow
from estimator.estimation.kalman import (
    Prior,
    _block_jacobian,
    _innovation_inverse,
    _reset_jacobian,
    _rotation,
    _rotation_log,
    _skew,
    ekf,
    field_at_grid,
    measurement_jacobian,
    mounted_measurement_jacobian,
)
from estimator.estimation.layout import StateLayout
from tests.synthetic_kalman import synthetic_case

RNG = np.random.default_rng(11)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 3e-9, 1e-7, 1e-4, 0.3, 2.0, 3.1])
def test_rotation_matches_scipy(angle):
    for _ in range(20):
        axis = RNG.normal(size=3)
        phi = angle * axis / np.linalg.norm(axis)
        np.testing.assert_allclose(
            _rotation(phi), Rotation.from_rotvec(phi).as_matrix(), rtol=0, atol=2e-15
        )


@pytest.mark.parametrize("angle", [0.0, 1e-9, 5e-7, 1e-4, 0.3, 2.0, np.pi - 0.02, np.pi - 1e-3])
def test_rotation_log_matches_scipy(angle):
    for _ in range(20):
        axis = RNG.normal(size=3)
        phi = angle * axis / np.linalg.norm(axis)
        m = Rotation.from_rotvec(phi).as_matrix()
        # the skew part loses digits as sin(angle) → 0 near π (where the quaternion takes over)
        atol = 5e-14 / max(np.sin(angle), 0.01)
        np.testing.assert_allclose(_rotation_log(m), phi, rtol=0, atol=atol)
        np.testing.assert_allclose(_rotation_log(m), matrix_to_rotvec(m), rtol=0, atol=atol / 10)


def test_skew_matches_the_cross_product():
    v, w = RNG.normal(size=3), RNG.normal(size=3)
    np.testing.assert_allclose(_skew(v) @ w, np.cross(v, w), rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(_skew(v), skew(v))


def _innovation_covariance(n_state: int) -> tuple[np.ndarray, np.ndarray]:
    """B P Bᵀ (3, 3) of a random filter state with the scales of the samples, and K_n."""
    sig = np.r_[[3e-3] * 3, [1e-5] * 3, [1e-7] * (n_state - 9), [40.0] * 3]
    c = RNG.normal(size=(n_state, n_state))
    corr = np.corrcoef(c @ c.T + n_state * np.eye(n_state))
    p = corr * np.outer(sig, sig)
    h = RNG.normal(size=3) * 3e4
    _, b = measurement_jacobian(np.eye(3), h, StateLayout(n_state - 9))
    return b @ p @ b.T, RNG.uniform(20.0, 300.0) ** 2 * np.eye(3)


@pytest.mark.parametrize("n_state", [12, 15, 18])
def test_innovation_inverse_matches_lu(n_state):
    for _ in range(50):
        bpb, k = _innovation_covariance(n_state)
        s = 0.5 * (bpb + k + (bpb + k).T)
        s_inv, logdet = _innovation_inverse(bpb, k)
        cond, lu = np.linalg.cond(s), np.linalg.inv(s)
        atol = cond * 1e-15 * np.linalg.norm(lu, 2)
        np.testing.assert_allclose(s_inv, lu, rtol=0, atol=atol)
        np.testing.assert_allclose(s_inv @ s, np.eye(3), rtol=0, atol=cond * 1e-15)
        assert logdet == pytest.approx(np.linalg.slogdet(s)[1], rel=1e-14)


def test_innovation_inverse_of_a_diverged_filter_is_that_of_lu():
    zero = np.zeros((3, 3))
    with pytest.raises(np.linalg.LinAlgError):
        _innovation_inverse(np.ones((3, 3)), zero)  # singular: np.linalg.solve raised too
    huge = np.diag([1e120, 2e120, 3e120])  # det overflows; slogdet does not
    s_inv, logdet = _innovation_inverse(huge, zero)
    np.testing.assert_allclose(s_inv, np.linalg.inv(huge), rtol=1e-15)
    assert logdet == pytest.approx(np.linalg.slogdet(huge)[1], rel=1e-15)
    s_inv, logdet = _innovation_inverse(np.full((3, 3), np.nan), zero)
    assert np.isnan(logdet) and np.all(np.isnan(s_inv))


def test_refilled_buffers_equal_fresh_matrices():
    n = 18
    mounted = StateLayout(6, has_mounting=True)
    g = Rotation.from_rotvec(RNG.normal(size=3)).as_matrix()
    h = RNG.normal(size=3) * 3e4
    b = mounted_measurement_jacobian(g, h, np.array([1e-3, -2e-3, 5e-4]), mounted)[1].copy()
    for _ in range(3):  # refills change only the blocks that depend on the state
        mu = RNG.normal(size=3) * 1e-2
        g = Rotation.from_rotvec(RNG.normal(size=3)).as_matrix()
        fresh = mounted_measurement_jacobian(g, h, mu, mounted)
        again = mounted_measurement_jacobian(g, h, mu, mounted, out=b)
        np.testing.assert_array_equal(again[0], fresh[0])
        np.testing.assert_array_equal(b, fresh[1])
    b = measurement_jacobian(g, h, StateLayout(6))[1].copy()
    for _ in range(3):
        g = Rotation.from_rotvec(RNG.normal(size=3)).as_matrix()
        np.testing.assert_array_equal(
            measurement_jacobian(g, h, StateLayout(6), b)[1],
            measurement_jacobian(g, h, StateLayout(6))[1],
        )
    a = np.eye(n)
    r = np.eye(n)
    for _ in range(3):
        phi = RNG.normal(size=(15, 15))
        dtheta = RNG.normal(size=3) * 1e-3
        np.testing.assert_array_equal(_block_jacobian(phi, n, a), _block_jacobian(phi, n))
        np.testing.assert_array_equal(
            _reset_jacobian(dtheta, mounted, r), _reset_jacobian(dtheta, mounted)
        )


def _plain_ekf(case, h):
    """(12) as written in docs/kalman.md, 12 states: LU solves, scipy's exp, fresh matrices."""
    model, env, t, noise = case.model, case.env, case.t, case.noise
    g, omega, params, bias, p = (np.array(v, dtype=float) for v in case.prior)
    x = np.r_[omega, params, bias]
    big_l, big_k = noise.process_noise(), noise.measurement_noise()
    field = field_at_grid(env, t)
    out = []
    run = 0
    for n in range(len(t)):
        if n > 0:
            g, x[0:3], phi = flow(model, env, t[n - 1], t[n], g, x[0:3], x[3:6])
            a = np.eye(12)
            a[:9, :9] = phi
            p = a @ p @ a.T + big_l
            p = 0.5 * (p + p.T)
        if np.isnan(h[n]).any():
            out.append((g, x.copy(), p, np.nan, np.nan))
            continue
        h_model = g.T @ field[n]
        b = np.zeros((3, 12))
        b[:, 0:3] = np.cross(h_model, np.eye(3)).T  # [ĥ]×: column i = ĥ × e_i
        b[:, 9:12] = np.eye(3)
        nu = h[n] - h_model - x[6:9]
        s = b @ p @ b.T + big_k
        s = 0.5 * (s + s.T)
        nis = float(nu @ np.linalg.solve(s, nu))
        logdet = np.linalg.slogdet(s)[1]
        if nis > noise.nis_gate and run < noise.max_rejected_run:
            run += 1
        else:
            run = 0
            c = np.linalg.solve(s, b @ p).T
            dx = c @ nu
            ikb = np.eye(12) - c @ b
            p = ikb @ p @ ikb.T + c @ big_k @ c.T
            g = g @ Rotation.from_rotvec(dx[0:3]).as_matrix()
            x = x + dx[3:]
            r = np.eye(12)
            r[0:3, 0:3] -= 0.5 * np.cross(dx[0:3], np.eye(3)).T
            p = r @ p @ r.T
            p = 0.5 * (p + p.T)
        out.append((g, x.copy(), p, nis, logdet))
    return out


def test_filter_matches_a_plain_loop_of_lu_solves():
    case = synthetic_case(3, hours=1.0, step=60.0)
    h = case.h.copy()
    h[20, 1] += 5000.0  # one outlier: gated
    h[35] = np.nan  # one missing node
    res = ekf(case.model, case.env, case.t, h, Prior(*case.prior), case.noise)
    assert res.n_rejected == 1
    for n, (g, x, p, nis, logdet) in enumerate(_plain_ekf(case, h)):
        if n == 35:
            assert np.isnan(res.nis[n]) and np.isnan(res.logdet_s[n])
        else:
            assert res.nis[n] == pytest.approx(nis, rel=1e-10)
            assert res.logdet_s[n] == pytest.approx(logdet, rel=1e-12)
        np.testing.assert_allclose(res.g[n], g, rtol=0, atol=1e-13)
        np.testing.assert_allclose(np.r_[res.omega[n], res.params[n], res.bias[n]], x, rtol=1e-10)
        scale = np.sqrt(np.outer(np.diag(p), np.diag(p)))
        np.testing.assert_allclose(res.cov[n] / scale, p / scale, rtol=0, atol=1e-12)
