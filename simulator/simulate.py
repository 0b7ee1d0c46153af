"""Truth simulator: a detailed flight model that is *not* the reduced models (2)–(5).

The estimator is tested against real model mismatch, as in the paper's §7. The simulator has

* a rigid body with a full (principal-axis) inertia tensor, attitude integrated as a quaternion
  body → TEME (quasi-inertial; Greenwich = TEME rotated by GMST) with RK4 at a fixed step;
* torques: gravity gradient 3μe/|r|³ · r̂ × I r̂, aerodynamic r_cp × F with the drag force
  F = −m c ρa |v| v (v relative to the co-rotating atmosphere, ρa from NRLMSIS 2.1), and the
  gyrostatic terms −ω × (h_rotors + Σ h_i a_i) − Σ τ_i a_i of constant rotors and wheels;
* reaction wheels driven by a discrete PD law (period 0.5–2 s) with zero-order hold and a torque
  limit: u = −I·(ξ² δθ + 2ξ (ω − ω_ref)) (orbital orientation, the reduced form is (4)) or
  u = I·(ξ² e₂ × s − 2ξ ω) (one-axis solar orientation, reduced form (5); free about s), with
  a gain ξ per body axis;
* a magnetometer (IGRF-14 plus an optional smooth field-model error, in the sensor frame,
  mounting, bias, white noise, irregular sampling, outages) and an optional gyro;
* the true microacceleration at given points from the simulator's own state and forces (the
  specific force felt at P, not the estimator's formula (1)) and its 200 s moving mean.

Everything here is numerics (arrays in, arrays out); the files are written by
``replay.commands.simulate``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numba
import numpy as np
import numpy.typing as npt

from estimator.astro.constants import MU_EARTH
from estimator.astro.frames import (
    argument_of_latitude,
    inertial_velocity,
    matrix_to_quat,
    nominal_matrix,
    orbital_frame,
    quat_conjugate,
    quat_multiply,
    quat_to_matrix,
    quat_to_rotvec,
    rotation_z,
    rotvec_to_matrix,
    rotvec_to_quat,
)
from estimator.astro.timescale import add_seconds, gmst, parse_iso
from estimator.environment.atmosphere import AtmosphereIndices, density
from estimator.environment.geomag import igrf_greenwich
from estimator.environment.sun import sun_direction_greenwich

if TYPE_CHECKING:
    from estimator.environment.orbit import OrbitSource
    from estimator.spacecraft import Point

MODE_CODES = {"uncontrolled": 0, "orbital": 1, "solar": 2}


@dataclass(frozen=True)
class RigidBody:
    """Mass properties and aerodynamics of the spacecraft (body axes = principal axes)."""

    inertia: np.ndarray
    """Principal moments [I1, I2, I3], kg·m²."""
    mass: float
    """kg (the drag force is m·c·ρa·|v|·v)."""
    ballistic_coefficient: float
    """c of formula (1), m²/kg."""
    cp_offset: np.ndarray
    """Centre of pressure minus centre of mass, body frame, m."""
    rotor_momentum: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Constant angular momentum of internal rotors (fans, pumps), body frame, N·m·s."""


@dataclass(frozen=True)
class Wheels:
    """Reaction wheels: spin axes (n,3) in the body frame, torque limit per wheel (N·m), and
    optionally their magnetic momentum unloading."""

    axes: np.ndarray
    torque_limit: float
    initial_momentum: np.ndarray | None = None
    """(n,) N·m·s; zeros when None."""
    unloading_s: float | None = None
    """Time constant of the magnetic unloading, s (None: none, the wheel momentum grows with
    the secular part of the disturbance torques); the cross-product law of :func:`_unloading`."""
    dipole_max: float = 400.0
    """Largest unloading dipole, A·m² (the dipole is scaled down to it)."""

    def momentum0(self) -> np.ndarray:
        """Initial wheel momenta (n,)."""
        n = len(self.axes)
        if self.initial_momentum is None:
            return np.zeros(n)
        return np.asarray(self.initial_momentum, dtype=float).reshape(n)


@dataclass(frozen=True)
class Controller:
    """The attitude-control law: ``mode`` uncontrolled/orbital/solar, ``xi`` (s⁻¹) the nominal
    gain (what spacecraft.toml says), ``gains`` the true ξ per body axis (None: ``xi`` on all
    three), ``period_s`` the control period (zero-order hold)."""

    mode: str = "uncontrolled"
    xi: float = 0.0
    nominal: tuple[str, str, str] = ("+X1", "+X3", "-X2")
    period_s: float = 1.0
    gains: tuple[float, float, float] | None = None

    def axis_gains(self) -> np.ndarray:
        """ξ per body axis (3,), s⁻¹."""
        if self.gains is None:
            return np.full(3, float(self.xi))
        return np.asarray(self.gains, dtype=float).reshape(3)


@dataclass(frozen=True)
class FieldError:
    """A smooth field-model error: the simulated field is IGRF + ΔH with, in the orbital frame
    OX1X2X3 (rows of ``orbital_frame``) and u the argument of latitude,
    ΔH = Σ_k (a_k cos k u + b_k sin k u), k = 1..K; ``coefficients`` (K, 2, 3) nT holds
    (a_k, b_k). The error repeats every orbit, as the residuals of real flights against IGRF do
    (crustal and external fields seen along the same track)."""

    coefficients: np.ndarray

    def rms(self) -> float:
        """RMS of |ΔH| over one orbit, nT: sqrt(½ Σ_k (|a_k|² + |b_k|²))."""
        return float(np.sqrt(0.5 * np.sum(np.asarray(self.coefficients, dtype=float) ** 2)))

    def greenwich(self, r_G: np.ndarray, v_G: np.ndarray) -> np.ndarray:
        """ΔH (N,3) nT in Greenwich components at positions r_G, Earth-relative velocities v_G."""
        u = argument_of_latitude(r_G, v_G)
        coef = np.asarray(self.coefficients, dtype=float)
        k = np.arange(1, len(coef) + 1)
        cos_ku, sin_ku = np.cos(np.outer(u, k)), np.sin(np.outer(u, k))
        d_orb = cos_ku @ coef[:, 0, :] + sin_ku @ coef[:, 1, :]
        return np.einsum("nji,nj->ni", orbital_frame(r_G, v_G), d_orb)


@dataclass(frozen=True)
class FlightEnvironment:
    """Orbit-dependent inputs on the integrator's half-step grid (M = 2·steps·ticks + 1)."""

    t0: np.datetime64
    step_s: float
    """Spacing of the grid (half the RK4 step), s."""
    r: np.ndarray
    """(M,3) Greenwich position, m."""
    v: np.ndarray
    """(M,3) Greenwich (Earth-relative) velocity, m/s."""
    rho: np.ndarray
    """(M,) air density, kg/m³."""
    theta: np.ndarray
    """(M,) GMST, rad, unwrapped (TEME → Greenwich is ``rotation_z(theta)``)."""


@dataclass(frozen=True)
class AttitudeHistory:
    """The integrated motion at the controller ticks (every ``tick_s`` from t0)."""

    tick_s: float
    q_I: np.ndarray
    """(N,4) scalar-first quaternion body → TEME."""
    q: np.ndarray
    """(N,4) scalar-first quaternion body → Greenwich (matrix g), sign-continuous."""
    omega: np.ndarray
    """(N,3) absolute angular velocity, body axes, rad/s."""
    omega_dot: np.ndarray
    """(N,3) its derivative just after the tick (the new zero-order-hold torque), rad/s²."""
    wheel_momentum: np.ndarray
    """(N,n) N·m·s."""
    wheel_torque: np.ndarray
    """(N,n) motor torque held over [t_k, t_k + tick), N·m."""
    theta: np.ndarray
    """(N,) GMST at the ticks, rad (unwrapped)."""


# --------------------------------------------------------------------------- numba kernels


@numba.njit(cache=True)
def _qmat(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    m = np.empty((3, 3))
    m[0, 0] = 1 - 2 * (y * y + z * z)
    m[0, 1] = 2 * (x * y - w * z)
    m[0, 2] = 2 * (x * z + w * y)
    m[1, 0] = 2 * (x * y + w * z)
    m[1, 1] = 1 - 2 * (x * x + z * z)
    m[1, 2] = 2 * (y * z - w * x)
    m[2, 0] = 2 * (x * z - w * y)
    m[2, 1] = 2 * (y * z + w * x)
    m[2, 2] = 1 - 2 * (x * x + y * y)
    return m


@numba.njit(cache=True)
def _to_body(c, theta, vec_G):
    """Body components of a Greenwich vector: Cᵀ Rz(θ)ᵀ x (C body → TEME)."""
    ct, st = math.cos(theta), math.sin(theta)
    x_I = ct * vec_G[0] - st * vec_G[1]
    y_I = st * vec_G[0] + ct * vec_G[1]
    z_I = vec_G[2]
    out = np.empty(3)
    for j in range(3):
        out[j] = c[0, j] * x_I + c[1, j] * y_I + c[2, j] * z_I
    return out


@numba.njit(cache=True)
def _greenwich_matrix(c, theta):
    """g = Rz(θ) C."""
    ct, st = math.cos(theta), math.sin(theta)
    g = np.empty((3, 3))
    for j in range(3):
        g[0, j] = ct * c[0, j] + st * c[1, j]
        g[1, j] = -st * c[0, j] + ct * c[1, j]
        g[2, j] = c[2, j]
    return g


@numba.njit(cache=True)
def _cross(a, b):
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


@numba.njit(cache=True)
def _torques(q, r_G, v_G, rho, theta, inertia, cp, mc, gg, aero):
    """External torques (body, N·m): gravity gradient and aerodynamic."""
    c = _qmat(q)
    out = np.zeros(3)
    if gg:
        r_B = _to_body(c, theta, r_G)
        rn = math.sqrt(r_B[0] ** 2 + r_B[1] ** 2 + r_B[2] ** 2)
        e = r_B / rn
        out += 3.0 * MU_EARTH / rn**3 * _cross(e, inertia * e)
    if aero:
        v_B = _to_body(c, theta, v_G)
        speed = math.sqrt(v_B[0] ** 2 + v_B[1] ** 2 + v_B[2] ** 2)
        out += _cross(cp, -mc * rho * speed * v_B)
    return out


@numba.njit(cache=True)
def _rhs(q, w, hw, tau, tau_m, r_G, v_G, rho, theta, inertia, h_rot, axes, cp, mc, gg, aero):
    """(q̇, ω̇): Euler's equations of a gyrostat, I ω̇ = T + T_m − ω × (Iω + h) − Σ τ_i a_i
    (T_m the unloading torque, body, held over the control period)."""
    torque = _torques(q, r_G, v_G, rho, theta, inertia, cp, mc, gg, aero) + tau_m
    h = h_rot.copy()
    for i in range(axes.shape[0]):
        for j in range(3):
            h[j] += hw[i] * axes[i, j]
            torque[j] -= tau[i] * axes[i, j]
    big_h = inertia * w + h
    wdot = (torque - _cross(w, big_h)) / inertia
    qdot = np.empty(4)
    qdot[0] = -0.5 * (q[1] * w[0] + q[2] * w[1] + q[3] * w[2])
    qdot[1] = 0.5 * (q[0] * w[0] + q[2] * w[2] - q[3] * w[1])
    qdot[2] = 0.5 * (q[0] * w[1] - q[1] * w[2] + q[3] * w[0])
    qdot[3] = 0.5 * (q[0] * w[2] + q[1] * w[1] - q[2] * w[0])
    return qdot, wdot


@numba.njit(cache=True)
def _rotvec(e):
    """Rotation vector of a rotation matrix (angle < π)."""
    v = 0.5 * np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])
    s = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    cos_angle = 0.5 * (e[0, 0] + e[1, 1] + e[2, 2] - 1.0)
    if s < 1e-300:
        return np.zeros(3)
    return math.atan2(s, cos_angle) / s * v


@numba.njit(cache=True)
def _control(mode, q, w, theta, inertia, xi, target, target_rate, sun, pinv, tau_max):
    """Wheel motor torques (n,) of the discrete PD law (ξ per body axis, (3,)), uniformly
    scaled to the limit."""
    n = pinv.shape[0]
    tau = np.zeros(n)
    if mode == 0 or n == 0:
        return tau
    g = _greenwich_matrix(_qmat(q), theta)
    if mode == 1:
        e = target.T @ g
        dth = _rotvec(e)
        wref = g.T @ target_rate
        acc = -(xi * xi * dth + 2.0 * xi * (w - wref))
    else:
        s = g.T @ sun
        acc = xi * xi * np.array([s[2], 0.0, -s[0]]) - 2.0 * xi * w
    u = inertia * acc
    big = 0.0
    for i in range(n):
        tau[i] = -(pinv[i, 0] * u[0] + pinv[i, 1] * u[1] + pinv[i, 2] * u[2])
        big = max(big, abs(tau[i]))
    if big > tau_max:
        tau *= tau_max / big
    return tau


@numba.njit(cache=True)
def _unloading(q, hw, axes, theta, b_g, gain, dipole_max):
    """Magnetic unloading torque (body, N·m): the cross-product law m = b × τ* / |b|² with
    τ* = −k Σ h_i a_i (k = 1/``unloading_s``; b the field in body axes, T), |m| ≤ dipole_max,
    and T_m = m × b, the part of τ* normal to b (the cross-product law)."""
    out = np.zeros(3)
    if gain <= 0.0:
        return out
    b = _to_body(_qmat(q), theta, b_g)
    b2 = b[0] ** 2 + b[1] ** 2 + b[2] ** 2
    want = np.zeros(3)
    for i in range(axes.shape[0]):
        for j in range(3):
            want[j] -= gain * hw[i] * axes[i, j]
    m = _cross(b, want) / b2
    size = math.sqrt(m[0] ** 2 + m[1] ** 2 + m[2] ** 2)
    if size > dipole_max:
        m *= dipole_max / size
    return _cross(m, b)


@numba.njit(cache=True)
def _integrate(
    q0, w0, hw0, n_ticks, steps, h, mode, xi, targets, target_rates, suns,
    r, v, rho, theta, inertia, h_rot, axes, pinv, tau_max, cp, mc, gg, aero, b_ticks, gain,
    dipole_max,
):  # fmt: skip
    nw = axes.shape[0]
    qs = np.empty((n_ticks + 1, 4))
    ws = np.empty((n_ticks + 1, 3))
    wds = np.empty((n_ticks + 1, 3))
    hs = np.empty((n_ticks + 1, nw))
    taus = np.empty((n_ticks + 1, nw))
    q, w, hw = q0.copy(), w0.copy(), hw0.copy()
    for k in range(n_ticks + 1):
        base = 2 * steps * k
        tau = _control(
            mode, q, w, theta[base], inertia, xi, targets[k], target_rates[k], suns[k], pinv,
            tau_max,
        )  # fmt: skip
        tau_m = _unloading(q, hw, axes, theta[base], b_ticks[k], gain, dipole_max)
        qs[k], ws[k], hs[k], taus[k] = q, w, hw, tau
        wds[k] = _rhs(
            q, w, hw, tau, tau_m, r[base], v[base], rho[base], theta[base], inertia, h_rot,
            axes, cp, mc, gg, aero,
        )[1]  # fmt: skip
        if k == n_ticks:
            break
        for j in range(steps):
            i0 = base + 2 * j
            a_q, a_w = _rhs(
                q, w, hw, tau, tau_m, r[i0], v[i0], rho[i0], theta[i0], inertia, h_rot, axes, cp,
                mc, gg, aero,
            )  # fmt: skip
            hw1 = hw + 0.5 * h * tau
            b_q, b_w = _rhs(
                q + 0.5 * h * a_q, w + 0.5 * h * a_w, hw1, tau, tau_m, r[i0 + 1], v[i0 + 1],
                rho[i0 + 1], theta[i0 + 1], inertia, h_rot, axes, cp, mc, gg, aero,
            )  # fmt: skip
            c_q, c_w = _rhs(
                q + 0.5 * h * b_q, w + 0.5 * h * b_w, hw1, tau, tau_m, r[i0 + 1], v[i0 + 1],
                rho[i0 + 1], theta[i0 + 1], inertia, h_rot, axes, cp, mc, gg, aero,
            )  # fmt: skip
            hw2 = hw + h * tau
            d_q, d_w = _rhs(
                q + h * c_q, w + h * c_w, hw2, tau, tau_m, r[i0 + 2], v[i0 + 2], rho[i0 + 2],
                theta[i0 + 2], inertia, h_rot, axes, cp, mc, gg, aero,
            )  # fmt: skip
            q = q + h / 6.0 * (a_q + 2.0 * b_q + 2.0 * c_q + d_q)
            q = q / math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
            w = w + h / 6.0 * (a_w + 2.0 * b_w + 2.0 * c_w + d_w)
            hw = hw2
    return qs, ws, wds, hs, taus


# --------------------------------------------------------------------------- python API


def external_torques(
    q_I: npt.ArrayLike,
    theta: float,
    r_G: npt.ArrayLike,
    v_G: npt.ArrayLike,
    rho: float,
    body: RigidBody,
    gravity: bool = True,
    aero: bool = True,
) -> np.ndarray:
    """Gravity-gradient + aerodynamic torque (body, N·m) at one state (diagnostics, tests)."""
    return _torques(
        np.asarray(q_I, dtype=float),
        np.asarray(r_G, dtype=float),
        np.asarray(v_G, dtype=float),
        float(rho),
        float(theta),
        np.asarray(body.inertia, dtype=float),
        np.asarray(body.cp_offset, dtype=float),
        body.mass * body.ballistic_coefficient,
        gravity,
        aero,
    )


def flight_environment(
    orbit: OrbitSource,
    t0: np.datetime64,
    duration_s: float,
    indices: AtmosphereIndices,
    *,
    tick_s: float = 1.0,
    steps_per_tick: int = 2,
    density_step_s: float = 10.0,
) -> FlightEnvironment:
    """Orbit (any object with ``.state(t)``), density and GMST on the half-step grid, over
    whole control periods ``tick_s`` that cover ``duration_s`` (a drawn length is rarely a
    whole number of them: the samples run to its end).

    Density is evaluated every ``density_step_s`` and interpolated (log-linear) in between.
    """
    n_ticks = math.ceil(duration_s / tick_s - 1e-9)
    m = 2 * steps_per_tick * n_ticks + 1
    step = tick_s / (2 * steps_per_tick)
    seconds = np.arange(m) * step
    t = add_seconds(t0, seconds)
    r, v = orbit.state(t)
    coarse = np.arange(0.0, seconds[-1] + density_step_s, density_step_s)
    coarse = np.minimum(coarse, seconds[-1])
    tc = add_seconds(t0, coarse)
    rc, _ = orbit.state(tc)
    log_rho = np.log(density(tc, rc, indices))
    rho = np.exp(np.interp(seconds, coarse, log_rho))
    return FlightEnvironment(
        # numpy stubs lack the datetime64(datetime64, unit) overload that numpy accepts
        t0=np.datetime64(t0, "ns"),  # type: ignore[call-overload]
        step_s=step,
        r=np.ascontiguousarray(r),
        v=np.ascontiguousarray(v),
        rho=rho,
        theta=np.unwrap(gmst(t)),
    )


def control_targets(
    env: FlightEnvironment, controller: Controller, ticks: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per tick: the target attitude g (3,3), its inertial rate (Greenwich components) and the
    Sun direction (Greenwich). Orbital: g_target = Oᵀ a_nominal, rate r × v_I / |r|²."""
    r, v = env.r[ticks], env.v[ticks]
    n = len(ticks)
    targets = np.zeros((n, 3, 3))
    rates = np.zeros((n, 3))
    suns = np.zeros((n, 3))
    if controller.mode == "orbital":
        frame = orbital_frame(r, v)
        targets = np.einsum("nji,jk->nik", frame, nominal_matrix(controller.nominal))
        rates = np.cross(r, inertial_velocity(r, v)) / np.sum(r * r, axis=1)[:, None]
    elif controller.mode == "solar":
        seconds = ticks * env.step_s
        suns = sun_direction_greenwich(add_seconds(env.t0, seconds))
    return targets, rates, suns


def _field_at_ticks(env: FlightEnvironment, ticks: np.ndarray, step_s: float = 10.0) -> np.ndarray:
    """IGRF-14 (T, Greenwich) at the control ticks: evaluated every ``step_s`` and linearly
    interpolated (the field changes by < 0.1 % in 10 s along a low orbit)."""
    seconds = ticks * env.step_s
    coarse = np.minimum(np.arange(0.0, seconds[-1] + step_s, step_s), seconds[-1])
    index = np.rint(coarse / env.step_s).astype(int)
    b = igrf_greenwich(add_seconds(env.t0, coarse), env.r[index]) * 1e-9
    return np.stack([np.interp(seconds, coarse, b[:, j]) for j in range(3)], axis=-1)


def integrate_attitude(
    env: FlightEnvironment,
    q0_I: npt.ArrayLike,
    omega0: npt.ArrayLike,
    body: RigidBody,
    controller: Controller = Controller(),
    wheels: Wheels | None = None,
    *,
    gravity_gradient: bool = True,
    aerodynamics: bool = True,
) -> AttitudeHistory:
    """Integrate the rigid gyrostat from (q0 body → TEME, ω0) over the environment's span.

    RK4 with step 2·``env.step_s``; the control (if any) is recomputed every
    ``controller.period_s`` and held constant in between (zero-order hold).
    """
    tick = controller.period_s
    steps = round(tick / (2 * env.step_s))
    if steps < 1 or not math.isclose(steps * 2 * env.step_s, tick):
        raise ValueError(f"the grid step {env.step_s} s does not divide the control period {tick}")
    n_ticks = (len(env.theta) - 1) // (2 * steps)
    if 2 * steps * n_ticks + 1 != len(env.theta):
        raise ValueError("the environment grid is not a whole number of control periods")
    ticks = np.arange(n_ticks + 1) * 2 * steps
    if controller.mode not in MODE_CODES:
        raise ValueError(f"control mode {controller.mode!r}: expected one of {list(MODE_CODES)}")
    if controller.mode != "uncontrolled" and wheels is None:
        raise ValueError(f"control mode {controller.mode!r} needs reaction wheels")
    targets, rates, suns = control_targets(env, controller, ticks)
    if wheels is None:
        axes = np.zeros((0, 3))
        hw0 = np.zeros(0)
        limit = 0.0
    else:
        axes = np.asarray(wheels.axes, dtype=float)
        axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
        hw0 = wheels.momentum0()
        limit = float(wheels.torque_limit)
    gain = 0.0 if wheels is None or wheels.unloading_s is None else 1.0 / wheels.unloading_s
    b_ticks = np.zeros((n_ticks + 1, 3))
    if gain > 0.0:
        b_ticks = _field_at_ticks(env, ticks)
    pinv = np.linalg.pinv(axes.T) if len(axes) else np.zeros((0, 3))
    q0 = np.asarray(q0_I, dtype=float)
    qs, ws, wds, hs, taus = _integrate(
        q0 / np.linalg.norm(q0),
        np.asarray(omega0, dtype=float),
        hw0,
        n_ticks,
        steps,
        2 * env.step_s,
        MODE_CODES[controller.mode],
        controller.axis_gains(),
        np.ascontiguousarray(targets),
        np.ascontiguousarray(rates),
        np.ascontiguousarray(suns),
        env.r,
        env.v,
        env.rho,
        env.theta,
        np.asarray(body.inertia, dtype=float),
        np.asarray(body.rotor_momentum, dtype=float),
        np.ascontiguousarray(axes),
        np.ascontiguousarray(pinv),
        limit,
        np.asarray(body.cp_offset, dtype=float),
        body.mass * body.ballistic_coefficient,
        gravity_gradient,
        aerodynamics,
        b_ticks,
        gain,
        0.0 if wheels is None else float(wheels.dipole_max),
    )
    theta = env.theta[ticks]
    return AttitudeHistory(
        tick_s=tick,
        q_I=qs,
        q=quat_multiply(_earth_rotation_quat(theta), qs),
        omega=ws,
        omega_dot=wds,
        wheel_momentum=hs,
        wheel_torque=taus,
        theta=theta,
    )


def _earth_rotation_quat(theta: npt.ArrayLike) -> np.ndarray:
    """Quaternion of ``rotation_z(theta)`` (TEME → Greenwich), continuous in θ."""
    theta = np.asarray(theta, dtype=float)
    zero = np.zeros_like(theta)
    return np.stack([np.cos(theta / 2), zero, zero, -np.sin(theta / 2)], axis=-1)


def interpolate_attitude(history: AttitudeHistory, seconds: npt.ArrayLike) -> np.ndarray:
    """Inertial quaternion (body → TEME) at ``seconds`` from t0: slerp between ticks."""
    s = np.asarray(seconds, dtype=float) / history.tick_s
    last = len(history.q_I) - 1
    if np.any(s < 0) or np.any(s > last + 1e-9):
        raise ValueError("interpolate_attitude: instant outside the integrated span")
    k = np.minimum(np.floor(s).astype(int), last - 1)
    frac = (s - k)[:, None]
    qa, qb = history.q_I[k], history.q_I[k + 1]
    step = quat_to_rotvec(quat_multiply(quat_conjugate(qa), qb))
    return quat_multiply(qa, rotvec_to_quat(frac * step))


def greenwich_attitude(
    history: AttitudeHistory, t0: npt.ArrayLike, seconds: npt.ArrayLike
) -> np.ndarray:
    """Attitude matrices g (N,3,3) at ``seconds`` from t0 (slerp in TEME, exact GMST)."""
    q = interpolate_attitude(history, seconds)
    rot = rotation_z(gmst(add_seconds(t0, seconds)))
    return rot @ quat_to_matrix(q)


# --------------------------------------------------------------------------- sensors


def sample_times(
    rng: np.random.Generator,
    duration_s: float,
    gap_min: float = 1.0,
    gap_max: float = 12.0,
    gap_mean: float = 5.0,
    outages: tuple[tuple[float, float], ...] = (),
) -> np.ndarray:
    """Irregular sample instants (s from t0, whole ms) in (0, duration]: gaps
    gap_min + (gap_max − gap_min)·Beta(2, b) with the requested mean; no sample inside the
    ``outages`` (start s, length s)."""
    if not gap_min < gap_mean < gap_max:
        raise ValueError(f"sampling: need gap_min < gap_mean < gap_max, got {gap_min}, "
                         f"{gap_mean}, {gap_max}")  # fmt: skip
    m = (gap_mean - gap_min) / (gap_max - gap_min)
    a = 2.0
    b = a * (1 - m) / m
    n = int(duration_s / gap_min) + 2
    gaps_ms = np.rint((gap_min + (gap_max - gap_min) * rng.beta(a, b, size=n)) * 1e3)
    seconds = np.cumsum(gaps_ms.astype(np.int64)) / 1e3
    seconds = seconds[seconds <= duration_s]
    keep = np.ones(len(seconds), dtype=bool)
    for start, length in outages:
        keep &= ~((seconds >= start) & (seconds < start + length))
    return seconds[keep]


def magnetometer(
    h_G: npt.ArrayLike,
    g: np.ndarray,
    sensor_to_body: npt.ArrayLike,
    bias: npt.ArrayLike,
    sigma: float,
    rng: np.random.Generator,
    scale: npt.ArrayLike | None = None,
    coil_field: np.ndarray | None = None,
) -> np.ndarray:
    """B_sensor = (I + D) Sᵀ gᵀ H + bias + Σ_k c_k i_k + N(0, σ²) per component (nT); S takes
    sensor → body, D the symmetric ``scale`` [D11 D22 D33 D12 D13 D23] (0 by default),
    ``coil_field`` (N, 3) the coils' Σ_k c_k i_k (0 by default)."""
    h_B = np.einsum("nji,nj->ni", g, np.asarray(h_G, dtype=float))
    h_sensor = h_B @ np.asarray(sensor_to_body, dtype=float)
    if scale is not None and np.any(scale):
        d11, d22, d33, d12, d13, d23 = np.asarray(scale, dtype=float)
        d = np.array([[d11, d12, d13], [d12, d22, d23], [d13, d23, d33]])
        h_sensor = h_sensor @ (np.eye(3) + d).T
    if coil_field is not None:
        h_sensor = h_sensor + coil_field
    noise = sigma * rng.standard_normal(h_sensor.shape) if sigma > 0 else 0.0
    return h_sensor + np.asarray(bias, dtype=float) + noise


def coil_currents(h_B: np.ndarray, seconds: np.ndarray, coils: int, current_a: float) -> np.ndarray:
    """Magnetorquer currents (N, coils) A at the magnetometer's samples, switched by a B-dot
    controller: coil k (along body axis k) carries −I sign(dB_k/dt) while |dB_k/dt| is above
    its median, else 0 (docs/simulator.md; their torque is not fed back: the wheels control)."""
    rate = np.gradient(h_B[:, :coils], seconds, axis=0)
    on = np.abs(rate) > np.median(np.abs(rate), axis=0)
    return np.where(on, -current_a * np.sign(rate), 0.0)


def gyro(
    omega: npt.ArrayLike, bias: npt.ArrayLike, sigma: float, rng: np.random.Generator
) -> np.ndarray:
    """ω_measured = ω + bias + N(0, σ²), body frame, rad/s."""
    omega = np.asarray(omega, dtype=float)
    noise = sigma * rng.standard_normal(omega.shape) if sigma > 0 else 0.0
    return omega + np.asarray(bias, dtype=float) + noise


# --------------------------------------------------------------------------- truth


def point_mass_gravity(r: npt.ArrayLike) -> np.ndarray:
    """−μe r/|r|³ (…,3), m/s²: the simulator's gravity (the torque model's field)."""
    r = np.asarray(r, dtype=float)
    return -MU_EARTH * r / np.linalg.norm(r, axis=-1, keepdims=True) ** 3


def centred_mean(x: npt.ArrayLike, step_s: float, window_s: float = 200.0) -> np.ndarray:
    """Mean of the uniformly spaced samples x (N,...) within ±window_s/2 of each one, the
    window truncated at the ends (the quasi-static value, docs/simulator.md)."""
    x = np.asarray(x, dtype=float)
    half = math.floor(0.5 * window_s / step_s + 1e-9)
    i = np.arange(len(x))
    lo, hi = np.maximum(i - half, 0), np.minimum(i + half + 1, len(x))
    offset = x.mean(axis=0) if len(x) else 0.0
    csum = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x - offset, axis=0)])
    count = (hi - lo).reshape((-1,) + (1,) * (x.ndim - 1))
    return (csum[hi] - csum[lo]) / count + offset


def truth_microacceleration(
    history: AttitudeHistory, env: FlightEnvironment, points_d: npt.ArrayLike, c: float
) -> tuple[np.ndarray, np.ndarray]:
    """The specific force felt at body-fixed points P = O + d at every tick (N,P,3) body axes,
    m/s², and its 200 s centred mean.

    From the simulator's own state and forces, not the estimator's formula (1):
    b = [G(r_cm + g d) − G(r_cm)] − a_drag − (ω̇ × d + ω × (ω × d)), with G the point-mass
    gravity (exact difference, not the linearized gradient), a_drag = −c ρa |v| v the drag
    acceleration of the centre of mass (the same force as the aerodynamic torque) and the last
    term the inertial acceleration of P relative to O of the integrated rigid body.
    """
    steps2 = round(history.tick_s / env.step_s)
    idx = np.arange(len(history.omega)) * steps2
    g = quat_to_matrix(history.q)
    r_cm_G = env.r[idx]
    d = np.asarray(points_d, dtype=float).reshape(-1, 3)
    d_G = np.einsum("nij,pj->npi", g, d)  # d in Greenwich components
    tidal_G = point_mass_gravity(r_cm_G[:, None, :] + d_G) - point_mass_gravity(r_cm_G)[:, None, :]
    tidal = np.einsum("nji,npj->npi", g, tidal_G)
    v_B = np.einsum("nji,nj->ni", g, env.v[idx])
    drag = -(c * env.rho[idx] * np.linalg.norm(v_B, axis=1))[:, None] * v_B
    w, wd = history.omega[:, None, :], history.omega_dot[:, None, :]
    relative = np.cross(wd, d) + np.cross(w, np.cross(w, d))
    b = tidal - drag[:, None, :] - relative
    return b, centred_mean(b, history.tick_s, 200.0)


def initial_attitude(
    env: FlightEnvironment,
    reference: str,
    rotvec: npt.ArrayLike,
    nominal: Sequence[str] = ("+X1", "+X3", "-X2"),
) -> np.ndarray:
    """q0 body → TEME: the reference attitude at t0 turned by ``rotvec`` (body frame).

    ``reference``: ``"orbital"`` (g = Oᵀ a_nominal) or ``"solar"`` (Ox2 to the Sun,
    Ox1 along Z × s).
    """
    r, v = env.r[:1], env.v[:1]
    if reference == "orbital":
        g_ref = orbital_frame(r, v)[0].T @ nominal_matrix(nominal)
    elif reference == "solar":
        s = sun_direction_greenwich(np.atleast_1d(env.t0))[0]
        x1 = np.cross([0.0, 0.0, 1.0], s)
        x1 /= np.linalg.norm(x1)
        g_ref = np.column_stack([x1, s, np.cross(x1, s)])
    else:
        raise ValueError(f"initial attitude reference {reference!r}: expected orbital or solar")
    g0 = g_ref @ rotvec_to_matrix(np.asarray(rotvec, dtype=float))
    return matrix_to_quat(rotation_z(env.theta[0]).T @ g0)


def field_at(orbit: OrbitSource, t: npt.ArrayLike, error: FieldError | None = None) -> np.ndarray:
    """The simulated field (nT, Greenwich) at the spacecraft position at instants t: IGRF-14,
    plus the field-model error ``error`` when given."""
    r, v = orbit.state(t)
    h = igrf_greenwich(t, r)
    return h if error is None else h + error.greenwich(r, v)


@dataclass(frozen=True)
class Truth:
    """Everything one simulated flight produces (before it is written to files)."""

    t0: np.datetime64
    env: FlightEnvironment
    history: AttitudeHistory
    point_names: tuple[str, ...]
    microaccel: np.ndarray
    """(N,P,3) the microacceleration (specific force at P) at every tick, m/s²."""
    microaccel_mean: np.ndarray
    """(N,P,3) its 200 s centred moving mean."""
    mag_t: np.ndarray
    mag: np.ndarray
    """(K,3) sensor frame, nT."""
    gyro_t: np.ndarray | None
    gyro: np.ndarray | None
    """(G,3) body frame, rad/s."""
    torquer: np.ndarray | None = None
    """(K, coils) magnetorquer currents at ``mag_t``, A (None without coils)."""

    @property
    def tick_times(self) -> np.ndarray:
        """Instants of the ticks (``datetime64[ns]``)."""
        n = len(self.history.omega)
        return add_seconds(self.t0, np.arange(n) * self.history.tick_s)


class MagnetometerSetup(Protocol):
    """What :func:`run` reads of a magnetometer (``scenarios.MagnetometerSpec``): the nominal
    mounting (quaternion sensor → body), the true mounting's error (rotation vector, sensor
    frame, rad), bias (nT), noise σ (nT), the sampling gaps (s) and outages
    ((start s, length s))."""

    @property
    def sensor_to_body(self) -> tuple[float, float, float, float]: ...
    @property
    def mounting_error(self) -> tuple[float, float, float]: ...
    @property
    def bias(self) -> tuple[float, float, float]: ...
    @property
    def noise(self) -> float: ...
    @property
    def gap_min(self) -> float: ...
    @property
    def gap_max(self) -> float: ...
    @property
    def gap_mean(self) -> float: ...
    @property
    def outages(self) -> tuple[tuple[float, float], ...]: ...


class GyroSetup(Protocol):
    """What :func:`run` reads of a rate gyro (``scenarios.GyroSpec``): a sample every
    ``period_s`` (s), white noise and bias (rad/s)."""

    @property
    def period_s(self) -> float: ...
    @property
    def noise(self) -> float: ...
    @property
    def bias(self) -> tuple[float, float, float]: ...


class FlightSetup(Protocol):
    """What :func:`run` reads of a flight (``scenarios.Scenario``, which is one): the start
    (ISO UTC), the atmosphere, the body, its control and wheels, the points of (1), the initial
    state (reference attitude, rotation vector rad, ω rad/s), the sensors and the field's
    deviation from IGRF."""

    @property
    def start(self) -> str: ...
    @property
    def atmosphere(self) -> AtmosphereIndices: ...
    @property
    def body(self) -> RigidBody: ...
    @property
    def controller(self) -> Controller: ...
    @property
    def wheels(self) -> Wheels | None: ...
    @property
    def points(self) -> Sequence[Point]: ...
    @property
    def initial_reference(self) -> str: ...
    @property
    def initial_rotvec(self) -> tuple[float, float, float]: ...
    @property
    def initial_omega(self) -> tuple[float, float, float]: ...
    @property
    def magnetometer(self) -> MagnetometerSetup: ...
    @property
    def gyro(self) -> GyroSetup | None: ...
    @property
    def field_error(self) -> FieldError | None: ...


def run(scenario: FlightSetup, orbit: OrbitSource, duration_s: float, seed: int) -> Truth:
    """Simulate ``scenario`` along ``orbit`` (``.state(t)``) for ``duration_s`` with ``seed``.

    The seed drives only the sensors (sampling instants, magnetometer and gyro noise, through
    independent streams); the initial state is part of the scenario.
    """
    start = parse_iso(scenario.start)
    assert isinstance(start, np.datetime64)  # a single string gives a scalar
    t0 = np.datetime64(start, "ns")
    ctrl = scenario.controller
    env = flight_environment(orbit, t0, duration_s, scenario.atmosphere, tick_s=ctrl.period_s)
    q0 = initial_attitude(env, scenario.initial_reference, scenario.initial_rotvec, ctrl.nominal)
    omega0 = np.asarray(scenario.initial_omega, dtype=float)
    if ctrl.mode == "orbital":
        _, rates, _ = control_targets(env, ctrl, np.array([0]))
        g0 = rotation_z(env.theta[0]) @ quat_to_matrix(q0)
        omega0 = omega0 + g0.T @ rates[0]
    history = integrate_attitude(env, q0, omega0, scenario.body, ctrl, scenario.wheels)
    d = np.array([p.d for p in scenario.points], dtype=float).reshape(-1, 3)
    b, b_mean = truth_microacceleration(history, env, d, scenario.body.ballistic_coefficient)

    rng_times, rng_mag, rng_gyro = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)
    )
    mag_spec = scenario.magnetometer
    seconds = sample_times(
        rng_times, duration_s, mag_spec.gap_min, mag_spec.gap_max, mag_spec.gap_mean,
        mag_spec.outages,
    )  # fmt: skip
    mag_t = add_seconds(t0, seconds)
    mount = quat_multiply(
        np.asarray(mag_spec.sensor_to_body, dtype=float),
        rotvec_to_quat(np.asarray(mag_spec.mounting_error, dtype=float)),
    )
    h_G = field_at(orbit, mag_t, scenario.field_error)
    g_mag = greenwich_attitude(history, t0, seconds)
    currents, coil_field = None, None
    if mag_spec.coils:
        h_B = np.einsum("nji,nj->ni", g_mag, h_G)
        currents = coil_currents(h_B, seconds, len(mag_spec.coils), mag_spec.coil_current_a)
        coil_field = currents @ np.asarray(mag_spec.coils, dtype=float)
    mag = magnetometer(
        h_G,
        g_mag,
        quat_to_matrix(mount),
        mag_spec.bias,
        mag_spec.noise,
        rng_mag,
        mag_spec.scale,
        coil_field,
    )
    gyro_t: np.ndarray | None = None
    gyro_w: np.ndarray | None = None
    if scenario.gyro is not None:
        stride = round(scenario.gyro.period_s / history.tick_s)
        idx = np.arange(0, len(history.omega), stride)
        gyro_t = add_seconds(t0, idx * history.tick_s)
        gyro_w = gyro(history.omega[idx], scenario.gyro.bias, scenario.gyro.noise, rng_gyro)
    return Truth(
        t0=t0,
        env=env,
        history=history,
        point_names=tuple(p.name for p in scenario.points),
        microaccel=b,
        microaccel_mean=b_mean,
        mag_t=mag_t,
        mag=mag,
        gyro_t=gyro_t,
        gyro=gyro_w,
        torquer=currents,
    )
