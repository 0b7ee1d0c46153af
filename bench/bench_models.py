"""Speed of estimator.dynamics.models: RK steps with Jacobian and EKF/smoother-like phase_step
loops.

Run: ``.venv/bin/python bench/bench_models.py`` (numba kernels are compiled/cached first).
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from estimator.astro.frames import rotvec_to_matrix
from estimator.dynamics.models import MotionModel, flow, phase_step, propagate
from simulator.analytic import circular_environment

T0 = "2007-03-21T12:00:00"
G0 = rotvec_to_matrix(np.array([0.4, -1.1, 0.7]))
W0 = np.array([1e-4, -2e-4, 1.5e-4])


def _best(fn, *args, repeat: int = 5) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t)
    return best


def _forward_backward(model, env, grid, x) -> None:
    """One phase_step per grid interval forward, then one per interval backward (F⁻¹)."""
    for a, b in itertools.pairwise(grid):
        phase_step(model, env, a, b, x)
    for a, b in itertools.pairwise(grid[::-1]):
        phase_step(model, env, a, b, x)


def _flows(model, env, n, prm, jacobian) -> None:
    for _ in range(n):
        flow(model, env, 0.0, 60.0, G0, W0, prm, jacobian)


def main() -> None:
    env3 = circular_environment(T0, 3 * 3600.0, 30.0)
    env3f = circular_environment(T0, 3 * 3600.0, 15.0)
    env24 = circular_environment(T0, 24 * 3600.0, 5.0)
    grid3 = np.arange(0.0, env3.duration + 1, 60.0)
    grid24 = np.arange(0.0, env24.duration + 1, 10.0)
    for kind in ("uncontrolled", "solar", "gyrostat"):
        model = MotionModel(kind, lam=0.16, mu=-0.45, xi=0.01)
        prm = np.zeros(model.n_params)
        x = np.r_[0.3, -0.8, 0.5, W0, prm, 0.0, 0.0, 0.0]
        _flows(model, env3, 1, prm, True)
        t_prop = _best(propagate, model, env3, grid3, G0, W0, prm)
        t_flow = _best(_flows, model, env3, 1000, prm, True) / 1000
        t_flow0 = _best(_flows, model, env3, 1000, prm, False) / 1000
        t_ekf = _best(_forward_backward, model, env3, grid3, x, repeat=3)
        t_ekf_f = _best(_forward_backward, model, env3f, grid3, x, repeat=3)
        t_day = _best(_forward_backward, model, env24, grid24, x, repeat=1)
        print(
            f"{kind}: kernel {t_prop / (len(grid3) - 1) * 1e6:.1f} µs per 60-s RK step with "
            f"Jacobian; flow() call {t_flow * 1e6:.1f} µs ({t_flow0 * 1e6:.1f} without); "
            f"phase_step fwd+bwd 3 h @ 60 s: {t_ekf * 1e3:.1f} ms (h = 60 s), "
            f"{t_ekf_f * 1e3:.1f} ms (h = 30 s); 24 h @ 10 s: {t_day:.2f} s"
        )


if __name__ == "__main__":
    main()
