"""Least squares (7) of Glotov & Sazonov (2010), docs/method.md §6.

The motion is a solution of the model's equations ((2) with the gyrostat, (3) without) fixed by
z = (attitude at t0, ω(t0), parameters); the pseudo-measurements (6) h⁽ⁿ⁾ are fitted by
ĥ(t_n) = g(t_n)ᵀ H(t_n) + Δ with the constant biases Δ eliminated analytically:

    Φ(z) = Σ_i { Σ_n [h_i⁽ⁿ⁾ − ĥ_i(t_n)]² − (N+1) Δ_i² },  Δ_i = mean_n [h_i⁽ⁿ⁾ − ĥ_i(t_n)]   (7)

Minimisation: Gauss–Newton with Levenberg–Marquardt damping. The attitude increment is
multiplicative, g0 ← g0·exp([δθ]×) (body-frame right perturbation), so the angles (γg, δg, βg)
and their singularity at βg = ±90° never enter the iteration; they are reported at the end.
Derivatives are analytic: ∂ĥ_n/∂δθ_n = [ĥ_n]×, and ∂δθ_n/∂z comes from the variational
equations (the step Jacobians of ``models.propagate`` chained). Accuracy (paper, §3):
K_z = σ² C⁻¹, σ² = Φ(z*)/(3N − dim z), C the Gauss–Newton normal matrix of the
bias-eliminated problem at z*.

With no prior attitude, ``coarse_search`` builds candidates from the first pseudo-measurement
and its time derivative: the attitude that maps h(t0) onto H(t0) up to a rotation ψ about the
field, and the rate whose component across h follows from ḣ = h × ω + gᵀ(Ḣ + ωe × H), leaving
ψ and the rate component along h to a grid; ``solve`` refines the best candidates by
Gauss–Newton on windows of growing length and finally over the whole interval.

Beyond the paper, ``gauss_newton(..., mounting=, mounting_sd=)`` also fits the magnetometer
mounting error μ, with the prior N(0, σ_m² I) added to the cost and the normal equations in
the residuals' scale (the MAP estimate; docs/estimate.md, *The magnetometer mounting*).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt

from estimator.astro.constants import OMEGA_EARTH
from estimator.astro.frames import (
    angles_from_matrix,
    matrix_to_rotvec,
    rotation_between,
    rotvec_to_matrix,
    skew,
)
from estimator.dynamics import models
from estimator.estimation.layout import StateLayout

if TYPE_CHECKING:
    from estimator.environment.grid import Environment

_EZ = np.array([0.0, 0.0, 1.0])
#: A fit from the coarse search whose residual σ exceeds this angle of the median |h| (rad)
#: sits in a wrong minimum (drawn flights: 24–27° there, 0.2–0.3° in the right one, before
#: the mounting fit): the search is repeated wider (``solve``).
WRONG_MINIMUM_ANGLE = np.radians(2.0)
#: The wider search: ḣ(t0) perturbed across h by ± this share of |ḣ(t0)| (a 3×3 grid), and
#: this many candidates kept.
WIDE_H_DOT_SPREAD = 0.3
WIDE_KEEP = 12
#: The continuation's windows grow ×2; where the best σ on the longer window exceeds this
#: multiple of the last accepted one, the start carried over the new part fell into another
#: minimum (drawn 18–22 h flights: 36 nT over 10.7 h, 10,800 nT over 20.8 h), and the step
#: is retried shorter, its factor square-rooted, down to MIN_GROWTH.
SIGMA_JUMP = 2.0
MIN_GROWTH = 1.1
#: A wrong minimum after the wide search: the continuation runs again from a first window of
#: this share of ``first_window_s`` (a large gyrostatic moment turns ω within 20 min, while
#: the parameters are still fixed at zero there: drawn flight 1072, 120° → 0.1°).
RETRY_FIRST_WINDOW = 0.5


@dataclass(frozen=True)
class LsqResult:
    """Least-squares solution z* of (7) and what goes with it.

    ``g0``, ``omega0``, ``params``: attitude (body → Greenwich), ω (rad/s) at t0 and model
    parameters (p m/kg, then q s⁻¹ for the gyrostat); ``bias`` Δ* (nT); ``angles0`` = (γg, δg,
    βg)(t0) rad with ``angles0_std``; ``cov`` = K_z on (δθ0, ω0, params) (δθ rad, body frame),
    ``cov_bias`` the joint covariance of (z, Δ); ``sigma`` (nT); ``phi`` = Φ(z*) (nT²).
    Along the grid: ``g`` (K,3,3), ``omega`` (K,3), ``model_field`` ĥ (K,3),
    ``residuals`` h − ĥ − Δ (K,3), ``jacobians`` ∂(δθ_n, ω_n, params)/∂z (K,D,D).
    ``mounting``: the rotation vector μ (rad) of the magnetometer mounting error when it was
    estimated (h_B = exp([μ]×) h), with ``mounting_cov`` (3, 3) and ``mounting_cross`` the
    covariance of (z, Δ) with μ (D+3, 3); ``cov``/``cov_bias`` are then the marginals over μ,
    and ``model_field``/``residuals`` in the corrected frame. With a mounting prior
    N(0, σ_m² I) (``gauss_newton(..., mounting_sd=σ_m)``) μ is the MAP estimate and these
    covariances, times ``inflation``, the posterior ones.
    ``inflation`` ≥ 1: the variance factor 1 + 2 Σ_k w_k ρ_k (Bartlett weights, lags ≤ 20) of
    the residuals' autocorrelation ρ_k, since the pseudo-measurements (6) are smoothed and so
    correlated; K_z itself is the paper's σ² C⁻¹ (white errors), ``inflation``·K_z is honest.
    """

    t: np.ndarray
    g0: np.ndarray
    omega0: np.ndarray
    params: np.ndarray
    bias: np.ndarray
    angles0: np.ndarray
    angles0_std: np.ndarray
    cov: np.ndarray
    cov_bias: np.ndarray
    sigma: float
    phi: float
    iterations: int
    converged: bool
    g: np.ndarray
    omega: np.ndarray
    model_field: np.ndarray
    residuals: np.ndarray
    jacobians: np.ndarray
    inflation: float
    mounting: np.ndarray | None = None
    mounting_cov: np.ndarray | None = None
    mounting_cross: np.ndarray | None = None

    @property
    def dim(self) -> int:
        """dim z."""
        return self.cov.shape[0]

    @property
    def layout(self) -> StateLayout:
        """The layout of (z, Δ) = (δθ_0, ω_0, params, Δ) in ``cov_bias`` (and of z in ``cov``)."""
        return StateLayout(len(self.params))


def trajectory(
    model: models.MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    g0: npt.ArrayLike,
    omega0: npt.ArrayLike,
    params: npt.ArrayLike,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Propagate and chain the step Jacobians: g (K,3,3), ω (K,3), J_n = ∂x_n/∂x_0 (K,D,D)."""
    g, omega, phis = models.propagate(model, env, t_grid, g0, omega0, params)
    dim = phis.shape[-1]
    jac = np.empty((len(t_grid), dim, dim))
    jac[0] = np.eye(dim)
    with np.errstate(over="ignore", invalid="ignore"):  # inf: judged by the caller (_finite)
        for k in range(1, len(t_grid)):
            jac[k] = phis[k - 1] @ jac[k - 1]
    return g, omega, jac


def model_field(env: Environment, t_grid: np.ndarray, g: np.ndarray) -> np.ndarray:
    """ĥ(t_n) = g(t_n)ᵀ H(t_n): the model field in the body frame, nT (K,3)."""
    return np.einsum("kji,kj->ki", g, env.field[env.nodes(t_grid, "t_grid")])


def misfit(
    model: models.MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: npt.ArrayLike,
    g0: np.ndarray,
    omega0: np.ndarray,
    params: np.ndarray,
    eliminate_bias: bool = True,
) -> float:
    """Φ of (7) (``eliminate_bias``) or the plain sum of squares Σ|h − ĥ|², nT²."""
    g, _, _ = models.propagate(model, env, t_grid, g0, omega0, params, jacobian=False)
    r = np.asarray(h) - model_field(env, t_grid, g)
    if eliminate_bias:
        r = r - r.mean(axis=0)
    return float(np.sum(r**2))


class Linearization(NamedTuple):
    """The trajectory of z and the linearized residuals of (7) about it."""

    g: np.ndarray  #: (K,3,3) attitude along the grid
    omega: np.ndarray  #: (K,3) rad/s
    jac: np.ndarray  #: (K,D,D) ∂(δθ_n, ω_n, params)/∂z
    hhat: np.ndarray  #: (K,3) model field ĥ = gᵀH, nT
    residuals: np.ndarray  #: (K,3) h − ĥ (Δ not removed), nT
    design: np.ndarray  #: (K,3,D) ∂ĥ_n/∂z


def _linearize(
    model: models.MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: npt.ArrayLike,
    g0: np.ndarray,
    omega0: np.ndarray,
    params: np.ndarray,
) -> Linearization:
    g, omega, jac = trajectory(model, env, t_grid, g0, omega0, params)
    hhat = model_field(env, t_grid, g)
    a = np.einsum("kij,kjl->kil", skew(hhat), jac[:, :3, :])  # ∂ĥ_n/∂z, (K,3,D)
    return Linearization(g, omega, jac, hhat, np.asarray(h) - hhat, a)


def _linearize_mounted(
    model: models.MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: npt.ArrayLike,
    g0: np.ndarray,
    omega0: np.ndarray,
    params: np.ndarray,
    mounting_rotvec: np.ndarray,
) -> Linearization:
    """As :func:`_linearize` with the measurements turned by the mounting μ, h' = exp([μ]×) h;
    the design gets ∂ĥ-equivalent columns [h']× for μ (left perturbation of exp([μ]×))."""
    hb = np.asarray(h) @ rotvec_to_matrix(mounting_rotvec).T
    lin = _linearize(model, env, t_grid, hb, g0, omega0, params)
    return lin._replace(design=np.concatenate([lin.design, skew(hb)], axis=-1))


class DivergedFitError(ValueError):
    """The least squares (7) cannot start: the Jacobians of the motion from the start overflow."""


def _finite(state: Linearization) -> bool:
    """The linearization holds only finite residuals, Jacobians and design rows."""
    return all(np.isfinite(x).all() for x in (state.residuals, state.jac, state.design))


def _phi(r: np.ndarray) -> float:
    return float(np.sum((r - r.mean(axis=0)) ** 2))


def _apply(
    g0: np.ndarray, omega0: np.ndarray, params: np.ndarray, dz: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The state moved by the correction dz = (δθ, δω, δparams): g0 exp([δθ]×), ω0 + δω, …"""
    z = StateLayout(params.size)
    return (
        g0 @ rotvec_to_matrix(dz[z.attitude]),
        omega0 + dz[z.omega],
        params + dz[z.params],
    )


def gauss_newton(
    model: models.MotionModel,
    env: Environment,
    t_grid: npt.ArrayLike,
    h: npt.ArrayLike,
    g0: npt.ArrayLike,
    omega0: npt.ArrayLike,
    params: npt.ArrayLike,
    fit_params: bool = True,
    max_iter: int = 50,
    ftol: float = 1e-9,
    xtol: float = 1e-3,
    callback: Callable[[int, float], None] | None = None,
    mounting: np.ndarray | None = None,
    mounting_sd: float | None = None,
) -> LsqResult:
    """Minimise (7) from (g0, ω0, params) by Gauss–Newton with Levenberg–Marquardt damping.

    ``t_grid`` seconds since env.t0 (on the environment grid), ``h`` (K,3) pseudo-measurements.
    Converged when the relative decrease of Φ is below ``ftol`` and every step component is
    below ``xtol`` standard deviations (or no damped step decreases Φ any more).
    ``fit_params=False`` keeps the parameters fixed (the early, short-window stages).
    ``mounting`` (a start μ, rad): also fit the magnetometer mounting error, z + (μ) (with
    ``fit_params``; docs/estimate.md, *The magnetometer mounting*; beyond the paper);
    ``mounting_sd`` (σ_m rad, > 0): with the prior μ ~ N(0, σ_m² I), i.e. the MAP estimate,
    minimising Φ + w |μ|² with w = inflation·σ²/σ_m² (:func:`mounting_weight`, re-evaluated at
    every iterate from its residuals); None: no prior.
    """
    t_grid = np.asarray(t_grid, dtype=float)
    h = np.asarray(h, dtype=float)
    g0, omega0, params = np.asarray(g0, float), np.asarray(omega0, float), np.asarray(params, float)
    mounting_rotvec = None if mounting is None else np.asarray(mounting, dtype=float)
    if mounting_rotvec is not None and not fit_params:
        raise ValueError("the mounting is fitted only with the parameters (fit_params=True)")
    if mounting_sd is not None and (mounting_rotvec is None or not mounting_sd > 0):
        raise ValueError(f"mounting_sd {mounting_sd!r}: expected > 0 rad, with a start mounting")
    n_dim = StateLayout(params.size).dynamics.stop  # dim z
    n_free = 6 + (params.size if fit_params else 0) + (0 if mounting_rotvec is None else 3)
    n_dof = max(3 * (len(t_grid) - 1) - n_free, 1)
    damping = 1e-3
    converged = False

    def linearize(
        g0: np.ndarray, omega0: np.ndarray, params: np.ndarray, mounting_rotvec: np.ndarray | None
    ) -> Linearization:
        if mounting_rotvec is None:
            return _linearize(model, env, t_grid, h, g0, omega0, params)
        return _linearize_mounted(model, env, t_grid, h, g0, omega0, params, mounting_rotvec)

    def apply(
        g0: np.ndarray,
        omega0: np.ndarray,
        params: np.ndarray,
        mounting_rotvec: np.ndarray | None,
        dz: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        z = _apply(g0, omega0, params, dz[:n_dim])
        if mounting_rotvec is None:
            return (*z, None)
        return (
            *z,
            matrix_to_rotvec(rotvec_to_matrix(dz[n_dim:]) @ rotvec_to_matrix(mounting_rotvec)),
        )

    def weight(state: Linearization) -> float:
        """w of the mounting prior at this iterate (0 without a prior)."""
        if mounting_sd is None:
            return 0.0
        return mounting_weight(state.residuals, _phi(state.residuals), n_dof, mounting_sd)

    def prior_cost(w: float, mounting_rotvec: np.ndarray | None) -> float:
        return 0.0 if mounting_rotvec is None else w * float(mounting_rotvec @ mounting_rotvec)

    state = linearize(g0, omega0, params, mounting_rotvec)
    if not _finite(state):
        raise DivergedFitError(
            f"least squares (7) over {t_grid[-1] - t_grid[0]:.0f} s: the motion from this start "
            "has non-finite sensitivities ∂x_n/∂z (overflow)"
        )
    phi = _phi(state.residuals)
    iterations = 0
    for iterations in range(1, max_iter + 1):
        r, a = state.residuals, state.design
        rc = (r - r.mean(axis=0)).reshape(-1)
        ac = (a - a.mean(axis=0)).reshape(-1, a.shape[-1])[:, :n_free]
        w = weight(state)
        normal = ac.T @ ac
        grad = ac.T @ rc
        if mounting_rotvec is not None:
            # the prior's rows: w (μ + δμ) ≈ 0 (δμ left-composed: ∂|μ|²/∂δμ = 2μ)
            normal[n_dim:, n_dim:] += w * np.eye(3)
            grad[n_dim:] -= w * mounting_rotvec
        cost = phi + prior_cost(w, mounting_rotvec)
        scale = np.sqrt(np.maximum(np.diag(normal), 1e-300))
        ns = normal / np.outer(scale, scale)
        gs = grad / scale
        while True:
            dz = np.zeros(a.shape[-1])
            dz[:n_free] = np.linalg.solve(ns + damping * np.eye(n_free), gs) / scale
            trial_z = apply(g0, omega0, params, mounting_rotvec, dz)
            trial = linearize(*trial_z)
            trial_phi = _phi(trial.residuals)
            trial_cost = trial_phi + prior_cost(w, trial_z[3])
            # a trial whose Jacobians overflow (a motion far from the data: fast, or driven by
            # a huge p or q) is no descent, whatever its Φ: its normal matrix is not finite
            if np.isfinite(trial_cost) and trial_cost <= cost and _finite(trial):
                damping = max(damping / 5.0, 1e-9)
                break
            damping *= 10.0
            if damping > 1e10:  # no descent left: Φ is at its minimum to rounding
                break
        if damping > 1e10:
            converged = True
            break
        decrease = (cost - trial_cost) / max(cost, 1e-300)
        (g0, omega0, params, mounting_rotvec), state, phi = trial_z, trial, trial_phi
        std = np.sqrt(phi / n_dof * np.diag(spd_inverse(ns))) / scale
        if callback is not None:
            callback(iterations, phi)
        if decrease < ftol and np.max(np.abs(dz[:n_free]) / std) < xtol:
            converged = True
            break
    prior = np.zeros(n_free)
    if mounting_rotvec is not None:
        prior[n_dim:] = weight(state)
    res = _result(t_grid, h, g0, omega0, params, state, phi, iterations, converged, n_free, prior)
    if mounting_rotvec is None:
        return res
    return _marginal_over_mounting(res, mounting_rotvec, n_dim)


#: Smallest eigenvalue kept in :func:`spd_inverse`, relative to the largest (of the
#: Jacobi-scaled matrix): a direction the data leave unresolved to rounding gets the variance
#: of this much information, large and finite, not rounding noise of either sign.
EIGEN_FLOOR = 1e-12


def spd_inverse(m: np.ndarray) -> np.ndarray:
    """The inverse of a symmetric positive semidefinite normal matrix ``m`` (n, n), itself
    symmetric positive definite: Jacobi-scaled (the parameters' units, rad to nT, span many
    decades), inverted by eigen-decomposition with the eigenvalues floored at EIGEN_FLOOR of
    the largest. (``np.linalg.inv`` of the unscaled matrix of a day-long fit gave negative
    variances.)"""
    d = np.sqrt(np.maximum(np.diag(m), 1e-300))
    lam, v = np.linalg.eigh(m / np.outer(d, d))
    lam = np.maximum(lam, EIGEN_FLOOR * max(float(lam[-1]), 1e-300))
    inv = (v / lam) @ v.T
    return inv / np.outer(d, d)


def mounting_weight(residuals: np.ndarray, phi: float, n_dof: int, mounting_sd: float) -> float:
    """w = inflation·σ²/σ_m² of the mounting prior in the least-squares scale (nT²/rad²): the
    prior's information 1/σ_m² against the data's C/(inflation·σ²), σ² = Φ/n_dof and the
    inflation of the residuals' correlation (:func:`correlation_inflation`), so that
    inflation·σ²·(C + w I)⁻¹ is the posterior covariance."""
    sigma2 = phi / max(n_dof, 1)
    r = residuals - residuals.mean(axis=0)
    return correlation_inflation(r) * sigma2 / mounting_sd**2


def _marginal_over_mounting(res: LsqResult, mounting_rotvec: np.ndarray, n_dim: int) -> LsqResult:
    """The result of a fit with μ: (z, Δ) covariances without the μ rows (their marginal)."""
    keep = np.r_[0:n_dim, n_dim + 3 : n_dim + 6]
    cov_bias = res.cov_bias[np.ix_(keep, keep)]
    m = slice(n_dim, n_dim + 3)
    d_angles = _angle_jacobian(res.g0)
    cov = cov_bias[:n_dim, :n_dim]
    th = res.layout.attitude
    std = np.sqrt(np.maximum(np.diag(d_angles @ cov[th, th] @ d_angles.T), 0.0))
    return replace(
        res,
        cov=cov,
        cov_bias=cov_bias,
        angles0_std=std,
        mounting=mounting_rotvec,
        mounting_cov=res.cov_bias[m, m],
        mounting_cross=res.cov_bias[keep, m],
    )


def _result(
    t_grid: np.ndarray,
    h: np.ndarray,
    g0: np.ndarray,
    omega0: np.ndarray,
    params: np.ndarray,
    state: Linearization,
    phi: float,
    iterations: int,
    converged: bool,
    n_free: int,
    prior: np.ndarray | None = None,
) -> LsqResult:
    g, omega, jac, hhat, r, a = (
        state.g,
        state.omega,
        state.jac,
        state.hhat,
        state.residuals,
        state.design,
    )
    k, dim = len(t_grid), a.shape[-1]
    bias = r.mean(axis=0)
    n_dof = 3 * (k - 1) - n_free  # 3N − dim z
    sigma2 = phi / max(n_dof, 1)
    # joint normal matrix of h ≈ ĥ(z) + Δ over (z_free, Δ); its z-block inverse is C⁻¹ of (7)
    af = a[:, :, :n_free]
    m = np.zeros((n_free + 3, n_free + 3))
    m[:n_free, :n_free] = np.einsum("kia,kib->ab", af, af)
    m[:n_free, n_free:] = af.sum(axis=0).T
    m[n_free:, :n_free] = af.sum(axis=0)
    m[n_free:, n_free:] = k * np.eye(3)
    if prior is not None:  # the prior's information, in the same scale (mounting_weight)
        m[:n_free, :n_free] += np.diag(prior)
    cov_free = sigma2 * spd_inverse(m)
    cov_bias = np.zeros((dim + 3, dim + 3))
    idx = np.r_[np.arange(n_free), dim + np.arange(3)]
    cov_bias[np.ix_(idx, idx)] = cov_free
    cov = cov_bias[:dim, :dim]
    angles0 = np.array(angles_from_matrix(g0))
    d_angles = _angle_jacobian(g0)
    th = StateLayout(params.size).attitude
    angles0_std = np.sqrt(np.maximum(np.diag(d_angles @ cov[th, th] @ d_angles.T), 0.0))
    return LsqResult(
        t=t_grid,
        g0=g0,
        omega0=omega0,
        params=params,
        bias=bias,
        angles0=angles0,
        angles0_std=angles0_std,
        cov=cov,
        cov_bias=cov_bias,
        sigma=float(np.sqrt(sigma2)),
        phi=phi,
        iterations=iterations,
        converged=bool(converged),
        g=g,
        omega=omega,
        model_field=hhat,
        residuals=r - bias,
        jacobians=jac,
        inflation=correlation_inflation(r - bias),
    )


def correlation_inflation(residuals: np.ndarray, max_lag: int = 20) -> float:
    """Variance inflation 1 + 2 Σ_{k=1..L} (1 − k/(L+1)) ρ_k of correlated residuals (K,3),
    averaged over the components, never below 1."""
    r = residuals - residuals.mean(axis=0)
    lags = min(max_lag, len(r) // 5)
    if lags < 1:
        return 1.0
    denom = np.sum(r * r, axis=0)
    rho = np.array([np.sum(r[:-k] * r[k:], axis=0) / denom for k in range(1, lags + 1)])
    weights = 1.0 - np.arange(1, lags + 1) / (lags + 1)
    return float(max(1.0, np.mean(1.0 + 2.0 * weights @ rho)))


def _angle_jacobian(g0: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """∂(γg, δg, βg)/∂δθ at g0 (central differences of the closed-form angles)."""
    base = np.array(angles_from_matrix(g0))
    out = np.empty((3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        plus = np.array(angles_from_matrix(g0 @ rotvec_to_matrix(d)))
        minus = np.array(angles_from_matrix(g0 @ rotvec_to_matrix(-d)))
        out[:, j] = np.angle(np.exp(1j * (plus - base))) - np.angle(np.exp(1j * (minus - base)))
    return out / (2 * eps)


def coarse_search(
    model: models.MotionModel,
    env: Environment,
    t_grid: npt.ArrayLike,
    h: npt.ArrayLike,
    h_dot0: np.ndarray,
    window_s: float = 600.0,
    n_psi: int = 36,
    n_along: int = 41,
    omega_max: float = 0.01,
    keep: int = 6,
    h_dot_spread: float = 0.0,
) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """Candidate (misfit, g0, ω0) with no prior attitude, best first (see the module docstring).

    h (K,3) pseudo-measurements on t_grid, h_dot0 (3,) their time derivative at t_grid[0]
    (nT/s, e.g. from the Fourier series); the misfit is Σ|h − ĥ|² over the first ``window_s``.
    ``h_dot_spread`` > 0: also ḣ(t0) ± that share of |ḣ(t0)| in the two directions across h
    (3×3 values; the series' derivative at the interval's edge can be off by tens of %).
    """
    h = np.asarray(h, dtype=float)
    h_dot0 = np.asarray(h_dot0, dtype=float)
    if h_dot_spread > 0:
        u = h[0] / np.linalg.norm(h[0])
        e1 = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        step = h_dot_spread * np.linalg.norm(h_dot0)
        scored = []
        for coef_1 in (-1.0, 0.0, 1.0):
            for coef_2 in (-1.0, 0.0, 1.0):
                h_dot = h_dot0 + step * (coef_1 * e1 + coef_2 * e2)
                scored += coarse_search(
                    model, env, t_grid, h, h_dot, window_s, n_psi, n_along, omega_max, keep
                )
        scored.sort(key=lambda c: c[0])
        return scored[:keep]
    t_grid = np.asarray(t_grid, dtype=float)
    h = np.asarray(h, dtype=float)
    j0 = env.index(t_grid[0], "t_grid")
    field = env.field[j0]
    field_dot = (env.field[min(j0 + 1, len(env.field) - 1)] - env.field[max(j0 - 1, 0)]) / (
        env.dt * (min(j0 + 1, len(env.field) - 1) - max(j0 - 1, 0))
    )
    h0 = h[0]
    h_unit, field_unit = h0 / np.linalg.norm(h0), field / np.linalg.norm(field)
    base = rotation_between(h_unit, field_unit)  # base @ h_unit = field_unit
    window = t_grid[t_grid <= t_grid[0] + window_s]
    hw = h[: len(window)]
    params = np.zeros(model.n_params)
    scored = []
    for psi in np.linspace(0.0, 2 * np.pi, n_psi, endpoint=False):
        g0 = rotvec_to_matrix(psi * field_unit) @ base
        h_cross_omega = h_dot0 - g0.T @ (field_dot + OMEGA_EARTH * np.cross(_EZ, field))
        omega_perp = np.cross(h_cross_omega, h0) / (h0 @ h0)
        for along in np.linspace(-omega_max, omega_max, n_along):
            omega0 = omega_perp + along * h_unit
            phi = misfit(model, env, window, hw, g0, omega0, params, eliminate_bias=False)
            scored.append((phi, g0, omega0))
    scored.sort(key=lambda c: c[0])
    return scored[:keep]


def solve(
    model: models.MotionModel,
    env: Environment,
    t_grid: npt.ArrayLike,
    h: npt.ArrayLike,
    h_dot0: npt.ArrayLike | None = None,
    g0: npt.ArrayLike | None = None,
    omega0: npt.ArrayLike | None = None,
    params0: npt.ArrayLike | None = None,
    first_window_s: float = 1200.0,
    progress: Callable[[str], None] | None = None,
    mounting_sd: float = 0.0,
) -> LsqResult:
    """Least squares (7) over the whole grid, with a coarse search when g0 is not given.

    Without g0 (then h_dot0 is required) the best ``coarse_search`` candidates are refined by
    Gauss–Newton on windows from t0 of ``first_window_s``, doubling while shorter than the
    interval (attitude and rate only on the first), halving the candidates each time; the
    survivors are carried through the whole interval with all of z free, the smallest Φ wins.
    With g0 the same continuation runs from that single candidate. A result of the coarse
    search with σ above WRONG_MINIMUM_ANGLE of the median |h| is a wrong minimum: the search
    runs again with ḣ(t0) spread (WIDE_H_DOT_SPREAD) and WIDE_KEEP candidates, and the smaller
    Φ of the two wins; if that is still a wrong minimum, the continuation of the first
    candidates runs once more from a first window RETRY_FIRST_WINDOW as long, and again the
    smaller Φ wins.

    ``mounting_sd`` (σ_m rad) > 0: the magnetometer mounting μ is fitted with its prior
    N(0, σ_m² I) on every window where the parameters are (``gauss_newton``), so that the
    result carries μ: a mis-mounted sensor's motion is no solution of the model, and a window
    of hours fitted without μ drifts to a wrong minimum (docs/estimate.md, *The magnetometer
    mounting*).
    """
    t_grid = np.asarray(t_grid, dtype=float)
    h = np.asarray(h, dtype=float)
    params = np.zeros(model.n_params) if params0 is None else np.asarray(params0, float)
    if g0 is None:
        if h_dot0 is None:
            raise ValueError("without an initial attitude g0, h_dot0 is required")
        candidates = [
            (c[1], c[2]) for c in coarse_search(model, env, t_grid, h, np.asarray(h_dot0))
        ]
        best = _continuation(
            model, env, t_grid, h, candidates, params, first_window_s, progress, mounting_sd
        )
        wrong = WRONG_MINIMUM_ANGLE * float(np.median(np.linalg.norm(h, axis=1)))
        if best.sigma > wrong:
            wide = coarse_search(
                model, env, t_grid, h, np.asarray(h_dot0), keep=WIDE_KEEP,
                h_dot_spread=WIDE_H_DOT_SPREAD,
            )  # fmt: skip
            again = _continuation(
                model, env, t_grid, h, [(c[1], c[2]) for c in wide], params, first_window_s,
                progress, mounting_sd,
            )  # fmt: skip
            best = again if again.phi < best.phi else best
        if best.sigma > wrong and RETRY_FIRST_WINDOW < 1.0:
            again = _continuation(
                model, env, t_grid, h, candidates, params, RETRY_FIRST_WINDOW * first_window_s,
                progress, mounting_sd,
            )  # fmt: skip
            best = again if again.phi < best.phi else best
        return best
    w0 = np.zeros(3) if omega0 is None else np.asarray(omega0, float)
    return _continuation(
        model, env, t_grid, h, [(np.asarray(g0, float), w0)], params, first_window_s, progress,
        mounting_sd,
    )  # fmt: skip


def _continuation(
    model: models.MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    candidates: list[tuple[np.ndarray, np.ndarray]],
    params: np.ndarray,
    first_window_s: float,
    progress: Callable[[str], None] | None,
    mounting_sd: float = 0.0,
) -> LsqResult:
    """Gauss–Newton on windows from t0 of ``first_window_s``, doubling (a step whose σ jumps
    beyond SIGMA_JUMP × the last is retried shorter), halving the candidates each time, then
    the survivors over the whole interval: the smallest Φ (``solve``). With
    ``mounting_sd`` > 0 each candidate carries its μ from the second window on (the first keeps
    the parameters fixed, and μ is fitted only with them)."""
    span = t_grid[-1] - t_grid[0]
    fit_params = False  # the parameters stay fixed on the first, shortest window
    window = first_window_s
    mounted = mounting_sd > 0
    starts = [(g, w, np.zeros(3)) for g, w in candidates]

    def fit(
        sub: slice | np.ndarray, g: np.ndarray, w: np.ndarray, mounting_rotvec: np.ndarray
    ) -> LsqResult:
        with_mounting = mounted and fit_params
        return gauss_newton(
            model, env, t_grid[sub], h[sub], g, w, params, fit_params,
            mounting=mounting_rotvec if with_mounting else None,
            mounting_sd=mounting_sd if with_mounting else None,
        )  # fmt: skip

    growth, done_window, done_sigma = 2.0, 0.0, np.inf
    while True:
        final = window >= span
        sub = slice(None) if final else t_grid <= t_grid[0] + window
        if final:
            fit_params = True
        refined = []
        for cg, cw, c_mounting in starts:
            try:
                res = fit(sub, cg, cw, c_mounting)
            except DivergedFitError:  # this start, carried over the window, overflows
                continue
            mounting_rotvec = c_mounting if res.mounting is None else res.mounting
            refined.append((res.sigma, res.g0, res.omega0, mounting_rotvec, res.params, res))
        if not refined:
            if done_window > 0 and growth > MIN_GROWTH:  # a shorter step from the last window
                growth = float(np.sqrt(growth))
                window = done_window * growth
                continue
            after = f" (after a fit over {done_window / 3600:.2f} h)" if done_window else ""
            raise DivergedFitError(
                f"least squares (7): the motion from every start has non-finite Jacobians "
                f"(overflow) over {min(window, span) / 3600:.2f} h of the {span / 3600:.2f} h "
                f"segment{after}: the model does not follow the data that long; choose a "
                "shorter segment (--start/--end)"
            )
        refined.sort(key=lambda c: c[0])
        if refined[0][0] > SIGMA_JUMP * done_sigma and growth > MIN_GROWTH:
            # the start, carried far beyond the fitted window, fell into another minimum
            growth = float(np.sqrt(growth))
            window = done_window * growth
            continue
        if final:
            return min((c[5] for c in refined), key=lambda r: r.phi)
        starts = [(c[1], c[2], c[3]) for c in refined[: max(1, len(refined) // 2)]]
        params = refined[0][4]
        if fit_params:  # the first window's σ (parameters fixed) is no reference
            done_sigma = refined[0][0]
        done_window = window
        fit_params = True
        if progress is not None:
            progress(f"least squares: {window / 60:.0f} min window, σ = {refined[0][0]:.0f} nT")
        window *= growth
