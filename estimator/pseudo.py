"""Pseudo-measurements (6) of Glotov & Sazonov (2010), method.md §5.

Each body-frame field component measured over [t0, t0 + T] is smoothed by a finite Fourier
series in the base period T *plus* a quadratic trend (method.md §9: a plain series rings at the
interval ends), and sampled on the uniform grid t_n = t0 + nT/N, n = 0..N:

    f_i(t) = Σ_{j=0..d_i} a_ij P_j(x) + Σ_{k=1..K_i} [c_ik cos(2πkτ) + s_ik sin(2πkτ)],
    τ = (t − t0)/T,  x = 2τ − 1,  h_i⁽ⁿ⁾ = f_i(t_n)                                      (6)

(P_j Legendre polynomials; the paper's series with a trend of degree d_i ≥ 2 added). The trend
degree d_i ∈ 2..8 and the number of harmonics K_i are chosen per component by the Bayesian
information criterion n·ln(RSS/n) + (d + 1 + 2K)·ln n over K = 0..K_max, with K_max = T/(2·step)
(the grid's Nyquist limit); samples further than ``clip`` RMS errors from the
fit are dropped and the series refitted (a spike must not distort the series).

Gaps: the fit *refuses* data with a gap longer than ``max_gap_s`` inside [t0, t0 + T] (the
series would ring across it), raising ``DataGapError`` that names the gap; choose start/end
within one contiguous segment (``contiguous_segments`` lists them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .timescale import NS, add_seconds, format_iso, from_unix_ns, seconds_since, unix_ns

Criterion = Literal["bic", "aic"]
MIN_DEGREE = 2
MAX_DEGREE = 8


class DataGapError(ValueError):
    """The data have a gap longer than allowed inside the requested interval."""


@dataclass(frozen=True)
class FourierFit:
    """The smoothing series f_i(t) of (6) for the three components.

    Component i has a Legendre trend of degree ``degrees[i]`` (≥ 2) and ``harmonics[i]``
    harmonics; ``coefficients[i]`` = (trend coefficients, c1, s1, c2, s2, ...) in nT;
    ``rms`` the RMS smoothing error per component (nT, over the samples used);
    ``n_used``/``n_rejected``: samples kept / dropped as outliers.
    """

    t0: np.datetime64
    period_s: float
    degrees: np.ndarray
    harmonics: np.ndarray
    coefficients: tuple[np.ndarray, np.ndarray, np.ndarray]
    rms: np.ndarray
    n_used: int
    n_rejected: int

    def __call__(self, t, derivative: int = 0) -> np.ndarray:
        """f(t) (nT) or its first/second time derivative (nT/s, nT/s²), shape (M, 3)."""
        tau = np.ravel(seconds_since(np.asarray(t, dtype=NS), self.t0) / self.period_s)
        return _evaluate(self.degrees, self.harmonics, self.coefficients, tau, derivative) / (
            self.period_s**derivative
        )


@dataclass(frozen=True)
class PseudoMeasurements:
    """h_i⁽ⁿ⁾ = f_i(t_n) on t_n = t0 + n·step (n = 0..N), body frame, nT."""

    t: np.ndarray
    h: np.ndarray
    step_s: float
    fit: FourierFit

    @property
    def rms(self) -> np.ndarray:
        """RMS smoothing error per component, nT."""
        return self.fit.rms


def _basis(tau: np.ndarray, degree: int, harmonics: int, derivative: int = 0) -> np.ndarray:
    """Columns [P0(x)..P_degree(x), cos 2πτ, sin 2πτ, ..., cos 2πKτ, sin 2πKτ], x = 2τ − 1,
    or their τ-derivatives."""
    if derivative not in (0, 1, 2):
        raise ValueError(f"derivative must be 0, 1 or 2, got {derivative}")
    x = 2.0 * tau - 1.0
    n_trend = degree + 1
    cols = np.empty((tau.size, n_trend + 2 * harmonics))
    for j in range(n_trend):
        leg = np.polynomial.legendre.Legendre.basis(j).deriv(derivative)
        cols[:, j] = leg(x) * 2.0**derivative
    if harmonics:
        w = 2 * np.pi * np.arange(1, harmonics + 1)
        phase = np.outer(tau, w)
        c, s = np.cos(phase), np.sin(phase)
        if derivative == 1:
            c, s = -w * s, w * c
        elif derivative == 2:
            c, s = -(w**2) * c, -(w**2) * s
        cols[:, n_trend::2], cols[:, n_trend + 1 :: 2] = c, s
    return cols


def _evaluate(degrees, harmonics, coefficients, tau: np.ndarray, derivative: int = 0):
    return np.column_stack(
        [
            _basis(tau, int(degrees[i]), int(harmonics[i]), derivative) @ coefficients[i]
            for i in range(3)
        ]
    )


def contiguous_segments(t, max_gap_s: float = 600.0) -> list[tuple[np.datetime64, np.datetime64]]:
    """(first, last) sample time of each run of samples without a gap longer than max_gap_s."""
    t = np.asarray(t, dtype=NS)
    if t.size == 0:
        return []
    breaks = np.nonzero(seconds_since(t[1:], t[:-1]) > max_gap_s)[0]
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [t.size - 1]])
    return [(t[a], t[b]) for a, b in zip(starts, ends, strict=True)]


def _check_gaps(t: np.ndarray, start: np.datetime64, end: np.datetime64, max_gap_s: float) -> None:
    edges = np.concatenate([[start], t, [end]]).astype(NS)
    gaps = seconds_since(edges[1:], edges[:-1])
    k = int(np.argmax(gaps))
    if gaps[k] > max_gap_s:
        a, b = format_iso(edges[k : k + 2], "s")
        where = "before the first sample" if k == 0 else "after the last sample"
        where = where if k in (0, len(gaps) - 1) else "inside the interval"
        raise DataGapError(
            f"magnetometer data gap of {gaps[k] / 60:.1f} min from {a} to {b} {where} "
            f"of the interval {format_iso(start, 's')} – {format_iso(end, 's')} "
            f"(longer than {max_gap_s:.0f} s): "
            "the Fourier series (6) would ring across it; choose --start/--end within one "
            "contiguous segment"
        )


def fit_fourier(
    t,
    h,
    t0,
    period_s: float,
    max_harmonics: int,
    clip: float = 5.0,
    criterion: Criterion = "bic",
) -> FourierFit:
    """Fit the series of (6) to samples h (M,3) at t (M,) ⊂ [t0, t0 + period_s].

    Trend degree (MIN_DEGREE..MAX_DEGREE) and number of harmonics (0..max_harmonics) by BIC
    per component; up to two refits after dropping samples beyond ``clip``·RMS.
    """
    h = np.asarray(h, dtype=float)
    tau = seconds_since(np.asarray(t, dtype=NS), t0) / period_s
    keep = np.ones(tau.size, dtype=bool)
    for round_ in range(3):
        degrees, harmonics, coefficients, rms = _fit_ic(
            tau[keep], h[keep], max_harmonics, criterion
        )
        resid = np.abs(h - _evaluate(degrees, harmonics, coefficients, tau))
        new_keep = np.all(resid <= clip * np.maximum(rms, 1e-9), axis=1)
        if np.array_equal(new_keep, keep) or round_ == 2:
            break
        keep = new_keep
    return FourierFit(
        t0=np.datetime64(t0, "ns"),
        period_s=float(period_s),
        degrees=degrees,
        harmonics=harmonics,
        coefficients=coefficients,
        rms=rms,
        n_used=int(keep.sum()),
        n_rejected=int((~keep).sum()),
    )


def _nested(a: np.ndarray, y: np.ndarray, n_trend: int, criterion: Criterion):
    """One QR of [trend | harmonics]: the information criterion of every K, and the factors.

    RSS with the first m columns = RSS(all) + Σ_{j ≥ m} c_j², c = Qᵀy.
    """
    n = len(y)
    cap = (a.shape[1] - n_trend) // 2
    q, r = np.linalg.qr(a)
    c = q.T @ y
    rss_full = np.sum((y - q @ c) ** 2, axis=0)
    tail = np.cumsum((c**2)[::-1], axis=0)[::-1]
    m = n_trend + 2 * np.arange(cap + 1)
    rss = rss_full + np.vstack([tail[m[:-1]], np.zeros((1, 3))])
    penalty = np.log(n) if criterion == "bic" else 2.0
    ic = n * np.log(np.maximum(rss, 1e-300) / n) + m[:, None] * penalty
    return ic, rss, r, c


def _fit_ic(tau: np.ndarray, y: np.ndarray, max_harmonics: int, criterion: Criterion):
    """Trend degree and number of harmonics per component by the information criterion.

    The harmonic cap doubles (from 32) with the lowest trend degree until the best K stays
    below ¾ of it; then one QR per trend degree at that cap gives every (degree, K).
    """
    n = tau.size
    limit = max(0, min(max_harmonics, (n - MAX_DEGREE - 1) // 2 - 1))
    cap = min(limit, 32)
    while True:
        ic, *_ = _nested(_basis(tau, MIN_DEGREE, cap), y, MIN_DEGREE + 1, criterion)
        if cap >= limit or np.argmin(ic, axis=0).max() < 0.75 * cap:
            break
        cap = min(2 * cap, limit)
    full = _basis(tau, MAX_DEGREE, cap)
    harmonic_cols = np.arange(MAX_DEGREE + 1, full.shape[1])
    best = [(np.inf, 0, 0, None, 0.0)] * 3  # (criterion, degree, K, coefficients, rms)
    for degree in range(MIN_DEGREE, MAX_DEGREE + 1):
        n_trend = degree + 1
        cols = np.concatenate([np.arange(n_trend), harmonic_cols])
        ic, rss, r, c = _nested(full[:, cols], y, n_trend, criterion)
        k_best = np.argmin(ic, axis=0)
        for i in range(3):
            k = int(k_best[i])
            if ic[k, i] < best[i][0]:
                mi = n_trend + 2 * k
                coef = np.linalg.solve(r[:mi, :mi], c[:mi, i])
                best[i] = (ic[k, i], degree, k, coef, np.sqrt(rss[k, i] / max(n - mi, 1)))
    degrees = np.array([b[1] for b in best])
    harmonics = np.array([b[2] for b in best])
    return degrees, harmonics, tuple(b[3] for b in best), np.array([b[4] for b in best])


def pseudo_measurements(
    t,
    h_body,
    start=None,
    end=None,
    step_s: float = 60.0,
    max_gap_s: float = 600.0,
    clip: float = 5.0,
    criterion: Criterion = "bic",
) -> PseudoMeasurements:
    """Pseudo-measurements (6) from magnetometer samples already rotated to the body frame.

    t (M,) ``datetime64[ns]``, h_body (M,3) nT. The interval starts at ``start`` (default: the
    first whole multiple of ``step_s`` since 1970 at or after the first sample, so grids are
    round UTC times) and has N = ⌊(end − start)/step⌋ steps (``end`` default: the last sample), so
    T = N·step. Raises ``DataGapError`` for a gap longer than ``max_gap_s`` inside [t0, t0 + T]
    (including before the first and after the last sample), ``ValueError`` for bad input.
    """
    t = np.asarray(t, dtype=NS)
    h = np.asarray(h_body, dtype=float)
    if t.ndim != 1 or h.shape != (t.size, 3):
        raise ValueError(f"expected t (M,) and h_body (M,3), got {t.shape} and {h.shape}")
    bad = ~np.all(np.isfinite(h), axis=1) | np.isnat(t)
    if bad.any():
        raise ValueError(f"magnetometer sample {int(np.argmax(bad))} is not finite")
    if t.size and np.any(np.diff(t.view("int64")) <= 0):
        raise ValueError("magnetometer times must be strictly increasing")
    if not step_s > 0:
        raise ValueError(f"step must be positive, got {step_s}")
    if t.size < 10:
        raise ValueError(f"need at least 10 magnetometer samples, got {t.size}")
    if start is None:  # the first whole multiple of the step (UTC) at or after the first sample
        step_ns = round(step_s * 1e9)
        t0 = from_unix_ns(-(-int(unix_ns(t[0])) // step_ns) * step_ns)
    else:
        t0 = np.datetime64(start, "ns")
    t_end = t[-1] if end is None else np.datetime64(end, "ns")
    n_steps = int(np.floor(seconds_since(t_end, t0) / step_s + 1e-9))
    if n_steps < 4:
        raise ValueError(
            f"interval {format_iso(t0, 's')} – {format_iso(t_end, 's')} is shorter than "
            f"4 steps of {step_s} s"
        )
    period = n_steps * step_s
    t1 = add_seconds(t0, period)
    inside = (t >= t0) & (t <= t1)
    _check_gaps(t[inside], t0, t1, max_gap_s)
    n_inside = int(inside.sum())
    max_harmonics = max(0, min(int(period // (2 * step_s)), (n_inside - 3) // 4))
    fit = fit_fourier(t[inside], h[inside], t0, period, max_harmonics, clip, criterion)
    grid = add_seconds(t0, step_s * np.arange(n_steps + 1))
    return PseudoMeasurements(t=grid, h=fit(grid), step_s=float(step_s), fit=fit)
