"""The ahead-of-time build of the kernels (``python -m replay.aot``, run by ``make``) against
numba's just-in-time compilation of the same source: the same step maps, Jacobians and
angular accelerations for every model, with and without the wheel momentum, on an analytic
environment. Skipped where no build matches the source (no C compiler at install, or an
edited models.py not rebuilt yet)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from estimator.dynamics import models

ROOT = Path(__file__).resolve().parent.parent

RUN = """
import sys
import numpy as np
from estimator.astro.frames import rotvec_to_matrix
from estimator.dynamics import models
from simulator.analytic import circular_environment

env = circular_environment("2020-01-01T00:00:00", 3600.0, 10.0)
rng = np.random.default_rng(11)
out = {"aot": np.array(models.AHEAD_OF_TIME)}
for kind in models.ModelKind:
    for wheels in ((False,) if kind in ("uncontrolled", "gyrostat") else (False, True)):
        model = models.MotionModel(kind, 0.16, -0.45, 0.01, wheels=wheels)
        prm = rng.normal(0.0, 1e-6, model.n_params)
        g0 = rotvec_to_matrix(rng.normal(0.0, 1.0, 3))
        w0 = rng.normal(0.0, 2e-3, 3)
        name = f"{kind}-{wheels}"
        g, w, phi = models.flow(model, env, 0.0, 600.0, g0, w0, prm)
        out[name + "-g"], out[name + "-w"], out[name + "-phi"] = g, w, phi
        nodes = np.arange(0, 40, 4)
        out[name + "-acc"] = models.angular_acceleration(
            model, env, nodes, np.broadcast_to(g0, (10, 3, 3)), w0, np.tile(prm, (10, 1))
        )
np.savez(sys.argv[1], **out)
"""


def _run(path: Path, jit: bool) -> dict[str, np.ndarray]:
    env = {k: v for k, v in os.environ.items() if k != models.JIT_ENV}
    if jit:
        env[models.JIT_ENV] = "1"
    subprocess.run(
        [sys.executable, "-c", RUN, str(path)],
        cwd=ROOT,
        env={**env, "PYTHONPATH": str(ROOT)},
        check=True,
        timeout=600,
    )
    with np.load(path) as data:
        return dict(data)


def test_ahead_of_time_build_against_numba_jit(tmp_path):
    aot = _run(tmp_path / "aot.npz", jit=False)
    if not aot.pop("aot"):
        pytest.skip("no ahead-of-time build of this source (python -m replay.aot)")
    jit = _run(tmp_path / "jit.npz", jit=True)
    assert not jit.pop("aot")
    assert aot.keys() == jit.keys() and len(aot) > 20
    for name, value in aot.items():
        # the same LLVM code for the same CPU (both target the host): equal to the last bit
        np.testing.assert_array_equal(value, jit[name], err_msg=name)
