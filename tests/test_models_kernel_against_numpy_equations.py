"""The compiled (numba) right-hand sides against a plain numpy transcription of the paper.

Each Euler right-hand side of (2)–(5) and of the generic ε model (docs/method.md §4) is written
out here component by component, as printed in the paper (SI: κ = ρ|v|, p in m/kg), the wheel
momentum's term of (5) with its growth rate too (docs/models.md, *Wheel momentum*), and
evaluated with numpy at random states and environment nodes; ``models.angular_acceleration``
(the numba kernel) must agree to rounding error. A sign or index slip in either fails.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator.astro.constants import MU_EARTH, OMEGA_EARTH
from estimator.astro.frames import rotation_z, rotvec_to_matrix
from estimator.dynamics.models import MotionModel, angular_acceleration
from simulator.analytic import circular_environment

T0 = np.datetime64("2007-03-21T12:00:00", "ns")
LAM, MU = 0.8, -0.3


@pytest.fixture(scope="module")
def env():
    return circular_environment(T0, 5400.0, 10.0, rho=4e-12, sun_G=(0.3, -0.8, 0.5))


def _states(env, n: int, seed: int):
    rng = np.random.default_rng(seed)
    nodes = rng.integers(0, env.n_nodes, n)
    g = np.stack([rotvec_to_matrix(rng.normal(0.0, 1.5, 3)) for _ in range(n)])
    omega = rng.normal(0.0, 2e-3, (n, 3))
    return nodes, g, omega, rng


def _euler(lam, mu, x, w):
    """Common Euler part of (2)–(5) with the gravity-gradient torque, ν = 3μe/|r|⁵."""
    nu = 3 * MU_EARTH / np.linalg.norm(x, axis=1) ** 5
    w1, w2, w3 = w.T
    x1, x2, x3 = x.T
    return np.stack(
        [
            mu * (w2 * w3 - nu * x2 * x3),
            (1 - lam) / (1 + lam * mu) * (w1 * w3 - nu * x1 * x3),
            -(1 - lam + lam * mu) * (w1 * w2 - nu * x1 * x2),
        ],
        axis=1,
    )


def _body(g, vec):
    return np.einsum("nji,nj->ni", g, vec)


def test_gyrostat_2_and_uncontrolled_3(env):
    nodes, g, omega, rng = _states(env, 40, 1)
    p = rng.normal(0.0, 3e-4, 3)
    q = rng.normal(0.0, 2e-4, 3)
    x, v = _body(g, env.r[nodes]), _body(g, env.v[nodes])
    kappa = env.rho[nodes] * np.linalg.norm(v, axis=1)
    v1, v2, v3 = v.T
    w1, w2, w3 = omega.T
    k1 = kappa * (v2 * p[2] - v3 * p[1]) + q[1] * w3 - q[2] * w2
    k2 = kappa * (v3 * p[0] - v1 * p[2]) + q[2] * w1 - q[0] * w3
    k3 = kappa * (v1 * p[1] - v2 * p[0]) + q[0] * w2 - q[1] * w1
    forcing = np.stack([k1, LAM * k2 / (1 + LAM * MU), LAM * k3], axis=1)
    expected = _euler(LAM, MU, x, omega) + forcing
    got = angular_acceleration(
        MotionModel("gyrostat", lam=LAM, mu=MU), env, nodes, g, omega, np.r_[p, q]
    )
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-18)
    # (3) is (2) with q = 0
    a1 = kappa * (v2 * p[2] - v3 * p[1])
    a2 = kappa * (v3 * p[0] - v1 * p[2])
    a3 = kappa * (v1 * p[1] - v2 * p[0])
    aero = np.stack([a1, LAM * a2 / (1 + LAM * MU), LAM * a3], axis=1)
    got3 = angular_acceleration(
        MotionModel("uncontrolled", lam=LAM, mu=MU), env, nodes, g, omega, p
    )
    np.testing.assert_allclose(got3, _euler(LAM, MU, x, omega) + aero, rtol=1e-10, atol=1e-18)


@pytest.mark.parametrize("xi", [0.01, (0.012, 0.004, 0.009)])
def test_orbital_orientation_4(env, xi):
    """(4) for the Foton nominal: ξ_i per axis multiplies the control terms of component i."""
    nodes, g, omega, rng = _states(env, 40, 2)
    eps = rng.normal(0.0, 1e-7, 3)
    x = _body(g, env.r[nodes])
    a = np.einsum("nij,njk->nik", env.orbital[nodes], g)  # a = O g, body → orbital
    xi1, xi2, xi3 = np.broadcast_to(np.asarray(xi, dtype=float), (3,))
    w0 = env.omega0
    control = np.stack(
        [
            -2 * xi1 * omega[:, 0] + xi1**2 * a[:, 1, 1],
            -2 * xi2 * omega[:, 1] - xi2**2 * a[:, 1, 0],
            -2 * xi3 * (omega[:, 2] + w0),
        ],
        axis=1,
    )
    expected = _euler(LAM, MU, x, omega) + control + eps
    got = angular_acceleration(
        MotionModel("orbital", lam=LAM, mu=MU, xi=xi), env, nodes, g, omega, eps
    )
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-18)


@pytest.mark.parametrize("xi", [0.01, (0.006, 0.011, 0.003)])
def test_solar_orientation_5(env, xi):
    nodes, g, omega, rng = _states(env, 40, 3)
    eps = rng.normal(0.0, 1e-7, 3)
    x = _body(g, env.r[nodes])
    s = _body(g, env.sun[nodes])
    xi1, xi2, xi3 = np.broadcast_to(np.asarray(xi, dtype=float), (3,))
    control = np.stack(
        [
            -2 * xi1 * omega[:, 0] + xi1**2 * s[:, 2],
            -2 * xi2 * omega[:, 1],
            -2 * xi3 * omega[:, 2] - xi3**2 * s[:, 0],
        ],
        axis=1,
    )
    expected = _euler(LAM, MU, x, omega) + control + eps
    got = angular_acceleration(
        MotionModel("solar", lam=LAM, mu=MU, xi=xi), env, nodes, g, omega, eps
    )
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-18)


def test_generic_eps_model(env):
    nodes, g, omega, rng = _states(env, 40, 4)
    eps = rng.normal(0.0, 1e-6, 3)
    expected = _euler(LAM, MU, _body(g, env.r[nodes]), omega) + eps
    got = angular_acceleration(MotionModel("generic", lam=LAM, mu=MU), env, nodes, g, omega, eps)
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-18)


def test_solar_wheel_momentum_with_its_rate(env):
    """(5) with the wheel momentum q0 growing at a known rate ṙ: q_b = gᵀ Rz(ωe τ)(q0 + τ ṙ),
    + (q_b × ω)_i (1, λ/(1+λμ), λ)_i, τ the node's time since env.t0."""
    nodes, g, omega, rng = _states(env, 40, 5)
    eps, q0 = rng.normal(0.0, 1e-7, 3), rng.normal(0.0, 3e-4, 3)
    rate = rng.normal(0.0, 2e-7, 3)
    xi = (0.006, 0.011, 0.003)
    tau = nodes * env.dt
    q_inertial = q0 + tau[:, None] * rate
    q_b = np.einsum("nji,njk,nk->ni", g, rotation_z(OMEGA_EARTH * tau), q_inertial)
    weights = np.array([1.0, LAM / (1 + LAM * MU), LAM])
    plain = MotionModel("solar", lam=LAM, mu=MU, xi=xi)
    expected = angular_acceleration(plain, env, nodes, g, omega, eps)
    expected = expected + weights * np.cross(q_b, omega)
    model = MotionModel("solar", lam=LAM, mu=MU, xi=xi, wheels=True, wheel_rate=tuple(rate))
    got = angular_acceleration(model, env, nodes, g, omega, np.r_[eps, q0])
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-18)
    assert np.abs(expected - angular_acceleration(plain, env, nodes, g, omega, eps)).min() > 0


@pytest.mark.parametrize("kind", ["orbital", "solar", "orbital-pd", "generic"])
def test_controlled_aerodynamic_moment(env, kind):
    """``aero``: the controlled models and generic with the wheel momentum gain the moment of
    (2), (3), + κ (v_b × p)_i (1, λ/(1+λμ), λ)_i with p after ε and q0; the orbital ones also
    the momentum the wheels took up from it along the nominal attitude, q0 + S(τ) p with
    S(τ) = ∫ κ Rz(ωe s)ᵀ [v]× Oᵀ a_nom ds (trapezoid on the grid)."""
    nodes, g, omega, rng = _states(env, 40, 6)
    eps, q0, p = rng.normal(0.0, 1e-7, 3), rng.normal(0.0, 3e-4, 3), rng.normal(0.0, 3e-4, 3)
    xi = 0.0 if kind == "generic" else (0.006, 0.011, 0.003)
    v = _body(g, env.v[nodes])
    kappa = env.rho[nodes] * np.linalg.norm(v, axis=1)
    v1, v2, v3 = v.T
    a1 = kappa * (v2 * p[2] - v3 * p[1])
    a2 = kappa * (v3 * p[0] - v1 * p[2])
    a3 = kappa * (v1 * p[1] - v2 * p[0])
    aero = np.stack([a1, LAM * a2 / (1 + LAM * MU), LAM * a3], axis=1)
    wheeled = MotionModel(kind, lam=LAM, mu=MU, xi=xi, wheels=True)
    expected = angular_acceleration(wheeled, env, nodes, g, omega, np.r_[eps, q0]) + aero
    model = MotionModel(kind, lam=LAM, mu=MU, xi=xi, wheels=True, aero=True)
    if kind.startswith("orbital"):
        tau_all = np.arange(env.n_nodes) * env.dt
        rz_all = rotation_z(OMEGA_EARTH * tau_all)
        g_nom = np.einsum("nji,jk->nik", env.orbital, model.nominal)
        torque = [
            env.rho[j] * np.linalg.norm(env.v[j]) * rz_all[j].T @ np.cross(env.v[j], g_nom[j] @ p)
            for j in range(env.n_nodes)
        ]
        stored = np.r_[[np.zeros(3)], np.cumsum(0.5 * env.dt * np.add(torque[1:], torque[:-1]), 0)]
        tau = nodes * env.dt
        q_b = np.einsum("nji,njk,nk->ni", g, rotation_z(OMEGA_EARTH * tau), stored[nodes])
        weights = np.array([1.0, LAM / (1 + LAM * MU), LAM])
        expected = expected + weights * np.cross(q_b, omega)
    assert model.n_params == 9
    got = angular_acceleration(model, env, nodes, g, omega, np.r_[eps, q0, p])
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-18)
    assert np.abs(aero).min() > 0
    with pytest.raises(ValueError, match="needs wheels"):
        MotionModel(kind, lam=LAM, mu=MU, xi=xi, aero=True)
