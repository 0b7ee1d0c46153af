"""StateLayout against the two places that build the state by its documented order.

``NoiseSettings.process_noise`` concatenates L_n as (δθ, ω, k[, q][, p_aero], Δ)
(docs/kalman.md, *Noise defaults and their units*) and ``kalman._augmented`` appends b_g and μ
after Δ (*The gyro*, *The mounting in the state*): every named slice of the layout must find
its own variances there.
"""

import numpy as np
import pytest

from estimator.dynamics.models import MotionModel
from estimator.estimation import kalman
from estimator.estimation.kalman import NoiseSettings
from estimator.estimation.layout import StateLayout

NOISE = NoiseSettings(
    q_attitude=1.0,
    q_omega=2.0,
    q_params=(3.0, 3.1, 3.2),
    q_gyrostat=(4.0, 4.1, 4.2),
    q_aero=(5.0, 5.1, 5.2),
    q_bias=6.0,
)


@pytest.mark.parametrize("n_params", [3, 6, 9])
def test_named_slices_hold_their_process_noise(n_params):
    lay = StateLayout(n_params)
    q = np.diag(NOISE.process_noise(n_params))
    assert lay.size == q.size == 9 + n_params
    np.testing.assert_array_equal(q[lay.attitude], [1.0] * 3)
    np.testing.assert_array_equal(q[lay.omega], [2.0] * 3)
    np.testing.assert_array_equal(q[lay.k], NOISE.q_params)
    np.testing.assert_array_equal(q[lay.bias], [6.0] * 3)
    if n_params >= 6:
        np.testing.assert_array_equal(q[lay.momentum], NOISE.q_gyrostat)
    else:
        with pytest.raises(ValueError, match="momentum"):
            _ = lay.momentum
    if n_params == 9:
        np.testing.assert_array_equal(q[lay.aero], NOISE.q_aero)
        assert lay.in_params(lay.aero) == slice(6, 9)
    np.testing.assert_array_equal(q[lay.params], q[6 : 6 + n_params])
    assert lay.dynamics == slice(0, 6 + n_params)


def test_appended_blocks_and_the_point_layout_match_the_augmented_prior():
    model = MotionModel("gyrostat", lam=0.9, mu=-0.5)
    n = kalman.tangent_size(model)
    p0 = np.diag(np.arange(1.0, n + 1))
    gyro_cov, mounting_cov = 7.0 * np.eye(3), 8.0 * np.eye(3)
    lay, p_aug, l_aug = kalman._augmented(model, NOISE, p0, mounting_cov, None, gyro_cov, 0.5)
    assert lay == StateLayout(6, has_gyro_bias=True, has_mounting=True)
    assert lay.size == p_aug.shape[0] == n + 6
    np.testing.assert_array_equal(p_aug[lay.base, lay.base], p0)
    assert lay.gyro_bias is not None and lay.mounting is not None
    np.testing.assert_array_equal(p_aug[lay.gyro_bias, lay.gyro_bias], gyro_cov)
    np.testing.assert_array_equal(p_aug[lay.mounting, lay.mounting], mounting_cov)
    np.testing.assert_array_equal(l_aug[lay.gyro_bias, lay.gyro_bias], 0.5 * np.eye(3))
    np.testing.assert_array_equal(l_aug[lay.mounting, lay.mounting], np.zeros((3, 3)))
    point = lay.point  # x: the tangent state less δθ, every block three earlier
    for name in ("omega", "params", "bias", "gyro_bias", "mounting"):
        whole, less = getattr(lay, name), getattr(point, name)
        assert (less.start, less.stop) == (whole.start - 3, whole.stop - 3), name
    assert point.size == lay.size - 3 and lay.beyond_attitude == slice(3, lay.size)
    with pytest.raises(ValueError, match="no attitude"):
        _ = point.attitude


def test_a_parameter_count_of_no_model_is_refused():
    with pytest.raises(ValueError, match="3, 6 or 9"):
        StateLayout(4)
