"""Drawn flights (one per mode, 1.5 h) through `replay convert` → `replay estimate` against the
simulator's truth: a regression guard for the whole pipeline on flights it was not tuned on.

The flights are the first seeds of the robustness benchmark (bench/robustness.py: 1000, 2000,
3000), drawn with their mounting, field-model error, gains and sampling, only shortened to
1.5 h. Each estimate is scored (``replay.scoring``, 10 min left out at each end) twice:
- the *sensor frame*: the estimated body attitude turned by the estimated mounting error
  (``mounting_rotvec_deg`` of the summary) against the apparent truth g_true · S exp([e]×) Sᵀ
  (the body attitude that a magnetometer with the nominal mounting S, true S exp([e]×), shows).
  That is what the data determine, whether the mounting is resolved (uncontrolled) or not
  (controlled: docs/kalman.md, *The mounting in the state*); the bounds guard it;
- the *body* attitude against the truth: no worse than the mounting error plus that bound
  (ignoring the mounting), and with an honest σ (mean NEES, σ including the mounting's).

Bounds on the sensor frame: above the figures measured (printed with ``pytest -s``) with the
estimators of commits 786c1d8 / ad63e14 / the mounting in the filter's state: uncontrolled LSQ
0.071° (mounting estimated), orbital 0.137° / 0.248° / 0.298°, solar 0.204° / 0.27–0.30° /
0.263°; |ω err| 4.3e-6, 8.7e-6, 9.9e-6 s⁻¹ now.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from estimator.astro.frames import matrix_to_quat, quat_to_matrix, rotvec_to_matrix
from estimator.estimation.pipeline import Options
from replay.commands.convert import run_convert
from replay.commands.estimate import run_estimate
from replay.commands.simulate import random_files
from replay.mcapfile.reader import read_flight
from replay.mcapfile.schema import SUMMARY_METADATA
from replay.scoring import estimate_series, read_reference, score
from simulator.population import draw_flight

pytestmark = pytest.mark.slow
HOURS = 1.5

#: seed, mode, method → bounds on (attitude RMS °, |ω error| RMS s⁻¹) of the sensor frame (the
#: estimate turned by its estimated mounting) against the apparent truth

CASES = {
    (1000, "uncontrolled", "lsq"): (0.8, 2e-5),
    (2000, "orbital", "ekf"): (0.35, 2e-5),
    (3000, "solar", "ekf"): (0.4, 2e-5),
}
#: mean NEES of the body attitude against its σ (which includes the mounting's): χ²(3) has mean 3
NEES_LIMIT = 12.0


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
    estimate = read_flight(out)
    body = estimate_series(estimate)
    mounting = json.loads(
        estimate.metadata[SUMMARY_METADATA].get("mounting_rotvec_deg", "[0, 0, 0]")
    )
    turn = rotvec_to_matrix(np.radians(mounting))  # the estimated mounting error, body axes
    sensor = dataclasses.replace(
        body, q=matrix_to_quat(quat_to_matrix(body.q) @ turn), omega=body.omega @ turn
    )
    truth = read_reference(tmp_path / "truth.csv")
    a = _apparent(flight)
    seen = dataclasses.replace(
        truth, q=matrix_to_quat(quat_to_matrix(truth.q) @ a), omega=truth.omega @ a
    )
    fig_body = score(body, truth).figures
    fig_sensor = score(sensor, seen).figures
    print(
        f"\n{mode} seed {seed} {method}: sensor frame {fig_sensor['attitude_error_rms_deg']:.4f}°, "
        f"body {fig_body['attitude_error_rms_deg']:.4f}° (mounting error "
        f"{flight.mounting_error_deg:.3f}°, estimated {np.linalg.norm(mounting):.3f}°), |ω err| "
        f"{fig_sensor['omega_error_rms_rad_s']:.3g}, body NEES {fig_body['nees_mean']:.3g}"
    )
    att_limit, omega_limit = CASES[(seed, mode, method)]
    assert fig_sensor["attitude_error_rms_deg"] <= att_limit  # what the data determine
    assert fig_sensor["omega_error_rms_rad_s"] <= omega_limit
    # the body attitude: no worse than ignoring the mounting, with an honest σ
    assert fig_body["attitude_error_rms_deg"] <= flight.mounting_error_deg + att_limit
    assert fig_body["nees_mean"] <= NEES_LIMIT
