"""Extended Kalman filter (12) and smoother (13) on the magnetometer pseudo-measurements (6).

The phase vector of §5 of the paper, x = (attitude, ω, p or ε [, q], Δ), is kept as a point
on SO(3) × R^(6+n_params): the attitude is the matrix g itself (body → Greenwich) and the filter
works on the tangent state of dimension 6 + n_params + 3 (12 for the three-parameter models
(3), (4), (5) and generic; 15 for the gyrostat (2), parameters p then q)

    δx = (δθ, δω, δk, δΔ),   g_true = ĝ @ rotvec_to_matrix(δθ)   (body-frame right perturbation)

so the singularity of the angles (γg, δg, βg) at β = ±90° never enters (multiplicative EKF).
The step map F_n and its Jacobian A_n come from :func:`estimator.dynamics.models.flow` (variational
equations), forwards for (12) and backwards for F⁻¹, A⁻¹ in (13). The measurement model is
G_n(x) = gᵀ H(t_n) + Δ with H the model field (Greenwich, nT) at the grid node.

Units: δθ rad, ω rad/s, k SI (p in m/kg, q in s⁻¹, ε in s⁻²), Δ nT; covariances in the
squares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from estimator.astro.frames import matrix_to_rotvec, rotvec_to_matrix
from estimator.dynamics import models
from estimator.dynamics.models import MotionModel, flow
from estimator.environment.grid import Environment
from estimator.estimation import kalman_kernels
from estimator.estimation.gyro import BIAS_WALK, PRIOR_BIAS_SD, GyroMeasurements
from estimator.estimation.layout import StateLayout

#: Tangent-state dimension of the three-parameter models; the gyrostat (2) has 15.
N_STATE = 12
#: The layout of the three-parameter models' tangent state (the helpers' default).
_LAYOUT3 = StateLayout(3)
_I3 = np.eye(3)
_I3.flags.writeable = False

# Paper's integration units (§2 of the paper): [ω] = 1e-3 s⁻¹, [p] = cm/kg = 1e-2 m/kg,
# [ε] = 1e-6 s⁻²; angles in rad. The paper's L_n entries are numbers in the squares of these.
_UNIT_OMEGA = 1e-3
_UNIT_P = 1e-2
_UNIT_EPS = 1e-6
#: Default per-step variance of each q_i of the gyrostat (2), (s⁻¹)² per grid step.
GYROSTAT_Q_VARIANCE = 1e-16
#: χ²(3) quantile at 99.99 % (scipy.stats.chi2.ppf(0.9999, 3)).
CHI2_3_9999 = 21.107513


@dataclass(frozen=True)
class NoiseSettings:
    """K_n and L_n of (12) (constant in n), SI units; L_n is per grid step.

    ``sigma_meas`` (nT): K_n = σ1² I3. The ``q_*`` are *variances* added per grid step on the
    tangent state: ``q_attitude`` rad² (each component of δθ), ``q_omega`` s⁻², ``q_params``
    per axis (m/kg)² for p or s⁻⁴ for ε, ``q_gyrostat`` per axis (s⁻¹)² for the q of the
    gyrostat model (2) (used only with it), ``q_bias`` nT². The defaults are the paper's
    uncontrolled-flight values (§5): L_n = diag(10⁻⁵ ×9, σ2² ×3), σ2 = 11 nT, the first nine in
    the squares of the integration units ([ω] = 10⁻³ s⁻¹, [p] = 10⁻² m/kg), so
    q_omega = 10⁻⁵·(10⁻³)² s⁻², q_params = 10⁻⁵·(10⁻²)² (m/kg)². The paper does not filter q
    (its filter is model (3)); q_gyrostat defaults to GYROSTAT_Q_VARIANCE (the rotors' momentum
    is nearly constant over an interval; docs/kalman.md). ``nis_gate``: a measurement
    whose normalized innovation squared exceeds it is rejected (χ²(3) at 99.99 %), unless
    the ``max_rejected_run`` measurements before it were all rejected: outliers are isolated,
    a run of large innovations means the filter is off (e.g. a large initial error) and
    locking it out would make that permanent.
    """

    sigma_meas: float = 224.0
    q_attitude: float = 1e-5
    q_omega: float = 1e-5 * _UNIT_OMEGA**2
    q_params: tuple[float, float, float] = (1e-5 * _UNIT_P**2,) * 3
    q_bias: float = 11.0**2
    q_gyrostat: tuple[float, float, float] = (GYROSTAT_Q_VARIANCE,) * 3
    q_aero: tuple[float, float, float] = (0.0,) * 3
    nis_gate: float = CHI2_3_9999
    max_rejected_run: int = 2

    @classmethod
    def paper_uncontrolled(cls) -> NoiseSettings:
        """Model (3), Foton M-3 uncontrolled (§5): σ1 = 224 nT, 10⁻⁵ ×9, σ2 = 11 nT."""
        return cls()

    @classmethod
    def paper_orbital(cls) -> NoiseSettings:
        """Model (4), Foton M-3 orbital orientation (§6): 10⁻⁶ ×9 ([ε] = 10⁻⁶ s⁻²), σ2 = 5 nT.

        The paper uses the same matrices for the solar orientation (5) of §7.
        """
        return cls._controlled(1e-6)

    @classmethod
    def paper_solar(cls) -> NoiseSettings:
        """Model (5), simulated solar orientation (§7): the same K_n, L_n as orbital."""
        return cls._controlled(1e-6)

    @classmethod
    def paper_yes2(cls) -> NoiseSettings:
        """Model (4) during the YES2 tether experiment (§6): 4·10⁻⁶ ×9, σ2 = 5 nT."""
        return cls._controlled(4e-6)

    @classmethod
    def _controlled(cls, level: float) -> NoiseSettings:
        return cls(
            q_attitude=level,
            q_omega=level * _UNIT_OMEGA**2,
            q_params=(level * _UNIT_EPS**2,) * 3,
            q_bias=5.0**2,
        )

    def process_noise(self, n_params: int = 3) -> np.ndarray:
        """L_n on the tangent state (δθ, ω, k, Δ), (12, 12); for n_params = 6 (the gyrostat (2),
        or ε and the wheel momentum q0) (δθ, ω, p, q, Δ), (15, 15) with ``q_gyrostat`` on q;
        for 9 (ε, q0 and the aerodynamic p) (18, 18) with ``q_aero`` on p."""
        if n_params not in (3, 6, 9):
            raise ValueError(f"n_params must be 3, 6 or 9, got {n_params}")
        parts = [
            np.full(3, self.q_attitude, dtype=float),
            np.full(3, self.q_omega, dtype=float),
            np.asarray(self.q_params, dtype=float).ravel(),
        ]
        if n_params >= 6:
            parts.append(np.asarray(self.q_gyrostat, dtype=float).ravel())
        if n_params == 9:
            parts.append(np.asarray(self.q_aero, dtype=float).ravel())
        parts.append(np.full(3, self.q_bias, dtype=float))
        q = np.concatenate(parts)
        if q.shape != (9 + n_params,) or np.any(q < 0) or not np.all(np.isfinite(q)):
            raise ValueError(f"process noise variances must be finite and ≥ 0, got {q}")
        return np.diag(q)

    def measurement_noise(self) -> np.ndarray:
        """K_n (3, 3) = σ1² I3, nT²."""
        if not self.sigma_meas > 0:
            raise ValueError(f"sigma_meas must be > 0 nT, got {self.sigma_meas}")
        return self.sigma_meas**2 * np.eye(3)


@dataclass
class KalmanResult:
    """Estimates on the grid ``t`` (seconds since ``env.t0``).

    ``params`` (K, n_params): p (m/kg) or ε (s⁻²); p then q (s⁻¹) for the gyrostat (2).
    ``cov`` (K, n, n) is on the tangent state (δθ body, ω, params, Δ[, b_g][, μ]) at each
    estimate, n = 6 + n_params + 3 (12, 15 or 18), + 3 with a gyro's bias b_g, + 3 when the
    magnetometer mounting μ (rad, body axes) is in the state (``mounting``, (K, 3); None
    otherwise; docs/kalman.md, *The mounting in the state*).
    ``cov_pred`` holds P'_n of the forward pass (P'_0 = P0), needed by the smoother (13);
    it is None for smoothed results. ``innovations`` are d_n − G_n(x'_n) of the forward pass
    (nT, NaN where h is missing), ``nis`` their normalized squares, ``rejected`` the gated
    steps (a smoothed result carries those of its forward pass), ``logdet_s`` ln det S_n of
    the innovation covariance (NaN where h is missing); ``residuals`` are h − G(x) at the
    result's own estimates; ``measurements`` the h processed. ``smoother_stopped_at``: the
    node where a smoother's backward pass diverged (a correction beyond
    SMOOTHER_MAX_CORRECTION or not finite); nodes 0..it keep the forward pass's estimate.
    With a gyro (docs/kalman.md, *The gyro*) its bias b_g (rad/s, body axes) follows Δ in the
    state (before μ): ``gyro_bias`` (K, 3), ``gyro_nis`` the NIS of the gyro's innovations
    (NaN where none), ``gyro_rejected`` those gated, ``gyro_bias_walk`` the variance per second
    of b_g's random walk ((rad/s)²/s); None and 0 without a gyro.
    """

    t: np.ndarray
    g: np.ndarray
    omega: np.ndarray
    params: np.ndarray
    bias: np.ndarray
    cov: np.ndarray
    nis: np.ndarray
    rejected: np.ndarray
    innovations: np.ndarray
    logdet_s: np.ndarray | None = None
    residuals: np.ndarray | None = None
    measurements: np.ndarray | None = None
    cov_pred: np.ndarray | None = None
    mounting: np.ndarray | None = None
    smoother_stopped_at: int | None = None
    gyro_bias: np.ndarray | None = None
    gyro_nis: np.ndarray | None = None
    gyro_rejected: np.ndarray | None = None
    gyro_bias_walk: float = 0.0
    layout: StateLayout = _LAYOUT3

    @property
    def sigma(self) -> np.ndarray:
        """(K, n) standard deviations (δθ rad, ω rad/s, params SI, Δ nT)."""
        return np.sqrt(np.clip(np.diagonal(self.cov, axis1=1, axis2=2), 0.0, None))

    @property
    def attitude_sigma_sensor(self) -> np.ndarray:
        """(K, 3) σ of the sensor-frame attitude δθ + δμ (rad, first order in μ) when the
        mounting μ is in the state, else of δθ: what the data determine."""
        th, mounting_block = self.layout.attitude, self.layout.mounting
        cov_sensor = self.cov[:, th, th]
        if mounting_block is not None:
            cross = self.cov[:, th, mounting_block]
            cov_sensor = (
                cov_sensor
                + self.cov[:, mounting_block, mounting_block]
                + cross
                + np.swapaxes(cross, 1, 2)
            )
        return np.sqrt(np.clip(np.diagonal(cov_sensor, axis1=1, axis2=2), 0.0, None))

    @property
    def n_rejected(self) -> int:
        """Number of measurements rejected by the NIS gate."""
        return int(np.count_nonzero(self.rejected))

    def loglik(self, scale: float = 1.0) -> float:
        """Innovation (prediction-error) log-likelihood of the forward pass (docs/method.md §10.8),
        ℓ = −½ Σ_n (ln det S_n + ν_nᵀS_n⁻¹ν_n + 3 ln 2π), with every S_n × ``scale`` (the
        filter's K_n, L_n and P0 all × scale leave ν_n unchanged and scale S_n); −∞ for a
        scale that is not positive (:meth:`best_scale` of a run whose S_n lost definiteness)."""
        assert self.logdet_s is not None, "no innovation log-determinants (the EKF sets them)"
        if not scale > 0:
            return -np.inf
        ok = np.isfinite(self.nis) & np.isfinite(self.logdet_s)
        n_meas = int(np.count_nonzero(ok))
        terms = self.logdet_s[ok] + 3.0 * np.log(scale) + self.nis[ok] / scale
        return float(-0.5 * (np.sum(terms) + 3 * n_meas * np.log(2 * np.pi)))

    def best_scale(self) -> float:
        """The ``scale`` that maximizes :meth:`loglik`: Σ NIS / (3 × measurements)."""
        nis = self.nis[np.isfinite(self.nis)]
        return float(np.sum(nis) / (3 * nis.size)) if nis.size else 1.0


def field_at_grid(env: Environment, t_grid: np.ndarray) -> np.ndarray:
    """H(t_n): rows of ``env.field`` (Greenwich, nT) at the grid nodes (``Environment.nodes``)."""
    return np.asarray(env.field, dtype=float)[env.nodes(t_grid, "t_grid")]


def tangent_size(model: MotionModel) -> int:
    """Dimension of the filter's tangent state (δθ, ω, params, Δ): 6 + n_params + 3."""
    return layout_of(model).size


def layout_of(model: MotionModel) -> StateLayout:
    """The tangent state (δθ, ω, params, Δ) of ``model``, without b_g and μ."""
    return StateLayout(model.n_params)


def measurement_jacobian(
    g: np.ndarray,
    field: np.ndarray,
    layout: StateLayout = _LAYOUT3,
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """ĥ = gᵀH and B = ∂G/∂δx (3, layout.size) = [[ĥ]×, 0, 0, I3] for the right perturbation
    of g (the zero block spans ω and the parameters). ``out``: a B of an earlier call to refill
    (only its attitude block changes)."""
    h_model = g.T @ field
    b = _measurement_template(layout) if out is None else out
    b[:, layout.attitude] = _skew(h_model)
    return h_model, b


def mounted_measurement_jacobian(
    g: np.ndarray,
    field: np.ndarray,
    mounting: np.ndarray,
    layout: StateLayout,
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """With the mounting μ (rad, body axes) in the state (``layout.mounting``):
    G = R(μ)ᵀ gᵀH + Δ, R = exp([μ]×) (h = R(μ)ᵀ × the body field: the sensor turned by μ from
    its nominal mounting), and B (3, layout.size) = [[h̃]× Rᵀ, 0, 0, I3, [h̃]× Rᵀ J_l(μ)] with
    h̃ = R(μ)ᵀ gᵀH, δθ a right perturbation of g and μ additive (J_l the left Jacobian of
    SO(3)); returns (h̃, B). ``out``: a B of an earlier call to refill (only its attitude and μ
    blocks change)."""
    th, mounting_block = layout.attitude, layout.mounting
    assert mounting_block is not None, "the layout has no mounting block"
    rot = _rotation(mounting)
    h_tilde = rot.T @ (g.T @ field)
    b = _measurement_template(layout) if out is None else out
    b[:, th] = _skew(h_tilde) @ rot.T
    b[:, mounting_block] = b[:, th] @ _left_jacobian(mounting)
    return h_tilde, b


def _measurement_template(layout: StateLayout) -> np.ndarray:
    """B (3, layout.size) with its constant blocks: I3 on Δ, 0 else."""
    b = np.zeros((3, layout.size))
    b[:, layout.bias] = _I3
    return b


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]× of one vector (3,): :func:`estimator.astro.frames.skew` without its broadcasting."""
    x, y, z = v.tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _rotation(phi: np.ndarray) -> np.ndarray:
    """exp([φ]×) of one rotation vector (3,), rad: the Rodrigues formula of
    :func:`estimator.astro.frames.rotvec_to_matrix` (and its small-angle series) on floats."""
    x, y, z = phi.tolist()
    angle2 = x * x + y * y + z * z
    angle = math.sqrt(angle2)
    if angle < 1e-8:
        c_sin, c_cos = 1.0 - angle2 / 6, 0.5 - angle2 / 24
    else:
        c_sin, c_cos = math.sin(angle) / angle, (1.0 - math.cos(angle)) / angle2
    cxy, cxz, cyz = c_cos * x * y, c_cos * x * z, c_cos * y * z
    return np.array(
        [
            [1.0 - c_cos * (y * y + z * z), cxy - c_sin * z, cxz + c_sin * y],
            [cxy + c_sin * z, 1.0 - c_cos * (x * x + z * z), cyz - c_sin * x],
            [cxz - c_sin * y, cyz + c_sin * x, 1.0 - c_cos * (x * x + y * y)],
        ]
    )


def _rotation_log(m: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of one rotation matrix (3, 3), rad: the skew-part formula of
    :func:`estimator.astro.frames.matrix_to_rotvec` on floats; that function itself within
    0.01 rad of π (where it goes through the quaternion)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m.tolist()
    cos_angle = min(max((m00 + m11 + m22 - 1.0) * 0.5, -1.0), 1.0)
    angle = math.acos(cos_angle)
    if angle >= math.pi - 0.01:
        return matrix_to_rotvec(m)
    if angle < 1e-6:
        scale = 0.5 + angle**2 / 12
    else:
        scale = angle / (2 * math.sqrt(1.0 - cos_angle * cos_angle))
    return np.array([(m21 - m12) * scale, (m02 - m20) * scale, (m10 - m01) * scale])


def _left_jacobian(phi: np.ndarray) -> np.ndarray:
    """J_l(φ) of SO(3): exp([φ + δ]×) = exp([J_l(φ) δ]×) exp([φ]×) to first order in δ."""
    angle = float(np.linalg.norm(phi))
    phi_x = _skew(phi)
    if angle < 1e-6:
        return _I3 + 0.5 * phi_x + phi_x @ phi_x / 6.0
    return (
        _I3
        + (1.0 - np.cos(angle)) / angle**2 * phi_x
        + (angle - np.sin(angle)) / angle**3 * (phi_x @ phi_x)
    )


def _reset_jacobian(
    dtheta: np.ndarray, layout: StateLayout = _LAYOUT3, out: np.ndarray | None = None
) -> np.ndarray:
    """Jacobian of the attitude-error reset ĝ ← ĝ exp(δθ̂): I − ½[δθ̂]× on the attitude block.
    ``out``: one of an earlier call to refill (only its attitude block changes)."""
    reset = np.eye(layout.size) if out is None else out
    th = layout.attitude
    reset[th, th] = _I3 - 0.5 * _skew(dtheta)
    return reset


def _block_jacobian(
    phi: np.ndarray, n_state: int | None = None, out: np.ndarray | None = None
) -> np.ndarray:
    """A = diag(Φ, I): Φ from ``flow`` on (δθ, ω, params), the biases (and the mounting)
    carried unchanged; n_state defaults to Φ's size + 3. ``out``: an A of an earlier call with
    a Φ of the same size to refill."""
    n_dyn = phi.shape[0]
    jac = np.eye(n_dyn + 3 if n_state is None else n_state) if out is None else out
    jac[:n_dyn, :n_dyn] = phi
    return jac


def _symmetrize(p: np.ndarray) -> np.ndarray:
    return 0.5 * (p + p.T)


def _solve_spd(m: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """M⁻¹ B for a symmetric M whose diagonal spans many decades (Jacobi-scaled solve)."""
    sc = 1.0 / np.sqrt(np.diag(m))
    return sc[:, None] * np.linalg.solve(_symmetrize(m * np.outer(sc, sc)), sc[:, None] * rhs)


def _predict(p: np.ndarray, a: np.ndarray, process: np.ndarray) -> np.ndarray:
    """P'_n = A_n P_{n−1} A_nᵀ + L_n of (12), symmetrized; all (n, n)."""
    return _symmetrize(a @ p @ a.T + process)


def _innovation_inverse(bpb: np.ndarray, meas: np.ndarray) -> tuple[np.ndarray, float]:
    """(S⁻¹, ln |det S|) of S = B P' Bᵀ + K_n (3, 3), symmetrized: by its cofactors (S is
    symmetric positive definite), by LU where its determinant is not a finite nonzero float
    (a diverged filter: LinAlgError if S is singular)."""
    s_rows = (bpb + meas).tolist()
    s00, s11, s22 = s_rows[0][0], s_rows[1][1], s_rows[2][2]
    s01, s02, s12 = (
        0.5 * (s_rows[0][1] + s_rows[1][0]),
        0.5 * (s_rows[0][2] + s_rows[2][0]),
        0.5 * (s_rows[1][2] + s_rows[2][1]),
    )
    c00, c01, c02 = s11 * s22 - s12 * s12, s02 * s12 - s01 * s22, s01 * s12 - s02 * s11
    c11, c12, c22 = s00 * s22 - s02 * s02, s01 * s02 - s00 * s12, s00 * s11 - s01 * s01
    det = s00 * c00 + s01 * c01 + s02 * c02
    if det == 0.0 or not math.isfinite(det):
        sym = np.array([[s00, s01, s02], [s01, s11, s12], [s02, s12, s22]])
        with np.errstate(all="ignore"):  # a diverged filter: inf, counted by the verdict
            return np.linalg.inv(sym), float(np.linalg.slogdet(sym)[1])
    inv = np.array([[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]])
    inv /= det
    return inv, math.log(abs(det))


def _gate(nis: float, run: int, noise: NoiseSettings) -> tuple[bool, int]:
    """(reject, consecutive rejections after this one): a NIS beyond ``noise.nis_gate`` is
    rejected unless the ``noise.max_rejected_run`` measurements before it all were."""
    if nis > noise.nis_gate and run < noise.max_rejected_run:
        return True, run + 1
    return False, 0


def _update(
    p: np.ndarray,
    g: np.ndarray,
    x: np.ndarray,
    b: np.ndarray,
    pbt: np.ndarray,
    s_inv: np.ndarray,
    nu: np.ndarray,
    meas: np.ndarray,
    eye: np.ndarray,
    rj: np.ndarray,
    layout: StateLayout,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The update of (12) in Joseph form, C = P' Bᵀ S⁻¹, δx̂ = C ν,
    P = (I − C B) P' (I − C B)ᵀ + C K Cᵀ, then the attitude reset ĝ exp(δθ̂) (:func:`_reset`,
    ``rj`` refilled). p (n, n) = P', b (3, n), pbt = P' Bᵀ (n, 3), s_inv (3, 3), nu (3,),
    meas = K_n (3, 3), eye (n, n); x̂ = (ω, params, Δ, …) without δθ, both as ``layout``.
    Returns (P, ĝ, x̂)."""
    gain = pbt @ s_inv
    ikh = eye - gain @ b
    dx = gain @ nu
    p = ikh @ p @ ikh.T + gain @ meas @ gain.T
    dtheta = dx[layout.attitude]
    return _reset(p, dtheta, rj, layout), g @ _rotation(dtheta), x + dx[layout.beyond_attitude]


def _reset(p: np.ndarray, dtheta: np.ndarray, rj: np.ndarray, layout: StateLayout) -> np.ndarray:
    """P carried to the reset attitude ĝ exp(δθ̂): R P Rᵀ, R = :func:`_reset_jacobian`
    (written into ``rj``, (n, n)), symmetrized."""
    rj = _reset_jacobian(dtheta, layout, rj)
    return _symmetrize(rj @ p @ rj.T)


def _smoothed_covariance(
    p: np.ndarray, d: np.ndarray, a_inv: np.ndarray, q_next: np.ndarray, eye: np.ndarray
) -> np.ndarray:
    """Q_n of (13) as a sum of positive semidefinite terms, (I − D) P (I − D)ᵀ + J Q Jᵀ with
    J = D A⁻¹; p = P_n, d = D_n, a_inv = A⁻¹, q_next = Q_{n+1} + L, eye: all (n, n)."""
    j = d @ a_inv
    i_d = eye - d
    return i_d @ p @ i_d.T + j @ q_next @ j.T


def _check_inputs(
    model: MotionModel,
    t_grid: npt.ArrayLike,
    h: npt.ArrayLike,
    g0: npt.ArrayLike,
    omega0: npt.ArrayLike,
    params0: npt.ArrayLike,
    bias0: npt.ArrayLike,
    p0: npt.ArrayLike,
) -> tuple[np.ndarray, np.ndarray]:
    npar = model.n_params
    n = tangent_size(model)
    if np.shape(params0) != (npar,):
        what = {"gyrostat": "p then q", "uncontrolled": "p"}.get(model.kind.value, "ε")
        raise ValueError(
            f"params0: expected shape ({npar},) (the {model.kind} model has {npar} parameters, "
            f"{what}), got {np.shape(params0)}"
        )
    t_grid = np.asarray(t_grid, dtype=float)
    k = len(t_grid)
    h = np.asarray(h, dtype=float)
    shapes = {
        "h": (h.shape, (k, 3)),
        "g0": (np.shape(g0), (3, 3)),
        "omega0": (np.shape(omega0), (3,)),
        "bias0": (np.shape(bias0), (3,)),
        "P0": (np.shape(p0), (n, n)),
    }
    for name, (got, want) in shapes.items():
        if got != want:
            raise ValueError(f"{name}: expected shape {want}, got {got}")
    if k < 1 or np.any(np.diff(t_grid) <= 0):
        raise ValueError("t_grid must be non-empty and strictly increasing")
    return t_grid, h


@dataclass(frozen=True)
class Prior:
    """x̂0 = (g0, ω0, params0, Δ0) and P0 of the filter (12) at t_grid[0], before its measurement.

    ``p0`` (n, n) is on the tangent state (δθ, ω, params, Δ), n = 6 + n_params + 3: 12, or 15
    for the gyrostat (2) with params0 = (p, q). Beyond the paper, the prior of the blocks
    :func:`ekf` appends: ``mounting_cov`` (3, 3, rad², body axes) the mounting μ's
    N(0, mounting_cov), ``mounting_cross`` (n, 3) the state's covariance with μ (zero if None)
    and ``gyro_bias_cov`` (3, 3) the gyro bias b_g's (default PRIOR_BIAS_SD² I).
    """

    g0: np.ndarray
    omega0: np.ndarray
    params0: np.ndarray
    bias0: np.ndarray
    p0: np.ndarray
    mounting_cov: np.ndarray | None = None
    mounting_cross: np.ndarray | None = None
    gyro_bias_cov: np.ndarray | None = None


def ekf(
    model: MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    prior: Prior,
    noise: NoiseSettings,
    gyro: GyroMeasurements | None = None,
    *,
    reference: bool = False,
) -> KalmanResult:
    """Multiplicative extended Kalman filter (12) with Joseph-form update and NIS gating.

    ``prior`` (:class:`Prior`) is the state and P0 at t_grid[0] before its measurement; every
    row of ``h`` (K, 3, body-frame pseudo-measurements (6), nT) is then processed (rows with
    NaN are skipped). A measurement whose NIS exceeds
    ``noise.nis_gate`` is rejected, x̂_n = x'_n, P_n = P'_n, unless it would be the
    (``noise.max_rejected_run`` + 1)-th rejection in a row.
    With ``prior.mounting_cov`` the magnetometer mounting μ, a constant, is estimated too,
    appended to the state (beyond the paper; docs/kalman.md, *The mounting in the state*);
    ``h`` is then the field as the nominal mounting turns it into body axes.
    ``gyro``: ω measured at the nodes (:func:`estimator.estimation.gyro.on_grid`, beyond the
    paper; docs/kalman.md, *The gyro*), processed after each magnetometer update with its own
    NIS gate; the gyro bias b_g, a random walk of BIAS_WALK² per second from the prior
    N(0, ``prior.gyro_bias_cov``), follows Δ in the state.
    """
    g0, omega0, params0, bias0, P0 = prior.g0, prior.omega0, prior.params0, prior.bias0, prior.p0
    mounting_cov, mounting_cross = prior.mounting_cov, prior.mounting_cross
    gyro_bias_cov = prior.gyro_bias_cov
    t_grid, h = _check_inputs(model, t_grid, h, g0, omega0, params0, bias0, P0)
    field = field_at_grid(env, t_grid)
    walk = 0.0
    if gyro is not None:
        if gyro.omega.shape != (len(t_grid), 3) or gyro.variance.shape != (len(t_grid), 3):
            raise ValueError(f"gyro: expected ω and variance of shape ({len(t_grid)}, 3)")
        if gyro_bias_cov is None:
            gyro_bias_cov = PRIOR_BIAS_SD**2 * np.eye(3)
        walk = BIAS_WALK**2
    step = float(np.median(np.diff(t_grid))) if len(t_grid) > 1 else 0.0
    layout, P0, L = _augmented(
        model, noise, P0, mounting_cov, mounting_cross, gyro_bias_cov if gyro else None,
        walk * step,
    )  # fmt: skip
    xl = layout.point  # x = (ω, params, Δ[, b_g][, μ])
    n_st = layout.size
    eye = np.eye(n_st)
    R = noise.measurement_noise()
    k_n = len(t_grid)
    out_g = np.empty((k_n, 3, 3))
    out_x = np.empty((k_n, xl.size))
    out_p = np.empty((k_n, n_st, n_st))
    out_pp = np.empty((k_n, n_st, n_st))
    nis = np.full(k_n, np.nan)
    logdet = np.full(k_n, np.nan)
    rejected = np.zeros(k_n, dtype=bool)
    innov = np.full((k_n, 3), np.nan)
    gyro_nis = np.full(k_n, np.nan)
    gyro_rejected = np.zeros(k_n, dtype=bool)

    g = np.array(g0, dtype=float)
    x = np.zeros(xl.size)
    x[xl.omega], x[xl.params], x[xl.bias] = omega0, params0, bias0
    P = _symmetrize(np.array(P0, dtype=float))
    has_h = np.all(np.isfinite(h), axis=1)
    has_w = np.zeros(k_n, dtype=bool) if gyro is None else np.all(np.isfinite(gyro.omega), axis=1)
    a, rj = eye.copy(), eye.copy()  # A_n and the reset Jacobian, refilled at every step
    b = _measurement_template(layout)
    b_w = np.zeros((3, n_st))
    if layout.gyro_bias is not None:
        b_w[:, layout.omega], b_w[:, layout.gyro_bias] = _I3, _I3

    def steps(
        n_from: int, g: np.ndarray, x: np.ndarray, P: np.ndarray, run: int, run_w: int
    ) -> None:
        """The Python loop (the reference) over the steps n_from.. from the state before
        step n_from and the consecutive rejections (magnetometer, gyro) before it."""
        for n in range(n_from, k_n):
            if n > 0:
                g, omega, phi = flow(
                    model, env, t_grid[n - 1], t_grid[n], g, x[xl.omega], x[xl.params]
                )
                assert phi is not None  # flow's jacobian=True
                x[xl.omega] = omega
                P = _predict(P, _block_jacobian(phi, n_st, a), L)
            out_pp[n] = P
            if has_h[n]:
                if xl.mounting is not None:
                    h_model, _ = mounted_measurement_jacobian(
                        g, field[n], x[xl.mounting], layout, b
                    )
                else:
                    h_model, _ = measurement_jacobian(g, field[n], layout, b)
                nu = h[n] - h_model - x[xl.bias]
                pbt = P @ b.T
                s_inv, logdet[n] = _innovation_inverse(b @ pbt, R)
                innov[n] = nu
                nis[n] = float(nu @ s_inv @ nu)
                rejected[n], run = _gate(nis[n], run, noise)
                if not rejected[n]:
                    P, g, x = _update(P, g, x, b, pbt, s_inv, nu, R, eye, rj, layout)
            if has_w[n]:
                assert gyro is not None
                nu, pbt, s_inv, r_w, gyro_nis[n] = _gyro_update(
                    P, x, gyro.omega[n], gyro.variance[n], b_w, layout
                )
                gyro_rejected[n], run_w = _gate(gyro_nis[n], run_w, noise)
                if not gyro_rejected[n]:
                    P, g, x = _update(P, g, x, b_w, pbt, s_inv, nu, r_w, eye, rj, layout)
            out_g[n] = g
            out_x[n] = x
            out_p[n] = P

    nodes = env.nodes(t_grid, "t_grid")
    if reference or np.any(np.diff(nodes) % 2):  # an odd step: flow() says what is wrong
        steps(0, g, x, P, 0, 0)
    else:
        runs = np.zeros(2, dtype=np.int64)
        w_meas = np.zeros((k_n, 3)) if gyro is None else _arg(gyro.omega)
        w_var = np.zeros((k_n, 3)) if gyro is None else _arg(gyro.variance)
        n_from = kalman_kernels.ekf_steps(
            *_kernel_model(model, env), nodes, float(2.0 * env.dt), _arg(field), _arg(h),
            has_h, w_meas, w_var, has_w, _arg(g), _arg(x), _arg(P), _arg(L), _arg(R),
            *_kernel_layout(layout), float(noise.nis_gate), int(noise.max_rejected_run), 0,
            runs, out_g, out_x, out_p, out_pp, nis, logdet, rejected, innov, gyro_nis,
            gyro_rejected,
        )  # fmt: skip
        if n_from < k_n:  # a step the kernel leaves to the reference
            if n_from > 0:
                g, x, P = out_g[n_from - 1].copy(), out_x[n_from - 1].copy(), out_p[n_from - 1]
            steps(n_from, g, x, P.copy(), int(runs[0]), int(runs[1]))
    mounting = None if xl.mounting is None else out_x[:, xl.mounting]
    return KalmanResult(
        t=t_grid,
        g=out_g,
        omega=out_x[:, xl.omega],
        params=out_x[:, xl.params],
        bias=out_x[:, xl.bias],
        cov=out_p,
        nis=nis,
        rejected=rejected,
        innovations=innov,
        logdet_s=logdet,
        residuals=_residuals(env, t_grid, h, out_g, out_x[:, xl.bias], mounting),
        measurements=h,
        cov_pred=out_pp,
        mounting=mounting,
        gyro_bias=None if xl.gyro_bias is None else out_x[:, xl.gyro_bias],
        gyro_nis=None if gyro is None else gyro_nis,
        gyro_rejected=None if gyro is None else gyro_rejected,
        gyro_bias_walk=walk,
        layout=layout,
    )


def _arg(a: np.ndarray) -> np.ndarray:
    """``a`` as the compiled steps take an array (float64, C order, writable: their one
    specialization), copied only where it is not."""
    return np.require(a, dtype=np.float64, requirements=["C", "W", "A"])


def _kernel_dynamics(layout: StateLayout) -> tuple[int, int, int, int]:
    """The layout's dynamic blocks as the compiled steps take them: x's first index in the
    tangent state (x: the state less δθ, which comes first), then in x the first index of ω,
    of the parameters, and their number."""
    xl = layout.point
    if layout.attitude.start != 0:
        raise ValueError("the compiled steps need δθ first in the tangent state")
    return layout.beyond_attitude.start, xl.omega.start, xl.params.start, layout.n_params


def _kernel_layout(layout: StateLayout) -> tuple[int, ...]:
    """:func:`_kernel_dynamics`, then the first index in x of Δ, b_g and μ (−1 when not in
    the state)."""
    xl = layout.point
    return (
        *_kernel_dynamics(layout),
        xl.bias.start,
        -1 if xl.gyro_bias is None else xl.gyro_bias.start,
        -1 if xl.mounting is None else xl.mounting.start,
    )


def _kernel_model(model: MotionModel, env: Environment) -> tuple[tuple, tuple]:
    """The model constants and the environment's arrays as the compiled steps take them
    (those of :func:`estimator.dynamics.models.flow`)."""
    return models._control_args(model, env), models._env_arrays(env)


def _augmented(
    model: MotionModel,
    noise: NoiseSettings,
    p0: npt.ArrayLike,
    mounting_cov: np.ndarray | None,
    mounting_cross: np.ndarray | None = None,
    gyro_bias_cov: np.ndarray | None = None,
    gyro_bias_step: float = 0.0,
) -> tuple[StateLayout, np.ndarray, np.ndarray]:
    """(the layout, P0, L_n): the tangent state with the gyro bias b_g appended when
    ``gyro_bias_cov`` is given (a random walk of variance ``gyro_bias_step`` per step), then
    the mounting μ (a constant: no process noise) when ``mounting_cov`` is given, correlated
    with the state by ``mounting_cross``."""
    layout = layout_of(model).with_blocks(
        gyro_bias=gyro_bias_cov is not None, mounting=mounting_cov is not None
    )
    base = layout.base
    n_st = base.stop
    L = noise.process_noise(model.n_params)
    for name, c in (("gyro_bias_cov", gyro_bias_cov), ("mounting_cov", mounting_cov)):
        if c is None:
            continue
        m = np.asarray(c, dtype=float)
        if m.shape != (3, 3) or not np.all(np.isfinite(m)) or np.any(np.linalg.eigvalsh(m) < 0):
            raise ValueError(f"{name}: expected a (3, 3) covariance, got {m!r}")
    n = layout.size
    p_aug = np.zeros((n, n))
    p_aug[base, base] = p0
    l_aug = np.zeros_like(p_aug)
    l_aug[base, base] = L
    gyro_block = layout.gyro_bias
    if gyro_block is not None:
        p_aug[gyro_block, gyro_block] = gyro_bias_cov
        l_aug[gyro_block, gyro_block] = gyro_bias_step * _I3
    mounting_block = layout.mounting
    if mounting_block is not None:
        p_aug[mounting_block, mounting_block] = mounting_cov
        if mounting_cross is not None:
            cross = np.asarray(mounting_cross, dtype=float)
            if cross.shape != (n_st, 3):
                raise ValueError(f"mounting_cross: expected shape ({n_st}, 3), got {cross.shape}")
            p_aug[base, mounting_block] = cross
            p_aug[mounting_block, base] = cross.T
    return layout, p_aug, l_aug


def _gyro_update(
    p: np.ndarray,
    x: np.ndarray,
    omega_meas: np.ndarray,
    var: np.ndarray,
    b: np.ndarray,
    layout: StateLayout,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """The gyro's innovation ν = ω_meas − ω − b_g (3,) with B (3, n) = [0, I3 on ω, …, I3 on
    b_g, …] (``b``, prefilled; P on the tangent state ``layout``, x on ``layout.point``):
    (ν, P Bᵀ, S⁻¹, R, NIS) for the Joseph update."""
    xl = layout.point
    assert layout.gyro_bias is not None and xl.gyro_bias is not None
    nu = omega_meas - x[xl.omega] - x[xl.gyro_bias]
    pbt = p[:, layout.omega] + p[:, layout.gyro_bias]
    r_gyro = np.diag(var)
    s_inv, _ = _innovation_inverse(b @ pbt, r_gyro)
    return nu, pbt, s_inv, r_gyro, float(nu @ s_inv @ nu)


#: Largest attitude correction of one smoother step, rad: a rotation vector longer than π
#: is no correction of the filter's attitude any more but a backward pass that diverged
#: (drawn flights of 17–22 h whose filter had lost the attitude: the corrections grew to
#: 33 rad, then NaN).
SMOOTHER_MAX_CORRECTION = math.pi
#: Largest ratio of a node's smoothed attitude variance (trace of the δθ block) to its
#: filtered one before the backward pass counts as diverged: the exact RTS smoother (13) has
#: Q_n ≤ P_n, and a Q_n far beyond it is the backward flow amplifying a departed smoothed state
#: (the control laws damp forward in time, so their backward flow is unstable; drawn solar
#: flight 3092: σ 1° filtered, 23° smoothed at 13 nodes before a correction exceeded π, a
#: variance ratio of 10⁷). The relinearization about x̃_{n+1} alone reached 1.6 (orbital
#: tuning seeds 2000–2029, at their first nodes; solar 3000–3029 1.1, uncontrolled 1000–1011
#: 1.0; 8.3 on the hold-out orbital 12026, 1.1 h, at node 1); 3092 is the same from 2 to 100
#: (1.32°–1.34° RMS), and 100 (σ × 10) leaves the most room to a start transient.
SMOOTHER_MAX_VARIANCE_RATIO = 100.0


def smooth(
    model: MotionModel,
    env: Environment,
    filtered: KalmanResult,
    noise: NoiseSettings,
    literal: bool = False,
    *,
    reference: bool = False,
) -> KalmanResult:
    """Smoother (13), backwards from x̃_N = x̂_N, Q_N = P_N.

    With A⁻¹ = ∂F⁻¹_{n+1}/∂x at x̃_{n+1} (backward flow and variational equations) and ⊕/⊖
    the right perturbation on the attitude (g ⊕ δθ = g exp(δθ), g1 ⊖ g0 = log(g0ᵀ g1)):

        x̃_n = x̂_n ⊕ D_n [F⁻¹_{n+1}(x̃_{n+1}) ⊖ x̂_n],   D_n = P_n M⁻¹,   M = A⁻¹ P'_{n+1} A⁻ᵀ,
        Q_n = (I − D_n) P_n (I − D_n)ᵀ + J (Q_{n+1} + L) Jᵀ,   J = D_n A⁻¹.

    By default P'_{n+1} is re-evaluated with the Jacobian of the backward flow,
    P'_{n+1} = A P_n Aᵀ + L with A = (A⁻¹)⁻¹, so M = P_n + A⁻¹ L A⁻ᵀ: identical to (13) for
    the linear model (8), and consistent when the forward linearization at x̂_n was poor (a
    large initial error), where the stored P'_{n+1} with the backward A⁻¹ makes D_n amplify
    instead of shrink. ``literal=True`` uses the stored P'_{n+1} as printed in the paper.
    Q_n is the paper's P_n + J (Q_{n+1} − P'_{n+1}) Jᵀ rewritten as a sum of positive
    semidefinite terms (equal when P'_{n+1} = A P_n Aᵀ + L), so it cannot become indefinite
    (the paper's remark on the RTS covariance recursion). A backward pass that diverges (an
    attitude correction beyond SMOOTHER_MAX_CORRECTION, an attitude variance beyond
    SMOOTHER_MAX_VARIANCE_RATIO × the filter's, or not finite) stops there: the nodes
    before keep the forward pass's estimate, and ``smoother_stopped_at`` says where (the
    verdict calls the estimate unreliable).
    """
    if filtered.cov_pred is None or filtered.measurements is None:
        raise ValueError("smooth() needs the forward-pass result of ekf() (cov_pred, h)")
    npar = model.n_params
    if filtered.params.shape[1] != npar:
        raise ValueError(
            f"filtered result has {filtered.params.shape[1]} parameters, the {model.kind} "
            f"model {npar}"
        )
    mounted = filtered.mounting is not None
    with_gyro = filtered.gyro_bias is not None
    n_base = tangent_size(model)
    step = float(np.median(np.diff(filtered.t))) if len(filtered.t) > 1 else 0.0
    layout, _, L = _augmented(
        model, noise, np.zeros((n_base, n_base)), np.zeros((3, 3)) if mounted else None,
        gyro_bias_cov=np.zeros((3, 3)) if with_gyro else None,
        gyro_bias_step=filtered.gyro_bias_walk * step,
    )  # fmt: skip
    xl = layout.point  # x = (ω, params, Δ[, b_g][, μ])
    th = layout.attitude
    n_st = layout.size
    eye = np.eye(n_st)
    t = filtered.t
    k_n = len(t)
    out_g = filtered.g.copy()
    out_x = np.empty((k_n, xl.size))
    out_x[:, xl.omega], out_x[:, xl.params] = filtered.omega, filtered.params
    out_x[:, xl.bias] = filtered.bias
    if xl.gyro_bias is not None and filtered.gyro_bias is not None:
        out_x[:, xl.gyro_bias] = filtered.gyro_bias
    if xl.mounting is not None and filtered.mounting is not None:
        out_x[:, xl.mounting] = filtered.mounting
    filtered_x = out_x.copy()
    out_q = filtered.cov.copy()
    delta = np.empty(n_st)
    a_inv, rj = eye.copy(), eye.copy()  # refilled at every step

    def steps(n_from: int) -> int | None:
        """The Python loop (the reference) over the nodes n_from, n_from − 1, .. 0: the node
        where the backward pass diverged, or None."""
        nonlocal a_inv
        assert filtered.cov_pred is not None
        for n in range(n_from, -1, -1):
            g_back, omega_back, phi_back = flow(
                model, env, t[n + 1], t[n], out_g[n + 1], out_x[n + 1, xl.omega],
                out_x[n + 1, xl.params],
            )  # fmt: skip
            assert phi_back is not None  # flow's jacobian=True
            a_inv = _block_jacobian(phi_back, n_st, a_inv)
            p_n = filtered.cov[n]
            if literal:
                m = a_inv @ filtered.cov_pred[n + 1] @ a_inv.T
            else:
                m = p_n + a_inv @ L @ a_inv.T
            d = _solve_spd(m, p_n).T  # P_n M⁻¹ (M, P_n symmetric)
            delta[th] = _rotation_log(filtered.g[n].T @ g_back)
            delta[layout.omega] = omega_back - filtered.omega[n]
            delta[layout.constants] = out_x[n + 1, xl.constants] - out_x[n, xl.constants]
            corr = d @ delta
            if not (np.all(np.isfinite(corr)) and _norm3(corr[th]) <= SMOOTHER_MAX_CORRECTION):
                return n  # the backward pass diverged: nodes 0..n keep the filter's estimate
            q_n = _smoothed_covariance(p_n, d, a_inv, out_q[n + 1] + L, eye)
            q_n = _reset(q_n, corr[th], rj, layout)
            ratio = SMOOTHER_MAX_VARIANCE_RATIO
            if not np.trace(q_n[th, th]) <= ratio * np.trace(p_n[th, th]):
                return n  # the smoothed σ outgrows the filter's: the pass diverges from here
            out_g[n] = filtered.g[n] @ _rotation(corr[th])
            out_x[n] += corr[layout.beyond_attitude]
            out_q[n] = q_n
        return None

    nodes = env.nodes(t, "t")
    if reference or k_n < 2 or np.any(np.diff(nodes) % 2):  # odd: flow() says what is wrong
        stopped = steps(k_n - 2)
    else:
        status = np.zeros(1, dtype=np.int64)
        n_from = kalman_kernels.smooth_steps(
            *_kernel_model(model, env), nodes, float(2.0 * env.dt), _arg(filtered.g),
            filtered_x, _arg(filtered.cov),
            _arg(filtered.cov_pred), _arg(L), *_kernel_dynamics(layout), bool(literal),
            float(SMOOTHER_MAX_CORRECTION), float(SMOOTHER_MAX_VARIANCE_RATIO), k_n - 2, out_g,
            out_x, out_q, status,
        )  # fmt: skip
        stopped = None if status[0] < 0 else int(status[0])
        if n_from >= 0:  # a node the kernel leaves to the reference
            stopped = steps(n_from)
    h = filtered.measurements
    mounting = None if xl.mounting is None else out_x[:, xl.mounting]
    return KalmanResult(
        t=t.copy(),
        g=out_g,
        omega=out_x[:, xl.omega],
        params=out_x[:, xl.params],
        bias=out_x[:, xl.bias],
        cov=out_q,
        nis=filtered.nis.copy(),
        rejected=filtered.rejected.copy(),
        innovations=filtered.innovations.copy(),
        logdet_s=None if filtered.logdet_s is None else filtered.logdet_s.copy(),
        residuals=_residuals(env, t, h, out_g, out_x[:, xl.bias], mounting),
        measurements=h,
        mounting=mounting,
        smoother_stopped_at=stopped,
        gyro_bias=None if xl.gyro_bias is None else out_x[:, xl.gyro_bias],
        gyro_nis=None if filtered.gyro_nis is None else filtered.gyro_nis.copy(),
        gyro_rejected=None if filtered.gyro_rejected is None else filtered.gyro_rejected.copy(),
        gyro_bias_walk=filtered.gyro_bias_walk,
        layout=layout,
    )


def _norm3(v: np.ndarray) -> float:
    return math.sqrt(float(v[0]) ** 2 + float(v[1]) ** 2 + float(v[2]) ** 2)


def _residuals(
    env: Environment,
    t: np.ndarray,
    h: np.ndarray,
    g: np.ndarray,
    bias: np.ndarray,
    mounting: np.ndarray | None = None,
) -> np.ndarray:
    """h − G(x) = h − gᵀH − Δ at every node (nT); h − R(μ)ᵀgᵀH − Δ with the mounting μ."""
    h_B = np.einsum("kji,kj->ki", g, field_at_grid(env, t))
    if mounting is not None:
        h_B = np.einsum("kji,kj->ki", rotvec_to_matrix(mounting), h_B)
    return h - h_B - bias


def ekf_smoother(
    model: MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    prior: Prior,
    noise: NoiseSettings,
) -> tuple[KalmanResult, KalmanResult]:
    """Filter (12) forwards, then smoother (13) backwards: (filtered, smoothed)."""
    filtered = ekf(model, env, t_grid, h, prior, noise)
    return filtered, smooth(model, env, filtered, noise)
