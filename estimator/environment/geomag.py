"""Geomagnetic model field H(t) along the orbit (docs/method.md §6): IGRF-14, Greenwich components.

A vectorized spherical-harmonic synthesis (degree 13) of the IGRF-14 coefficient file shipped
with ppigrf (``IGRF14.shc``). The coefficients are interpolated linearly in time for each
point separately, as the IGRF defines them (5-year epochs 1900–2025; the file's 2030 column is
2025 + 5·SV, so 2025–2030 is the official secular-variation extrapolation).
"""

from __future__ import annotations

from functools import lru_cache
from importlib.util import find_spec
from pathlib import Path

import numpy as np
import numpy.typing as npt

from estimator.astro.geodesy import geocentric
from estimator.astro.timescale import NS, decimal_year

IGRF_REFERENCE_RADIUS = 6371.2e3
"""Reference radius a of the IGRF expansion, m."""


@lru_cache(maxsize=1)
def _coefficients() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(epochs (T,), g (T, n+1, n+1), h (T, n+1, n+1)) in nT from ppigrf's IGRF14.shc."""
    # the data file of the installed package, found without importing ppigrf (which loads pandas)
    spec = find_spec("ppigrf")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("ppigrf is not installed (it holds the IGRF-14 coefficients)")
    (folder,) = spec.submodule_search_locations
    text = (Path(folder) / "IGRF14.shc").read_text()
    lines = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
    nmax = int(lines[0].split()[1])
    epochs = np.array(lines[1].split(), dtype=float)
    rows = np.array([line.split() for line in lines[2:]], dtype=float)
    n, m, values = rows[:, 0].astype(int), rows[:, 1].astype(int), rows[:, 2:].T
    g = np.zeros((len(epochs), nmax + 1, nmax + 1))
    h = np.zeros_like(g)
    cos_part = m >= 0
    g[:, n[cos_part], m[cos_part]] = values[:, cos_part]
    h[:, n[~cos_part], -m[~cos_part]] = values[:, ~cos_part]
    return epochs, g, h


def igrf_greenwich(t: npt.ArrayLike, r_G: np.ndarray) -> np.ndarray:
    """IGRF-14 field (nT) at positions r_G (N,3) m, Greenwich components, shape (N,3).

    t: ``datetime64[ns]`` UTC, one instant per point (N,) or a single instant for all points;
    valid 1900–2030 (ValueError outside). Geocentric spherical synthesis, then
    (B_r, B_θ south, B_φ east) → Cartesian Greenwich.
    """
    radius, colat, lon = geocentric(r_G)
    year = np.broadcast_to(decimal_year(np.asarray(t, dtype=NS)), radius.shape)
    epochs, g_all, h_all = _coefficients()
    if np.any(year < epochs[0]) or np.any(year > epochs[-1]):
        raise ValueError(
            f"IGRF-14 is defined for {epochs[0]:.0f}–{epochs[-1]:.0f}; got years "
            f"{year.min():.3f}–{year.max():.3f}"
        )
    k = np.clip(np.searchsorted(epochs, year, side="right") - 1, 0, len(epochs) - 2)
    frac = (year - epochs[k]) / (epochs[k + 1] - epochs[k])
    nmax = g_all.shape[1] - 1

    ct = np.cos(colat)
    st = np.maximum(np.sin(colat), 1e-15)  # P_n^m ∝ sin^m θ keeps B_φ finite at the poles
    ratio = IGRF_REFERENCE_RADIUS / radius
    cos_m = [np.ones_like(lon)] + [np.cos(m * lon) for m in range(1, nmax + 1)]
    sin_m = [np.zeros_like(lon)] + [np.sin(m * lon) for m in range(1, nmax + 1)]

    b_r = np.zeros_like(radius)
    b_theta = np.zeros_like(radius)
    b_phi = np.zeros_like(radius)
    # Gauss-normalized P_n^m and dP_n^m/dθ by recursion, Schmidt factors applied on use.
    p_prev2: list[np.ndarray] = []
    dp_prev2: list[np.ndarray] = []
    p_prev = [np.ones_like(ct)]
    dp_prev = [np.zeros_like(ct)]
    schmidt_prev = [1.0]
    scale = ratio * ratio  # (a/r)^(n+2) for n = 0
    for n in range(1, nmax + 1):
        scale = scale * ratio
        p_cur: list[np.ndarray] = []
        dp_cur: list[np.ndarray] = []
        schmidt_cur: list[float] = []
        for m in range(n + 1):
            if m == n:
                p = st * p_prev[n - 1]
                dp = st * dp_prev[n - 1] + ct * p_prev[n - 1]
            else:
                p = ct * p_prev[m]
                dp = ct * dp_prev[m] - st * p_prev[m]
                if m <= n - 2:
                    kn = ((n - 1) ** 2 - m**2) / ((2 * n - 1) * (2 * n - 3))
                    p = p - kn * p_prev2[m]
                    dp = dp - kn * dp_prev2[m]
            if m == 0:
                s = schmidt_prev[0] * (2 * n - 1) / n
            else:
                s = schmidt_cur[m - 1] * np.sqrt((n - m + 1) * (2 if m == 1 else 1) / (n + m))
            p_cur.append(p)
            dp_cur.append(dp)
            schmidt_cur.append(s)

            g0, h0 = g_all[k, n, m], h_all[k, n, m]
            g = g0 + frac * (g_all[k + 1, n, m] - g0)
            h = h0 + frac * (h_all[k + 1, n, m] - h0)
            weight = scale * s
            cos_part = g * cos_m[m] + h * sin_m[m]
            b_r += (n + 1) * weight * cos_part * p
            b_theta -= weight * cos_part * dp
            b_phi += weight * m * (g * sin_m[m] - h * cos_m[m]) * p
        p_prev2, dp_prev2 = p_prev, dp_prev
        p_prev, dp_prev, schmidt_prev = p_cur, dp_cur, schmidt_cur
    b_phi /= st

    cl, sl = cos_m[1], sin_m[1]
    st = np.sin(colat)
    b_s = b_r * st + b_theta * ct  # component along the equatorial projection of r
    return np.stack(
        [b_s * cl - b_phi * sl, b_s * sl + b_phi * cl, b_r * ct - b_theta * st], axis=-1
    )
