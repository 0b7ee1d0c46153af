"""Truth simulator dynamics against conservation laws and hand-derived torques.

References: a torque-free gyrostat conserves its kinetic energy ½ωᵀIω and its inertial angular
momentum C(Iω + h); with wheels driven by the controller and no external torque the total
inertial momentum C(Iω + Σ h_i a_i) is still conserved; the gravity-gradient torque
3μ/r⁵ ((I3−I2) y z, (I1−I3) z x, (I2−I1) x y) and the drag torque r_cp × F by hand, with the
frame rotations done by scipy.
"""

import numpy as np
from scipy.spatial.transform import Rotation

from estimator.astro.constants import MU_EARTH
from estimator.astro.timescale import parse_iso
from simulator.simulate import (
    Controller,
    FlightEnvironment,
    RigidBody,
    Wheels,
    external_torques,
    integrate_attitude,
)

T0 = parse_iso("2007-03-21T12:00:00Z")
BODY = RigidBody(
    inertia=np.array([400.0, 2320.0, 2500.0]),
    mass=1800.0,
    ballistic_coefficient=0.004,
    cp_offset=np.array([0.1, 0.05, -0.2]),
)


def synthetic_environment(seconds: float, tick: float = 1.0, steps: int = 2) -> FlightEnvironment:
    """A circular equatorial orbit at 7000 km (inertial), Greenwich rotating at ωe."""
    n_ticks = round(seconds / tick)
    step = tick / (2 * steps)
    s = np.arange(2 * steps * n_ticks + 1) * step
    n = np.sqrt(MU_EARTH / 7.0e6**3)
    we = 7.292115e-5
    theta = 1.0 + we * s
    u = n * s
    r_i = 7.0e6 * np.column_stack([np.cos(u), np.sin(u), np.zeros_like(u)])
    c, sn = np.cos(theta), np.sin(theta)
    r_g = np.column_stack(
        [c * r_i[:, 0] + sn * r_i[:, 1], -sn * r_i[:, 0] + c * r_i[:, 1], r_i[:, 2]]
    )
    v_g = np.gradient(r_g, step, axis=0)
    return FlightEnvironment(T0, step, r_g, v_g, np.full(len(s), 1e-12), theta)


def inertial_momentum(hist, body, wheels=None):
    c = Rotation.from_quat(hist.q_I[:, [1, 2, 3, 0]]).as_matrix()
    h_body = body.inertia * hist.omega + body.rotor_momentum
    if wheels is not None:
        h_body = h_body + hist.wheel_momentum @ wheels.axes
    return np.einsum("nij,nj->ni", c, h_body)


def test_torque_free_gyrostat_conserves_energy_and_momentum():
    body = RigidBody(
        inertia=BODY.inertia,
        mass=BODY.mass,
        ballistic_coefficient=0.0,
        cp_offset=np.zeros(3),
        rotor_momentum=np.array([0.5, -2.0, 1.0]),
    )
    env = synthetic_environment(2000.0)
    q0 = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_quat()[[3, 0, 1, 2]]
    omega0 = np.array([0.02, -0.004, 0.006])  # fast tumbling about the minor axis: a hard case
    hist = integrate_attitude(env, q0, omega0, body, gravity_gradient=False, aerodynamics=False)
    energy = 0.5 * np.sum(body.inertia * hist.omega**2, axis=1)
    h = inertial_momentum(hist, body)
    assert np.ptp(energy) / energy[0] < 1e-9
    assert np.max(np.linalg.norm(h - h[0], axis=1)) / np.linalg.norm(h[0]) < 1e-9
    assert np.ptp(hist.omega[:, 0]) > 1e-3  # the motion is not trivial (the rotor couples axes)


def test_wheel_torques_conserve_total_momentum():
    wheels = Wheels(axes=np.array([[1.0, 1, 0], [0, 1, 1], [1, 0, 1], [1, -1, 1]]) / np.sqrt(
        [[2.0], [2.0], [2.0], [3.0]]
    ), torque_limit=0.02)  # fmt: skip
    env = synthetic_environment(600.0)
    q0 = Rotation.from_rotvec([0.4, 0.2, -0.3]).as_quat()[[3, 0, 1, 2]]
    hist = integrate_attitude(
        env, q0, np.array([0.003, -0.002, 0.001]), BODY, Controller("orbital", xi=0.01), wheels,
        gravity_gradient=False, aerodynamics=False,
    )  # fmt: skip
    h = inertial_momentum(hist, BODY, wheels)
    assert np.max(np.abs(hist.wheel_torque)) > 0.01  # the wheels work (and saturate)
    assert np.max(np.linalg.norm(h - h[0], axis=1)) < 1e-9 * np.max(np.abs(hist.wheel_momentum))


def test_gravity_gradient_torque_matches_hand_formula():
    rot = Rotation.from_rotvec([0.6, -0.9, 0.35])  # body → TEME
    theta = 0.83
    r_g = np.array([5.1e6, -3.9e6, 2.7e6])
    # body components: TEME = Rz(θ)ᵀ Greenwich, body = Cᵀ TEME
    r_teme = Rotation.from_euler("z", theta).apply(r_g)
    x, y, z = rot.inv().apply(r_teme)
    i1, i2, i3 = BODY.inertia
    k = 3 * MU_EARTH / np.linalg.norm(r_g) ** 5
    expected = k * np.array([(i3 - i2) * y * z, (i1 - i3) * z * x, (i2 - i1) * x * y])
    got = external_torques(rot.as_quat()[[3, 0, 1, 2]], theta, r_g, np.zeros(3), 0.0, BODY,
                           aero=False)  # fmt: skip
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-20)
    assert np.linalg.norm(expected) > 1e-5


def test_drag_torque_matches_hand_formula():
    rot = Rotation.from_rotvec([-0.2, 0.5, 1.3])
    theta = -0.4
    v_g = np.array([1200.0, 7100.0, -900.0])
    rho = 3e-11
    v_b = rot.inv().apply(Rotation.from_euler("z", theta).apply(v_g))
    force = -BODY.mass * BODY.ballistic_coefficient * rho * np.linalg.norm(v_b) * v_b
    expected = np.cross(BODY.cp_offset, force)
    got = external_torques(rot.as_quat()[[3, 0, 1, 2]], theta, np.array([7e6, 0, 0]), v_g, rho,
                           BODY, gravity=False)  # fmt: skip
    np.testing.assert_allclose(got, expected, rtol=1e-12)
