"""NRLMSIS 2.1 density vs the U.S. Standard Atmosphere 1976 table, diffusive-equilibrium scale
height, index pass-through; geodetic conversion vs astropy."""

import numpy as np
from astropy import units as u
from astropy.coordinates import EarthLocation
from astropy.utils import iers
from pymsis import msis

from estimator.astro.constants import MU_EARTH, WGS84_A
from estimator.astro.geodesy import geocentric, geodetic
from estimator.environment.atmosphere import AtmosphereIndices, density

iers.conf.auto_download = False
T0 = np.datetime64("2007-03-21T12:00:00", "ns")
K_B = 1.380649e-23
AMU = 1.66053906660e-27
# species order of pymsis output columns 1..9 (N2 O2 O He H Ar N anomalous-O NO), molar masses
MASSES = np.array([28.0134, 31.9988, 15.9994, 4.0026, 1.00794, 39.948, 14.0067, 15.9994, 30.0061])


def _sphere(alt_m: float) -> np.ndarray:
    lon, lat = np.meshgrid(np.radians(np.arange(-180, 180, 15)), np.radians(np.arange(-60, 61, 15)))
    rad = WGS84_A + alt_m
    return np.stack(
        [rad * np.cos(lat) * np.cos(lon), rad * np.cos(lat) * np.sin(lon), rad * np.sin(lat)], -1
    ).reshape(-1, 3)


def test_global_mean_within_factor_two_of_ussa76():
    # USSA-1976 (T∞ = 1000 K, moderate activity), NOAA/NASA/USAF 1976, Table 1
    table = {200e3: 2.541e-10, 400e3: 2.803e-12, 800e3: 1.136e-14}
    for alt, rho76 in table.items():
        rho = density(T0, _sphere(alt), AtmosphereIndices(150.0, 150.0, 12.0))
        assert 0.5 < rho.mean() / rho76 < 2.0, alt


def test_scale_height_matches_diffusive_equilibrium():
    # d ln ρ / dz = −g Σ n_i m_i² / (k T Σ n_i m_i) for an isothermal mixture of species each
    # in diffusive equilibrium (the thermosphere above ~350 km)
    r = np.array([[WGS84_A + 450e3 - 1e3, 0, 0], [WGS84_A + 450e3 + 1e3, 0, 0]])
    rho = density(T0, r, AtmosphereIndices())
    slope = np.log(rho[1] / rho[0]) / 2e3
    out = msis.calculate(T0, 0.0, 0.0, 450.0, 150.0, 150.0, np.full((1, 7), 12.0), version=2.1)
    out = np.asarray(out, dtype=float).reshape(-1)
    n_i = np.nan_to_num(out[1:10])
    m_i = MASSES * AMU
    g = MU_EARTH / (WGS84_A + 450e3) ** 2
    expected = -g * np.sum(n_i * m_i**2) / (K_B * out[10] * np.sum(n_i * m_i))
    assert abs(slope / expected - 1) < 0.03


def test_indices_are_passed_through():
    r = _sphere(400e3)[:20]
    base = density(T0, r, AtmosphereIndices(150.0, 150.0, 12.0))
    assert np.all(density(T0, r, AtmosphereIndices(250.0, 250.0, 12.0)) > 2 * base)
    assert np.all(density(T0, r, AtmosphereIndices(150.0, 150.0, 80.0)) > 1.1 * base)
    times = T0 + np.arange(20) * np.timedelta64(3, "h")
    assert density(times, r, AtmosphereIndices()).shape == (20,)


def test_geodetic_and_geocentric_match_astropy():
    rng = np.random.default_rng(3)
    lat = rng.uniform(-90, 90, 500)
    lat[:2] = [90.0, -90.0]
    lon = rng.uniform(-180, 180, 500)
    h = rng.uniform(-1e3, 4e7, 500)
    loc = EarthLocation.from_geodetic(lon * u.deg, lat * u.deg, h * u.m, ellipsoid="WGS84")
    r = np.stack([loc.x.to_value(u.m), loc.y.to_value(u.m), loc.z.to_value(u.m)], -1)
    glat, glon, gh = geodetic(r)
    assert np.max(np.abs(gh - h)) < 1e-3
    assert np.max(np.abs(glat - np.radians(lat))) * WGS84_A < 1e-3
    dlon = np.angle(np.exp(1j * (glon - np.radians(lon))))
    assert np.max(np.abs(dlon[2:]) * np.cos(np.radians(lat[2:]))) * WGS84_A < 1e-3
    radius, colat, lon_c = geocentric(r)
    assert np.allclose(radius, np.linalg.norm(r, axis=1))
    assert np.allclose(np.cos(colat), r[:, 2] / radius)
    assert np.allclose(np.sin(colat) * radius * np.cos(lon_c), r[:, 0])
