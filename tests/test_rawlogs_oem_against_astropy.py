"""CCSDS OEM (KVN) frames against astropy: TEME, GCRF and EME2000 states written from astropy's
transformations of one SGP4 trajectory must come out of ``read_oem`` as astropy's ITRS.

astropy applies polar motion (IERS, ~0.2″ in 2007, i.e. ≲ 10 m at 7000 km) that the
Greenwich frame neglects; UT1 − UTC is set to 0 on both sides. Tolerances: 25 m, 3 cm/s.
"""

from pathlib import Path

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import (
    GCRS,
    ITRS,
    TEME,
    CartesianDifferential,
    CartesianRepresentation,
    PrecessedGeocentric,
)
from astropy.time import Time
from astropy.utils import iers
from sgp4.api import Satrec

from estimator.astro.timescale import julian_date
from replay.formats.errors import RawLogError
from replay.formats.orbitfiles import read_orbit

iers.conf.auto_download = False

L1 = "1 25544U 98067A   07080.50000000  .00010000  00000-0  70000-4 0  9995"
L2 = "2 25544  51.6400 120.0000 0005000 100.0000 260.0000 15.70000000    07"


@pytest.fixture(scope="module")
def trajectory():
    t = np.datetime64("2007-03-21T12:00:00", "ns") + np.arange(0, 3600, 60).astype("m8[s]")
    sat = Satrec.twoline2rv(L1, _fix(L2))
    jd, fr = julian_date(t)
    err, r, v = sat.sgp4_array(jd, fr)
    assert not err.any()
    time = Time(t.astype("datetime64[ns]"), scale="utc")
    time.delta_ut1_utc = 0.0
    teme = TEME(
        CartesianRepresentation(r.T * u.km).with_differentials(
            CartesianDifferential(v.T * u.km / u.s)
        ),
        obstime=time,
    )

    def rv(frame):
        c = teme.transform_to(frame)
        return c.cartesian.xyz.to_value(u.km).T, c.velocity.d_xyz.to_value(u.km / u.s).T

    return {
        "t": t,
        "TEME": (r, v),
        "ITRF-93": rv(ITRS(obstime=time)),
        "GCRF": rv(GCRS(obstime=time)),
        "EME2000": rv(PrecessedGeocentric(equinox="J2000", obstime=time)),
    }


def _fix(line: str) -> str:
    """Recompute a TLE line's checksum (the lines above are made up)."""
    s = sum(int(c) if c.isdigit() else c == "-" for c in line[:68]) % 10
    return line[:68] + str(s)


def oem(t, r, v, frame: str, time_system: str = "UTC") -> str:
    rows = "\n".join(
        f"{ti}  {a[0]!r} {a[1]!r} {a[2]!r} {b[0]!r} {b[1]!r} {b[2]!r}"
        for ti, a, b in zip(
            np.datetime_as_string(t, unit="ms"), r.tolist(), v.tolist(), strict=True
        )
    )
    return (
        "CCSDS_OEM_VERS = 2.0\nCREATION_DATE = 2007-03-22T00:00:00\nORIGINATOR = TEST\n\n"
        "META_START\nOBJECT_NAME = SAT\nOBJECT_ID = 2007-001A\nCENTER_NAME = EARTH\n"
        f"REF_FRAME = {frame}\nTIME_SYSTEM = {time_system}\n"
        f"START_TIME = {t[0]}\nSTOP_TIME = {t[-1]}\nMETA_STOP\n\n"
        "COMMENT made by the test from astropy\n" + rows + "\n"
    )


@pytest.mark.parametrize("frame", ["ITRF-93", "TEME", "GCRF", "EME2000"])
def test_frames_against_astropy_itrs(tmp_path: Path, trajectory, frame):
    t = trajectory["t"]
    r, v = trajectory[frame]
    p = tmp_path / "orbit.oem"
    p.write_text(oem(t, r, v, frame))
    orbit = read_orbit(p)
    assert orbit.kind == "oem" and orbit.frame == frame
    rg, vg = orbit.orbit.state(t)
    r_ref, v_ref = trajectory["ITRF-93"]
    dr = np.linalg.norm(rg - r_ref * 1e3, axis=1)
    dv = np.linalg.norm(vg - v_ref * 1e3, axis=1)
    assert dr.max() < 25.0, dr.max()
    assert dv.max() < 0.03, dv.max()
    if frame != "ITRF-93":
        # the transformation does something: the input frame differs by kilometres
        assert np.linalg.norm(r - r_ref, axis=1).max() > 100


def test_gps_time_system(tmp_path, trajectory):
    t = trajectory["t"]
    r, v = trajectory["ITRF-93"]
    p = tmp_path / "orbit.oem"
    p.write_text(oem(t + np.timedelta64(14, "s"), r, v, "ITRF", "GPS"))  # GPS − UTC = 14 s
    orbit = read_orbit(p)
    assert orbit.epochs[0] == t[0]


def test_oem_errors(tmp_path, trajectory):
    t = trajectory["t"][:9]
    r, v = trajectory["TEME"]
    text = oem(t, r[:9], v[:9], "TEME")
    cases = {
        "frame": (text.replace("REF_FRAME = TEME", "REF_FRAME = MOD"), 9, "REF_FRAME"),
        "number": (text.replace(repr(float(r[2][1])), "1.2.3", 1), 18, "Y"),
        "time system": (text.replace("TIME_SYSTEM = UTC", "TIME_SYSTEM = UT1"), 10, "TIME_SYSTEM"),
        "epoch": (text.replace(str(t[3].astype("M8[ms]")), "2007-13-01T00:00:00", 1), 19, "EPOCH"),
    }
    for name, (bad, line, field) in cases.items():
        p = tmp_path / f"{name}.oem"
        p.write_text(bad)
        with pytest.raises(RawLogError) as info:
            read_orbit(p)
        assert (info.value.line, info.value.field) == (line, field), (name, str(info.value))
        assert f"{p}, line {line}" in str(info.value)


def test_day_of_year_epochs(tmp_path, trajectory):
    t = trajectory["t"]
    r, v = trajectory["ITRF-93"]
    text = oem(t, r, v, "ITRF")
    p = tmp_path / "orbit.oem"
    # 2007-03-21 is day 31 + 28 + 21 = 80 of 2007
    p.write_text(text.replace("2007-03-21T", "2007-080T"))
    assert "2007-080T12:01:00.000" in p.read_text()
    orbit = read_orbit(p)
    assert orbit.epochs[0] == t[0] and orbit.epochs[-1] == t[-1]
