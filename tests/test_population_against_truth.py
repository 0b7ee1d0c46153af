"""Drawn flights (one per mode, 1.5 h) through `replay convert` → `replay estimate` against the
simulator's truth: a regression guard for the whole pipeline on flights it was not tuned on.

The flights are the first seeds of the robustness benchmark (bench/robustness.py: 1000, 2000,
3000), drawn with their mounting, field-model error, gains and sampling, only shortened to
1.5 h. Each estimate is scored (``replay.scoring``, 10 min left out at each end) against the
truth and, for the controlled flights, against the *apparent* truth g_true · S exp([e]×) Sᵀ:
the body attitude that a magnetometer with the nominal mounting S (true S exp([e]×)) shows,
i.e. the estimator's own error without the mounting error it does not estimate. Then the
error against the truth lies within the apparent error of the mounting error (a check of
that convention). In uncontrolled flight the dynamics tie the attitude to the principal axes,
so the apparent attitude is not a motion the estimator could find; it is scored against the
truth only.

Bounds: about 1.5–3 × the figures measured with the estimator of the commit that added this
file (printed with ``pytest -s``): uncontrolled LSQ 0.714° vs truth (mounting error 0.933°),
|ω err| 4.0e-5; orbital 0.137° vs apparent, 3.9e-6; solar 0.204° vs apparent, 6.2e-6.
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

#: seed, mode, method → bounds on (attitude RMS °: vs the truth for uncontrolled flight, vs the
#: apparent truth for controlled flight; |ω error| RMS s⁻¹)
CASES = {
    (1000, "uncontrolled", "lsq"): (1.0, 8e-5),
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
    print(
        f"\n{mode} seed {seed} {method}: vs apparent {att_seen:.4f}°, vs truth {att_truth:.4f}° "
        f"(mounting error {flight.mounting_error_deg:.3f}°), |ω err| "
        f"{fig['omega_error_rms_rad_s']:.3g}, NEES {fig['nees_mean']:.3g}"
    )
    att_limit, omega_limit = CASES[(seed, mode, method)]
    if mode == "uncontrolled":
        assert att_truth <= att_limit
        assert fig_truth["omega_error_rms_rad_s"] <= omega_limit
    else:
        assert att_seen <= att_limit
        assert fig["omega_error_rms_rad_s"] <= omega_limit
        # per point |∠(est, truth) − mounting| ≤ ∠(est, apparent); RMS keeps it (Minkowski)
        assert abs(att_truth - flight.mounting_error_deg) <= att_seen + 1e-3
