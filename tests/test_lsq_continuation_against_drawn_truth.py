"""The continuation of the least squares (7) on drawn uncontrolled flights against their truth
(beyond the paper; docs/estimate.md, *Least squares*):

* a mis-mounted magnetometer over hours (seed 1064, 8.2 h, 2.24° mounting error): the sensor
  frame's motion is no solution of the model, so a continuation without the mounting μ that
  doubles every window drifts to a wrong minimum; shorter steps where σ jumps
  (``lsq.SIGMA_JUMP``) keep the minimum but leave the misfit of the mounting; with μ fitted
  from the second window on the fit follows the body truth;
* a large rotor moment (seed 1072, 1.6 h, |q| = 3·10⁻⁴ s⁻¹ against |ω| = 1.7·10⁻³ s⁻¹): ω turns
  within the first 20-min window, where the parameters are still fixed at zero, and every
  candidate ends in a wrong minimum; the retry from a window half as long finds the truth.
"""

import numpy as np
import pytest
from drawn_lsq import DrawnLsqCase, drawn_lsq_case

from estimator.astro import frames
from estimator.estimation import lsq

pytestmark = pytest.mark.slow


def _error_deg(case: DrawnLsqCase, mounting_sd: float) -> tuple[float, float]:
    """(body attitude error RMS in degrees, residual σ as an angle of |h| in degrees)."""
    h_dot0 = case.pm.fit(case.pm.t[:1], derivative=1)[0]
    res = lsq.solve(
        case.model, case.env, case.t_grid, case.pm.h, h_dot0=h_dot0, mounting_sd=mounting_sd
    )
    d = frames.matrix_to_rotvec(np.einsum("kji,kjl->kil", res.g, case.g_true))
    angle = res.sigma / float(np.median(np.linalg.norm(case.pm.h, axis=1)))
    return float(np.degrees(np.sqrt(np.mean(np.sum(d**2, axis=1))))), float(np.degrees(angle))


@pytest.fixture(scope="module")
def mis_mounted():
    return drawn_lsq_case(1064)


@pytest.fixture(scope="module")
def rotor():
    return drawn_lsq_case(1072)


def test_without_the_mounting_nor_the_shorter_steps_the_continuation_drifts(
    mis_mounted, monkeypatch
):
    monkeypatch.setattr(lsq, "SIGMA_JUMP", np.inf)  # every step doubles
    error, angle = _error_deg(mis_mounted, mounting_sd=0.0)
    assert error > 10.0 and angle > 2.0


def test_the_shorter_steps_keep_the_minimum_but_not_the_mounting(mis_mounted):
    error, angle = _error_deg(mis_mounted, mounting_sd=0.0)
    assert 1.0 < error < 3.0  # about the drawn 2.24° mounting error, unmodelled
    assert angle > 0.5  # its misfit: the motion of the sensor frame is no solution


def test_with_the_mounting_the_long_continuation_follows_the_truth(mis_mounted):
    assert mis_mounted.mounting_sd > 0  # the drawn flight states a tolerance: the default
    error, angle = _error_deg(mis_mounted, mounting_sd=mis_mounted.mounting_sd)
    assert error < 0.3 and angle < 0.2


def test_without_the_shorter_first_window_every_candidate_is_wrong(rotor, monkeypatch):
    monkeypatch.setattr(lsq, "RETRY_FIRST_WINDOW", 1.0)
    error, angle = _error_deg(rotor, mounting_sd=rotor.mounting_sd)
    assert error > 30.0 and angle > 2.0


def test_the_shorter_first_window_finds_the_truth(rotor):
    error, angle = _error_deg(rotor, mounting_sd=rotor.mounting_sd)
    assert error < 0.5 and angle < 0.2
