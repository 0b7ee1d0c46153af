"""Rate-gyro samples as measurements of ω on the estimator's grid (beyond the paper, which
uses the magnetometer alone; docs/kalman.md, *The gyro*).

The filter (12) updates its state at the grid nodes t_n. A gyro samples ω + b_g + white noise
(body axes, rad/s) every few seconds, so every node gets the value at t_n of a least-squares
polynomial in t through the samples of its cell [t_n − T/2, t_n + T/2) (degree 2 with at least
5 samples, 1 with 3–4, the mean with 1–2): the curvature of a tumbling body's ω over a 60 s
cell (~10⁻⁴ rad/s for a 10-min nutation) is then no error. Its variance is the white-noise σ²
times e₀ᵀ(XᵀX)⁻¹e₀ of that fit; the cells do not overlap, so the node values are independent.
σ is that of the data (:func:`white_noise_sigma`) unless given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

#: Fewest gyro samples from which σ and the node values are estimated; fewer: no gyro.
MIN_SAMPLES = 10
#: σ of the prior of the gyro bias b_g per axis, rad/s (0.057 °/s): beyond the biases of
#: MEMS rate gyros (~10⁻⁴) and far beyond the drawn flights' (±3·10⁻⁵, docs/simulator.md).
PRIOR_BIAS_SD = 1e-3
#: Random walk of b_g, rad/s per √s (10⁻⁶ rad/s per √h): the drawn biases are constant; a
#: real one drifts, and a day-long flight would otherwise hold it to 10⁻⁸ rad/s.
BIAS_WALK = 1e-6 / 60.0
#: Half-width (s) of the window of :func:`rate_slope`: ω̇ of (1) with a gyro is the slope of
#: the smoothed ω over ±200 s. The quasi-static microacceleration is the 200 s mean, and ±100 s
#: was worse on 2 of the 10 tuning flights it was tried on (docs/kalman.md, *The gyro*).
SLOPE_HALF_WINDOW_S = 200.0
#: Normal consistency constant of the median absolute deviation.
_MAD_TO_SD = 1.482602218505602


@dataclass(frozen=True)
class GyroMeasurements:
    """ω measured at the grid nodes: ``omega`` (K, 3) rad/s body axes (NaN rows where a cell
    holds no sample), ``variance`` (K, 3) (rad/s)² of each value's white-noise error,
    ``sigma`` (3,) rad/s the per-sample white noise, ``samples`` the samples used."""

    omega: np.ndarray
    variance: np.ndarray
    sigma: np.ndarray
    samples: int

    @property
    def nodes(self) -> int:
        """Number of nodes with a measurement."""
        return int(np.count_nonzero(np.all(np.isfinite(self.omega), axis=1)))


def white_noise_sigma(t: npt.ArrayLike, omega: npt.ArrayLike) -> np.ndarray:
    """σ (3,) rad/s of the white noise of samples ``omega`` (M, 3) at increasing times ``t``
    (M,) s: the median absolute deviation of each sample's departure from the quadratic through
    its neighbours i − 1, i + 1, i + 2 (Lagrange weights l_j), divided by √(1 + Σ l_j²), the
    noise's gain in that departure. A motion quadratic over four samples cancels at any
    spacing (jitter included: plain second differences of a 10-min nutation sampled every
    4 ± 1 s read 10⁻⁵ rad/s for a σ of 10⁻⁶); the median ignores gaps and outliers."""
    t = np.asarray(t, dtype=float)
    w = np.asarray(omega, dtype=float)
    if w.ndim != 2 or w.shape != (len(t), 3) or len(w) < 4:
        raise ValueError(f"omega: expected (M ≥ 4, 3) rad/s samples at M times, got {w.shape}")
    t0, t1, t2, t3 = t[:-3], t[1:-2], t[2:-1], t[3:]  # t1 is predicted from t0, t2, t3
    l0 = (t1 - t2) * (t1 - t3) / ((t0 - t2) * (t0 - t3))
    l2 = (t1 - t0) * (t1 - t3) / ((t2 - t0) * (t2 - t3))
    l3 = (t1 - t0) * (t1 - t2) / ((t3 - t0) * (t3 - t2))
    r = w[1:-2] - (l0[:, None] * w[:-3] + l2[:, None] * w[2:-1] + l3[:, None] * w[3:])
    z = r / np.sqrt(1.0 + l0**2 + l2**2 + l3**2)[:, None]
    return _MAD_TO_SD * np.median(np.abs(z - np.median(z, axis=0)), axis=0)


def on_grid(
    t_grid: npt.ArrayLike,
    t_gyro: npt.ArrayLike,
    omega: npt.ArrayLike,
    step_s: float,
    sigma: npt.ArrayLike | None = None,
) -> GyroMeasurements | None:
    """The gyro's ω at the nodes ``t_grid`` (K,) s (module docstring) from the samples at
    ``t_gyro`` (M,) s (same origin) of ``omega`` (M, 3) rad/s; ``sigma`` (3,) rad/s, default
    :func:`white_noise_sigma`. Samples sharing a time stamp count as one, their mean. None with
    fewer than MIN_SAMPLES distinct finite sample times in the grid's span or a σ that is not
    positive (a quantized or constant output: no white-noise model)."""
    t_grid = np.asarray(t_grid, dtype=float)
    t = np.asarray(t_gyro, dtype=float)
    w = np.asarray(omega, dtype=float)
    if w.shape != (len(t), 3):
        raise ValueError(f"omega: expected shape ({len(t)}, 3), got {w.shape}")
    half = 0.5 * step_s
    keep = np.all(np.isfinite(w), axis=1) & (t >= t_grid[0] - half) & (t < t_grid[-1] + half)
    t, w = t[keep], w[keep]
    order = np.argsort(t, kind="stable")
    t, w = t[order], w[order]
    samples = len(t)
    # samples sharing a time stamp count as one, their mean: a logger's double write repeats
    # one sample, and counting its copies as independent would shrink the variance
    t, first, count = np.unique(t, return_index=True, return_counts=True)
    w = np.add.reduceat(w, first, axis=0) / count[:, None] if len(t) else w
    if len(t) < MIN_SAMPLES:
        return None
    if sigma is None:
        sd = white_noise_sigma(t, w)
    else:
        sd = np.broadcast_to(np.asarray(sigma, dtype=float), 3)
    if not np.all(sd > 0):
        return None
    k_n = len(t_grid)
    out = np.full((k_n, 3), np.nan)
    factor = np.full(k_n, np.nan)
    cell = np.searchsorted(t_grid - half, t, side="right") - 1  # node whose cell holds t
    bounds = np.searchsorted(cell, np.arange(k_n + 1))
    for n in range(k_n):
        lo, hi = bounds[n], bounds[n + 1]
        if hi > lo:
            out[n], factor[n] = _node_value(t[lo:hi] - t_grid[n], w[lo:hi])
    return GyroMeasurements(
        omega=out,
        variance=factor[:, None] * sd[None, :] ** 2,
        sigma=np.array(sd, dtype=float),
        samples=samples,
    )


def _node_value(dt: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """(value at dt = 0 (3,), its variance / σ²) of the polynomial fit of the module docstring
    to the samples ``w`` (m, 3) at distinct offsets ``dt`` (m,) s from the node."""
    m = len(dt)
    degree = 2 if m >= 5 else 1 if m >= 3 else 0
    scale = max(float(np.max(np.abs(dt))), 1.0)
    x = np.vander(dt / scale, degree + 1, increasing=True)
    xtx_inv = np.linalg.inv(x.T @ x)
    coef = xtx_inv @ (x.T @ w)
    return coef[0], float(xtx_inv[0, 0])


def rate_slope(
    t: npt.ArrayLike, omega: npt.ArrayLike, half_window_s: float = SLOPE_HALF_WINDOW_S
) -> tuple[np.ndarray, np.ndarray]:
    """(ω̇ (K, 3) rad/s², its variance factor (K,) s⁻²): the slope of the least-squares line
    through ``omega`` (K, 3) at the times ``t`` (K,) s within ± ``half_window_s`` of each
    time, and 1/Σ(t_j − t̄)² (× the variance of one ω value gives the slope's, for
    independent errors). With a gyro the filter's ω follows the measured rates node by node,
    and the model's ω̇ at that ω (the control law's damping of its noise, ε) no longer
    describes the motion; the measured rates' own slope does (docs/kalman.md, *The gyro*)."""
    t = np.asarray(t, dtype=float)
    w = np.asarray(omega, dtype=float)
    if w.shape != (len(t), 3):
        raise ValueError(f"omega: expected shape ({len(t)}, 3), got {w.shape}")
    lo = np.searchsorted(t, t - half_window_s, side="left")
    hi = np.searchsorted(t, t + half_window_s, side="right")
    slope = np.zeros_like(w)
    factor = np.full(len(t), np.inf)
    for n in range(len(t)):
        dt = t[lo[n] : hi[n]] - t[n]
        dev = dt - dt.mean()
        sxx = float(dev @ dev)
        if sxx > 0:
            slope[n] = dev @ w[lo[n] : hi[n]] / sxx
            factor[n] = 1.0 / sxx
    return slope, factor
