"""Benchmark: a 24 h segment to .rrd (target ≤ 2 s), against per-row logging in the same run.

The segment is ``replay.viz.scene.example_scene``: 8640 grid points at 10 s and 17,280 raw
magnetometer samples (one every 5 s), written to .rrd directly and through an estimate MCAP
(read back as ``replay rrd`` does). The baseline logs the same kinds of entities one row at a
time (``set_time`` + ``log``) on a subset of the grid and is extrapolated linearly.

Last, the whole ``replay rrd`` process on that estimate MCAP (median of 3; target ≤ 0.5 s)
against a process that only imports what it imports, in the same run at the commit printed:
the difference is the work, the rest start-up.

Run: ``.venv/bin/python -m bench.bench_rrd`` (or ``make bench``).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

from bench.record import record
from replay.formats.spacecraft_toml import spacecraft_from_toml
from replay.mcapfile.flight import OrbitSamples
from replay.mcapfile.reader import read_flight
from replay.mcapfile.writer import FlightWriter
from replay.viz.rerunlog import TIMELINE, new_recording, write_rrd
from replay.viz.scene import ReplayScene, example_scene, scene_from_flight

GRID_POINTS = 8640
STEP_S = 10.0
MAG_SAMPLES = 17_280
BASELINE_ROWS = 200
TARGET_S = 2.0
PROCESS_TARGET_S = 0.5
ROOT = Path(__file__).resolve().parent.parent
#: what `replay rrd` imports, without running it
IMPORTS = "import replay.cli, replay.commands.view, replay.viz.rerunlog, replay.mcapfile.reader"


def _process_s(args: list[str]) -> float:
    """Median wall seconds of three ``python ARGS`` processes with this tree first on the path."""
    path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    walls = []
    for _ in range(3):
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, *args], env={**os.environ, "PYTHONPATH": path}, check=True,
            capture_output=True,
        )  # fmt: skip
        walls.append(time.perf_counter() - start)
    return statistics.median(walls)


def _commit() -> str:
    git = ["git", "-C", str(ROOT)]
    head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(
        [*git, "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
    ).stdout.strip()
    return head.stdout.strip() + ("+dirty" if dirty else "")


def _per_row(scene: ReplayScene, path: Path, rows: int) -> float:
    """Log the first ``rows`` grid points row by row; seconds taken."""
    vectors = [
        scene.omega,
        scene.pseudo,
        scene.model_field,
        scene.residuals,
        scene.k,
        scene.bias,
        scene.omega_dot,
        scene.e,
        scene.ba,
        scene.sun_body,
        *scene.microaccel.values(),
    ]
    rec = new_recording(scene)
    rr.set_log_time_enabled(False, recording=rec)
    start = time.perf_counter()
    rec.save(path)
    q_xyzw = np.roll(scene.q, -1, axis=1)
    r_km = scene.r * 1e-3
    for i in range(rows):
        rec.set_time(TIMELINE, timestamp=scene.t[i])
        rec.log("world/earth", rr.Transform3D(quaternion=q_xyzw[i]))
        rec.log("world/spacecraft", rr.Transform3D(translation=r_km[i], quaternion=q_xyzw[i]))
        for name, x in (("measured", scene.pseudo), ("model", scene.model_field)):
            rec.log(f"world/spacecraft/field/{name}", rr.Arrows3D(vectors=[x[i]]))
        for name, x in (("sun", scene.sun_g), ("velocity", scene.v)):
            rec.log(f"world/{name}", rr.Arrows3D(vectors=[x[i]], origins=[r_km[i]]))
        for j, x in enumerate(vectors):
            rec.log(f"plots/p{j}", rr.Scalars(x[i]))
            rec.log(f"plots/p{j}/plus_sigma", rr.Scalars(x[i] + 1.0))
    rec.flush()
    rec.disconnect()
    return time.perf_counter() - start


def _write_estimate_mcap(scene: ReplayScene, path: Path) -> Path:
    """The scene in the estimate MCAP layout of docs/ARCHITECTURE.md (as ``replay estimate``)."""
    t = scene.t

    def cols(names: str, x: np.ndarray) -> dict[str, np.ndarray]:
        return {n: x[:, i] for i, n in enumerate(names.split())}

    sig = " ".join(f"sig_{a}{i}" for a in ("th", "w", "k", "d") for i in (1, 2, 3))
    state = np.hstack(
        [scene.q, scene.omega, scene.k, scene.bias]
        + [scene.sig_theta, scene.sig_omega, scene.sig_k, scene.sig_bias]
    )
    with FlightWriter(path) as w:
        w.add_vectors("/mag", scene.mag_t, scene.mag_body)
        w.add_orbit(OrbitSamples(t, scene.r, scene.v))
        w.add_table("/estimate/pseudo", t, cols("h1 h2 h3", scene.pseudo))
        for topic in ("/estimate/filtered", "/estimate/smoothed"):
            w.add_table(topic, t, cols("qw qx qy qz wx wy wz k1 k2 k3 d1 d2 d3 " + sig, state))
        w.add_frame_transforms("/estimate/attitude", t, scene.q, "greenwich", "body")
        w.add_table("/estimate/angles", t, cols("gamma delta delta_prime beta", scene.angles))
        w.add_table("/estimate/model_field", t, cols("h1 h2 h3", scene.model_field))
        w.add_table("/estimate/residuals", t, cols("r1 r2 r3", scene.residuals))
        w.add_table("/estimate/omega_dot", t, cols("x y z", scene.omega_dot))
        for point, b in scene.microaccel.items():
            w.add_table(f"/estimate/microaccel/{point}", t, cols("b1 b2 b3", b))
        env = np.hstack([scene.e, scene.ba, scene.sun_body])
        w.add_table("/estimate/environment", t, cols("e1 e2 e3 ba1 ba2 ba3 s1 s2 s3", env))
    return path


def main() -> dict[str, float]:
    """Run the benchmark, print the figures and return them."""
    with tempfile.TemporaryDirectory(prefix="bench-rrd-") as tmp:
        tmp = Path(tmp)
        write_rrd(example_scene(10, STEP_S, 10), tmp / "warmup.rrd")
        start = time.perf_counter()
        scene = example_scene(GRID_POINTS, STEP_S, MAG_SAMPLES)
        build_s = time.perf_counter() - start
        start = time.perf_counter()
        path = write_rrd(scene, tmp / "flight.rrd")
        columnar_s = time.perf_counter() - start
        size_mb = path.stat().st_size / 1e6
        mcap = _write_estimate_mcap(scene, tmp / "estimate.mcap")
        start = time.perf_counter()
        flight = read_flight(mcap, parse_spacecraft=spacecraft_from_toml)
        write_rrd(scene_from_flight(flight), tmp / "from_mcap.rrd")
        mcap_s = time.perf_counter() - start
        baseline_s = _per_row(scene, tmp / "per_row.rrd", BASELINE_ROWS)
        rrd = ["-m", "replay", "rrd", str(mcap), "-o", str(tmp / "cli.rrd"), "--force", "-q"]
        process_s = _process_s(rrd)
        imports_s = _process_s(["-c", IMPORTS])
    baseline_full_s = baseline_s * GRID_POINTS / BASELINE_ROWS
    figures = {
        "scene_build_s": build_s,
        "columnar_rrd_s": columnar_s,
        "rrd_size_mb": size_mb,
        "mcap_to_rrd_s": mcap_s,
        "per_row_subset_s": baseline_s,
        "per_row_extrapolated_s": baseline_full_s,
        "speedup": baseline_full_s / columnar_s,
        "process_s": process_s,
        "imports_s": imports_s,
    }
    print(f"24 h segment: {GRID_POINTS} grid points at {STEP_S:g} s, {MAG_SAMPLES} mag samples")
    print(f"  synthetic scene built          {build_s:7.3f} s")
    print(
        f"  scene → .rrd (send_columns)    {columnar_s:7.3f} s   target ≤ {TARGET_S:g} s "
        f"({'met' if columnar_s <= TARGET_S else 'MISSED'}), {size_mb:.1f} MB"
    )
    print(
        f"  estimate MCAP → .rrd           {mcap_s:7.3f} s   (read_flight + scene + the above; "
        f"what `replay rrd` does)"
    )
    print(
        f"  per-row log, {BASELINE_ROWS} rows          {baseline_s:7.3f} s   "
        f"→ {baseline_full_s:.1f} s for {GRID_POINTS} rows (extrapolated)"
    )
    print(f"  columnar is {figures['speedup']:.0f}× faster than per-row logging")
    print(
        f"  `replay rrd` process            {process_s:7.3f} s   target ≤ {PROCESS_TARGET_S:g} s "
        f"({'met' if process_s <= PROCESS_TARGET_S else 'MISSED'}); its imports alone "
        f"{imports_s:.3f} s ({imports_s / process_s:.0%}); commit {_commit()}, "
        f"load {os.getloadavg()[0]:.1f}"
    )
    record(
        "rrd.segment_24h_cli",
        "`replay rrd` of a 24 h estimate, whole process",
        f"{process_s:.2f} s wall (imports {imports_s:.2f} s)",
        baseline=f"per-row `rr.log`, {baseline_full_s:.1f} s for the scene alone "
        f"(columnar {columnar_s:.2f} s)",
        ratio=f"×{figures['speedup']:.0f} (scene → .rrd)",
        target=f"≤ {PROCESS_TARGET_S:g} s",
        met=process_s <= PROCESS_TARGET_S,
    )
    return figures


if __name__ == "__main__":
    main()
