"""Numerical orbit vs analytic theory: J2 nodal regression, Jacobi integral and h_z
conservation, Lagrange interpolation of a two-body orbit, the paper's §7 initial state."""

import numpy as np
import pytest

from estimator.astro.constants import MU_EARTH, OMEGA_EARTH, WGS84_A
from estimator.astro.frames import argument_of_latitude, greenwich_to_teme, inertial_velocity
from estimator.astro.geodesy import geodetic
from estimator.astro.timescale import add_seconds, parse_iso
from estimator.environment import gravity, orbit
from estimator.environment.atmosphere import AtmosphereIndices, density

T0 = parse_iso("2007-03-21T12:00:00")
NO_DRAG = AtmosphereIndices()


def test_j2_nodal_regression_matches_analytic_rate():
    i = np.radians(60.0)
    r0, v0 = orbit.elements_to_state(T0, 7.0e6, 0.0, i, 0.3, 0.0, 0.0)
    t = add_seconds(T0, np.arange(0.0, 86400.0, 20.0))
    eph = orbit.propagate(T0, r0, v0, t, 0.0, NO_DRAG, degree=2, order=0)
    r, v = eph.state(t)
    r_i, v_i = greenwich_to_teme(t, r, v)
    h = np.cross(r_i, v_i)
    node = np.unwrap(np.arctan2(h[:, 0], -h[:, 1]))
    s = (t - T0) / np.timedelta64(1, "s")
    # Ω at each ascending-node crossing (same u: short-period terms cancel in the slope)
    k = np.flatnonzero((r_i[:-1, 2] < 0) & (r_i[1:, 2] >= 0))
    frac = -r_i[k, 2] / (r_i[k + 1, 2] - r_i[k, 2])
    tk = s[k] + frac * (s[k + 1] - s[k])
    omega_k = node[k] + frac * (node[k + 1] - node[k])
    rate = np.polyfit(tk, omega_k, 1)[0]
    a_mean = np.mean(1.0 / (2.0 / np.linalg.norm(r_i, axis=1) - np.sum(v_i**2, 1) / MU_EARTH))
    n = np.sqrt(MU_EARTH / a_mean**3)
    _, radius, _, _ = gravity.model()
    expected = -1.5 * n * gravity.j2() * (radius / a_mean) ** 2 * np.cos(i)
    assert abs(rate / expected - 1) < 0.01


def test_jacobi_integral_and_hz_are_conserved_without_drag():
    r0, v0 = orbit.elements_to_state(T0, 7.1e6, 0.01, np.radians(51.6), 1.0, 0.5, 0.2)
    t = add_seconds(T0, np.arange(0.0, 5 * 6000.0, 60.0))
    r, v = orbit.propagate(T0, r0, v0, t, 0.0, NO_DRAG).state(t)
    rot = OMEGA_EARTH**2 * np.sum(r[:, :2] ** 2, axis=1)  # |ω × r|²
    jacobi = 0.5 * np.sum(v**2, axis=1) - 0.5 * rot - gravity.potential(r)
    assert np.ptp(jacobi) / abs(jacobi[0]) < 1e-9
    # zonal field only: axisymmetric, so the inertial angular momentum about Z is conserved
    r, v = orbit.propagate(T0, r0, v0, t, 0.0, NO_DRAG, order=0).state(t)
    hz = np.cross(r, inertial_velocity(r, v))[:, 2]
    assert np.ptp(hz) / abs(hz[0]) < 1e-9


def _two_body(s: np.ndarray, a: float, e: float) -> tuple[np.ndarray, np.ndarray]:
    """Perifocal two-body position and velocity by Kepler's equation (Newton iterations)."""
    n = np.sqrt(MU_EARTH / a**3)
    mean = n * s
    ecc = mean.copy()
    for _ in range(30):
        ecc -= (ecc - e * np.sin(ecc) - mean) / (1 - e * np.cos(ecc))
    b = a * np.sqrt(1 - e * e)
    edot = n / (1 - e * np.cos(ecc))
    zero = np.zeros_like(s)
    r = np.stack([a * (np.cos(ecc) - e), b * np.sin(ecc), zero], axis=1)
    v = np.stack([-a * np.sin(ecc) * edot, b * np.cos(ecc) * edot, zero], axis=1)
    return r, v


def test_ephemeris_interpolation_of_two_body_orbit():
    a, e = 7.0e6, 0.05
    s = np.arange(0.0, 12000.0, 60.0)
    r, v = _two_body(s, a, e)
    t = add_seconds(T0, s)
    mid = s[:-1] + 30.0
    r_mid, v_mid = _two_body(mid, a, e)
    t_mid = add_seconds(T0, mid)
    for table in (orbit.EphemerisOrbit(t, r, v), orbit.EphemerisOrbit(t, r)):
        ri, vi = table.state(t_mid)
        assert np.max(np.linalg.norm(ri - r_mid, axis=1)) < 0.01  # measured 0.5 mm
        assert np.max(np.linalg.norm(vi - v_mid, axis=1)) < 1e-4  # measured 1.5e-5 m/s
    rs, _ = orbit.EphemerisOrbit(t, r).state(t[7])
    assert rs.shape == (3,) and np.allclose(rs, r[7], atol=1e-6)
    table = orbit.EphemerisOrbit(t, r)
    assert table.start == t[0] and table.end == t[-1]
    late = add_seconds(T0, 12000.0)
    with pytest.raises(ValueError, match=r"2007-03-21T15:20:00.000Z.*outside.*12:00:00.000Z"):
        table.state(late)


def test_section7_initial_state():
    t0, r0, v0 = orbit.section7_orbit()
    assert t0 == np.datetime64("2007-03-21T12:00:00", "ns")
    lat, _, alt = geodetic(r0)
    assert abs(alt - 800e3) < 1.0 and abs(lat) < 1e-9
    assert argument_of_latitude(r0, v0) < 1e-9 or argument_of_latitude(r0, v0) > 2 * np.pi - 1e-9
    r_i, v_i = greenwich_to_teme(t0, r0, v0)
    h = np.cross(r_i, v_i)
    assert abs(np.degrees(np.arccos(h[2] / np.linalg.norm(h))) - 99.0) < 1e-9
    assert abs(np.degrees(np.arctan2(h[0], -h[1])) - 90.0) < 1e-9
    a = 1.0 / (2.0 / np.linalg.norm(r_i) - v_i @ v_i / MU_EARTH)
    assert abs(2 * a - np.linalg.norm(r_i) - (WGS84_A + 1000e3)) < 1.0  # apogee radius


def test_drag_dissipates_the_jacobi_integral_at_the_rate_c_rho_v3():
    # d/dt (½|v|² − ½|ωe × r|² − U) = v · a_drag = −c ρa |v|³ (hand derivation, rotating frame)
    c = 0.01
    r0, v0 = orbit.elements_to_state(T0, WGS84_A + 350e3, 0.0, np.radians(51.6), 0.0, 0.0, 0.0)
    t = add_seconds(T0, np.arange(0.0, 5500.0, 10.0))
    r, v = orbit.propagate(T0, r0, v0, t, c, AtmosphereIndices()).state(t)
    rot = OMEGA_EARTH**2 * np.sum(r[:, :2] ** 2, axis=1)
    jacobi = 0.5 * np.sum(v**2, axis=1) - 0.5 * rot - gravity.potential(r)
    power = -c * density(t, r, AtmosphereIndices()) * np.linalg.norm(v, axis=1) ** 3
    expected = np.sum(0.5 * (power[1:] + power[:-1]) * 10.0)
    assert expected < -10.0  # m²/s², a measurable loss
    assert abs((jacobi[-1] - jacobi[0]) / expected - 1) < 0.01
