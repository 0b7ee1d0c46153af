"""Attitude representations against scipy's Rotation and explicit rotation compositions."""

import numpy as np
from scipy.spatial.transform import Rotation

from estimator.astro import frames

rng = np.random.default_rng(7)


def _random_quats(n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, :1] < 0, -q, q)


def test_quaternion_matrix_against_scipy():
    q = _random_quats(500)
    expected = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy is scalar last
    np.testing.assert_allclose(frames.quat_to_matrix(q), expected, atol=1e-14)


def test_quaternion_round_trip_including_near_pi_rotations():
    q = _random_quats(500)
    q[:50, 0] = 1e-9  # rotations by almost exactly π: the hard branch of Shepperd's method
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    back = frames.matrix_to_quat(frames.quat_to_matrix(q))
    same = np.minimum(np.abs(back - q).max(axis=1), np.abs(back + q).max(axis=1))
    assert same.max() < 1e-12


def test_hamilton_product_composes_like_matrices():
    p, q = _random_quats(100), _random_quats(100)
    np.testing.assert_allclose(
        frames.quat_to_matrix(frames.quat_multiply(p, q)),
        frames.quat_to_matrix(p) @ frames.quat_to_matrix(q),
        atol=1e-14,
    )
    identity = frames.quat_multiply(p, frames.quat_conjugate(p))
    np.testing.assert_allclose(identity, np.tile([1.0, 0, 0, 0], (100, 1)), atol=1e-15)


def test_rotation_vectors_against_scipy():
    phi = rng.normal(size=(200, 3))
    phi *= rng.uniform(0, 3.1, (200, 1)) / np.linalg.norm(phi, axis=1, keepdims=True)  # angle < π
    phi[:5] *= 1e-10
    np.testing.assert_allclose(
        frames.rotvec_to_matrix(phi), Rotation.from_rotvec(phi).as_matrix(), atol=1e-14
    )
    q = frames.rotvec_to_quat(phi)
    np.testing.assert_allclose(frames.quat_to_rotvec(q), phi, atol=1e-12)
    np.testing.assert_allclose(
        frames.matrix_to_rotvec(frames.rotvec_to_matrix(phi)), phi, atol=1e-12
    )


def test_aij_formulas_against_composition_of_the_three_rotations():
    """§3: from OX1X2X3 turn by δ+π/2 about X2, then β about the new X3, then γ about the new X1."""
    n = 400
    gamma, delta = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)
    beta = rng.uniform(-np.pi / 2, np.pi / 2, n)
    composed = (
        Rotation.from_rotvec(np.c_[np.zeros(n), delta + np.pi / 2, np.zeros(n)])
        * Rotation.from_rotvec(np.c_[np.zeros(n), np.zeros(n), beta])
        * Rotation.from_rotvec(np.c_[gamma, np.zeros(n), np.zeros(n)])
    ).as_matrix()
    np.testing.assert_allclose(frames.matrix_from_angles(gamma, delta, beta), composed, atol=1e-14)


def test_angles_round_trip():
    n = 400
    gamma, delta = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)
    beta = rng.uniform(-1.5, 1.5, n)
    back = frames.angles_from_matrix(frames.matrix_from_angles(gamma, delta, beta))
    for got, want in zip(back, (gamma, delta, beta), strict=True):
        assert np.abs(np.angle(np.exp(1j * (got - want)))).max() < 1e-12


def test_foton_nominal_is_the_papers_angles():
    """docs/method.md §3: Ox1, Ox2, Ox3 along OX1, OX3, −OX2 means γ = 90°, δ = −90°, β = 0."""
    a = frames.nominal_matrix()
    np.testing.assert_allclose(a, frames.matrix_from_angles(np.pi / 2, -np.pi / 2, 0.0), atol=1e-15)
    nadir = frames.nominal_matrix(["+X1", "-X2", "-X3"])
    np.testing.assert_allclose(nadir @ [0, 0, 1], [0, 0, -1])


def test_nominal_rejects_bad_axes():
    for bad in (["+X1", "+X1", "+X3"], ["+X1", "+X2", "-X3"], ["X1", "+X2", "+X3"]):
        try:
            frames.nominal_matrix(bad)
        except ValueError as exc:
            assert "nominal" in str(exc)
        else:
            raise AssertionError(f"accepted {bad}")


def _kepler_state(u, inclination, raan):
    """Circular orbit by hand: position and inertial velocity in an inertial frame."""
    r_node = np.array([np.cos(raan), np.sin(raan), 0.0])
    h_dir = np.array(
        [
            np.sin(inclination) * np.sin(raan),
            -np.sin(inclination) * np.cos(raan),
            np.cos(inclination),
        ]
    )
    along = np.cross(h_dir, r_node)
    r = 7.0e6 * (np.cos(u)[:, None] * r_node + np.sin(u)[:, None] * along)
    v = 7.5e3 * (-np.sin(u)[:, None] * r_node + np.cos(u)[:, None] * along)
    return r, v, h_dir, r_node


def test_orbital_and_quasi_inertial_frames_against_kepler_geometry():
    u = rng.uniform(0, 2 * np.pi, 50)
    r, v_inertial, h_dir, node = _kepler_state(u, np.radians(63.0), np.radians(40.0))
    v = v_inertial - np.cross([0, 0, frames.OMEGA_EARTH], r)  # Earth-relative, as the API takes
    o = frames.orbital_frame(r, v)
    z = frames.quasi_inertial_frame(r, v)
    np.testing.assert_allclose(o[:, 2], r / 7.0e6, atol=1e-14)
    np.testing.assert_allclose(o[:, 1], np.tile(h_dir, (50, 1)), atol=1e-14)
    np.testing.assert_allclose(z[:, 2], np.tile(node, (50, 1)), atol=1e-14)
    np.testing.assert_allclose(frames.argument_of_latitude(r, v), u, atol=1e-12)


def test_quasi_inertial_angles_are_orbital_angles_with_delta_plus_u():
    """§3: b_ij = a_ij with δ → δ' = δ + u."""
    u = rng.uniform(0, 2 * np.pi, 50)
    r, v_inertial, _, _ = _kepler_state(u, np.radians(99.0), np.radians(90.0))
    v = v_inertial - np.cross([0, 0, frames.OMEGA_EARTH], r)
    gamma, delta, beta = rng.uniform(-3, 3, 50), rng.uniform(-3, 3, 50), rng.uniform(-1.4, 1.4, 50)
    a = frames.matrix_from_angles(gamma, delta, beta)
    g = np.swapaxes(frames.orbital_frame(r, v), -1, -2) @ a
    b = frames.quasi_inertial_frame(r, v) @ g
    np.testing.assert_allclose(b, frames.matrix_from_angles(gamma, delta + u, beta), atol=1e-13)


def test_matrix_to_rotvec_both_branches_against_scipy():
    axis = rng.normal(size=(300, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    for angles in (np.linspace(1e-9, 3.1, 300), np.linspace(np.pi - 0.009, np.pi - 1e-7, 300)):
        phi = axis * angles[:, None]
        m = Rotation.from_rotvec(phi).as_matrix()
        np.testing.assert_allclose(frames.matrix_to_rotvec(m), phi, atol=1e-8)
        np.testing.assert_allclose(frames.matrix_to_rotvec(m[7]), phi[7], atol=1e-8)


def test_rotation_between_vectors_against_scipy_align():
    for a, b in [rng.normal(size=(2, 3)) for _ in range(20)] + [
        (np.array([1.0, 0, 0]), np.array([-1.0, 0, 0])),
        (np.array([0, 0, 1.0]), np.array([0, 0, 1.0])),
    ]:
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        r = frames.rotation_between(a, b)
        np.testing.assert_allclose(r @ a, b, atol=1e-12)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        if abs(a @ b) < 0.999:  # the smallest rotation is unique: scipy's align_vectors finds it
            ref, _ = Rotation.align_vectors([b], [a])
            np.testing.assert_allclose(r, ref.as_matrix(), atol=1e-9)
