"""EGM2008 n16 gravity vs finite differences, analytic point mass + J2, scipy Legendre functions."""

import math

import numpy as np
from scipy.special import lpmv

from estimator.environment import gravity

GM, R, CBAR, SBAR = gravity.model()
RNG = np.random.default_rng(7)


def _points(n: int) -> np.ndarray:
    d = RNG.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * RNG.uniform(6.6e6, 8.0e6, size=(n, 1))


def test_header_constants_and_published_j2():
    assert GM == 3.986004415e14
    assert R == 6378136.3
    # GRS80 dynamic form factor J2 = 108263e-8 (Moritz 2000); EGM2008 tide-free differs by the
    # permanent-tide convention (~1e-8) only
    assert abs(gravity.j2() - 108263e-8) < 1e-8


def test_c20_only_matches_point_mass_plus_j2_formula():
    r = _points(50)
    x, y, z = r.T
    rn = np.linalg.norm(r, axis=1)
    j2 = -math.sqrt(5.0) * CBAR[2, 0]
    k = 1.5 * j2 * GM * R**2 / rn**5
    zz = 5 * z**2 / rn**2
    expected = -GM * r / rn[:, None] ** 3 - np.stack(
        [k * x * (1 - zz), k * y * (1 - zz), k * z * (3 - zz)], axis=1
    )
    got = gravity.acceleration(r, degree=2, order=0)
    assert np.max(np.linalg.norm(got - expected, axis=1)) < 1e-12


def test_acceleration_is_gradient_of_potential():
    r = _points(20)
    a = gravity.acceleration(r)
    h = 10.0
    for k in range(len(r)):

        def disturbing(p):
            return gravity.potential(p) - GM / np.linalg.norm(p)

        fd = np.array(
            [(disturbing(r[k] + h * e) - disturbing(r[k] - h * e)) / (2 * h) for e in np.eye(3)]
        )
        central = -GM * r[k] / np.linalg.norm(r[k]) ** 3
        assert np.linalg.norm(a[k] - central - fd) < 2e-8


def test_potential_matches_scipy_legendre_synthesis():
    r = _points(10)
    rn = np.linalg.norm(r, axis=1)
    sinlat = r[:, 2] / rn
    lon = np.arctan2(r[:, 1], r[:, 0])
    u = np.zeros(len(r))
    for n in range(17):
        for m in range(n + 1):
            norm = math.sqrt(
                (2 - (m == 0)) * (2 * n + 1) * math.factorial(n - m) / math.factorial(n + m)
            )
            p = (-1) ** m * lpmv(m, n, sinlat) * norm  # remove the Condon–Shortley phase
            u += (R / rn) ** n * p * (CBAR[n, m] * np.cos(m * lon) + SBAR[n, m] * np.sin(m * lon))
    u *= GM / rn
    assert np.max(np.abs(gravity.potential(r) - u)) < 1e-6  # of ~6e7 m²/s²
    # the non-central part is resolved: the degree-16 terms alone are ~1e-2 m²/s²
    assert np.max(np.abs(gravity.potential(r) - gravity.potential(r, degree=15))) > 1e-3


def test_single_position_shape():
    p = np.array([7.0e6, 0.0, 0.0])
    assert gravity.acceleration(p).shape == (3,)
    assert np.allclose(gravity.acceleration(p), gravity.acceleration(p[None])[0])
