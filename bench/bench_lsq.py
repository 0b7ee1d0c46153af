"""Speed of the least squares (7), and a first-draft baseline on the same problem.

Case (synthetic: analytic circular orbit at 280 km and dipole field; truth from
``models.propagate`` of model (3) with 200 nT noise and constant biases on the pseudo-
measurements; environment at dt = step/6 as in ``estimator.estimation.pipeline``): 3 h at a 60 s
grid,
z = (attitude, ω, p), dim 9. Reported: best-of wall times of ``lsq.gauss_newton`` from a
start 1°, 4e-6 rad/s in ω and 10 % in p off the truth (inside the basin
of convergence over 3 h), of ``lsq.solve`` with no prior attitude (coarse search +
staged Gauss–Newton), and of the same fit written the way one would first write it:
``scipy.optimize.least_squares`` with 2-point finite-difference Jacobians, the residual
integrating the model with ``solve_ivp`` (RK45, rtol 1e-9) on the paper's z = (γg, δg, βg,
ω, p), biases eliminated as in (7). The baseline is stopped after its first Jacobian (a full
run took 593 s here and stalled at 1.0° from the 0.9° start); its cost per Gauss–Newton iteration
(one residual and a 2-point Jacobian) times the iterations our fit needs gives the ratio.

Run: ``.venv/bin/python -m bench`` (all benches) or ``.venv/bin/python bench/bench_lsq.py``.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

from bench.record import record
from estimator.astro.constants import OMEGA_EARTH
from estimator.astro.frames import (
    angles_from_matrix,
    matrix_from_angles,
    rotation_angle_between,
    rotvec_to_matrix,
    skew,
)
from estimator.dynamics.models import MotionModel, angular_acceleration, propagate
from estimator.estimation import lsq
from simulator.analytic import circular_environment

T0 = "2007-03-21T12:00:00"
HOURS, STEP = 3.0, 60.0
SIGMA_H = 200.0
MODEL = MotionModel("uncontrolled", lam=0.92, mu=-0.55)
P_TRUE = np.array([-2.3e-4, -3.4e-4, -2.6e-4])
W_TRUE = np.array([1.2e-3, -2.4e-3, 2.9e-3])
#: the baseline is stopped after this many residual evaluations (one took ~3 s here)
BASELINE_NFEV = 1


def _case(seed: int = 0):
    env = circular_environment(T0, HOURS * 3600.0, STEP / 6, altitude_m=280e3, rho=3e-11)
    t = np.arange(round(HOURS * 3600 / STEP) + 1) * STEP
    g_true, _, _ = propagate(MODEL, env, t, rotvec_to_matrix([1.1, -2.0, 0.7]), W_TRUE, P_TRUE)
    rng = np.random.default_rng(seed)
    h = lsq.model_field(env, t, g_true) + np.array([150.0, -250.0, 80.0])
    h += rng.normal(0.0, SIGMA_H, h.shape)
    g_start = g_true[0] @ rotvec_to_matrix(np.radians([0.6, -0.5, 0.6]))
    h_dot0 = (lsq.model_field(env, t[1:2], g_true[1:2]) - lsq.model_field(env, t[:1], g_true[:1]))[
        0
    ] / STEP
    w_start = W_TRUE + np.array([3e-6, -2e-6, 2e-6])
    return env, t, h, g_true, (g_start, w_start, 0.9 * P_TRUE), h_dot0


def _best(repeat: int, fn, *args, **kwargs):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn(*args, **kwargs)
        best = min(best, time.perf_counter() - t)
    return best, out


def _baseline_residuals(env, t, h):
    """The residual of a first-draft fit: solve_ivp over the grid on z = (γg, δg, βg, ω, p)."""
    field = env.field[np.rint(t / env.dt).astype(int)]

    def rhs(s, y, p):
        g = y[:9].reshape(3, 3)
        w = y[9:12]
        j = min(max(round(s / env.dt), 0), env.n_nodes - 1)
        wd = angular_acceleration(MODEL, env, [j], g[None], w[None], p)[0]
        gd = g @ skew(w) - skew([0.0, 0.0, OMEGA_EARTH]) @ g  # Poisson, Greenwich frame
        return np.concatenate([gd.ravel(), wd])

    def residuals(z):
        y0 = np.concatenate([matrix_from_angles(*z[0:3]).ravel(), z[3:6]])
        sol = solve_ivp(rhs, (t[0], t[-1]), y0, t_eval=t, args=(z[6:9],), rtol=1e-9, atol=1e-12)
        g = sol.y[:9].T.reshape(-1, 3, 3)
        r = h - np.einsum("kji,kj->ki", g, field)
        return (r - r.mean(axis=0)).ravel()  # the biases eliminated, as in (7)

    return residuals


def _baseline(residuals, start, max_nfev):
    """scipy least_squares (trf, 2-point finite-difference Jacobian), at most max_nfev."""
    g0, w0, p0 = start
    z0 = np.concatenate([angles_from_matrix(g0), w0, p0])
    scale = np.array([1.0] * 3 + [1e-3] * 3 + [1e-4] * 3)
    return least_squares(
        residuals, z0, jac="2-point", x_scale=scale, method="trf", max_nfev=max_nfev
    )


def main() -> None:
    env, t, h, g_true, start, h_dot0 = _case()
    lsq.gauss_newton(MODEL, env, t[:5], h[:5], *start)  # numba caches, warm-up
    t_gn, res = _best(5, lsq.gauss_newton, MODEL, env, t, h, *start)
    t_solve, res_free = _best(3, lsq.solve, MODEL, env, t, h, h_dot0=h_dot0)
    err = np.degrees(rotation_angle_between(res.g0, g_true[0]))
    err_free = np.degrees(rotation_angle_between(res_free.g0, g_true[0]))
    print(
        f"least squares (7), model (3), dim z = {res.dim}, {HOURS:.0f} h @ {STEP:.0f} s "
        f"({len(t) - 1} steps):\n"
        f"  Gauss-Newton from a start 1° / 4e-6 rad/s / 10 % in p off: {t_gn * 1e3:.0f} ms "
        f"({res.iterations} iterations, σ = {res.sigma:.0f} nT, attitude error at t0 "
        f"{err:.3f}°) (limit 2 s)\n"
        f"  with no prior attitude (coarse search + staged Gauss-Newton): {t_solve:.2f} s "
        f"(σ = {res_free.sigma:.0f} nT, attitude error at t0 {err_free:.3f}°)",
        flush=True,
    )
    residuals = _baseline_residuals(env, t, h)
    t_base, sol = _best(1, _baseline, residuals, start, BASELINE_NFEV)
    per_eval = t_base / (sol.nfev + sol.njev * res.dim)
    iteration = per_eval * (res.dim + 1)  # one residual and its 2-point Jacobian
    print(
        f"  baseline (scipy least_squares + solve_ivp + finite differences), stopped after "
        f"{sol.nfev} residual and {sol.njev} Jacobian evaluations: {t_base:.1f} s, i.e. "
        f"{per_eval:.2f} s per integration, {iteration:.1f} s per Gauss-Newton iteration\n"
        f"  ours / baseline per iteration: {t_gn / res.iterations / iteration:.2e}; for the "
        f"{res.iterations} iterations our fit takes the baseline needs ≥ "
        f"{iteration * res.iterations:.0f} s: ours / baseline ≤ "
        f"{t_gn / (iteration * res.iterations):.2e} (×{iteration * res.iterations / t_gn:.0f})",
        flush=True,
    )
    record(
        "lsq.gauss_newton_3h",
        f"least squares (7), {HOURS:.0f} h at {STEP:.0f} s, {res.iterations} Gauss-Newton "
        "iterations",
        f"{t_gn * 1e3:.0f} ms",
        baseline=f"scipy least_squares + solve_ivp + finite differences, {iteration:.1f} s per "
        "iteration",
        ratio=f"×{iteration * res.iterations / t_gn:,.0f}",
        target="≤ 2 s",
        met=t_gn <= 2.0,
    )


if __name__ == "__main__":
    main()
