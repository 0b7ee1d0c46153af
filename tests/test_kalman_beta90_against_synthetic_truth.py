"""The multiplicative EKF + smoother through β = ±90° (the singularity of the paper's angles)."""

import numpy as np
from synthetic_kalman import T0, attitude_error, run, synthetic_case

from estimator.astro.frames import angles_from_matrix, rotation_angle_between
from estimator.dynamics.models import MotionModel, flow
from simulator.analytic import circular_environment


def test_tumbling_body_passing_through_beta_90():
    # at t = 30 min the body axis Ox1 is along +Y2 (βg = 90°), Ox3 along Y1, spin about Ox3;
    # the truth starts from this state integrated back to t = 0
    g_mid = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    env = circular_environment(T0, 3600.0, 15.0, rho=5e-12)
    model = MotionModel("uncontrolled", lam=0.8, mu=-0.3)
    p = np.array([1e-4, -2e-4, 1e-4])
    g_init, w_init, _ = flow(model, env, 1800.0, 0.0, g_mid, np.array([0, 0, 0.006]), p, False)
    case = synthetic_case(5, hours=1.0, g_init=g_init, omega_init=w_init)
    _, _, beta = angles_from_matrix(case.g)
    near = np.abs(beta) > np.radians(80)
    assert np.degrees(np.abs(beta)).max() > 89.9 and near.sum() >= 4

    filtered, smoothed = run(case)
    for res in (filtered, smoothed):
        assert np.all(np.isfinite(res.g)) and np.all(np.isfinite(res.cov))
        z = np.abs(attitude_error(res, case)) / res.sigma[:, 0:3]
        assert np.all(z[near] < 3.0)
        assert np.mean(np.all(z < 3.0, axis=1)) >= 0.95
    err = rotation_angle_between(smoothed.g, case.g)
    assert np.degrees(err[near]).max() < 0.2
    assert np.all(np.linalg.det(smoothed.g) > 0.999999)
