"""The simulator's TLE history (simulator.tle_history, scenarios.with_tle_history) against the
sgp4 library itself, and a TLE-history file through ``replay convert`` against sgp4 of the
nearest-epoch set and astropy's TEME → ITRS."""

import dataclasses

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import ITRS, TEME, CartesianRepresentation
from astropy.time import Time
from astropy.utils import iers
from sgp4.api import WGS72, Satrec
from sgp4.exporter import export_tle
from typer.testing import CliRunner

from estimator.astro.timescale import add_seconds, julian_date, parse_iso
from estimator.environment.orbit import TleOrbit, parse_tle_text
from replay.cli import app
from replay.commands.simulate import orbit_file
from replay.mcapfile.reader import read_flight
from simulator import scenarios
from simulator.tle_history import ChunkedOrbit, fit_tle, tle_history, tle_text

iers.conf.auto_download = False
DAY = 86400.0


def _sgp4_km(lines: tuple[str, str], t: np.ndarray) -> np.ndarray:
    """TEME positions (km) of a TLE by the sgp4 library."""
    jd, fr = julian_date(t)
    err, r, _ = Satrec.twoline2rv(*lines).sgp4_array(jd, fr)
    assert not np.any(err)
    return r


def test_fit_recovers_the_sgp4_orbit_it_was_fitted_to():
    """The truth is SGP4 of a known set (B* = 2.7e-4 at 265 km): the fitted set reproduces it
    over its day to the TLE's rounding (angles 1e-4°, ≈ 12 m), and B* to 1 %."""
    known = scenarios.tle_lines(scenarios.get("foton-orbital"))
    epoch = add_seconds(scenarios.start_time(scenarios.get("foton-orbital")), DAY)
    fitted = fit_tle(TleOrbit([known]), epoch, satnum=99002, bstar=1e-4)
    t = add_seconds(epoch, np.arange(-DAY, 1.0, 300.0))
    diff = np.linalg.norm(_sgp4_km(fitted, t) - _sgp4_km(known, t), axis=1)
    assert diff.max() < 0.05  # km; measured 0.005
    b_known, b_fit = Satrec.twoline2rv(*known).bstar, Satrec.twoline2rv(*fitted).bstar
    assert abs(b_fit / b_known - 1) < 0.01  # measured 2e-4
    assert fitted[0][18:32] != known[0][18:32]  # another epoch: a real fit, not a copy


@pytest.fixture(scope="module")
def history():
    """A 12 h foton-orbital flight with a TLE every 6 h fitted over the 6 h before each epoch
    (short spans: the propagation over [−6 h, +18 h] takes ≈ 1 s)."""
    base = scenarios.with_tle_history(scenarios.get("foton-orbital"))
    spec = dataclasses.replace(base.orbit, every_s=DAY / 4, span_s=DAY / 4)
    scenario = dataclasses.replace(base, orbit=spec)
    name, text, truth = orbit_file(scenario, DAY / 2)
    return scenario, name, text, truth


def test_history_follows_the_propagated_truth_and_sets_differ(history):
    scenario, name, text, truth = history
    tles = parse_tle_text(text)
    start = scenarios.start_time(scenario)
    assert name == "orbit.tle" and len(tles) == 3
    orbit = TleOrbit(tles)
    assert np.all(orbit.epochs == add_seconds(start, np.array([0.0, 0.25, 0.5]) * DAY))
    assert len({l2[8:63] for _, l2 in tles}) == 3  # the elements differ from set to set
    t = add_seconds(start, np.arange(0.0, DAY / 2 + 1, 60.0))
    r_truth, _ = truth.state(t)
    error = np.linalg.norm(orbit.state(t)[0] - r_truth, axis=1)
    assert error.max() < 5e3  # m; measured 2.9 km (3 h after an epoch: prediction)
    # the scenario's own TLE (mean elements at the start) is not that truth: measured 17 km
    single = TleOrbit([scenarios.tle_lines(scenario)]).state(t)[0]
    assert np.linalg.norm(single - r_truth, axis=1).max() > 1e4


def test_history_fits_each_set_over_the_span_before_its_epoch(history):
    scenario, _, text, truth = history
    start = scenarios.start_time(scenario)
    again = tle_history(
        truth, start, add_seconds(start, DAY / 2), every_s=DAY / 4, span_s=DAY / 4, satnum=99002
    )
    assert tle_text("X", again).count("\n") == 9
    for k, lines in enumerate(parse_tle_text(text)):
        t = add_seconds(start, k * DAY / 4 + np.arange(-DAY / 4, 1.0, 120.0))
        teme = TEME(
            CartesianRepresentation(_sgp4_km(lines, t).T * u.km), obstime=Time(t, scale="utc")
        )
        r_truth, _ = truth.state(t)
        # Greenwich = TEME rotated by GMST (polar motion, UT1 − UTC: tens of metres)
        r_itrs = teme.transform_to(ITRS(obstime=Time(t, scale="utc"))).cartesian.xyz
        residual = np.linalg.norm(r_itrs.to_value(u.m).T - r_truth, axis=1)
        assert np.sqrt(np.mean(residual**2)) < 1e3  # m; measured 0.1–0.3 km


def test_chunked_orbit_against_one_call(history):
    """The chunks give the unchunked call's states (the same arithmetic per row)."""
    scenario, _, _, truth = history
    t = add_seconds(scenarios.start_time(scenario), np.linspace(0.0, DAY / 2, 101))
    r, v = truth.state(t)
    r7, v7 = ChunkedOrbit(truth, chunk=7).state(t)
    np.testing.assert_allclose(r7, r, rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(v7, v, rtol=1e-12, atol=0.0)
    assert r7.shape == (101, 3) and ChunkedOrbit(truth).state(t[3])[0].shape == (3,)


def _set(epoch: np.datetime64, mean_anomaly_deg: float) -> tuple[str, str]:
    """A TLE written by the sgp4 library (sgp4init + export_tle)."""
    jd, fr = julian_date(epoch)
    sat = Satrec()
    sat.sgp4init(
        WGS72, "i", 12345, float(jd - 2433281.5) + float(fr), 1e-5, 0.0, 0.0, 0.0012,
        np.radians(80.0), np.radians(51.6), np.radians(mean_anomaly_deg),
        2 * np.pi * 15.5 / 1440, np.radians(120.0),
    )  # fmt: skip
    return export_tle(sat)


def test_convert_of_a_tle_history_uses_the_nearest_epoch(tmp_path):
    """Three sets 12 h apart, deliberately far apart in mean anomaly: every /orbit state is
    SGP4 of the set with the nearest epoch (astropy TEME → ITRS, 30 m) and > 100 km from the
    others'."""
    t0 = parse_iso("2008-09-20T12:00:00")
    sets = [_set(add_seconds(t0, k * DAY / 2), 40.0 * k) for k in range(3)]
    (tmp_path / "orbit.tle").write_text(tle_text("HISTORY", sets))
    mag_t = add_seconds(t0, np.arange(-3600.0, 1.05 * DAY, 600.0))
    rows = "".join(f"{s}Z,20000.0,-5000.0,30000.0\n" for s in np.datetime_as_string(mag_t, "ms"))
    (tmp_path / "mag.csv").write_text("time,bx,by,bz\n" + rows)
    (tmp_path / "spacecraft.toml").write_text(
        '[spacecraft]\nname = "h"\ninertia = [60.0, 80.0, 100.0]\n'
        'ballistic_coefficient = 0.01\n\n[mode]\ntype = "uncontrolled"\n'
    )
    out = tmp_path / "flight.mcap"
    args = ["convert", "--mag", str(tmp_path / "mag.csv"), "--orbit", str(tmp_path / "orbit.tle")]
    args += ["--spacecraft", str(tmp_path / "spacecraft.toml"), "-o", str(out)]
    args += ["--orbit-step", "300"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    orbit = read_flight(out).orbit
    hours = (orbit.t - t0) / np.timedelta64(3600, "s")
    nearest = np.clip(np.ceil(hours / 12.0 - 0.5), 0, 2).astype(int)  # a tie: the earlier
    time = Time(orbit.t, scale="utc")
    time.delta_ut1_utc = 0.0
    for k, lines in enumerate(sets):
        teme = TEME(CartesianRepresentation(_sgp4_km(lines, orbit.t).T * u.km), obstime=time)
        r_ref = teme.transform_to(ITRS(obstime=time)).cartesian.xyz.to_value(u.m).T
        d = np.linalg.norm(orbit.r - r_ref, axis=1)
        assert np.all(d[nearest == k] < 30.0), k
        assert np.all(d[nearest != k] > 1e5), k
    assert set(nearest) == {0, 1, 2}
