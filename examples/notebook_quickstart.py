"""Quick start of the Python API (docs/api.md), cell by cell as in a notebook.

Run: ``python examples/notebook_quickstart.py [OUTPUT_DIR]`` (default ``out/quickstart``).
Takes a bundled sample through convert → estimate → score → .rrd in a few seconds.
"""

import sys
from pathlib import Path

import replay

sample = Path(__file__).resolve().parent.parent / "samples" / "foton-orbital"
out = Path(sys.argv[1] if len(sys.argv) > 1 else "out/quickstart")
out.mkdir(parents=True, exist_ok=True)

# %% raw telemetry → flight MCAP (paths as str or Path)
flight = replay.convert(
    mag=sample / "mag.csv",
    gyro=sample / "gyro.csv",
    orbit=str(sample / "orbit.tle"),
    spacecraft=sample / "spacecraft.toml",
    output=out / "flight.mcap",
    force=True,
)
print(f"{flight.spacecraft.name}: {len(flight.mag)} magnetometer samples")

# %% attitude estimate: EKF + smoother, the model from spacecraft.toml
est = replay.estimate(flight, method="ekf", output=out / "estimate.mcap", force=True)
attitude = est.attitude  # pyarrow.Table: time, qw..qz, wx..wz, sig_th1..3, sig_w1..3
units = {f.name: f.metadata[b"unit"].decode() for f in attitude.schema}
print(f"model {est.model}: {attitude.num_rows} grid points")
print({name: units[name] for name in attitude.column_names[:8]})  # time, qw..qz, wx..wz
print(est.microaccel.slice(0, 2).to_pylist())  # .to_pandas() with pandas installed

# %% accuracy against the simulator's truth (first and last 10 min left out)
score = replay.score(est, sample / "truth.csv", trim_s=600.0)
for key in ("attitude_error_rms_deg", "omega_error_rms_rad_s", "within_3sigma_fraction"):
    print(f"{key} = {score.figures[key]:.4g}")

# %% the Rerun recording (open with `rerun out/quickstart/flight.rrd`)
path = replay.write_rrd(est, out / "flight.rrd", truth=sample / "truth.csv", force=True)
print(f"wrote {path}")
