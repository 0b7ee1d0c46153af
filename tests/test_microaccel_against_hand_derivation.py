"""Formula (1) and the moving mean against cases derived by hand."""

import numpy as np
import pytest

from estimator.astro.constants import MU_EARTH
from estimator.astro.timescale import add_seconds, parse_iso
from estimator.dynamics.microaccel import drag_term, microacceleration, moving_mean, radial_unit

ZERO = np.zeros((1, 3))
R = 7.0e6
T0 = parse_iso("2007-03-21T12:00:00Z")


def b_of(d, omega=ZERO, omega_dot=ZERO, r=((0.0, 0.0, R),), v=ZERO, rho=(0.0,), c=0.0):
    return microacceleration(
        np.asarray(d, float), np.asarray(omega, float), np.asarray(omega_dot, float),
        np.asarray(r, float), np.asarray(v, float), np.asarray(rho, float), c,
    )  # fmt: skip


def test_pure_spin_is_centrifugal_outward():
    # ω = w e3, d = a e1 + h e3: ω×d = w a e2; (w a e2)×(w e3) = w² a e1 (d_⊥ only, outward).
    # Far from the Earth so that the gravity-gradient term is negligible.
    w, a, h = 0.01, 0.3, -0.7
    b = b_of([a, 0.0, h], omega=[[0.0, 0.0, w]], r=[[0.0, 0.0, 1e30]])
    np.testing.assert_allclose(b, [[w**2 * a, 0.0, 0.0]], atol=1e-18)


def test_rotation_term_general_matches_vector_identity():
    # (ω×d)×ω = ω² d − (ω·d) ω, written out by hand for ω = (1, 2, 3)·1e-3, d = (0.5, -1, 2).
    w = np.array([1.0, 2.0, 3.0]) * 1e-3
    d = np.array([0.5, -1.0, 2.0])
    w2, wd = 14e-6, (0.5 - 2.0 + 6.0) * 1e-3
    expected = w2 * d - wd * w
    b = b_of(d, omega=[w], r=[[0.0, 0.0, 1e30]])
    np.testing.assert_allclose(b[0], expected, rtol=1e-12)


def test_angular_acceleration_term():
    # d = e1, ω̇ = α e3: d × ω̇ = α (e1 × e3) = −α e2.
    alpha = 2e-6
    b = b_of([1.0, 0.0, 0.0], omega_dot=[[0.0, 0.0, alpha]], r=[[0.0, 0.0, 1e30]])
    np.testing.assert_allclose(b, [[0.0, -alpha, 0.0]], atol=1e-20)


def test_gravity_gradient_along_radius_is_twice_mu_d_over_r3():
    d = [0.0, 0.0, 0.5]
    b = b_of(d, r=[[0.0, 0.0, R]])
    np.testing.assert_allclose(b, [[0.0, 0.0, 2 * MU_EARTH * 0.5 / R**3]], rtol=1e-12)
    # same along an oblique radius: d ∥ r
    u = np.array([1.0, -2.0, 2.0]) / 3.0
    b = b_of(0.4 * u, r=[R * u])
    np.testing.assert_allclose(b[0], 2 * MU_EARTH * 0.4 * u / R**3, rtol=1e-12)


def test_gravity_gradient_across_radius_is_minus_mu_d_over_r3():
    d = np.array([0.3, -0.2, 0.0])
    b = b_of(d, r=[[0.0, 0.0, R]])
    np.testing.assert_allclose(b[0], -MU_EARTH * d / R**3, rtol=1e-12)


def test_drag_alone():
    c, rho, v = 0.01, 3e-12, np.array([3000.0, 4000.0, 0.0])  # |v| = 5000
    expected = c * rho * 5000.0 * v
    b = b_of([0.0, 0.0, 0.0], v=[v], rho=[rho], c=c, r=[[0.0, 0.0, R]])
    np.testing.assert_allclose(b[0], expected, rtol=1e-12)
    np.testing.assert_allclose(drag_term(v[None], [rho], c)[0], expected, rtol=1e-12)


def test_radial_unit():
    np.testing.assert_allclose(radial_unit([[0.0, 3.0, -4.0]]), [[0.0, 0.6, -0.8]])


def test_broadcast_over_points_matches_one_point_at_a_time():
    rng = np.random.default_rng(1)
    n, p = 5, 4
    args = dict(
        omega=rng.normal(size=(n, 3)) * 1e-3,
        omega_dot=rng.normal(size=(n, 3)) * 1e-6,
        r_body=rng.normal(size=(n, 3)) * 4e6,
        v_body=rng.normal(size=(n, 3)) * 4e3,
        rho=rng.uniform(1e-13, 1e-11, n),
        c=0.02,
    )
    d = rng.normal(size=(p, 3))
    b = microacceleration(d, **args)
    assert b.shape == (n, p, 3)
    for k in range(p):
        np.testing.assert_allclose(b[:, k, :], microacceleration(d[k], **args), rtol=1e-13)


def test_bad_shapes_raise_naming_the_argument():
    with pytest.raises(ValueError, match="omega must"):
        microacceleration([0, 0, 1], np.zeros(3), ZERO, ZERO + 1, ZERO, [0.0], 0.0)
    with pytest.raises(ValueError, match="d must"):
        microacceleration([0, 1], ZERO, ZERO, ZERO + 1, ZERO, [0.0], 0.0)
    with pytest.raises(ValueError, match=r"d must have shape \(3,\) or \(P,3\), got \(1, 1, 3\)"):
        microacceleration(np.zeros((1, 1, 3)), ZERO, ZERO, ZERO + 1, ZERO, [0.0], 0.0)
    args = [ZERO, ZERO, ZERO + 1, ZERO]
    for i, name in enumerate(("omega", "omega_dot", "r_body", "v_body")):
        bad = list(args)
        bad[i] = np.zeros((len(ZERO), 2))
        with pytest.raises(ValueError, match=rf"^{name} must have shape \(N,3\)"):
            microacceleration([0, 0, 1], *bad, [0.0], 0.0)


def test_moving_mean_uniform_by_hand():
    t = add_seconds(T0, np.arange(6.0))
    x = np.arange(6.0) ** 2  # 0 1 4 9 16 25
    # window 2 s: neighbours within ±1 s; the ends use two samples only
    expected = [(0 + 1) / 2, (0 + 1 + 4) / 3, (1 + 4 + 9) / 3, (4 + 9 + 16) / 3,
                (9 + 16 + 25) / 3, (16 + 25) / 2]  # fmt: skip
    np.testing.assert_allclose(moving_mean(t, x, 2.0), expected, rtol=1e-14)


def test_moving_mean_irregular_and_vector_by_hand():
    t = add_seconds(T0, [0.0, 1.0, 5.0, 6.5, 20.0])
    x = np.array([[1.0, -1.0], [3.0, 0.0], [10.0, 2.0], [20.0, 4.0], [7.0, 7.0]])
    # window 4 s (±2 s): {0,1}, {0,1}, {5,6.5}, {5,6.5}, {20}
    expected = [[2.0, -0.5], [2.0, -0.5], [15.0, 3.0], [15.0, 3.0], [7.0, 7.0]]
    np.testing.assert_allclose(moving_mean(t, x, 4.0), expected, rtol=1e-14)


def test_moving_mean_rejects_a_window_that_is_not_positive_and_mismatched_shapes():
    t = add_seconds(T0, np.arange(3.0))
    for window in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="window_s must be positive"):
            moving_mean(t, np.zeros(3), window)
    with pytest.raises(
        ValueError, match=r"t must be \(N,\) and x \(N,...\); got t \(3,\), x \(2,\)"
    ):
        moving_mean(t, np.zeros(2), 1.0)


def test_moving_mean_rejects_unsorted_time():
    t = add_seconds(T0, [0.0, 2.0, 1.0])
    with pytest.raises(ValueError, match="non-decreasing"):
        moving_mean(t, np.zeros(3), 200.0)
