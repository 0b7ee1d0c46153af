"""EKF + smoother on the controlled models (4) and (5) from a 30° error about the free axis.

Truth: the discrete model itself (``models.flow`` with random-walk ε and small kicks on ω and
the attitude), 3 h at a 60 s grid, 200 nT noise on h. The prior is the nominal orientation
turned by 30° about the axis the control leaves free (docs/method.md §10.6), with a large
variance on that axis only.
"""

import dataclasses

import numpy as np
import pytest
from synthetic_kalman import T0, controlled_truth

from estimator.astro.frames import matrix_to_rotvec, rotation_angle_between, rotvec_to_matrix
from estimator.dynamics.models import MotionModel
from estimator.estimation.kalman import NoiseSettings, Prior, ekf_smoother
from simulator.analytic import circular_environment

SUN = np.array([0.3, 0.9, 0.3]) / np.linalg.norm([0.3, 0.9, 0.3])


def controlled_case(kind: str, seed: int = 3):
    env = circular_environment(
        T0, 3 * 3600.0, 30.0, rho=5e-12, sun_G=SUN, inclination_rad=np.radians(99)
    )
    if kind == "solar":
        model = MotionModel("solar", lam=0.16, mu=-0.45, xi=0.01)
        e2 = SUN
        e1 = np.cross(e2, [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        g_nom = np.stack([e1, e2, np.cross(e1, e2)], axis=1)  # Ox2 along the Sun
        w_nom = np.zeros(3)
        free = np.array([0.0, 1.0, 0.0])
    else:
        model = MotionModel("orbital", lam=0.16, mu=-0.45, xi=0.01)
        g_nom = env.orbital[0].T @ model.nominal  # Foton nominal
        free = model.nominal[1]  # body components of +OX2
        w_nom = env.omega0 * free
    # ε random walk 10× larger on the free axis (the pipeline's choice is larger still)
    base = NoiseSettings.paper_solar()
    q_eps = np.asarray(base.q_params) * (1 + 9 * free**2)
    noise = dataclasses.replace(base, sigma_meas=200.0, q_params=tuple(q_eps))
    t, g, h, rng = controlled_truth(model, env, g_nom, w_nom, noise, seed)
    h += rng.normal(0.0, 200.0, h.shape)
    g0 = g_nom @ rotvec_to_matrix(np.radians(30.0) * free)
    att_var = 0.02**2 * np.eye(3) + (1.0 - 0.02**2) * np.outer(free, free)
    p0 = np.zeros((12, 12))
    p0[0:3, 0:3] = att_var
    p0[3:6, 3:6] = np.eye(3) * 1e-4**2
    p0[6:9, 6:9] = np.eye(3) * 1e-6**2
    p0[9:12, 9:12] = np.eye(3) * 500.0**2
    prior = (g0, w_nom, np.zeros(3), np.zeros(3), p0)
    return model, env, t, h, g, prior, noise


@pytest.mark.parametrize("kind", ["solar", "orbital"])
def test_converges_from_30_degrees_about_the_free_axis(kind):
    model, env, t, h, g_true, prior, noise = controlled_case(kind)
    filtered, smoothed = ekf_smoother(model, env, t, h, Prior(*prior), noise)
    err = np.degrees(rotation_angle_between(smoothed.g, g_true))
    assert np.sqrt(np.mean(err[10:-10] ** 2)) < 0.3
    e = matrix_to_rotvec(np.einsum("kji,kjl->kil", smoothed.g, g_true))  # g_true = ĝ exp(e)
    z = np.abs(e) / smoothed.sigma[:, 0:3]
    assert np.mean(np.all(z < 3.0, axis=1)) >= 0.95
    assert filtered.n_rejected < 10  # a few while converging, then none
    assert not np.any(filtered.rejected[60:])

    # a gate with no limit on consecutive rejections locks the filter out for good
    locked = dataclasses.replace(noise, max_rejected_run=len(t))
    filtered_l, smoothed_l = ekf_smoother(model, env, t, h, Prior(*prior), locked)
    assert filtered_l.n_rejected > len(t) // 2
    err_l = np.degrees(rotation_angle_between(smoothed_l.g, g_true))
    assert np.sqrt(np.mean(err_l[10:-10] ** 2)) > 1.0
