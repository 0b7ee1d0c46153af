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


@pytest.fixture(scope="session")
def tiny_flight(tmp_path_factory):
    """A 30 min simulated flight through the CLI (tests/test_faults_output_*.py): a folder with
    sim/ (`replay simulate`), flight.mcap, estimate.mcap, export/ and flight.rrd. Read only:
    tests that change files copy the folder first."""
    from typer.testing import CliRunner

    from replay.cli import app

    d = tmp_path_factory.mktemp("tiny_flight")
    sim = d / "sim"
    commands = [
        ["simulate", "foton-uncontrolled", "--hours", "0.5", "-o", sim],
        [
            "convert",
            "--mag",
            sim / "mag.csv",
            "--orbit",
            sim / "orbit.tle",
            "--spacecraft",
            sim / "spacecraft.toml",
            "-o",
            d / "flight.mcap",
        ],
        ["estimate", d / "flight.mcap", "-o", d / "estimate.mcap"],
        ["export", d / "estimate.mcap", "-o", d / "export"],
        ["rrd", d / "estimate.mcap", "-o", d / "flight.rrd"],
    ]
    for args in commands:
        result = CliRunner().invoke(app, [str(a) for a in args])
        assert result.exit_code == 0, result.output
    return d
