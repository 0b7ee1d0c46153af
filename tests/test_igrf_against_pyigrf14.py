"""IGRF-14 synthesis against pyIGRF14 (independent pure-Python port of the official Fortran).

pyIGRF14 is called with geocentric coordinates (itype = 2) and returns north, east, down
components; they are turned into Greenwich Cartesian components here.
"""

import numpy as np
import pytest
from pyIGRF14.calculate import igrf12syn

from estimator.astro.timescale import decimal_year, from_unix_ns, parse_iso
from estimator.environment.geomag import igrf_greenwich

A_KM = 6371.2


def _pyigrf_greenwich(year: float, radius_m: float, lat_deg: float, lon_deg: float):
    north, east, down, _ = igrf12syn(year, 2, radius_m / 1e3, lat_deg, lon_deg)
    th, ph = np.radians(90.0 - lat_deg), np.radians(lon_deg)
    e_r = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    e_th = np.array([np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph), -np.sin(th)])
    e_ph = np.array([-np.sin(ph), np.cos(ph), 0.0])
    return -down * e_r - north * e_th + east * e_ph


def _position(radius_m, lat_deg, lon_deg):
    th, ph = np.radians(90.0 - np.asarray(lat_deg)), np.radians(np.asarray(lon_deg))
    return np.stack(
        [radius_m * np.sin(th) * np.cos(ph), radius_m * np.sin(th) * np.sin(ph),
         radius_m * np.cos(th)], axis=-1,
    )  # fmt: skip


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(2024)
    n = 60
    lat = np.degrees(np.arcsin(rng.uniform(-1.0, 1.0, n)))
    lat[:4] = [89.9, -89.9, 0.0, 45.0]
    lon = rng.uniform(-180.0, 180.0, n)
    radius = (A_KM + rng.uniform(200.0, 1000.0, n)) * 1e3
    lo, hi = parse_iso(["2007-01-01T00:00:00Z", "2026-12-31T23:59:59Z"]).view("int64")
    t = from_unix_ns(rng.integers(lo, hi, n))
    year = decimal_year(t)
    ref = np.array([_pyigrf_greenwich(*args) for args in zip(year, radius, lat, lon, strict=True)])
    return t, _position(radius, lat, lon), ref


def test_leo_points_2007_2026_within_1_nt(cases):
    t, r, ref = cases
    b = igrf_greenwich(t, r)
    assert b.shape == r.shape
    assert np.abs(ref).max() > 2e4  # the reference is a real field, not zeros
    assert np.abs(b - ref).max() < 1.0


def test_single_instant_for_all_points(cases):
    t, r, _ = cases
    year = float(decimal_year(t[0]))
    ref = [
        _pyigrf_greenwich(year, np.linalg.norm(p), np.degrees(np.arcsin(p[2] / np.linalg.norm(p))),
                          np.degrees(np.arctan2(p[1], p[0])))
        for p in r[:10]
    ]  # fmt: skip
    assert np.abs(igrf_greenwich(t[0], r[:10]) - ref).max() < 1.0


def test_exact_pole_is_finite_and_matches():
    radius = (A_KM + 500.0) * 1e3
    t = parse_iso("2015-06-01T00:00:00Z")
    b = igrf_greenwich(t, [[0.0, 0.0, radius]])
    ref = _pyigrf_greenwich(float(decimal_year(t)), radius, 90.0, 0.0)
    assert np.abs(b[0] - ref).max() < 1.0


def test_outside_model_span_raises():
    with pytest.raises(ValueError, match="IGRF-14"):
        igrf_greenwich(parse_iso("2031-01-01T00:00:00Z"), [[7e6, 0.0, 0.0]])


def test_twenty_thousand_points_in_one_call_equal_the_points_one_by_one(cases):
    """The vectorized synthesis (its speed is measured in bench/bench_fields.py) is exact."""
    t, r, _ = cases
    rr = np.repeat(r, 334, axis=0)[:20_000]
    tt = np.repeat(t, 334)[:20_000]
    whole = igrf_greenwich(tt, rr)
    pick = np.arange(0, 20_000, 997)
    one_by_one = np.concatenate([igrf_greenwich(tt[i : i + 1], rr[i : i + 1]) for i in pick])
    np.testing.assert_allclose(whole[pick], one_by_one, rtol=1e-12, atol=1e-9)
