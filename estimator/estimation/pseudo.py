"""Pseudo-measurements (6) of Glotov & Sazonov (2010), docs/method.md §5.

Each body-frame field component measured over [t0, t0 + T] is smoothed by a finite Fourier
series in the base period T *plus* a quadratic trend (docs/method.md §10.2: a plain series rings
at the interval ends), and sampled on the uniform grid t_n = t0 + nT/N, n = 0..N:

    f_i(t) = Σ_{j=0..d_i} a_ij P_j(x) + Σ_{k=1..K_i} [c_ik cos(2πkτ) + s_ik sin(2πkτ)],
    τ = (t − t0)/T,  x = 2τ − 1,  h_i⁽ⁿ⁾ = f_i(t_n)                                      (6)

(P_j Legendre polynomials; the paper's series with a trend of degree d_i ≥ 2 added). The trend
degree d_i ∈ 2..8 and the number of harmonics K_i are chosen per component by the Bayesian
information criterion n·ln(RSS/n) + (d + 1 + 2K)·ln n over K = 0..K_max, with K_max = T/(2·step)
(the grid's Nyquist limit; the cap on K grows from 32 while the residual's spectrum shows a
larger K would win); samples further than ``clip`` RMS errors from the
fit are dropped and the series refitted (a spike must not distort the series). One Householder
QR of [P0..P8 | harmonics | h] serves every (d_i, K_i) of the three components (``_nested``).

Bounded memory: the design has one row per sample and up to N + 9 columns. A grid whose estimate
would need more memory than the caller says is available (:func:`grid_bytes` against
``memory_bytes``) is refused with ``GridSizeError`` naming both figures; when there are more
samples than ``FIT_CELLS`` / (columns at the harmonic limit) rows, the series is fitted to bin
means instead (equal-width bins in time, the design's columns averaged over the same samples,
so the fit is exact for the means), outliers are still dropped sample by sample, and every
evaluation over the samples runs in blocks of at most ``_BLOCK_CELLS`` values.

Gaps: the fit *refuses* data with a gap longer than ``max_gap_s`` inside [t0, t0 + T] (the
series would ring across it), raising ``DataGapError`` that names the gap; choose start/end
within one contiguous segment (``contiguous_segments`` lists them).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cached_property
from typing import Literal, cast

import numpy as np
import numpy.typing as npt
from numpy.linalg import lapack_lite
from threadpoolctl import threadpool_limits

from estimator.astro.timescale import (
    NS,
    add_seconds,
    format_iso,
    from_unix_ns,
    seconds_since,
    unix_ns,
)

Criterion = Literal["bic", "aic"]
MIN_DEGREE = 2
MAX_DEGREE = 8
N_TREND = MAX_DEGREE + 1
#: Largest tangent state of the filter (docs/kalman.md): δθ, ω, 9 parameters (ε, q0, p), Δ,
#: the gyro bias b_g and the mounting μ.
MAX_STATE = 24
#: n × n float64 covariances held per grid point at the peak of an estimate: the filter's
#: P_n and P'_n and the smoother's Q_n of a candidate, for the two candidates (a model and
#: its rival, a tuning run) held at once, with room for a temporary copy of each (measured:
#: 23.8 kB per point on the orbital sample with its gyro, 6.7 covariances of its 21 states).
GRID_COVARIANCES = 8
#: Copies of the fit's design (float64) at the peak of an estimate, for :func:`fit_bytes`:
#: measured 4.4 GB of peak resident memory for 24 h at 10 s from 17,268 samples, whose design
#: at the harmonic limit fills FIT_CELLS (537 MB), 0.3 GB of it the grid.
FIT_COPIES = 8
#: float64 vectors per grid point besides the covariances (states, attitudes, innovations,
#: NIS, residuals, the pseudo-measurements), all candidates.
GRID_VECTORS = 64
#: Design cells (rows × columns, 8 bytes each; FIT_COPIES copies at the peak) of the fit.
FIT_CELLS = 2**26
#: Fewest magnetometer samples inside the interval (the trend alone has N_TREND columns).
MIN_SAMPLES = N_TREND + 3
_BLOCK_CELLS = 2**22  # 32 MB of float64 per block of a basis evaluated over the samples
_THREADED_SAMPLES = 2**16  # samples beyond which _evaluate runs one thread per component


class DataGapError(ValueError):
    """The data have a gap longer than allowed inside the requested interval."""


class GridSizeError(ValueError):
    """The estimate on the grid t_0..t_N would need more memory than is available."""


def grid_bytes(n_points: int, n_state: int = MAX_STATE) -> int:
    """Memory (bytes) an estimate on a grid of ``n_points`` needs: per point GRID_COVARIANCES
    (n_state × n_state) and GRID_VECTORS float64 (8 bytes each)."""
    return int(n_points) * 8 * (GRID_COVARIANCES * n_state * n_state + GRID_VECTORS)


def _size(n_bytes: float) -> str:
    for unit in ("bytes", "KB", "MB", "GB", "TB"):
        if n_bytes < 1000 or unit == "TB":
            return f"{n_bytes:.3g} {unit}"
        n_bytes /= 1000
    raise AssertionError  # unreachable: the loop returns at "TB"


def fit_bytes(n_samples: int, n_steps: int) -> int:
    """Peak memory (bytes) of the fit of the series (6) to ``n_samples`` samples on a grid of
    ``n_steps`` steps: FIT_COPIES copies of its design (float64) at the harmonic limit of
    :func:`pseudo_measurements`, at most ``FIT_CELLS`` cells (the binned fit beyond)."""
    harmonics = max(0, min(n_steps // 2, (n_samples - 3) // 4))
    columns = N_TREND + 2 * harmonics
    return FIT_COPIES * 8 * min(n_samples, FIT_CELLS // columns) * columns


def check_grid_memory(n_points: int, span_s: float, memory_bytes: int, n_samples: int = 0) -> None:
    """``GridSizeError`` if the estimate on ``n_points`` grid points spanning ``span_s`` seconds
    from ``n_samples`` magnetometer samples needs more than ``memory_bytes`` (:func:`grid_bytes`
    and :func:`fit_bytes`); the message names what it would need, what is available and the
    shortest step that fits."""
    fit = fit_bytes(n_samples, n_points - 1)
    need = grid_bytes(n_points) + fit
    if need <= memory_bytes:
        return
    fits = max(int((memory_bytes - fit) // grid_bytes(1)), 2)
    raise GridSizeError(
        f"{n_points:,} grid points would need about {_size(need)} of memory "
        f"({_size(grid_bytes(1))} per point, {_size(fit)} for the fit of the series (6)), more "
        f"than the {_size(memory_bytes)} available: choose a step of at least "
        f"{span_s / (fits - 1):.3g} s or a shorter interval"
    )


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

    def __call__(self, t: npt.ArrayLike, derivative: int = 0) -> np.ndarray:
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


def _harmonics(tau: np.ndarray, first: int, last: int) -> np.ndarray:
    """Columns [cos 2πkτ, sin 2πkτ] for k = first..last, (M, 2(last − first + 1)).

    cos and sin of 2π·first·τ and 2πτ are evaluated; the higher k by the angle-addition
    recurrence (cos, sin)((k+1)θ) = (cos kθ cos θ − sin kθ sin θ, sin kθ cos θ + cos kθ sin θ),
    eight times faster than a cos and a sin per entry, its rounding error growing by about
    one ulp per step (≤ 4e-13 at k = 300, against the direct evaluation)."""
    n = last - first + 1
    cols = np.empty((tau.size, 2 * max(n, 0)))
    if n <= 0:
        return cols
    theta = 2 * np.pi * tau
    cos_1, sin_1 = np.cos(theta), np.sin(theta)
    cos_k, sin_k = (cos_1, sin_1) if first == 1 else (np.cos(first * theta), np.sin(first * theta))
    cols[:, 0], cols[:, 1] = cos_k, sin_k
    for j in range(1, n):
        cos_k, sin_k = cos_k * cos_1 - sin_k * sin_1, sin_k * cos_1 + cos_k * sin_1
        cols[:, 2 * j], cols[:, 2 * j + 1] = cos_k, sin_k
    return cols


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
        cs = _harmonics(tau, 1, harmonics)
        w = 2 * np.pi * np.arange(1, harmonics + 1)
        if derivative == 1:  # (cos, sin)' = (−w sin, w cos)
            cs[:, ::2], cs[:, 1::2] = -w * cs[:, 1::2], w * cs[:, ::2]
        elif derivative == 2:
            cs *= -np.repeat(w**2, 2)
        cols[:, n_trend:] = cs
    return cols


def _evaluate(
    degrees: np.ndarray,
    harmonics: np.ndarray,
    coefficients: Sequence[np.ndarray],
    tau: np.ndarray,
    derivative: int = 0,
) -> np.ndarray:
    """f_i (or a τ-derivative) at ``tau``, (M, 3), in blocks of ``_BLOCK_CELLS`` values; beyond
    ``_THREADED_SAMPLES`` samples the three components in three threads (numpy releases the
    GIL; each component's arithmetic is the same as in one thread)."""
    out = np.empty((tau.size, 3))

    def component(i: int) -> None:
        d, k = int(degrees[i]), int(harmonics[i])
        rows = max(1, _BLOCK_CELLS // (d + 1 + 2 * k))
        for a in range(0, tau.size, rows):
            out[a : a + rows, i] = _basis(tau[a : a + rows], d, k, derivative) @ coefficients[i]

    if tau.size <= _THREADED_SAMPLES:
        for i in range(3):
            component(i)
    else:
        with ThreadPoolExecutor(max_workers=3) as pool:
            list(pool.map(component, range(3)))  # list: re-raises a thread's exception
    return out


def contiguous_segments(
    t: npt.ArrayLike, max_gap_s: float = 600.0
) -> list[tuple[np.datetime64, np.datetime64]]:
    """(first, last) sample time of each run of samples without a gap longer than max_gap_s."""
    t = np.asarray(t, dtype=NS)
    if t.size == 0:
        return []
    breaks = np.nonzero(seconds_since(t[1:], t[:-1]) > max_gap_s)[0]
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [t.size - 1]])
    return [(t[i0], t[i1]) for i0, i1 in zip(starts, ends, strict=True)]


def _check_gaps(
    t: np.ndarray,
    start: np.datetime64 | np.ndarray,
    end: np.datetime64 | np.ndarray,
    max_gap_s: float,
) -> None:
    edges = np.concatenate([[start], t, [end]]).astype(NS)
    gaps = seconds_since(edges[1:], edges[:-1])
    k = int(np.argmax(gaps))
    if gaps[k] > max_gap_s:
        from_utc, to_utc = format_iso(edges[k : k + 2], "s")
        where = "before the first sample" if k == 0 else "after the last sample"
        where = where if k in (0, len(gaps) - 1) else "inside the interval"
        raise DataGapError(
            f"magnetometer data gap of {gaps[k] / 60:.1f} min from {from_utc} to {to_utc} {where} "
            f"of the interval {format_iso(start, 's')} – {format_iso(end, 's')} "
            f"(longer than {max_gap_s:.0f} s): "
            "the Fourier series (6) would ring across it; choose --start/--end within one "
            "contiguous segment"
        )


def fit_fourier(
    t: npt.ArrayLike,
    h: npt.ArrayLike,
    t0: np.datetime64 | np.ndarray,
    period_s: float,
    max_harmonics: int,
    clip: float = 5.0,
    criterion: Criterion = "bic",
) -> FourierFit:
    """Fit the series of (6) to samples h (M,3) at t (M,) ⊂ [t0, t0 + period_s].

    Trend degree (MIN_DEGREE..MAX_DEGREE) and number of harmonics (0..max_harmonics) by BIC
    per component; up to two refits after dropping samples beyond ``clip``·RMS. Above
    ``fit_rows`` samples the series is fitted to bin means (module docstring).
    """
    h = np.asarray(h, dtype=float)
    tau = seconds_since(np.asarray(t, dtype=NS), t0) / period_s
    rows = fit_rows(max_harmonics)
    with threadpool_limits(limits=1, user_api="blas"):
        if tau.size > rows:
            degrees, harmonics, coefficients, rms, keep = _fit_binned(
                tau, h, rows, max_harmonics, clip, criterion
            )
        else:
            degrees, harmonics, coefficients, rms, keep = _fit_samples(
                tau, h, max_harmonics, clip, criterion
            )
    return FourierFit(
        # numpy stubs lack the datetime64(datetime64 or 0-d array, unit) overload numpy accepts
        t0=np.datetime64(t0, "ns"),  # type: ignore[call-overload]
        period_s=float(period_s),
        degrees=degrees,
        harmonics=harmonics,
        # _fit_ic returns one coefficient array per column of h, which has three
        coefficients=cast("tuple[np.ndarray, np.ndarray, np.ndarray]", coefficients),
        rms=rms,
        n_used=int(keep.sum()),
        n_rejected=int((~keep).sum()),
    )


def fit_rows(max_harmonics: int) -> int:
    """Most design rows for a fit with up to ``max_harmonics`` harmonics (``FIT_CELLS``)."""
    return FIT_CELLS // (N_TREND + 2 * max(max_harmonics, 0))


def _fit_samples(
    tau: np.ndarray, h: np.ndarray, max_harmonics: int, clip: float, criterion: Criterion
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...], np.ndarray, np.ndarray]:
    """The fit with one design row per sample."""
    design = _Design(tau, h)
    keep = np.ones(tau.size, dtype=bool)
    cap = 0
    for round_ in range(3):
        degrees, harmonics, coefficients, rms, cap = _fit_ic(
            design, keep, max_harmonics, criterion, cap
        )
        resid = np.abs(h - design.evaluate(degrees, harmonics, coefficients))
        new_keep = np.all(resid <= clip * np.maximum(rms, 1e-9), axis=1)
        if np.array_equal(new_keep, keep) or round_ == 2 or new_keep.sum() < MIN_SAMPLES:
            break
        keep = new_keep
    return degrees, harmonics, coefficients, rms, keep


class _Bins:
    """Equal-width bins of [0, 1] holding sorted samples τ: the first sample of each non-empty
    bin and the count; ``mean`` averages columns of the samples over each bin in blocks."""

    def __init__(self, tau: np.ndarray, n_bins: int):
        idx = np.minimum((tau * n_bins).astype(np.int64), n_bins - 1)
        self.tau = tau
        self.first = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
        self.count = np.diff(np.r_[self.first, tau.size])

    def mean(
        self, columns: Callable[[slice], np.ndarray], width: int, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Per-bin means of ``columns(samples)`` (a slice of the samples → their ``width``
        columns), (bins, width), written into ``out`` when given."""
        if out is None:
            out = np.empty((self.first.size, width))
        rows = max(1, _BLOCK_CELLS // max(1, width))  # samples per block, ``width`` columns
        step = max(1, rows // max(1, int(np.max(self.count))))
        for k0 in range(0, self.first.size, step):
            first = self.first[k0 : k0 + step]
            end = self.first[k0 + step] if k0 + step < self.first.size else self.tau.size
            values = columns(slice(first[0], end))
            sums = np.add.reduceat(values, first - first[0], axis=0)
            out[k0 : k0 + step] = sums / self.count[k0 : k0 + step, None]
        return out


def _fit_binned(
    tau: np.ndarray,
    h: np.ndarray,
    n_bins: int,
    max_harmonics: int,
    clip: float,
    criterion: Criterion,
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...], np.ndarray, np.ndarray]:
    """The fit to the means of the kept samples in ``n_bins`` time bins, with the design's
    columns averaged over the same samples (so the normal equations are exact for the means);
    the RMS and the outlier clip per sample."""
    keep = np.ones(tau.size, dtype=bool)
    cap = 0
    for round_ in range(3):
        tau_kept, h_kept = (tau, h) if keep.all() else (tau[keep], h[keep])
        bins = _Bins(tau_kept, n_bins)
        means = np.column_stack(
            [bins.mean(tau_kept[:, None].__getitem__, 1), bins.mean(h_kept.__getitem__, 3)]
        )
        del h_kept
        design = _Design(means[:, 0], means[:, 1:], bins, max_harmonics)
        degrees, harmonics, coefficients, _, cap = _fit_ic(
            design, np.ones(bins.first.size, dtype=bool), max_harmonics, criterion, cap
        )
        del design, bins, tau_kept
        resid = _evaluate(degrees, harmonics, coefficients, tau)
        np.abs(np.subtract(h, resid, out=resid), out=resid)
        m = degrees + 1 + 2 * harmonics
        kept = resid if keep.all() else resid[keep]  # a view while every sample is kept
        rms = np.sqrt(np.sum(kept**2, axis=0) / np.maximum(keep.sum() - m, 1))
        new_keep = np.all(resid <= clip * np.maximum(rms, 1e-9), axis=1)
        del resid, kept  # not held through the next round's design
        if np.array_equal(new_keep, keep) or round_ == 2 or new_keep.sum() < MIN_SAMPLES:
            break
        keep = new_keep
    return degrees, harmonics, coefficients, rms, keep


class _Reflectors:
    """Householder reflectors H_1⋯H_k = I − V T Vᵀ (the compact WY form) acting on the rows
    from ``start`` on: the lower part of numpy's ``qr(mode="raw")`` array ``factor``
    (transposed back to LAPACK's geqrf layout, its R already copied out), turned into V in
    place; T upper triangular, formed when first needed."""

    def __init__(self, start: int, factor: np.ndarray, tau: np.ndarray):
        k = tau.size
        v = factor[:, :k]
        v[:k] = np.tril(v[:k], -1)
        np.fill_diagonal(v, 1.0)
        self.start, self.v, self.tau = start, v, tau

    @cached_property
    def t(self) -> np.ndarray:
        """T by LAPACK's larft recurrence T[:i, i] = −τ_i T[:i, :i] V[:, :i]ᵀ v_i."""
        g = self.v.T @ self.v
        t = np.zeros_like(g)
        for i, tau in enumerate(self.tau):
            t[:i, i] = -tau * (t[:i, :i] @ g[:i, i])
            t[i, i] = tau
        return t

    def apply_transpose(self, rhs: np.ndarray) -> None:
        """b[start:] ← Qᵀ b[start:] = b − V Tᵀ (Vᵀ b), in place."""
        rows = rhs[self.start :]
        rows -= self.v @ (self.t.T @ (self.v.T @ rows))


def _geqrf(a: np.ndarray) -> np.ndarray:
    """The Householder QR of the Fortran-ordered ``a`` (M, N) in place: LAPACK's dgeqrf from
    numpy's own LAPACK with its optimal workspace, as ``np.linalg.qr(a, mode="raw")`` calls
    it (the same bits) without the two copies of ``a`` that makes; R above the diagonal, the
    reflectors below. Returns τ (min(M, N),)."""
    m, n = a.shape
    tau, work = np.empty(min(m, n)), np.empty(1)
    lda = max(m, 1)
    lapack_lite.dgeqrf(m, n, a.T, lda, tau, work, -1, 0)  # a.T: the same bytes, C-ordered
    work = np.empty(max(1, int(work[0])))
    info = lapack_lite.dgeqrf(m, n, a.T, lda, tau, work, work.size, 0)["info"]
    if info != 0:
        raise np.linalg.LinAlgError(f"dgeqrf: argument {-info} illegal")
    return tau


def _drop_top_rows(a: np.ndarray, rows: int) -> np.ndarray:
    """``a[rows:]`` of the Fortran-ordered ``a`` as a Fortran-contiguous array in ``a``'s own
    memory (each column moved up over the dropped rows, in order: no copy of the matrix);
    ``a`` is overwritten."""
    if rows == 0:
        return a
    m, n = a.shape
    flat = a.reshape(-1, order="F")  # a view: a is F-contiguous
    kept = m - rows
    for j in range(n):  # column j's kept rows to their place (overlapping moves: numpy buffers)
        flat[j * kept : (j + 1) * kept] = flat[j * m + rows : (j + 1) * m]
    return flat[: kept * n].reshape((kept, n), order="F")


def _solve_upper(r: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x with R x = rhs, R upper triangular (its LU has L = I: the solve is back substitution)."""
    return np.linalg.solve(r, rhs)


class _Design:
    """The columns [P0..P8 | cos 2πτ, sin 2πτ, cos 4πτ, ...] of (6) at every sample or bin mean
    (harmonics added on demand as the cap grows) and their Householder QR on the kept samples,
    extended block by block (no Q formed: each block's reflectors kept, ``_Reflectors``).
    Every model (degree d, K harmonics) uses the columns 0..d and the first 2K harmonic ones."""

    def __init__(
        self,
        tau: np.ndarray,
        y: np.ndarray,
        bins: _Bins | None = None,
        max_harmonics: int | None = None,
    ):
        self.tau, self.y, self.bins = tau, y, bins
        # with ``max_harmonics``: one Fortran-ordered array for every column the fit may need,
        # filled as the cap grows (pages never written take no memory; no copy on growth)
        self.full: np.ndarray | None = None
        if max_harmonics is not None:
            self.full = np.empty((tau.size, N_TREND + 2 * max_harmonics), order="F")
            self.a = self._columns(lambda x: _basis(x, MAX_DEGREE, 0), self.full[:, :N_TREND])
        else:
            self.a = self._columns(lambda x: _basis(x, MAX_DEGREE, 0))
        self.keep: np.ndarray | None = None  # the samples of the factorization below
        self.blocks: list[_Reflectors] = []  # Q is the product of the blocks' reflectors
        self.r, self.z = np.zeros((0, 0)), np.zeros((0, 3))

    def grow(self, harmonics: int) -> None:
        """Make sure the columns of the first ``harmonics`` harmonics are there."""
        have = (self.a.shape[1] - N_TREND) // 2
        if harmonics > have:
            width = self.a.shape[1]
            if self.full is not None:
                a = self.full[:, : width + 2 * (harmonics - have)]
            else:
                a = np.empty((self.a.shape[0], width + 2 * (harmonics - have)))
                a[:, :width] = self.a
            self.a = a  # the new columns computed in place (no second copy of the design)
            self._columns(lambda x: _harmonics(x, have + 1, harmonics), a[:, width:])

    def _columns(
        self, columns: Callable[[np.ndarray], np.ndarray], out: np.ndarray | None = None
    ) -> np.ndarray:
        """``columns(τ)`` at the rows: the samples, or the bin means of the binned samples;
        written into ``out`` when given (its width: the number of columns)."""
        bins = self.bins
        if bins is None:
            if out is None:
                return columns(self.tau)
            out[...] = columns(self.tau)
            return out
        width = N_TREND if out is None else out.shape[1]
        return bins.mean(lambda s: columns(bins.tau[s]), width, out)

    def factor(self, keep: np.ndarray, cap: int) -> tuple[np.ndarray, np.ndarray]:
        """(R, z): A = QR over the samples ``keep`` for the columns of harmonics 1..≥cap,
        z = Qᵀy (all rows). R[:p, :p] factors the first p columns, whose residual sums of
        squares are Σ_{j ≥ p} z_j².

        Each block of new columns is factored with z appended ([A_new | z], rows ≥ done):
        the reflectors of the z columns only mix rows below the block's R, so z keeps its
        sums of squares there and later blocks get those reflectors too (one Q for all)."""
        if self.keep is None or not np.array_equal(keep, self.keep):
            self.keep, self.blocks = keep.copy(), []
            self.r, self.z = np.zeros((0, 0)), self.y[keep]
        self.grow(cap)
        done, n_cols = self.r.shape[0], N_TREND + 2 * cap
        if n_cols > done:
            w = n_cols - done
            new = np.empty((self.z.shape[0], w + 3), order="F")  # LAPACK's layout
            new[:, :w] = self.a[:, done:n_cols] if keep.all() else self.a[keep, done:n_cols]
            for block in self.blocks:  # apply the earlier reflectors, then factor
                block.apply_transpose(new[:, :w])
            new[done:, w:] = self.z[done:]
            r = np.zeros((n_cols, n_cols))
            r[:done, :done], r[:done, done:] = self.r, new[:done, :w]
            factor = _drop_top_rows(new, done)  # rows done.. F-contiguous, in new's memory
            tau = _geqrf(factor)  # R above the diagonal, the reflectors below
            r[done:, done:] = np.triu(factor[:w, :w])
            self.r = r
            self.z[done:] = np.triu(factor[:, w:], -w)  # [Q_newᵀ z; R of the z columns; 0]
            self.blocks.append(_Reflectors(done, factor, tau))
        return self.r, self.z

    @staticmethod
    def columns(degree: int, harmonics: int) -> np.ndarray:
        """Column indices of the model (degree, harmonics)."""
        return np.concatenate([np.arange(degree + 1), N_TREND + np.arange(2 * harmonics)])

    def evaluate(
        self, degrees: np.ndarray, harmonics: np.ndarray, coefficients: Sequence[np.ndarray]
    ) -> np.ndarray:
        """f_i at every sample, (M, 3)."""
        out = np.empty((self.tau.size, 3))
        for i, (d, k, coef) in enumerate(zip(degrees, harmonics, coefficients, strict=True)):
            out[:, i] = self.a[:, : d + 1] @ coef[: d + 1]
            out[:, i] += self.a[:, N_TREND : N_TREND + 2 * k] @ coef[d + 1 :]
        return out


def _nested(
    r: np.ndarray, z: np.ndarray, degree: int, cap: int, criterion: Criterion
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The information criterion of every K = 0..cap for one trend degree, from the QR
    (R, z = Qᵀy) of [P0..P8 | harmonics 1..≥cap] (``_Design.factor``).

    Dropping the trend columns above ``degree`` leaves R[:p, cols] banded below the diagonal;
    re-triangularizing it with z[:p] appended gives the factor R_d of the model and c = Q_dᵀy,
    and RSS with the first m columns = RSS(all) + Σ_{j ≥ m} c_j² as in one QR of that model."""
    n = z.shape[0]
    n_cols = N_TREND + 2 * cap
    cols = _Design.columns(degree, cap)
    rest = np.sum(z[n_cols:] ** 2, axis=0)  # residual of the first p columns
    # numpy stubs type every mode as QRResult; mode="r" returns the R array alone
    rd: np.ndarray = np.linalg.qr(np.hstack([r[:n_cols, cols], z[:n_cols]]), mode="r")  # type: ignore[assignment]
    n_cols = cols.size
    c = rd[:n_cols, n_cols:]
    rss_full = rest + np.sum(rd[n_cols:, n_cols:] ** 2, axis=0)
    tail = np.cumsum((c**2)[::-1], axis=0)[::-1]
    m = degree + 1 + 2 * np.arange(cap + 1)
    rss = rss_full + np.vstack([tail[m[:-1]], np.zeros((1, 3))])
    penalty = np.log(n) if criterion == "bic" else 2.0
    ic = n * np.log(np.maximum(rss, 1e-300) / n) + m[:, None] * penalty
    return ic, rss, rd[:n_cols, :n_cols], c


def _content_above(
    design: _Design,
    keep: np.ndarray,
    k_best: np.ndarray,
    rss: np.ndarray,
    rd: np.ndarray,
    c: np.ndarray,
    cap: int,
    limit: int,
    penalty: float,
) -> bool:
    """Whether some K in cap < K ≤ limit would beat the best K ≤ cap (``k_best``) of the
    degree-2 fits (``_nested``: rss, rd, c) by the information criterion (``penalty`` per
    column), the harmonics above the cap taken as orthogonal to the model. (Stopping instead
    when the best K is well below the cap fails for a fast spin whose body-frame field has no
    content below the cap: it settles at K = 0.)

    Harmonic k lowers the RSS by ≈ 2|Σ r_j exp(−2πikτ_j)|²/n (r the residual), summed here by
    an FFT of the residual binned at 1/(16·limit) of the period (phase error ≤ π/16)."""
    tau, n = design.tau[keep], int(keep.sum())
    bins = 16 * limit
    idx = np.rint(tau * bins).astype(int) % bins
    k = np.arange(cap + 1, limit + 1)
    for i in range(3):
        kb = int(k_best[i])
        m = MIN_DEGREE + 1 + 2 * kb
        coef = _solve_upper(rd[:m, :m], c[:m, i])
        cols = _Design.columns(MIN_DEGREE, kb)
        kept_rows, block = np.flatnonzero(keep), max(1, _BLOCK_CELLS // cols.size)
        resid = design.y[keep, i]
        for a in range(0, kept_rows.size, block):  # in blocks: no copy of the whole design
            resid[a : a + block] -= design.a[np.ix_(kept_rows[a : a + block], cols)] @ coef
        spectrum = np.fft.rfft(np.bincount(idx, weights=resid, minlength=bins))[k]
        rss_k = rss[cap, i] - np.cumsum(2.0 * np.abs(spectrum) ** 2 / n)
        gain = n * np.log(np.maximum(rss_k, 1e-300) / rss[kb, i]) + 2 * (k - kb) * penalty
        if np.any(gain < 0):
            return True
    return False


def _fit_ic(
    design: _Design, keep: np.ndarray, max_harmonics: int, criterion: Criterion, hint: int = 0
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...], np.ndarray, int]:
    """Trend degree and number of harmonics per component by the information criterion, on the
    samples ``keep``; also returns the final harmonic cap.

    The harmonic cap doubles (from 32) until, for the lowest trend degree, no K above it up to
    the limit would beat the best K ≤ cap by the criterion (``_content_above``: the residual's
    spectrum beyond the cap). One Householder QR of [trend up to degree 8 | harmonics | y] at
    the largest cap needed (first tried at ``hint``, the previous round's cap) serves every
    smaller cap (leading block) and, re-triangularized without the higher trend columns, every
    (degree, K)."""
    n = int(keep.sum())
    limit = max(0, min(max_harmonics, (n - MAX_DEGREE - 1) // 2 - 1))
    cap = min(limit, 32)
    penalty = np.log(n) if criterion == "bic" else 2.0
    design.factor(keep, max(cap, min(limit, hint)))  # one block if the cap is as before
    while True:
        r, z = design.factor(keep, cap)
        ic, rss, rd, c = _nested(r, z, MIN_DEGREE, cap, criterion)
        k_best = np.argmin(ic, axis=0)
        if cap >= limit or not _content_above(
            design, keep, k_best, rss, rd, c, cap, limit, penalty
        ):
            break
        cap = min(2 * cap, limit)
    # (criterion, degree, K, (R_d, c) of the model's coefficients, rms)
    empty = (np.zeros((0, 0)), np.zeros(0))
    best: list[tuple[float, int, int, tuple[np.ndarray, np.ndarray], float]] = [
        (np.inf, 0, 0, empty, 0.0)
    ] * 3
    for degree in range(MIN_DEGREE, MAX_DEGREE + 1):
        ic, rss, rd, c = _nested(r, z, degree, cap, criterion)
        k_best = np.argmin(ic, axis=0)
        for i in range(3):
            k = int(k_best[i])
            if ic[k, i] < best[i][0]:
                mi = degree + 1 + 2 * k
                system = (rd[:mi, :mi], c[:mi, i])
                best[i] = (ic[k, i], degree, k, system, np.sqrt(rss[k, i] / max(n - mi, 1)))
    # every component has a finite criterion at some degree
    assert all(np.isfinite(fit[0]) for fit in best)
    degrees = np.array([fit[1] for fit in best])
    harmonics = np.array([fit[2] for fit in best])
    coefficients = tuple(_solve_upper(*fit[3]) for fit in best)
    return degrees, harmonics, coefficients, np.array([fit[4] for fit in best]), cap


def interval(
    t: npt.ArrayLike,
    start: np.datetime64 | str | None = None,
    end: np.datetime64 | str | None = None,
    step_s: float = 60.0,
    max_gap_s: float = 600.0,
    memory_bytes: int | None = None,
) -> tuple[np.datetime64, int]:
    """The interval of the pseudo-measurements (6) on the sample times ``t`` (M,)
    ``datetime64[ns]``, strictly increasing: (t0, N). It starts at ``start`` (default: the
    first whole multiple of ``step_s`` since 1970 at or after the first sample, so grids are
    round UTC times) and has N = ⌊(end − start)/step⌋ steps (``end`` default: the last
    sample), so T = N·step. Cheap (no fit): callers check their input with it before any work.
    Raises ``DataGapError`` for a gap longer than ``max_gap_s`` inside [t0, t0 + T] (including
    before the first and after the last sample), ``GridSizeError`` for a grid whose estimate
    needs more than ``memory_bytes`` (:func:`check_grid_memory`; None: not checked),
    ``ValueError`` for fewer than 4 steps or too few samples."""
    t = np.asarray(t, dtype=NS)
    if not (step_s >= 1e-9 and np.isfinite(step_s)):
        raise ValueError(f"step must be a finite number of seconds ≥ 1 ns, got {step_s}")
    if t.size < 10:
        raise ValueError(f"need at least 10 magnetometer samples, got {t.size}")
    t0: np.datetime64 | np.ndarray
    if start is None:  # the first whole multiple of the step (UTC) at or after the first sample
        step_ns = round(step_s * 1e9)
        t0 = from_unix_ns(-(-int(unix_ns(t[0])) // step_ns) * step_ns)
    else:
        # numpy stubs lack the datetime64(datetime64 or 0-d array, unit) overload numpy accepts
        t0 = np.datetime64(start, "ns")  # type: ignore[call-overload]
    t_end = t[-1] if end is None else np.datetime64(end, "ns")  # type: ignore[call-overload]
    n_steps = int(np.floor(seconds_since(t_end, t0) / step_s + 1e-9))
    if n_steps < 4:
        raise ValueError(
            f"interval {format_iso(t0, 's')} – {format_iso(t_end, 's')} is shorter than "
            f"4 steps of {step_s:g} s: expected a longer --start/--end window or a shorter --step"
        )
    t1 = add_seconds(t0, n_steps * step_s)
    inside = (t >= t0) & (t <= t1)
    n_inside = int(inside.sum())
    if memory_bytes is not None:
        try:
            span = float(seconds_since(t_end, t0))
            check_grid_memory(n_steps + 1, span, memory_bytes, n_inside)
        except GridSizeError as exc:
            raise GridSizeError(
                f"the grid {format_iso(t0, 's')} – {format_iso(t_end, 's')} at a step of "
                f"{step_s:g} s: {exc}"
            ) from None
    _check_gaps(t[inside], t0, t1, max_gap_s)
    if n_inside < MIN_SAMPLES:
        raise ValueError(
            f"interval {format_iso(t0, 's')} – {format_iso(t1, 's')} holds {n_inside} "
            f"magnetometer samples; the series (6) needs at least {MIN_SAMPLES}"
        )
    return cast("np.datetime64", t0), n_steps


def pseudo_measurements(
    t: npt.ArrayLike,
    h_B: npt.ArrayLike,
    start: np.datetime64 | str | None = None,
    end: np.datetime64 | str | None = None,
    step_s: float = 60.0,
    max_gap_s: float = 600.0,
    clip: float = 5.0,
    criterion: Criterion = "bic",
    memory_bytes: int | None = None,
) -> PseudoMeasurements:
    """Pseudo-measurements (6) from magnetometer samples already rotated to the body frame.

    t (M,) ``datetime64[ns]``, h_B (M,3) nT, on the interval of :func:`interval` (its
    errors: ``DataGapError``, ``GridSizeError``, ``ValueError``); ``ValueError`` for bad input.
    """
    t = np.asarray(t, dtype=NS)
    h = np.asarray(h_B, dtype=float)
    if t.ndim != 1 or h.shape != (t.size, 3):
        raise ValueError(f"expected t (M,) and h_B (M,3), got {t.shape} and {h.shape}")
    bad = ~np.all(np.isfinite(h), axis=1) | np.isnat(t)
    if bad.any():
        raise ValueError(f"magnetometer sample {int(np.argmax(bad))} is not finite")
    if t.size and np.any(np.diff(t.view("int64")) <= 0):
        raise ValueError("magnetometer times must be strictly increasing")
    t0, n_steps = interval(t, start, end, step_s, max_gap_s, memory_bytes)
    period = n_steps * step_s
    t1 = add_seconds(t0, period)
    # the samples in [t0, t1]: one run of the increasing times, taken as views
    inside = slice(int(np.searchsorted(t, t0, "left")), int(np.searchsorted(t, t1, "right")))
    n_inside = inside.stop - inside.start
    max_harmonics = max(0, min(int(period // (2 * step_s)), (n_inside - 3) // 4))
    fit = fit_fourier(t[inside], h[inside], t0, period, max_harmonics, clip, criterion)
    grid = add_seconds(t0, step_s * np.arange(n_steps + 1))
    return PseudoMeasurements(t=grid, h=fit(grid), step_s=float(step_s), fit=fit)
