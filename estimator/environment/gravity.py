"""Geopotential EGM2008 to degree and order 16 in the Greenwich frame (docs/method.md §4).

The fully normalized Stokes coefficients of ``data/egm2008_n16.txt`` (GM and R in its header)
are de-normalized once (harmless up to degree 17) and summed with the recursions of
Cunningham for the solid harmonics V_nm, W_nm (Montenbruck & Gill, *Satellite Orbits*, §3.2).
The kernel is compiled with numba: it is called at every integrator stage.
"""

from __future__ import annotations

import math
import re
from functools import cache, lru_cache
from importlib import resources

import numba
import numpy as np
import numpy.typing as npt

MAX_DEGREE = 16


def _header_value(text: str, pattern: str) -> str:
    m = re.search(pattern, text)
    if m is None:
        raise ValueError(f"data/egm2008_n16.txt: no header line matching {pattern!r}")
    return m.group(1)


@lru_cache(maxsize=1)
def model() -> tuple[float, float, np.ndarray, np.ndarray]:
    """(GM m³/s², R m, C, S): fully normalized coefficients, arrays indexed [n, m]."""
    text = resources.files("estimator.environment").joinpath("data/egm2008_n16.txt").read_text()
    gm = float(_header_value(text, r"GM\s*=\s*([0-9.eE+-]+)"))
    radius = float(_header_value(text, r"radius R\s*=\s*([0-9.eE+-]+)"))
    c = np.zeros((MAX_DEGREE + 1, MAX_DEGREE + 1))
    s = np.zeros_like(c)
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        n, m, cnm, snm = line.split()
        c[int(n), int(m)] = float(cnm)
        s[int(n), int(m)] = float(snm)
    return gm, radius, c, s


def normalization(n: int, m: int) -> float:
    """N_nm with C̄_nm = C_nm / N_nm: sqrt((n+m)! / ((2 − δ_m0)(2n+1)(n−m)!))."""
    return math.sqrt(math.factorial(n + m) / ((2 - (m == 0)) * (2 * n + 1) * math.factorial(n - m)))


@cache
def _unnormalized(degree: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    if not 0 <= order <= degree <= MAX_DEGREE:
        raise ValueError(
            f"gravity degree {degree}, order {order}: expected 0 <= order <= degree <= {MAX_DEGREE}"
        )
    _, _, cbar, sbar = model()
    c = np.zeros_like(cbar)
    s = np.zeros_like(sbar)
    for n in range(degree + 1):
        for m in range(min(n, order) + 1):
            f = 1.0 / normalization(n, m)
            c[n, m] = cbar[n, m] * f
            s[n, m] = sbar[n, m] * f
    return c, s


@numba.njit(cache=True)
def _harmonics(
    x: float, y: float, z: float, radius: float, nmax: int, v: np.ndarray, w: np.ndarray
) -> None:
    """Fill V_nm, W_nm (n ≤ nmax) at one point: V_nm + i W_nm = (R/r)^(n+1) P_nm(sinφ) e^(imλ)."""
    r2 = x * x + y * y + z * z
    rho = radius * radius / r2
    x0, y0, z0 = x * radius / r2, y * radius / r2, z * radius / r2
    v[0, 0] = radius / math.sqrt(r2)
    w[0, 0] = 0.0
    for m in range(nmax + 1):
        if m > 0:
            v[m, m] = (2 * m - 1) * (x0 * v[m - 1, m - 1] - y0 * w[m - 1, m - 1])
            w[m, m] = (2 * m - 1) * (x0 * w[m - 1, m - 1] + y0 * v[m - 1, m - 1])
        if m + 1 <= nmax:
            v[m + 1, m] = (2 * m + 1) * z0 * v[m, m]
            w[m + 1, m] = (2 * m + 1) * z0 * w[m, m]
        for n in range(m + 2, nmax + 1):
            v[n, m] = ((2 * n - 1) * z0 * v[n - 1, m] - (n + m - 1) * rho * v[n - 2, m]) / (n - m)
            w[n, m] = ((2 * n - 1) * z0 * w[n - 1, m] - (n + m - 1) * rho * w[n - 2, m]) / (n - m)


@numba.njit(cache=True)
def _acceleration_kernel(
    r: np.ndarray,
    gm: float,
    radius: float,
    c: np.ndarray,
    s: np.ndarray,
    degree: int,
    order: int,
) -> np.ndarray:
    out = np.empty_like(r)
    v = np.zeros((degree + 2, degree + 2))
    w = np.zeros((degree + 2, degree + 2))
    scale = gm / (radius * radius)
    for k in range(r.shape[0]):
        _harmonics(r[k, 0], r[k, 1], r[k, 2], radius, degree + 1, v, w)
        ax = ay = az = 0.0
        for n in range(degree + 1):
            for m in range(min(n, order) + 1):
                cnm, snm = c[n, m], s[n, m]
                if m == 0:
                    ax -= cnm * v[n + 1, 1]
                    ay -= cnm * w[n + 1, 1]
                    az -= (n + 1) * cnm * v[n + 1, 0]
                else:
                    fac = (n - m + 2) * (n - m + 1)
                    ax += 0.5 * (
                        -cnm * v[n + 1, m + 1]
                        - snm * w[n + 1, m + 1]
                        + fac * (cnm * v[n + 1, m - 1] + snm * w[n + 1, m - 1])
                    )
                    ay += 0.5 * (
                        -cnm * w[n + 1, m + 1]
                        + snm * v[n + 1, m + 1]
                        + fac * (-cnm * w[n + 1, m - 1] + snm * v[n + 1, m - 1])
                    )
                    az += (n - m + 1) * (-cnm * v[n + 1, m] - snm * w[n + 1, m])
        out[k, 0] = scale * ax
        out[k, 1] = scale * ay
        out[k, 2] = scale * az
    return out


@numba.njit(cache=True)
def _potential_kernel(
    r: np.ndarray,
    gm: float,
    radius: float,
    c: np.ndarray,
    s: np.ndarray,
    degree: int,
    order: int,
) -> np.ndarray:
    out = np.empty(r.shape[0])
    v = np.zeros((degree + 1, degree + 1))
    w = np.zeros((degree + 1, degree + 1))
    for k in range(r.shape[0]):
        _harmonics(r[k, 0], r[k, 1], r[k, 2], radius, degree, v, w)
        u = 0.0
        for n in range(degree + 1):
            for m in range(min(n, order) + 1):
                u += c[n, m] * v[n, m] + s[n, m] * w[n, m]
        out[k] = gm / radius * u
    return out


def _points(r_G: npt.ArrayLike) -> tuple[np.ndarray, bool]:
    r = np.asarray(r_G, dtype=float)
    if r.shape[-1:] != (3,) or r.ndim > 2:
        raise ValueError(f"position: expected shape (3,) or (N, 3), got {r.shape}")
    return np.ascontiguousarray(r.reshape(-1, 3)), r.ndim == 1


def acceleration(
    r_G: npt.ArrayLike, degree: int = MAX_DEGREE, order: int | None = None
) -> np.ndarray:
    """Gravitational acceleration ∇U (m/s²) at Greenwich positions ``r_G`` (N, 3) m.

    Includes the central term; ``degree``/``order`` truncate the model (``order`` defaults to
    ``degree``; ``order=0``: zonal terms only).
    A single (3,) position gives a (3,) result.
    """
    r, single = _points(r_G)
    gm, radius, _, _ = model()
    order = degree if order is None else order
    c, s = _unnormalized(degree, order)
    a = _acceleration_kernel(r, gm, radius, c, s, degree, order)
    return a[0] if single else a


def potential(r_G: npt.ArrayLike, degree: int = MAX_DEGREE, order: int | None = None) -> np.ndarray:
    """Geopotential U (m²/s², positive, U = GM/r for a point mass) at Greenwich positions."""
    r, single = _points(r_G)
    gm, radius, _, _ = model()
    order = degree if order is None else order
    c, s = _unnormalized(degree, order)
    u = _potential_kernel(r, gm, radius, c, s, degree, order)
    return u[0] if single else u


def j2() -> float:
    """Unnormalized J2 = −C20 = −√5 C̄20 of the model."""
    return -math.sqrt(5.0) * model()[2][2, 0]
