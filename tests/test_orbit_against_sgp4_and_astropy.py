"""TLE orbits vs the sgp4 library and astropy's TEME → ITRS; numerical propagation vs SGP4;
TLE text parsing; TLE export round trip."""

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import ITRS, TEME, CartesianDifferential, CartesianRepresentation
from astropy.time import Time
from astropy.utils import iers
from sgp4.api import WGS72, Satrec
from sgp4.exporter import export_tle

from estimator.astro.timescale import add_seconds, julian_date, parse_iso
from estimator.environment import orbit
from estimator.environment.atmosphere import AtmosphereIndices

iers.conf.auto_download = False
T0 = parse_iso("2007-03-21T06:00:00")


def _tle(epoch, mean_anomaly_deg: float, bstar: float = 0.0, rev_per_day: float = 14.2):
    """A TLE written by the sgp4 library itself (sgp4init + export_tle)."""
    jd, fr = julian_date(epoch)
    sat = Satrec()
    sat.sgp4init(
        WGS72, "i", 12345, float(jd - 2433281.5) + float(fr), bstar, 0.0, 0.0, 0.0012,
        np.radians(80.0), np.radians(98.7), np.radians(mean_anomaly_deg),
        2 * np.pi * rev_per_day / 1440, np.radians(120.0),
    )  # fmt: skip
    return export_tle(sat)


def _sgp4_teme(tle, t):
    jd, fr = julian_date(t)
    err, r, v = Satrec.twoline2rv(*tle).sgp4_array(jd, fr)
    assert not np.any(err)
    return r, v  # km, km/s


def test_nearest_epoch_tle_is_used_and_greenwich_matches_astropy_itrs():
    first, second = _tle(T0, 30.0), _tle(add_seconds(T0, 86400.0), 200.0)
    tles = orbit.TleOrbit([second, first])
    assert np.all(tles.epochs == np.array([T0, add_seconds(T0, 86400.0)]))
    t = add_seconds(T0, np.array([0.0, 3600.0, 43100.0, 43300.0, 86400.0]))
    assert list(tles.select(t)) == [0, 0, 0, 1, 1]
    r, v = tles.state(t)
    for k, tle in ((0, first), (3, second)):
        rt, vt = _sgp4_teme(tle, t[k : k + 1])
        frame = Time(t[k : k + 1], scale="utc")
        teme = TEME(
            CartesianRepresentation(
                rt.T * u.km, differentials=CartesianDifferential(vt.T * u.km / u.s)
            ),
            obstime=frame,
        )
        itrs = teme.transform_to(ITRS(obstime=frame))
        # astropy applies UT1 − UTC and polar motion (IERS): ~13 m here
        assert np.linalg.norm(itrs.cartesian.xyz.to_value(u.m)[:, 0] - r[k]) < 50.0
        assert np.linalg.norm(itrs.velocity.d_xyz.to_value(u.m / u.s)[:, 0] - v[k]) < 0.1
    # the other TLE would be ~thousands of km away at the same instant
    other = orbit.TleOrbit([second]).state(t[2])[0]
    assert np.linalg.norm(other - r[2]) > 1e5


def test_propagation_agrees_with_sgp4_over_one_orbit():
    tle = _tle(T0, 30.0)
    t = add_seconds(T0, np.arange(0.0, 6100.0, 20.0))  # one orbit (period 6085 s)
    r, v = orbit.TleOrbit([tle]).state(t)
    eph = orbit.propagate(t[0], r[0], v[0], t, 0.0, AtmosphereIndices())
    diff = np.linalg.norm(eph.state(t)[0] - r, axis=1)
    # SGP4 (J2–J4 mean-element theory) vs EGM2008 16×16: measured 230 m after one orbit
    assert diff[-1] < 2000.0
    assert diff[-1] > 1.0  # the models do differ


def test_sgp4_failure_is_reported():
    decaying = orbit.TleOrbit([_tle(T0, 30.0, bstar=0.05, rev_per_day=16.0)])
    decaying.state(T0)
    with pytest.raises(ValueError, match=r"SGP4 failed .* at 2007-03-22T06:00:00.000Z: "):
        decaying.state(add_seconds(T0, np.array([0.0, 86400.0])))


def test_parse_tle_text_and_checksums():
    l1, l2 = _tle(T0, 30.0)
    m1, m2 = _tle(add_seconds(T0, 86400.0), 200.0)
    text = f"SAT A\n{l1}\n{l2}\n\n{m1}\n{m2}\n"
    assert orbit.parse_tle_text(text) == [(l1, l2), (m1, m2)]
    bad = l2[:68] + str((int(l2[68]) + 1) % 10)
    with pytest.raises(ValueError, match="TLE line 3: checksum"):
        orbit.parse_tle_text(f"SAT A\n{l1}\n{bad}\n")
    with pytest.raises(ValueError, match="TLE line 2: line 1 is not followed by line 2"):
        orbit.parse_tle_text(f"\n{l1}\n{l1}\n")


def test_tle_from_state_reproduces_the_state_at_epoch():
    t0, r0, v0 = orbit.section7_orbit()
    lines = orbit.tle_from_state(t0, r0, v0, satnum=7)
    assert orbit.parse_tle_text("\n".join(lines)) == [lines]
    r, v = orbit.TleOrbit([lines]).state(t0)
    assert np.linalg.norm(r - r0) < 50.0 and np.linalg.norm(v - v0) < 0.05
