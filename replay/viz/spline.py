"""The not-a-knot cubic spline of ``scipy.interpolate.CubicSpline`` (its default), in numpy.

``replay rrd`` puts the orbit on the estimation grid with it; scipy's interpolate package
takes about 0.3 s of CPU to import, more than the interpolation of a day of samples. The
slopes s_i at the knots solve the tridiagonal system of C² continuity (de Boor, *A Practical
Guide to Splines*, ch. IV, (4.3) with the not-a-knot end conditions (4.11)), the rows of
scipy's banded matrix; each interval is then the cubic Hermite polynomial of (y_i, s_i).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def cubic_spline(x: npt.ArrayLike, y: npt.ArrayLike, x_new: npt.ArrayLike) -> np.ndarray:
    """The not-a-knot cubic spline through ``(x, y)`` evaluated at ``x_new``.

    ``x`` (n,) strictly increasing, n ≥ 2; ``y`` (n,) or (n, m), interpolated along axis 0;
    ``x_new`` (k,). Outside ``[x[0], x[-1]]`` the end polynomials are extrapolated. n = 2
    gives the straight line, n = 3 the parabola through the points (as scipy does).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    x_new = np.asarray(x_new, dtype=float)
    columns = y.reshape(len(y), -1)
    n = len(x)
    if n < 2 or columns.shape[0] != n:
        raise ValueError(f"cubic_spline: {n} knots for {columns.shape[0]} values (need ≥ 2)")
    dx = np.diff(x)
    if not np.all(dx > 0):
        raise ValueError("cubic_spline: x must be strictly increasing")
    slope = np.diff(columns, axis=0) / dx[:, None]
    if n == 2:
        s = np.vstack([slope, slope])
    elif n == 3:  # the parabola: p'(x_i) = f01 + f012 (2 x_i − x0 − x1)
        f012 = (slope[1] - slope[0]) / (x[2] - x[0])
        s = slope[0] + f012 * (2.0 * x[:, None] - x[0] - x[1])
    else:
        s = _slopes(x, dx, slope)
    i = np.clip(np.searchsorted(x, x_new, side="right") - 1, 0, n - 2)
    h = dx[i][:, None]
    u = ((x_new - x[i]) / dx[i])[:, None]
    y0, y1, s0, s1 = columns[i], columns[i + 1], s[i] * h, s[i + 1] * h
    # cubic Hermite basis: h00 = 2u³ − 3u² + 1, h10 = u³ − 2u² + u, h01 = 3u² − 2u³, h11 = u³ − u²
    u2, u3 = u * u, u * u * u
    out = (2 * u3 - 3 * u2 + 1) * y0 + (u3 - 2 * u2 + u) * s0 + (3 * u2 - 2 * u3) * y1
    out += (u3 - u2) * s1
    return out.reshape((len(x_new), *y.shape[1:]))


def _slopes(x: np.ndarray, dx: np.ndarray, slope: np.ndarray) -> np.ndarray:
    """The knot slopes (n, m) of the not-a-knot spline (n ≥ 4): the tridiagonal system of
    scipy's ``CubicSpline`` (lower l_i, diagonal d_i, upper u_i of row i) by elimination
    without pivoting, d'_i = d_i − w_i u_{i−1}, w_i = l_i / d'_{i−1} (the rows but the first
    and last are diagonally dominant by 2), its two sweeps as linear recurrences
    (:func:`_recurrence`)."""
    n = len(x)
    lower, diag, upper = np.zeros(n), np.empty(n), np.zeros(n)
    rhs = np.empty((n, slope.shape[1]))
    diag[1:-1] = 2.0 * (dx[:-1] + dx[1:])
    upper[1:-1] = dx[:-1]
    lower[1:-1] = dx[1:]
    rhs[1:-1] = 3.0 * (dx[1:, None] * slope[:-1] + dx[:-1, None] * slope[1:])
    d0, d1 = x[2] - x[0], x[-1] - x[-3]
    diag[0], upper[0] = dx[1], d0
    rhs[0] = ((dx[0] + 2 * d0) * dx[1] * slope[0] + dx[0] ** 2 * slope[1]) / d0
    diag[-1], lower[-1] = dx[-2], d1
    rhs[-1] = (dx[-1] ** 2 * slope[-2] + (2 * d1 + dx[-1]) * dx[-2] * slope[-1]) / d1
    low, dia, upp = lower.tolist(), diag.tolist(), upper.tolist()
    w = [0.0] * n
    for k in range(1, n):  # a continued fraction: scalar, shared by the columns
        w[k] = low[k] / dia[k - 1]
        dia[k] -= w[k] * upp[k - 1]
    pivot = np.asarray(dia)
    y = _recurrence(-np.asarray(w), rhs)  # y_k = rhs_k − w_k y_{k−1}
    # s_k = y_k / d'_k − (u_k / d'_k) s_{k+1}, from the last row back
    back = _recurrence(-(upper / pivot)[::-1], (y / pivot[:, None])[::-1])
    return back[::-1]


def _recurrence(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z_k = a_k z_{k−1} + b_k (z_{−1} = 0) for every column of ``b`` (n, m), by doubling
    (log₂ n vectorized steps: after the step of offset s, z_k holds the terms of b_{k−2s+1..k}
    and a_k their product); |a_k| ≤ 1 but for an end row, so the products only shrink."""
    a, z = a.copy(), b.copy()
    s = 1
    while s < len(a):
        z[s:] = z[s:] + a[s:, None] * z[:-s]
        a[s:] = a[s:] * a[:-s]
        s *= 2
    return z
