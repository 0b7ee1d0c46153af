"""Time conversions against astropy (offline: IERS downloads disabled)."""

import numpy as np
import pytest
from astropy.utils import iers

iers.conf.auto_download = False
from astropy.time import Time  # noqa: E402

from estimator.astro import timescale  # noqa: E402

ISO = ["2007-03-21T12:00:00Z", "1999-12-31T23:59:59.999Z", "2026-12-12T05:05:27.123456789Z"]


def test_parse_variants():
    t = timescale.parse_iso(
        [
            "2007-03-21T12:00:02.500Z",
            "2007-03-21T15:00:02.5+03:00",
            "2007-03-21 12:00:02.5",
            "2007-03-21T10:30:02.500-0130",
        ]
    )
    assert (t == np.datetime64("2007-03-21T12:00:02.500", "ns")).all()


def test_parse_rejects_garbage_with_the_string():
    with pytest.raises(ValueError, match="12:00:xx"):
        timescale.parse_iso(["2007-03-21T12:00:xx"])


def test_iso_round_trip_nanoseconds():
    t = timescale.parse_iso(ISO)
    again = timescale.parse_iso(timescale.format_iso(t, unit="ns"))
    assert (again == t).all()


def test_julian_date_against_astropy():
    t = timescale.parse_iso(ISO)
    whole, frac = timescale.julian_date(t)
    ref = Time([s[:-1] for s in ISO], format="isot", scale="utc")
    np.testing.assert_allclose((whole - ref.jd1) + (frac - ref.jd2), 0.0, atol=1e-11)
    back = timescale.from_julian_date(whole, frac)
    assert np.abs(timescale.unix_ns(back) - timescale.unix_ns(t)).max() <= 1


def test_gmst_against_astropy_iau1982():
    days = np.linspace(0, 9000, 40)
    t = timescale.add_seconds(np.datetime64("2000-01-01T00:00:00", "ns"), days * 86400.0 + 1234.5)
    ours = timescale.gmst(t)
    ref = Time(t, scale="utc")
    theirs = ref.sidereal_time("mean", "greenwich", model="IAU1982").radian
    # astropy uses UT1 from its bundled IERS table; we take UT1 = UTC (|DUT1| < 0.9 s ≈ 6.6e-5 rad)
    diff = np.angle(np.exp(1j * (ours - theirs)))
    assert np.abs(diff).max() < 7e-5


def test_decimal_year():
    t = timescale.parse_iso(["2007-07-02T12:00:00Z", "2008-01-01T00:00:00Z"])
    np.testing.assert_allclose(timescale.decimal_year(t), [2007.5, 2008.0], atol=2e-3)
