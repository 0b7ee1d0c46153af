"""Direction Earth → Sun: the paper's "simple analytic formulas" (docs/method.md §8, §10.1),
used by model (5).

Low-precision formula of the Astronomical Almanac (section C, "Sun"): apparent ecliptic
longitude with the mean anomaly's equation of centre and the aberration folded into the mean
longitude, ecliptic latitude taken as 0, mean obliquity of date. Stated precision 0.01° over
1950–2050. The time argument is UTC (TT − UTC ≈ 1 min changes the longitude by < 0.001°).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from estimator.astro.frames import rotation_z
from estimator.astro.timescale import gmst, julian_date

_J2000_JD = 2451545.0


def sun_direction_inertial(t: npt.ArrayLike) -> np.ndarray:
    """Unit vector Earth → Sun, (N,3), equatorial frame of date (mean equator and equinox).

    Also serves as the TEME direction (TEME differs from mean-of-date by < 0.005°).
    """
    whole, frac = julian_date(np.atleast_1d(t))
    n = (whole - _J2000_JD) + frac
    mean_longitude = np.radians(280.460 + 0.9856474 * n)
    mean_anomaly = np.radians(357.528 + 0.9856003 * n)
    longitude = mean_longitude + np.radians(
        1.915 * np.sin(mean_anomaly) + 0.020 * np.sin(2.0 * mean_anomaly)
    )
    obliquity = np.radians(23.439 - 0.0000004 * n)
    sin_lon = np.sin(longitude)
    return np.stack(
        [np.cos(longitude), np.cos(obliquity) * sin_lon, np.sin(obliquity) * sin_lon], axis=-1
    )


def sun_direction_greenwich(t: npt.ArrayLike) -> np.ndarray:
    """Unit vector Earth → Sun, (N,3), Greenwich frame (equatorial of date rotated by GMST).

    Same convention as ``frames.teme_to_greenwich``: GMST (IAU-82) with UT1 = UTC, no nutation
    in right ascension (equation of the equinoxes, ≤ 0.005°) and no polar motion.
    """
    t = np.atleast_1d(t)
    return np.einsum("nij,nj->ni", rotation_z(gmst(t)), sun_direction_inertial(t))
