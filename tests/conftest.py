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


@pytest.fixture(scope="session")
def orbital_estimate(tmp_path_factory):
    """The bundled foton-orbital sample through `replay convert` and `replay estimate`:
    (sample directory, flight MCAP, estimate MCAP)."""
    from pathlib import Path

    from estimator.estimation.pipeline import Options
    from replay.commands.convert import run_convert
    from replay.commands.estimate import run_estimate

    sample = Path(__file__).resolve().parent.parent / "samples" / "foton-orbital"
    folder = tmp_path_factory.mktemp("orbital")
    flight, estimate = folder / "flight.mcap", folder / "estimate.mcap"
    run_convert(
        sample / "mag.csv",
        sample / "orbit.tle",
        sample / "spacecraft.toml",
        flight,
        gyro=sample / "gyro.csv",
    )
    run_estimate(flight, estimate, Options())
    return sample, flight, estimate
