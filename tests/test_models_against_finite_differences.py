"""The step Jacobians of estimator.dynamics.models against central finite differences of the step
map."""

import numpy as np
import pytest
from finite_differences import flow_jacobians

from estimator.astro.frames import matrix_to_rotvec, rotvec_to_matrix
from estimator.dynamics.models import MotionModel, flow, phase_step, propagate
from simulator.analytic import circular_environment

ENV = circular_environment("2007-03-21T12:00:00", 2 * 3600, 30.0, rho=1e-11, sun_G=(0.3, 0.9, 0.2))
G0 = rotvec_to_matrix(np.array([0.4, -1.1, 0.7]))
W0 = np.array([1.0e-3, -2.0e-3, 1.5e-3])
PARAMS = {
    "gyrostat": np.array([2e-4, -3e-4, 1e-4, 1e-4, 2e-4, -1e-4]),
    "uncontrolled": np.array([2e-4, -3e-4, 1e-4]),
    "orbital": np.array([1e-7, 2e-8, -1e-7]),
    "solar": np.array([1e-7, 2e-8, -1e-7]),
    "generic": np.array([1e-7, 2e-8, -1e-7]),
    "orbital-pd": np.array([1e-7, 2e-8, -1e-7]),
}
# Forward 30 min, backward 10 min, one 120-s step each way. Backward integration of the
# controlled models (4), (5) amplifies deviations by e^{2ξ|t|}: keep their backward spans short
# (the smoother (13) steps back one grid interval at a time).
SPANS = [(600.0, 2400.0), (2400.0, 1800.0), (1200.0, 1320.0), (1320.0, 1200.0)]
CONTROLLED = ("orbital", "solar", "orbital-pd")


def _start(kind, span):
    if kind in CONTROLLED and span[1] < span[0] - 120:
        span = (span[0], span[0] - 120)
    w0 = W0 * (0.1 if kind in CONTROLLED else 1.0)
    return span, w0


def _model(kind):
    xi = (0.01, 0.004, 0.0015) if kind == "orbital-pd" else 0.01  # per-axis gains
    return MotionModel(kind, lam=0.16, mu=-0.45, xi=xi)


def _column_errors(numeric, analytic):
    return np.linalg.norm(numeric - analytic, axis=0) / np.linalg.norm(analytic, axis=0)


@pytest.mark.parametrize("span", SPANS)
@pytest.mark.parametrize("kind", list(PARAMS))
def test_flow_jacobian(kind, span):
    model, prm = _model(kind), PARAMS[kind]
    span, w0 = _start(kind, span)
    phi, numeric = flow_jacobians(model, ENV, span, G0, w0, prm)
    assert _column_errors(numeric, phi).max() < 1e-5


@pytest.mark.parametrize("span", SPANS)
@pytest.mark.parametrize("kind", [*CONTROLLED, "generic"])
def test_flow_jacobian_aero(kind, span):
    """With the wheel momentum q0 and the aerodynamic p of ``aero``: ∂/∂ψ and ∂/∂p of
    κ (v_b × p) (ε, q0, p of comparable effect: κ |v| |p| ≈ 1e-7 s⁻²)."""
    xi = (0.01, 0.004, 0.0015) if kind == "orbital-pd" else (0.0 if kind == "generic" else 0.01)
    model = MotionModel(kind, lam=0.16, mu=-0.45, xi=xi, wheels=True, aero=True)
    prm = np.r_[PARAMS[kind], 1e-4, -2e-4, 3e-5, 2e-4, -3e-4, 1e-4]
    span, w0 = _start(kind, span)
    phi, numeric = flow_jacobians(model, ENV, span, G0, w0, prm)
    assert phi.shape == (15, 15)
    assert np.abs(phi[3:6, 12:15]).max() > 0
    assert _column_errors(numeric, phi).max() < 1e-5


@pytest.mark.parametrize("span", SPANS[:2])
def test_flow_jacobian_fast_spin(span):
    """0.8 rad per RK step: the closed-form branches of exp, Jr and Jr⁻¹."""
    model, prm = _model("uncontrolled"), PARAMS["uncontrolled"]
    w0 = np.array([1e-2, -5e-3, 8e-3])
    g1, w1, phi = flow(model, ENV, *span, G0, w0, prm)
    steps = np.r_[np.full(3, 1e-6), np.full(3, 1e-9), 1e-4 * np.abs(prm)]
    numeric = np.empty_like(phi)
    for k in range(9):
        outs = []
        for sign in (1.0, -1.0):
            d = np.zeros(9)
            d[k] = sign * steps[k]
            g, w, _ = flow(
                model, ENV, *span, G0 @ rotvec_to_matrix(d[:3]), w0 + d[3:6], prm + d[6:], False
            )
            outs.append(np.r_[matrix_to_rotvec(g1.T @ g), w - w1, d[6:]])
        numeric[:, k] = (outs[0] - outs[1]) / (2 * steps[k])
    assert _column_errors(numeric, phi).max() < 1e-5


@pytest.mark.parametrize("span", SPANS[:2])
@pytest.mark.parametrize("kind", list(PARAMS))
def test_phase_step_jacobian(kind, span):
    model, prm = _model(kind), PARAMS[kind]
    span, w0 = _start(kind, span)
    x = np.r_[0.3, -0.8, 0.5, w0, prm, 100.0, -50.0, 20.0]
    x1, a = phase_step(model, ENV, *span, x)
    n = len(x)
    assert a.shape == (n, n)
    steps = np.r_[np.full(3, 1e-6), np.full(3, 1e-9), 1e-4 * np.abs(prm), np.full(3, 1e-3)]
    numeric = np.empty_like(a)
    for k in range(n):
        d = np.zeros(n)
        d[k] = steps[k]
        xp, _ = phase_step(model, ENV, *span, x + d)
        xm, _ = phase_step(model, ENV, *span, x - d)
        numeric[:, k] = (xp - xm) / (2 * steps[k])
    assert _column_errors(numeric, a).max() < 1e-5
    np.testing.assert_array_equal(x1[6:], x[6:])


@pytest.mark.parametrize("kind", ["uncontrolled", "solar"])
def test_propagate_composes_like_flow(kind):
    model, prm = _model(kind), PARAMS[kind]
    grid = np.arange(600.0, 2401.0, 120.0)
    g, w, phis = propagate(model, ENV, grid, G0, W0, prm)
    g1, w1, phi = flow(model, ENV, grid[0], grid[-1], G0, W0, prm)
    np.testing.assert_allclose(g[-1], g1, rtol=0, atol=1e-14)
    np.testing.assert_allclose(w[-1], w1, rtol=1e-13)
    prod = np.eye(phi.shape[0])
    for p in phis:
        prod = p @ prod
    np.testing.assert_allclose(prod, phi, rtol=1e-10, atol=1e-12 * np.abs(phi).max())
    back = propagate(model, ENV, grid[::-1], g[-1], w[-1], prm)
    assert back[2].shape == phis.shape
