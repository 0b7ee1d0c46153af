"""Sun direction against astropy ``get_sun`` (IAU 2006/2000A, VSOP87/ERFA epv00), offline.

Frame handling: ``get_sun`` gives the apparent geocentric Sun in GCRS. The inertial direction
(mean equator and equinox of date) is compared with its transform to ``PrecessedGeocentric``
(equinox = obstime: precession only, no nutation). The Greenwich direction is compared with
the transform to ITRS, which uses GAST, UT1 (IERS) and polar motion where our frame uses GMST
with UT1 = UTC and no polar motion: that adds up to 0.005° (equation of the equinoxes)
+ 0.004° (|UT1 − UTC| < 0.9 s) to the formula's own 0.01°.
"""

import warnings

import numpy as np
import pytest
from astropy.coordinates import ITRS, PrecessedGeocentric, get_sun
from astropy.time import Time
from astropy.utils import iers

from estimator.astro.timescale import from_unix_ns, parse_iso
from estimator.environment.sun import sun_direction_greenwich, sun_direction_inertial

iers.conf.auto_download = False
iers.conf.auto_max_age = None  # bundled table; beyond its end astropy holds the last values
iers.conf.iers_degraded_accuracy = "warn"


def _epochs(n: int = 300) -> np.ndarray:
    lo, hi = parse_iso(["1990-01-01T00:00:00Z", "2030-12-31T23:59:59Z"]).view("int64")
    return from_unix_ns(np.sort(np.random.default_rng(7).integers(lo, hi, n)))


def _unit(coord) -> np.ndarray:
    xyz = coord.cartesian.xyz.value.T
    return xyz / np.linalg.norm(xyz, axis=1, keepdims=True)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1)))


@pytest.fixture(scope="module")
def astropy_sun():
    t = _epochs()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ERFA "dubious year" after the last known leap second
        at = Time(t, scale="utc")
        sun = get_sun(at)
        mean_of_date = _unit(sun.transform_to(PrecessedGeocentric(equinox=at, obstime=at)))
        itrs = _unit(sun.transform_to(ITRS(obstime=at)))
    return t, mean_of_date, itrs


def test_inertial_direction_within_0p015_deg(astropy_sun):
    t, mean_of_date, _ = astropy_sun
    mine = sun_direction_inertial(t)
    np.testing.assert_allclose(np.linalg.norm(mine, axis=1), 1.0, rtol=1e-14)
    assert _angle_deg(mine, mean_of_date).max() < 0.015


def test_greenwich_direction_within_0p02_deg(astropy_sun):
    t, _, itrs = astropy_sun
    assert _angle_deg(sun_direction_greenwich(t), itrs).max() < 0.02


def test_scalar_time_gives_one_row():
    t = parse_iso("2007-03-21T12:00:00Z")
    s = sun_direction_greenwich(t)
    assert s.shape == (1, 3)
    # near the March equinox at noon UTC the Sun is close to the Greenwich meridian, equator
    assert s[0, 0] > 0.99 and abs(s[0, 2]) < 0.01
