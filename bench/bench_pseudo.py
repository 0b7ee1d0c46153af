"""Speed of the pseudo-measurements (6) against the previous implementation, in the same run.

Cases (synthetic, exactly reproducible): a body spinning at 0.005 rad/s about an axis tilted
0.5 rad from a precession axis (0.0015 rad/s), in a dipole-like field that varies with the
orbit (92 min) and the Earth's rotation, sampled 1–9 s apart (≈ 5 s on average) with 200 nT
Gaussian noise; 3 h (≈ 2,200 samples) and 24 h (≈ 17,000 samples), 60 s grid. Both fits get
the same samples, interval and harmonic limit (as ``pseudo.pseudo_measurements`` computes
them) and run with one BLAS thread (as ``estimator.estimation.pseudo`` does; multithreaded
OpenBLAS on
the shared 2-core machine was 5–20× slower still). Reported: best-of wall times, the ratio,
whether the chosen (degree, K) agree, the largest difference of the pseudo-measurements
on the grid, and for both fits the error against the noise-free signal (max over the interior
grid points n = 1..N−1 and over the two end points, RMS over the interior).

Truth check (ours only): 24 h of foton-uncontrolled, foton-gyrostat and solar-flywheel
(``simulator.simulate``, seed 3, 200 nT noise, zero bias) against the noise-free body-frame
field (IGRF at the orbit position rotated by the true attitude) at the grid points.

Baseline (frozen below, not in the package): the previous ``estimator.estimation.pseudo`` fit — the
harmonic cap doubling with one ``numpy.linalg.qr`` (Q formed) of [trend | harmonics] per cap,
then one QR per trend degree 2..8, each spike-clipping round starting over.

Run: ``.venv/bin/python -m bench`` (all benches) or ``.venv/bin/python bench/bench_pseudo.py``.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from threadpoolctl import threadpool_limits

from estimator.astro.frames import quat_to_matrix
from estimator.astro.timescale import add_seconds, seconds_since
from estimator.estimation import pseudo
from replay.commands.simulate import orbit_file
from simulator import scenarios
from simulator.simulate import field_at, greenwich_attitude, run

T0 = np.datetime64("2007-03-21T12:00:00", "ns")
STEP = 60.0
SIGMA = 200.0
SPIN, PRECESSION, TILT = 0.005, 0.0015, 0.5  # rad/s, rad/s, rad
ORBIT_S = 5520.0


def _rotate(v: np.ndarray, axis: int, angle: np.ndarray) -> np.ndarray:
    """Components of v in axes turned by ``angle`` about ``axis``."""
    i, j = [k for k in range(3) if k != axis]
    c, s = np.cos(angle), np.sin(angle)
    out = v.copy()
    out[:, i], out[:, j] = c * v[:, i] + s * v[:, j], -s * v[:, i] + c * v[:, j]
    return out


def _signal(s: np.ndarray) -> np.ndarray:
    """The noise-free body-frame signal (nT) at ``s`` seconds from T0."""
    u, e = 2 * np.pi * s / ORBIT_S, 2 * np.pi * s / 86164.0
    b = np.column_stack(
        [
            30000 * np.cos(u) * (1 + 0.1 * np.cos(e)),
            3000 * np.sin(e + u),
            -60000 * np.sin(u) * (1 + 0.05 * np.sin(e)),
        ]
    )
    for axis, angle in ((2, PRECESSION * s), (0, np.full(s.size, TILT)), (2, SPIN * s)):
        b = _rotate(b, axis, angle)
    return b


def _case(hours: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    span = hours * 3600.0
    s = np.cumsum(rng.uniform(1.0, 9.0, size=int(span / 4)))
    s = np.concatenate([[0.0], s[s < span]])
    b = _signal(s)
    return add_seconds(T0, s), b + rng.normal(0.0, SIGMA, b.shape), span


def _errors(h: np.ndarray, truth: np.ndarray) -> str:
    """max |error| over the interior grid points and over the two ends, RMS over the interior
    (every component), nT."""
    e = h - truth
    inner, ends = np.abs(e[1:-1]).max(), np.abs(e[[0, -1]]).max()
    return f"{inner:4.0f} {ends:4.0f} {np.sqrt(np.mean(e[1:-1] ** 2)):5.1f}"


# ---- baseline: the previous implementation, frozen -------------------------------------------


def _basis_old(tau, degree, harmonics):
    x = 2.0 * tau - 1.0
    n_trend = degree + 1
    cols = np.empty((tau.size, n_trend + 2 * harmonics))
    for j in range(n_trend):
        cols[:, j] = np.polynomial.legendre.Legendre.basis(j)(x)
    if harmonics:
        phase = np.outer(tau, 2 * np.pi * np.arange(1, harmonics + 1))
        cols[:, n_trend::2], cols[:, n_trend + 1 :: 2] = np.cos(phase), np.sin(phase)
    return cols


def _evaluate_old(degrees, harmonics, coefficients, tau):
    return np.column_stack(
        [_basis_old(tau, int(degrees[i]), int(harmonics[i])) @ coefficients[i] for i in range(3)]
    )


def _nested_old(a, y, n_trend):
    n = len(y)
    cap = (a.shape[1] - n_trend) // 2
    q, r = np.linalg.qr(a)
    c = q.T @ y
    rss_full = np.sum((y - q @ c) ** 2, axis=0)
    tail = np.cumsum((c**2)[::-1], axis=0)[::-1]
    m = n_trend + 2 * np.arange(cap + 1)
    rss = rss_full + np.vstack([tail[m[:-1]], np.zeros((1, 3))])
    ic = n * np.log(np.maximum(rss, 1e-300) / n) + m[:, None] * np.log(n)
    return ic, rss, r, c


def _fit_ic_old(tau, y, max_harmonics):
    n = tau.size
    limit = max(0, min(max_harmonics, (n - 9) // 2 - 1))
    cap = min(limit, 32)
    while True:
        ic, *_ = _nested_old(_basis_old(tau, 2, cap), y, 3)
        if cap >= limit or np.argmin(ic, axis=0).max() < 0.75 * cap:
            break
        cap = min(2 * cap, limit)
    full = _basis_old(tau, 8, cap)
    harmonic_cols = np.arange(9, full.shape[1])
    best = [(np.inf, 0, 0, None, 0.0)] * 3
    for degree in range(2, 9):
        n_trend = degree + 1
        cols = np.concatenate([np.arange(n_trend), harmonic_cols])
        ic, rss, r, c = _nested_old(full[:, cols], y, n_trend)
        k_best = np.argmin(ic, axis=0)
        for i in range(3):
            k = int(k_best[i])
            if ic[k, i] < best[i][0]:
                mi = n_trend + 2 * k
                coef = np.linalg.solve(r[:mi, :mi], c[:mi, i])
                best[i] = (ic[k, i], degree, k, coef, np.sqrt(rss[k, i] / max(n - mi, 1)))
    return (
        np.array([b[1] for b in best]),
        np.array([b[2] for b in best]),
        tuple(b[3] for b in best),
        np.array([b[4] for b in best]),
    )


def _baseline(tau, h, max_harmonics, clip=5.0):
    keep = np.ones(tau.size, dtype=bool)
    for round_ in range(3):
        degrees, harmonics, coefficients, rms = _fit_ic_old(tau[keep], h[keep], max_harmonics)
        resid = np.abs(h - _evaluate_old(degrees, harmonics, coefficients, tau))
        new_keep = np.all(resid <= clip * np.maximum(rms, 1e-9), axis=1)
        if np.array_equal(new_keep, keep) or round_ == 2:
            break
        keep = new_keep
    return degrees, harmonics, coefficients


# ----------------------------------------------------------------------------------------------


def _best_of(repeats: int, fn, *args):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best, out


def _run(hours: float) -> None:
    t, h, period = _case(hours)
    max_harmonics = max(0, min(int(period // (2 * STEP)), (t.size - 3) // 4))
    ours_s, fit = _best_of(3, pseudo.fit_fourier, t, h, T0, period, max_harmonics)
    tau = seconds_since(t, T0) / period
    with threadpool_limits(limits=1, user_api="blas"):
        base_s, (d_old, k_old, c_old) = _best_of(
            1 if hours > 3 else 3, _baseline, tau, h, max_harmonics
        )
    same = np.array_equal(d_old, fit.degrees) and np.array_equal(k_old, fit.harmonics)
    grid = add_seconds(T0, STEP * np.arange(round(period / STEP) + 1))
    tau_grid = seconds_since(grid, T0) / period
    ours_h, old_h = fit(grid), _evaluate_old(d_old, k_old, c_old, tau_grid)
    truth = _signal(seconds_since(grid, T0))
    orders = f"{fit.degrees.tolist()}; {fit.harmonics.tolist()}"
    orders += " same" if same else f" DIFFERENT from {d_old.tolist()}; {k_old.tolist()}"
    print(
        f"{hours:>5.0f}h {t.size:>8d} {ours_s:>7.2f}s {base_s:>8.2f}s "
        f"{base_s / ours_s:>5.1f}×  {orders}  {np.abs(ours_h - old_h).max():.1e} nT  "
        f"vs truth: ours {_errors(ours_h, truth)}, previous {_errors(old_h, truth)}"
    )


def _run_simulated(name: str, hours: float = 24.0, seed: int = 3) -> None:
    sc = scenarios.get(name)
    sc = dataclasses.replace(sc, magnetometer=dataclasses.replace(sc.magnetometer, bias=(0, 0, 0)))
    _, _, orbit = orbit_file(sc, hours * 3600.0)
    sim = run(sc, orbit, hours * 3600.0, seed)
    h_B = sim.mag @ quat_to_matrix(np.asarray(sc.magnetometer.sensor_to_body, float)).T
    seconds, pm = _best_of(1, pseudo.pseudo_measurements, sim.mag_t, h_B)
    g = greenwich_attitude(sim.history, sim.t0, seconds_since(pm.t, sim.t0))
    truth = np.einsum("nji,nj->ni", g, field_at(orbit, pm.t))
    orders = f"{pm.fit.degrees.tolist()}; {pm.fit.harmonics.tolist()}"
    print(
        f"{name:>18} {hours:.0f}h {sim.mag_t.size:>6d} {seconds:>6.2f}s  {orders}  "
        f"{_errors(pm.h, truth)}"
    )


def main() -> None:
    print(
        f"{'case':>6} {'samples':>8} {'ours':>8} {'baseline':>9} {'ratio':>6}  (d; K)  max|Δh|  "
        "vs truth (nT): max interior, max ends, RMS interior"
    )
    for hours in (3.0, 24.0):
        _run(hours)
    print(f"{'simulated':>18} span samples  fit  (d; K)  vs truth: max interior, ends, RMS (nT)")
    for name in ("foton-uncontrolled", "foton-gyrostat", "solar-flywheel"):
        _run_simulated(name)


if __name__ == "__main__":
    main()
