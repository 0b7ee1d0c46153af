"""Drawn flights (one per mode, 1.5 h) through `replay convert` → `replay estimate` against the
simulator's truth: a regression guard for the whole pipeline on flights it was not tuned on.

The flights are the first seeds of the robustness benchmark (bench/robustness.py: 1000, 2000,
3000), drawn with their mounting, field-model error, gains and sampling, only shortened to
1.5 h. Each estimate is scored (``replay.scoring``, 10 min left out at each end) against the
truth and against the *apparent* truth g_true · S exp([e]×) Sᵀ: the body attitude that a
magnetometer with the nominal mounting S (true S exp([e]×)) shows. An estimator that does not
estimate the mounting can at best find the apparent attitude (its error against the truth is
then the mounting error, 0.9–2.5° on these flights); one that does, the truth. The bound is
on the nearer of the two, so the test fails on a regression and not when the mounting
becomes estimated.

Bounds: above the figures measured (printed with ``pytest -s``) with two estimators — commit
786c1d8 (before the self-tuning) / the self-tuning one of ad63e14: uncontrolled LSQ 0.71° vs
truth (mounting not estimated) / 0.071° vs truth (estimated), |ω err| 4.0e-5 / 4.3e-6; orbital
0.137° / 0.248° vs apparent, 3.9e-6 / 8.1e-6; solar 0.204° / 0.27–0.30° vs apparent,
6.2e-6 / 1.1e-5. The attitude bounds sit 1.2–1.5 × above the worse of the two, the ω bounds
2–5 × above the newer one.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from estimator.astro.frames import matrix_to_quat, quat_to_matrix, rotvec_to_matrix
from estimator.estimation.pipeline import Options
from replay.commands.convert import run_convert
from replay.commands.estimate import run_estimate
from replay.commands.simulate import random_files
from replay.mcapfile.reader import read_flight
from replay.scoring import estimate_series, read_reference, score
from simulator.population import draw_flight

pytestmark = pytest.mark.slow
HOURS = 1.5

#: seed, mode, method → bounds on (attitude RMS °, |ω error| RMS s⁻¹), against the nearer of the
#: truth and the apparent truth
CASES = {
    (1000, "uncontrolled", "lsq"): (0.8, 2e-5),
    (2000, "orbital", "ekf"): (0.35, 2e-5),
    (3000, "solar", "ekf"): (0.4, 2e-5),
}


def _apparent(flight) -> np.ndarray:
    s = quat_to_matrix(np.asarray(flight.mounting_nominal, dtype=float))
    return s @ rotvec_to_matrix(np.asarray(flight.mounting_error_rotvec, dtype=float)) @ s.T


@pytest.mark.parametrize(("seed", "mode", "method"), sorted(CASES))
def test_drawn_flight_end_to_end(tmp_path: Path, seed: int, mode: str, method: str):
    flight = draw_flight(seed, mode, HOURS)
    for name, text in random_files(flight).items():
        (tmp_path / name).write_text(text, encoding="utf-8")
    gyro = tmp_path / "gyro.csv"
    run_convert(
        tmp_path / "mag.csv", tmp_path / "orbit.tle", tmp_path / "spacecraft.toml",
        tmp_path / "flight.mcap", gyro=gyro if gyro.exists() else None,
    )  # fmt: skip
    out = tmp_path / "estimate.mcap"
    run_estimate(tmp_path / "flight.mcap", out, Options(method=method))
    series = estimate_series(read_flight(out))
    truth = read_reference(tmp_path / "truth.csv")
    a = _apparent(flight)
    seen = dataclasses.replace(
        truth, q=matrix_to_quat(quat_to_matrix(truth.q) @ a), omega=truth.omega @ a
    )
    fig_truth = score(series, truth).figures
    fig = score(series, seen).figures
    att_seen, att_truth = fig["attitude_error_rms_deg"], fig_truth["attitude_error_rms_deg"]
    nearer = fig_truth if att_truth <= att_seen else fig
    print(
        f"\n{mode} seed {seed} {method}: vs apparent {att_seen:.4f}°, vs truth {att_truth:.4f}° "
        f"(mounting error {flight.mounting_error_deg:.3f}°), |ω err| "
        f"{nearer['omega_error_rms_rad_s']:.3g}, NEES {nearer['nees_mean']:.3g} (the nearer)"
    )
    att_limit, omega_limit = CASES[(seed, mode, method)]
    assert nearer["attitude_error_rms_deg"] <= att_limit
    assert nearer["omega_error_rms_rad_s"] <= omega_limit
