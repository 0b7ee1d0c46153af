"""The least squares (7) from no prior attitude on a drawn uncontrolled flight whose first coarse
search lands in a wrong minimum (seed 1018 of the robustness tuning seeds, 2 h, 405 nT noise):
the wider search that ``lsq.solve`` runs on a σ above WRONG_MINIMUM_ANGLE finds the attitude
of the truth (within the drawn mounting error, 0.98°, which this fit does not estimate)."""

import numpy as np
import pytest
from drawn_lsq import drawn_lsq_case

from estimator.astro import frames
from estimator.estimation import lsq

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def case():
    return drawn_lsq_case(1018, 2.0)


def _solve(case):
    h_dot0 = case.pm.fit(case.pm.t[:1], derivative=1)[0]
    res = lsq.solve(case.model, case.env, case.t_grid, case.pm.h, h_dot0=h_dot0)
    d = frames.matrix_to_rotvec(np.einsum("kji,kjl->kil", res.g, case.g_true))
    angle = res.sigma / float(np.median(np.linalg.norm(case.pm.h, axis=1)))
    return angle, float(np.degrees(np.sqrt(np.mean(np.sum(d**2, axis=1)))))


def test_the_first_search_alone_lands_in_a_wrong_minimum(case, monkeypatch):
    threshold = lsq.WRONG_MINIMUM_ANGLE
    monkeypatch.setattr(lsq, "WRONG_MINIMUM_ANGLE", np.inf)  # no second search
    angle, error_deg = _solve(case)
    assert angle > threshold and error_deg > 30.0


def test_the_wider_search_finds_the_truth(case):
    angle, error_deg = _solve(case)
    assert angle < np.radians(0.5)
    assert error_deg < case.drawn.mounting_error_deg + 0.5  # the mounting error is not fitted here
