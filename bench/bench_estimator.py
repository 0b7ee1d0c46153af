"""Speed of the EKF (12) + smoother (13), and a first-draft baseline in the same run.

The filter and the smoother run their compiled steps (``estimator.estimation.kalman_kernels``)
and, in the same run, the Python loop they replace (``reference=True``): both times, their
ratio (wall and CPU time: on a loaded machine the CPU time is the cost of the work) and the
largest difference of the smoothed attitude matrices are printed with the commit
measured (``git describe --always --dirty``) and whether the steps came from the ahead-of-time
build.
The models' step map with its Jacobian over the same grid, forwards and backwards
(``models.propagate``), is timed too: the part of a compiled run that is the integration.

Cases (synthetic: analytic circular orbit and dipole field, truth from ``models.flow`` with
200 nT noise on h; the environment at dt = step/6 as in ``estimator.estimation.pipeline``):
3 h at a 60 s grid (180 steps) and 24 h at a 10 s grid (8640 steps), uncontrolled model (3)
and solar model (5). Reported: best-of wall times, the 24 h / 3 h ratio per step (cost linear
in N ⇒ ≈ 1), peak traced memory of the 24 h run (tracemalloc, separate run), and the time of
the same 3 h problem through filterpy's ``ExtendedKalmanFilter`` with scipy ``solve_ivp`` and
forward-difference Jacobians on the paper's phase vector (γg, δg, βg, ω, p, Δ), the way one
would write it first; our time is given as a ratio to it.

Run: ``.venv/bin/python -m bench`` (all benches) or ``.venv/bin/python bench/bench_estimator.py``.
"""

from __future__ import annotations

import subprocess
import time
import tracemalloc
from pathlib import Path

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.integrate import solve_ivp

from bench.record import record
from estimator.astro.constants import OMEGA_EARTH
from estimator.astro.frames import (
    angles_from_matrix,
    matrix_from_angles,
    rotation_angle_between,
    rotvec_to_matrix,
    skew,
)
from estimator.dynamics.models import MotionModel, angular_acceleration, flow, propagate
from estimator.estimation import kalman_kernels
from estimator.estimation.kalman import (
    NoiseSettings,
    Prior,
    ekf,
    ekf_smoother,
    field_at_grid,
    smooth,
)
from simulator.analytic import circular_environment

T0 = "2007-03-21T12:00:00"
SIGMA_H = 200.0
MODELS = {
    "uncontrolled": (MotionModel("uncontrolled", lam=0.8, mu=-0.3), np.array([1e-4, -2e-4, 1e-4])),
    "solar": (MotionModel("solar", lam=0.16, mu=-0.45, xi=0.01), np.zeros(3)),
}


def _case(kind: str, hours: float, step: float, seed: int = 0):
    """Environment, grid, truth attitude and pseudo-measurements, prior (g0, ω0, k0, Δ0, P0)."""
    model, params = MODELS[kind]
    env = circular_environment(T0, hours * 3600.0, step / 6, rho=5e-12, sun_G=(0, 1, 0))
    t = np.arange(round(hours * 3600 / step) + 1) * step
    rng = np.random.default_rng(seed)
    g = np.empty((len(t), 3, 3))
    g[0] = rotvec_to_matrix([0.3, -0.2, 1.0])
    w = np.array([1e-3, -2e-3, 1.5e-3])
    for n in range(1, len(t)):
        g[n], w, _ = flow(model, env, t[n - 1], t[n], g[n - 1], w, params, False)
    bias = np.array([300.0, -150.0, 80.0])
    h = np.einsum("kji,kj->ki", g, field_at_grid(env, t)) + bias
    h += rng.normal(0.0, SIGMA_H, h.shape)
    k_var = (1e-4) ** 2 if kind == "uncontrolled" else (1e-7) ** 2  # p (m/kg)² or ε (s⁻⁴)
    p0 = np.diag([0.02**2] * 3 + [(1e-4) ** 2] * 3 + [k_var] * 3 + [300.0**2] * 3)
    w0 = np.array([1e-3, -2e-3, 1.5e-3]) + 5e-5
    prior = Prior(g[0] @ rotvec_to_matrix([0.01, -0.01, 0.01]), w0, params * 0.5, np.zeros(3), p0)
    return model, env, t, h, g, prior


def _noise(kind: str) -> NoiseSettings:
    q_params = (1e-14,) * 3 if kind == "uncontrolled" else (1e-18,) * 3
    return NoiseSettings(
        sigma_meas=SIGMA_H, q_attitude=1e-10, q_omega=1e-14, q_params=q_params, q_bias=1.0
    )


def _best(repeat: int, fn, *args) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t)
    return best, out


class _FirstDraftEKF(ExtendedKalmanFilter):
    """filterpy EKF on (γg, δg, βg, ω, k, Δ): solve_ivp steps, forward-difference A and B."""

    def __init__(self, model, env, params_dim: int = 3):
        super().__init__(dim_x=9 + params_dim, dim_z=3)
        self.model, self.env = model, env
        self.t_from = self.t_to = 0.0

    def _rhs(self, t, y):
        g = y[:9].reshape(3, 3)
        w = y[9:12]
        j = min(max(round(t / self.env.dt), 0), self.env.n_nodes - 1)
        wd = angular_acceleration(self.model, self.env, [j], g[None], w[None], self._k)[0]
        gd = g @ skew(w) - skew([0.0, 0.0, OMEGA_EARTH]) @ g  # Poisson, Greenwich frame
        return np.concatenate([gd.ravel(), wd])

    def step_map(self, x):
        self._k = x[6:9]
        y0 = np.concatenate([matrix_from_angles(*x[0:3]).ravel(), x[3:6]])
        sol = solve_ivp(self._rhs, (self.t_from, self.t_to), y0, rtol=1e-9, atol=1e-12)
        g1 = sol.y[:9, -1].reshape(3, 3)
        u, _, vt = np.linalg.svd(g1)
        x1 = x.copy()
        x1[0:3] = angles_from_matrix(u @ vt)
        x1[3:6] = sol.y[9:12, -1]
        return x1

    def jacobian_fd(self, fn, x, m):
        f0 = fn(x)
        jac = np.empty((m, len(x)))
        for i in range(len(x)):
            d = max(abs(x[i]) * 1e-6, 1e-9 if i < 9 else 1e-3)
            xp = x.copy()
            xp[i] += d
            jac[:, i] = (fn(xp) - f0) / d
        return f0, jac

    def predict_x(self, u=0):
        pass  # the state is advanced in run(), with the Jacobian, before predict()


def _baseline(model, env, t, h, prior, noise):
    g0, w0, k0, d0, p0 = prior.g0, prior.omega0, prior.params0, prior.bias0, prior.p0
    fd = _FirstDraftEKF(model, env)
    gamma, delta, beta = angles_from_matrix(g0)
    fd.x = np.concatenate([[gamma, delta, beta], w0, k0, d0])
    fd.P = p0.copy()  # attitude variances taken as those of the angles (first draft)
    fd.Q = noise.process_noise()
    fd.R = noise.measurement_noise()
    field = field_at_grid(env, t)

    def hx(x):
        return matrix_from_angles(*x[0:3]).T @ fd.field_n + x[9:12]

    def h_jac(x):
        return fd.jacobian_fd(hx, x, 3)[1]

    out = np.empty((len(t), 3, 3))
    for n in range(len(t)):
        if n > 0:
            fd.t_from, fd.t_to = t[n - 1], t[n]
            fd.x, fd.F = fd.jacobian_fd(fd.step_map, fd.x, 12)
            fd.predict()
        fd.field_n = field[n]
        fd.update(h[n], h_jac, hx)
        out[n] = matrix_from_angles(*fd.x[0:3])
    return out


def _best_cpu(repeat: int, fn, *args) -> tuple[float, float, object]:
    """(best wall time, best CPU time of this process, result): on a loaded machine the CPU
    time is the cost of the work itself, the wall time also the waits for a core."""
    wall, cpu, out = np.inf, np.inf, None
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn(*args)
        cpu = min(cpu, time.process_time() - c)
        wall = min(wall, time.perf_counter() - t)
    return wall, cpu, out


def _commit() -> str:
    """The commit measured (``git describe --always --dirty``), or "unknown"."""
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return out.stdout.strip()


def _reference(model, env, t, h, prior, noise):
    """EKF + smoother on the Python loop (the reference of the compiled steps)."""
    filtered = ekf(model, env, t, h, prior, noise, reference=True)
    return filtered, smooth(model, env, filtered, noise, reference=True)


def _flows(model, env, t, g, prior) -> None:
    """The step map with its Jacobian over the grid, forwards then backwards."""
    g_end, w_end, _ = propagate(model, env, t, g[0], prior.omega0, prior.params0)
    propagate(model, env, t[::-1], g_end[-1], w_end[-1], prior.params0)


def _compiled_vs_reference(kind, model, cases) -> None:
    """Compiled and reference EKF + smoother in this run: times, ratio, attitude difference."""
    for key, label, (env, t, h, g, prior, repeat), limit in cases:
        args = (model, env, t, h, prior, _noise(kind))
        t_c, c_c, (_, s_c) = _best_cpu(repeat, ekf_smoother, *args)
        t_r, c_r, (_, s_r) = _best_cpu(max(1, repeat // 2), _reference, *args)
        t_flow, c_flow, _ = _best_cpu(repeat, _flows, model, env, t, g, prior)
        diff = np.max(np.abs(s_c.g - s_r.g))  # arccos of the angle would floor at 2e-8
        print(
            f"  {label} ({len(t) - 1} steps), wall (CPU): compiled {t_c * 1e3:.1f} "
            f"({c_c * 1e3:.1f}) ms (target {limit}), reference {t_r * 1e3:.1f} ({c_r * 1e3:.1f}) "
            f"ms: ×{t_r / t_c:.1f} (×{c_r / c_c:.1f}); the step map with its Jacobian both ways "
            f"{t_flow * 1e3:.1f} ({c_flow * 1e3:.1f}) ms, {c_flow / c_c:.0%} of the compiled CPU "
            f"time; smoothed attitude matrices differ by {diff:.1e} at most",
            flush=True,
        )
        record(
            f"estimator.ekf_{key}.{kind}",
            f"EKF + smoother, {label}, {kind} model, in-process",
            f"{t_c * 1e3:.1f} ms wall ({c_c * 1e3:.1f} ms CPU)",
            baseline=f"the Python step loop (`reference=True`), {t_r * 1e3:.0f} ms wall",
            ratio=f"×{t_r / t_c:.1f}",
            target=f"≤ {limit}",
            met=t_c <= float(limit.split()[0]) / 1e3,
        )


def _bench(kind: str) -> None:
    noise = _noise(kind)
    model, env3, t3, h3, g3, prior3 = _case(kind, 3.0, 60.0)
    _, env24, t24, h24, g24, prior24 = _case(kind, 24.0, 10.0)
    ekf_smoother(model, env3, t3[:3], h3[:3], prior3, noise)  # numba caches, warm-up
    args3 = (model, env3, t3, h3, prior3, noise)
    args24 = (model, env24, t24, h24, prior24, noise)
    print(f"{kind} (model {model.kind}), compiled steps against the Python loop:")
    _compiled_vs_reference(
        kind,
        model,
        [
            ("3h_60s", "3 h at 60 s", (env3, t3, h3, g3, prior3, 5), "10 ms"),
            ("24h_10s", "24 h at 10 s", (env24, t24, h24, g24, prior24, 2), "250 ms"),
        ],
    )
    t_f3, f3 = _best(5, ekf, *args3)
    t_fs3, (_, s3) = _best(5, ekf_smoother, *args3)
    t_fs24, (_, s24) = _best(2, ekf_smoother, *args24)
    tracemalloc.start()
    ekf_smoother(*args24)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    per3, per24 = t_fs3 / (len(t3) - 1), t_fs24 / (len(t24) - 1)
    err3 = np.degrees(np.sqrt(np.mean(rotation_angle_between(s3.g, g3) ** 2)))
    err24 = np.degrees(np.sqrt(np.mean(rotation_angle_between(s24.g, g24) ** 2)))
    print(
        f"{kind} (model {model.kind}):\n"
        f"  3 h @ 60 s ({len(t3) - 1} steps): EKF {t_f3 * 1e3:.1f} ms, "
        f"EKF + smoother {t_fs3 * 1e3:.1f} ms (limit 500 ms); attitude RMS {err3:.3f}°\n"
        f"  24 h @ 10 s ({len(t24) - 1} steps): EKF + smoother {t_fs24:.2f} s "
        f"(limit 10 s); attitude RMS {err24:.3f}°\n"
        f"  per step {per3 * 1e6:.0f} µs (3 h) vs {per24 * 1e6:.0f} µs (24 h): "
        f"24 h / 3 h time ratio {t_fs24 / t_fs3:.1f} for N ratio "
        f"{(len(t24) - 1) / (len(t3) - 1):.0f} (per-step ratio {per24 / per3:.2f})\n"
        f"  peak traced memory of the 24 h run: {peak / 2**20:.1f} MiB",
        flush=True,
    )
    if kind != "uncontrolled":
        return
    t_base, g_base = _best(1, _baseline, model, env3, t3, h3, prior3, noise)
    err_b = np.degrees(np.sqrt(np.mean(rotation_angle_between(g_base, g3) ** 2)))
    err_f = np.degrees(np.sqrt(np.mean(rotation_angle_between(f3.g, g3) ** 2)))
    print(
        f"  baseline (filterpy ExtendedKalmanFilter + solve_ivp + finite differences, "
        f"filter only), 3 h @ 60 s: {t_base:.1f} s, filtered attitude RMS "
        f"{err_b:.3f}° (ours {err_f:.3f}°)\n"
        f"  ours / baseline: EKF {t_f3 / t_base:.2e} (×{t_base / t_f3:.0f} faster), "
        f"EKF + smoother {t_fs3 / t_base:.2e} (×{t_base / t_fs3:.0f} faster)",
        flush=True,
    )
    record(
        "estimator.filterpy_3h",
        "EKF (filter only), 3 h at 60 s, uncontrolled model",
        f"{t_f3 * 1e3:.1f} ms",
        baseline=f"filterpy `ExtendedKalmanFilter` + `solve_ivp` + finite differences, "
        f"{t_base:.1f} s",
        ratio=f"×{t_base / t_f3:,.0f}",
    )


def main() -> None:
    build = "ahead-of-time build" if kalman_kernels.AHEAD_OF_TIME else "numba just in time"
    print(f"commit {_commit()}; filter and smoother steps from the {build}", flush=True)
    for kind in MODELS:
        _bench(kind)


if __name__ == "__main__":
    main()
