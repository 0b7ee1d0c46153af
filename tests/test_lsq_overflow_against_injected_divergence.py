"""Least squares (7) when the motion's Jacobians ∂x_n/∂z overflow (``lsq.trajectory`` chains the
step Jacobians of ``models.propagate``; a day at a 10 s step is 8,640 products): a trial whose
Jacobians are not finite is no descent, a start whose Jacobians are not finite is refused, and
when every start of a window overflows the fit says so in one line naming --start/--end,
instead of a non-finite covariance reaching the estimate. The overflow is injected: a huge
gyrostat moment q (a motion that diverges in a few steps), or one trial's design set to inf."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.astro import frames
from estimator.dynamics import models
from estimator.estimation import lsq
from simulator.analytic import circular_environment

T0 = np.datetime64("2007-03-21T12:00:00", "ns")
GRID = np.arange(0.0, 3600.0 + 1, 60.0)
MODEL = models.MotionModel("gyrostat", lam=0.8, mu=-0.3)
G0 = frames.rotvec_to_matrix([0.3, -0.2, 1.0])
W0 = np.array([1e-3, -2e-3, 1.5e-3])
PARAMS = np.array([1e-4, -2e-4, 1e-4, 1e-4, 2e-4, -1e-4])
#: q of 1 s⁻¹: the motion (and its Jacobians) diverges within two steps
DIVERGING = np.array([0.0, 0.0, 0.0, 1.0, -1.0, 0.5])


@pytest.fixture(scope="module")
def env():
    return circular_environment(T0, 3600.0, 10.0, rho=5e-12, sun_G=(0, 1, 0))


@pytest.fixture(scope="module")
def h(env):
    g, _, _ = models.propagate(MODEL, env, GRID, G0, W0, PARAMS)
    rng = np.random.default_rng(0)
    return lsq.model_field(env, GRID, g) + rng.normal(0.0, 100.0, (len(GRID), 3))


def test_the_injected_motion_overflows(env):
    with np.errstate(over="ignore", invalid="ignore"):
        _, _, jac = lsq.trajectory(MODEL, env, GRID, G0, W0, DIVERGING)
    assert not np.isfinite(jac).all()


def test_a_start_with_overflowing_jacobians_is_refused(env, h):
    with np.errstate(over="ignore", invalid="ignore"), pytest.raises(lsq.DivergedFitError):
        lsq.gauss_newton(MODEL, env, GRID, h, G0, W0, DIVERGING)


def test_a_trial_with_overflowing_jacobians_is_no_descent(env, h, monkeypatch):
    """The first trial of the fit gets an infinite design (its residuals, hence Φ, kept): the
    fit must step past it to a finite result, where accepting it left NaN in K_z."""
    real = lsq._linearize
    calls = {"n": 0}

    def overflowing_first_trial(*args, **kwargs):
        state = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 2:  # call 1 is the start, call 2 the first trial
            return state._replace(design=np.full_like(state.design, np.inf))
        return state

    monkeypatch.setattr(lsq, "_linearize", overflowing_first_trial)
    start = G0 @ frames.rotvec_to_matrix([0.02, -0.01, 0.015])
    res = lsq.gauss_newton(MODEL, env, GRID, h, start, W0 * 1.05, PARAMS)
    assert calls["n"] > 2
    assert np.isfinite(res.cov).all() and np.isfinite(res.jacobians).all()
    assert res.sigma == pytest.approx(100.0, rel=0.15)


def test_every_start_overflowing_is_one_clear_error(env, h):
    with (
        np.errstate(over="ignore", invalid="ignore"),
        pytest.raises(lsq.DivergedFitError, match=r"non-finite Jacobians.*--start/--end"),
    ):
        lsq.solve(MODEL, env, GRID, h, g0=G0, omega0=W0, params0=DIVERGING, first_window_s=600.0)
    assert issubclass(lsq.DivergedFitError, ValueError)  # the CLI's one-line refusal, exit 2
