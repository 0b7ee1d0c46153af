"""Greenwich (Earth-fixed) Cartesian position to geodetic (WGS-84) and geocentric coordinates."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from estimator.astro.constants import WGS84_A, WGS84_F

_E2 = WGS84_F * (2.0 - WGS84_F)
_B = WGS84_A * (1.0 - WGS84_F)
_EP2 = _E2 / (1.0 - _E2)


def _xyz(r_G: npt.ArrayLike) -> np.ndarray:
    r = np.asarray(r_G, dtype=float)
    if r.shape[-1:] != (3,):
        raise ValueError(f"position: expected shape (..., 3), got {r.shape}")
    return r


def geodetic(r_G: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(latitude rad, longitude rad, height m) on the WGS-84 ellipsoid, r_G (..., 3) m.

    Bowring's iteration on the parametric latitude (three passes: < 0.1 mm from the ground to
    beyond geostationary height); the height formula is regular at the poles.
    """
    r = _xyz(r_G)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    beta = np.arctan2(z, (1.0 - WGS84_F) * p)
    for _ in range(3):
        lat = np.arctan2(z + _EP2 * _B * np.sin(beta) ** 3, p - _E2 * WGS84_A * np.cos(beta) ** 3)
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
    sl, cl = np.sin(lat), np.cos(lat)
    n = WGS84_A / np.sqrt(1.0 - _E2 * sl * sl)
    height = p * cl + z * sl - WGS84_A * WGS84_A / n
    return lat, lon, height


def geocentric(r_G: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(radius m, colatitude rad in [0, π], longitude rad in (−π, π]) of r_G (..., 3) m."""
    r = _xyz(r_G)
    radius = np.linalg.norm(r, axis=-1)
    colat = np.arctan2(np.hypot(r[..., 0], r[..., 1]), r[..., 2])
    return radius, colat, np.arctan2(r[..., 1], r[..., 0])
