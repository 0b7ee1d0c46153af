"""Air density along the orbit: NRLMSIS 2.1 (pymsis), indices always passed (docs/method.md §4).

The paper used the Russian standard GOST R 25645.166-2004, for which no package exists;
NRLMSIS 2.1 with the same F10.7, F81 and Ap plays its role. pymsis is never allowed to
look indices up (that would download a file): they come from ``AtmosphereIndices``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from estimator.astro.geodesy import geodetic

_MASS_DENSITY = 0


@dataclass(frozen=True)
class AtmosphereIndices:
    """Solar and geomagnetic indices for NRLMSIS, constant over a segment."""

    f107: float = 150.0
    f107a: float = 150.0
    ap: float = 12.0


def density(t: npt.ArrayLike, r_G: npt.ArrayLike, indices: AtmosphereIndices) -> np.ndarray:
    """Total mass density ρa (N,) kg/m³ at instants ``t`` (scalar or (N,) datetime64) and
    Greenwich positions ``r_G`` (N, 3) m; ``indices`` F10.7 (previous day), F81, daily Ap.
    """
    r = np.asarray(r_G, dtype=float).reshape(-1, 3)
    n = len(r)
    times = np.asarray(t, dtype="datetime64[ns]")
    if times.ndim == 0:
        times = np.full(n, times)
    elif times.shape != (n,):
        raise ValueError(f"density: {times.shape[0]} instants for {n} positions")
    from pymsis import msis  # ~0.05 s of CPU to import: only where a density is computed

    lat, lon, alt = geodetic(r)
    out = msis.calculate(
        times,
        np.degrees(lon),
        np.degrees(lat),
        alt * 1e-3,
        np.full(n, float(indices.f107)),
        np.full(n, float(indices.f107a)),
        np.full((n, 7), float(indices.ap)),
        version=2.1,
    )
    return np.asarray(out[:, _MASS_DENSITY], dtype=float)
