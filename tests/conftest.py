"""Session fixtures shared by several test files (built once, on first use)."""

from __future__ import annotations

import pytest
from synthetic_kalman import Case, run, synthetic_case

from estimator.estimation.kalman import KalmanResult


@pytest.fixture(scope="session")
def uncontrolled_runs() -> list[tuple[Case, tuple[KalmanResult, KalmanResult]]]:
    """Three synthetic uncontrolled cases (seeds 1–3) with their (filtered, smoothed) runs."""
    cases = [synthetic_case(seed) for seed in (1, 2, 3)]
    return [(case, run(case)) for case in cases]
