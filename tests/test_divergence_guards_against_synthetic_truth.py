"""The guards that turn a diverged fit into an estimate flagged ``unreliable`` instead of NaN
(drawn flights of 17–22 h: the least squares' ``np.linalg.inv`` of an unscaled normal matrix
gave negative variances; a smoother whose filter had lost the attitude corrected it by 33 rad,
then NaN, and nothing was written).

References: ``numpy.linalg.inv`` where it is exact (a well-conditioned matrix), a hand-built
normal matrix with parameters in units 10¹² apart and a null direction, and the forward pass
itself (what the smoother must keep where it stops)."""

from __future__ import annotations

import numpy as np

from estimator.estimation import kalman
from estimator.estimation.lsq import EIGEN_FLOOR, spd_inverse
from tests.synthetic_kalman import synthetic_case


def test_spd_inverse_against_numpy_on_a_well_conditioned_matrix():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(40, 6))
    m = a.T @ a
    np.testing.assert_allclose(spd_inverse(m), np.linalg.inv(m), rtol=1e-10, atol=0)


def test_spd_inverse_of_badly_scaled_and_singular_normal_matrices():
    """Columns in units 10⁶ and 10⁻⁶ (rad/s against nT): numpy's inverse of the unscaled
    matrix has negative variances; ours is the exact inverse (Jacobi scaling is exact). With
    a null direction: positive semidefinite, every variance positive and that direction the
    largest, bounded by the floor."""
    rng = np.random.default_rng(5)
    units = np.array([1e6, 1e6, 1.0, 1e-6, 1e-6, 1e-6])
    a = rng.normal(size=(200, 6)) * units
    m = a.T @ a
    inv = spd_inverse(m)
    exact = np.linalg.inv(m / np.outer(units, units)) / np.outer(units, units)
    np.testing.assert_allclose(inv, exact, rtol=1e-8)
    a[:, 5] = a[:, 4] * 2.0  # the last two parameters cannot be told apart
    m = a.T @ a
    inv = spd_inverse(m)
    assert np.all(np.diag(inv) > 0)
    d = np.sqrt(np.diag(m))
    scaled = inv * np.outer(d, d)
    lam = np.linalg.eigvalsh(0.5 * (scaled + scaled.T))
    assert lam[0] >= -1e-9 * lam[-1]
    assert lam[-1] <= 1.01 / (EIGEN_FLOOR * np.linalg.eigvalsh(m / np.outer(d, d))[-1])


def test_a_diverging_backward_pass_stops_and_keeps_the_filter(monkeypatch):
    """With the largest correction lowered below what the smoother applies (as if it
    diverged), the pass stops at the first such node: the nodes up to it are the forward
    pass's, those after it smoothed, and the result says where."""
    case = synthetic_case(1, hours=1.0)
    filtered = kalman.ekf(
        case.model, case.env, case.t, case.h, kalman.Prior(*case.prior), case.noise
    )
    full = kalman.smooth(case.model, case.env, filtered, case.noise)
    assert full.smoother_stopped_at is None
    corrections = np.linalg.norm(
        np.array([kalman._rotation_log(f.T @ s) for f, s in zip(filtered.g, full.g, strict=True)]),
        axis=1,
    )
    k = len(case.t)
    limit = float(np.max(corrections[k // 2 : -1])) * 0.999  # reached in the second half
    monkeypatch.setattr(kalman, "SMOOTHER_MAX_CORRECTION", limit)
    part = kalman.smooth(case.model, case.env, filtered, case.noise)
    n = part.smoother_stopped_at
    assert n is not None and k // 2 <= n < k - 1
    np.testing.assert_array_equal(part.g[: n + 1], filtered.g[: n + 1])
    np.testing.assert_array_equal(part.cov[: n + 1], filtered.cov[: n + 1])
    np.testing.assert_array_equal(part.g[n + 1 :], full.g[n + 1 :])
