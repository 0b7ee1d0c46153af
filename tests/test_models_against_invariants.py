"""estimator.dynamics.models against hand derivations, the full Euler equations and conservation
laws."""

import numpy as np
import pytest

from estimator.astro.constants import MU_EARTH, OMEGA_EARTH
from estimator.astro.frames import (
    matrix_from_angles,
    matrix_to_rotvec,
    nominal_matrix,
    orbital_frame,
    rotation_z,
    rotvec_to_matrix,
)
from estimator.dynamics.models import MotionModel, angular_acceleration, flow, propagate
from estimator.environment.grid import Environment
from simulator.analytic import circular_environment

T0 = "2007-03-21T12:00:00"
RNG = np.random.default_rng(20100063)


def _far_env(duration_s: float, dt_s: float) -> Environment:
    """No gravity gradient (|r| = 10¹⁵ m), no air: torque-free motion."""
    n = round(duration_s / dt_s) + 1
    r = np.tile([1e15, 0.0, 0.0], (n, 1))
    v = np.tile([0.0, 1.0, 0.0], (n, 1))
    return Environment(
        t0=np.datetime64(T0, "ns"),
        dt=dt_s,
        r=r,
        v=v,
        rho=np.zeros(n),
        sun=np.tile([1.0, 0.0, 0.0], (n, 1)),
        field=np.zeros((n, 3)),
        orbital=orbital_frame(r, v),
        omega0=1e-3,
    )


def _inertia(lam, mu, i3=2000.0):
    """Principal moments with I1/I3 = λ and (I2 − I3)/I1 = μ."""
    return i3 * np.array([lam, 1.0 + lam * mu, 1.0])


def _random_attitudes(n):
    return rotvec_to_matrix(RNG.normal(size=(n, 3)))


def test_torque_free_axisymmetric_by_hand():
    # I1 = I2 = 1.3 I3: λ = 1.3, μ = 0.3/1.3. Euler: ω̇1 = (0.3/1.3) ω2ω3, ω̇2 = −(0.3/1.3) ω1ω3.
    model = MotionModel("generic", lam=1.3, mu=0.3 / 1.3)
    env = _far_env(600.0, 30.0)
    w = np.array([[1e-3, 2e-3, 3e-3], [-4e-3, 1e-3, -2e-3]])
    wdot = angular_acceleration(model, env, [0, 5], _random_attitudes(2), w, np.zeros(3))
    k = 0.3 / 1.3
    expected = np.array([[k * 6e-6, -k * 3e-6, 0.0], [k * -2e-6, -k * 8e-6, 0.0]])
    np.testing.assert_allclose(wdot, expected, rtol=1e-12, atol=1e-20)


def test_gravity_gradient_against_inertia_tensor_form():
    lam, mu = 0.16, -0.45
    inertia = _inertia(lam, mu)
    env = circular_environment(T0, 3600.0, 60.0, altitude_m=300e3, rho=0.0)
    model = MotionModel("generic", lam=lam, mu=mu)
    nodes = np.array([0, 7, 23, 51])
    g = _random_attitudes(len(nodes))
    wdot = angular_acceleration(model, env, nodes, g, np.zeros((len(nodes), 3)), np.zeros(3))
    for k, j in enumerate(nodes):
        r_body = g[k].T @ env.r[j]
        rn = np.linalg.norm(r_body)
        e = r_body / rn
        torque = 3 * MU_EARTH / rn**3 * np.cross(e, inertia * e)
        np.testing.assert_allclose(wdot[k], torque / inertia, rtol=1e-12)
        assert np.linalg.norm(wdot[k]) > 1e-8


@pytest.mark.parametrize("kind", ["gyrostat", "uncontrolled"])
@pytest.mark.parametrize(("lam", "mu"), [(0.16, -0.45), (0.9, 0.3), (1.7, -0.2)])
def test_reduced_euler_coefficients_against_full_euler(kind, lam, mu):
    """(2)/(3): ω̇ = I⁻¹(−ω × Iω + 3μe/|r|⁵ x × Ix + I1 κ v × p − ω × I1 q)."""
    inertia = _inertia(lam, mu)
    env = circular_environment(T0, 3600.0, 60.0, altitude_m=250e3, rho=3e-10)
    model = MotionModel(kind, lam=lam, mu=mu)
    n = 6
    nodes = RNG.integers(0, env.n_nodes, size=n)
    g = _random_attitudes(n)
    w = RNG.normal(scale=3e-3, size=(n, 3))
    p = RNG.normal(scale=3e-4, size=(n, 3))
    q = RNG.normal(scale=2e-4, size=(n, 3)) if kind == "gyrostat" else np.zeros((n, 3))
    params = np.hstack([p, q]) if kind == "gyrostat" else p
    wdot = angular_acceleration(model, env, nodes, g, w, params)
    for k, j in enumerate(nodes):
        x = g[k].T @ env.r[j]
        vb = g[k].T @ env.v[j]
        kappa = env.rho[j] * np.linalg.norm(env.v[j])
        torque = (
            -np.cross(w[k], inertia * w[k])
            + 3 * MU_EARTH / np.linalg.norm(x) ** 5 * np.cross(x, inertia * x)
            + inertia[0] * kappa * np.cross(vb, p[k])
            - np.cross(w[k], inertia[0] * q[k])
        )
        np.testing.assert_allclose(wdot[k], torque / inertia, rtol=1e-11, atol=1e-20)


def test_orbital_control_is_literal_system_4_for_foton():
    xi = 0.01
    env = circular_environment(T0, 3600.0, 60.0)
    orbital = MotionModel("orbital", lam=0.16, mu=-0.45, xi=xi)
    free = MotionModel("generic", lam=0.16, mu=-0.45)
    nodes = np.array([3, 17, 44])
    g = _random_attitudes(3)
    w = RNG.normal(scale=1e-3, size=(3, 3))
    eps = np.array([1e-7, -2e-7, 3e-7])
    control = angular_acceleration(orbital, env, nodes, g, w, eps) - angular_acceleration(
        free, env, nodes, g, w, eps
    )
    for k, j in enumerate(nodes):
        a = env.orbital[j] @ g[k]
        literal = [
            xi**2 * a[1, 1] - 2 * xi * w[k, 0],
            -(xi**2) * a[1, 0] - 2 * xi * w[k, 1],
            -2 * xi * (w[k, 2] + env.omega0),
        ]
        np.testing.assert_allclose(control[k], literal, rtol=1e-10, atol=1e-20)


def test_solar_control_is_literal_system_5():
    xi = 0.01
    env = circular_environment(T0, 3600.0, 60.0, sun_G=(0.2, -0.5, 0.8))
    solar = MotionModel("solar", lam=0.16, mu=-0.45, xi=xi)
    free = MotionModel("generic", lam=0.16, mu=-0.45)
    nodes = np.array([1, 30])
    g = _random_attitudes(2)
    w = RNG.normal(scale=1e-3, size=(2, 3))
    control = angular_acceleration(solar, env, nodes, g, w, np.zeros(3)) - angular_acceleration(
        free, env, nodes, g, w, np.zeros(3)
    )
    for k, j in enumerate(nodes):
        s = g[k].T @ env.sun[j]
        literal = [
            xi**2 * s[2] - 2 * xi * w[k, 0],
            -2 * xi * w[k, 1],
            -(xi**2) * s[0] - 2 * xi * w[k, 2],
        ]
        np.testing.assert_allclose(control[k], literal, rtol=1e-10, atol=1e-20)


NOMINALS = [("+X1", "+X3", "-X2"), ("+X2", "-X1", "+X3"), ("-X3", "+X2", "+X1")]


def test_foton_nominal_is_the_papers_angles_and_rate():
    """§6 of the paper: γ = 90°, δ = −90°, β = 0 and ω = (0, 0, −ω0) in the nominal orientation."""
    a_nom = MotionModel("orbital", lam=0.16, mu=-0.45, xi=0.01).nominal
    np.testing.assert_allclose(a_nom, matrix_from_angles(np.pi / 2, -np.pi / 2, 0.0), atol=1e-15)
    np.testing.assert_array_equal(a_nom[1], [0.0, 0.0, -1.0])


@pytest.mark.parametrize("nominal", NOMINALS)
def test_nominal_orbital_attitude_is_an_equilibrium_and_restoring(nominal):
    xi = 0.01
    env = circular_environment(T0, 3600.0, 60.0)
    a_nom = nominal_matrix(nominal)
    orbital = MotionModel("orbital", lam=0.16, mu=-0.45, xi=xi, nominal=a_nom)
    free = MotionModel("generic", lam=0.16, mu=-0.45)
    j = 11
    u = a_nom[1]
    g = env.orbital[j].T @ a_nom
    w = env.omega0 * u

    def control(gg, ww):
        args = (env, [j], gg[None], ww[None], np.zeros(3))
        return (angular_acceleration(orbital, *args) - angular_acceleration(free, *args))[0]

    assert np.abs(control(g, w)).max() < 1e-20
    # tilt by δ ⊥ u: the ξ² term is −ξ² δ to first order (drives the body back).
    delta = 1e-5 * np.cross(u, RNG.normal(size=3))
    np.testing.assert_allclose(control(g @ rotvec_to_matrix(delta), w), -(xi**2) * delta, rtol=1e-4)
    # rotation about u (the axis the control leaves free) is not opposed
    assert np.abs(control(g @ rotvec_to_matrix(0.3 * u), w)).max() < 1e-20


def test_solar_attitude_with_x2_on_the_sun_is_an_equilibrium_and_restoring():
    xi = 0.01
    env = circular_environment(T0, 3600.0, 60.0, sun_G=(0.2, -0.5, 0.8))
    solar = MotionModel("solar", lam=0.16, mu=-0.45, xi=xi)
    free = MotionModel("generic", lam=0.16, mu=-0.45)
    s = env.sun[0]
    # body axes: x2 along s
    x1 = np.cross(s, [0.0, 0.0, 1.0])
    x1 /= np.linalg.norm(x1)
    g = np.column_stack([x1, s, np.cross(x1, s)])

    def control(gg):
        args = (env, [0], gg[None], np.zeros((1, 3)), np.zeros(3))
        return (angular_acceleration(solar, *args) - angular_acceleration(free, *args))[0]

    assert np.abs(control(g)).max() < 1e-20
    delta = np.array([1e-5, 0.0, -2e-5])
    np.testing.assert_allclose(control(g @ rotvec_to_matrix(delta)), -(xi**2) * delta, rtol=1e-4)


def test_torque_free_motion_conserves_inertial_momentum_and_energy():
    lam, mu = 0.16, -0.45
    inertia = _inertia(lam, mu)
    model = MotionModel("generic", lam=lam, mu=mu)
    env = _far_env(3 * 3600.0, 2.5)
    grid = np.arange(0.0, 3 * 3600.0 + 1, 600.0)
    g, w, _ = propagate(model, env, grid, _random_attitudes(1)[0], [2e-3, -1e-3, 3e-3], np.zeros(3))
    # inertial components: Greenwich turned back by the Earth rotation angle ωe t
    greenwich = np.einsum("kij,kj->ki", g, inertia * w)
    momentum = np.einsum("kji,kj->ki", rotation_z(OMEGA_EARTH * grid), greenwich)
    energy = 0.5 * np.einsum("ki,ki->k", w, inertia * w)
    assert np.abs(momentum - momentum[0]).max() < 1e-9 * np.linalg.norm(momentum[0])
    assert np.abs(energy - energy[0]).max() < 1e-9 * energy[0]
    assert np.abs(w - w[0]).max() > 1e-4  # the motion is not trivial


def test_poisson_equations_as_written_in_the_paper():
    """ġ11 = g12ω3 − g13ω2 + ωe g21, ..., ġ21 = g22ω3 − g23ω2 − ωe g11, ...; row 3 = row1 × row2."""
    env = circular_environment(T0, 1200.0, 0.5, rho=1e-11)
    model = MotionModel("uncontrolled", lam=0.16, mu=-0.45)
    grid = np.arange(299.0, 302.0, 1.0)
    g, w, _ = propagate(model, env, grid, _random_attitudes(1)[0], [2e-3, -3e-3, 1e-3], [1e-4] * 3)
    gdot = (g[2] - g[0]) / 2.0
    gg, om, we = g[1], w[1], OMEGA_EARTH
    written = np.array(
        [
            [
                gg[0, 1] * om[2] - gg[0, 2] * om[1] + we * gg[1, 0],
                gg[0, 2] * om[0] - gg[0, 0] * om[2] + we * gg[1, 1],
                gg[0, 0] * om[1] - gg[0, 1] * om[0] + we * gg[1, 2],
            ],
            [
                gg[1, 1] * om[2] - gg[1, 2] * om[1] - we * gg[0, 0],
                gg[1, 2] * om[0] - gg[1, 0] * om[2] - we * gg[0, 1],
                gg[1, 0] * om[1] - gg[1, 1] * om[0] - we * gg[0, 2],
            ],
        ]
    )
    np.testing.assert_allclose(gdot[:2], written, rtol=0, atol=1e-5 * np.abs(written).max())
    np.testing.assert_allclose(g[:, 2], np.cross(g[:, 0], g[:, 1]), atol=1e-14)


@pytest.mark.parametrize("kind", ["gyrostat", "uncontrolled", "generic"])
def test_forward_then_backward_returns_to_the_start(kind):
    model = MotionModel(kind, lam=0.16, mu=-0.45)
    env = circular_environment(T0, 3 * 3600.0, 1.25, rho=1e-11)
    prm = {"gyrostat": [2e-4, -3e-4, 1e-4, 1e-4, 2e-4, -1e-4]}.get(kind, [2e-4, -3e-4, 1e-4])
    prm = np.array(prm) * (1e-3 if kind == "generic" else 1.0)
    g0, w0 = _random_attitudes(1)[0], np.array([1e-3, -2e-3, 1.5e-3])
    g1, w1, _ = flow(model, env, 0.0, env.duration, g0, w0, prm, jacobian=False)
    gb, wb, _ = flow(model, env, env.duration, 0.0, g1, w1, prm, jacobian=False)
    assert np.linalg.norm(matrix_to_rotvec(g0.T @ g1)) > 0.1
    assert np.linalg.norm(matrix_to_rotvec(g0.T @ gb)) < 1e-9
    assert np.linalg.norm(wb - w0) < 1e-9 * np.linalg.norm(w0)


@pytest.mark.parametrize("kind", ["orbital", "solar"])
def test_controlled_forward_then_backward_over_one_filter_step(kind):
    model = MotionModel(kind, lam=0.16, mu=-0.45, xi=0.01)
    env = circular_environment(T0, 600.0, 0.5, sun_G=(0.3, 0.9, 0.2))
    g0, w0 = _random_attitudes(1)[0], np.array([1e-4, -2e-4, 1.5e-4])
    g1, w1, p1 = flow(model, env, 120.0, 180.0, g0, w0, [1e-7, 0, -1e-7])
    gb, wb, pb = flow(model, env, 180.0, 120.0, g1, w1, [1e-7, 0, -1e-7])
    assert np.linalg.norm(matrix_to_rotvec(g0.T @ gb)) < 1e-9
    # relative to the rate reached (the control slews the body at ~ξ² from this start)
    assert np.linalg.norm(wb - w0) < 1e-9 * np.linalg.norm(w1)
    # the backward Jacobian is the inverse of the forward one (A⁻¹ of (13))
    np.testing.assert_allclose(pb @ p1, np.eye(9), atol=1e-6)


@pytest.mark.parametrize("kind", ["uncontrolled", "orbital", "solar"])
def test_attitude_matrix_stays_orthonormal_over_3_hours(kind):
    model = MotionModel(kind, lam=0.16, mu=-0.45, xi=0.01)
    env = circular_environment(T0, 3 * 3600.0, 30.0, rho=1e-11)
    grid = np.arange(0.0, env.duration + 1, 60.0)
    prm = [2e-4, -3e-4, 1e-4] if kind == "uncontrolled" else [1e-7, 0.0, 0.0]
    g, _, _ = propagate(model, env, grid, _random_attitudes(1)[0], [5e-3, -2e-3, 4e-3], prm)
    err = np.einsum("kji,kjl->kil", g, g) - np.eye(3)
    assert np.abs(err).max() < 1e-10


def test_integrator_is_fourth_order():
    model = MotionModel("uncontrolled", lam=0.16, mu=-0.45)
    g0, w0, prm = _random_attitudes(1)[0], np.array([1e-3, -2e-3, 1.5e-3]), [2e-4, -3e-4, 1e-4]
    ends = []
    for dt in (30.0, 15.0, 7.5):
        env = circular_environment(T0, 3600.0, dt, rho=1e-11)
        ends.append(flow(model, env, 0.0, 3600.0, g0, w0, prm, jacobian=False))
    e1 = np.linalg.norm(matrix_to_rotvec(ends[0][0].T @ ends[2][0]))
    e2 = np.linalg.norm(matrix_to_rotvec(ends[1][0].T @ ends[2][0]))
    # errors against the finest run: (h⁴ − (h/4)⁴) / ((h/2)⁴ − (h/4)⁴) = 17 for order 4
    assert 13 < e1 / e2 < 21
