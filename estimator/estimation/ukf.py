"""Comparison method: filterpy's UnscentedKalmanFilter and its ``rts_smoother``.

Same model (:func:`estimator.dynamics.models.flow`, without the variational equations), same
measurement model G_n(x) = gᵀH(t_n) + Δ, same K_n, L_n and NIS gate as
:mod:`estimator.estimation.kalman`.

filterpy works on an n-vector (n = 6 + n_params + 3: 12, or 15 for the gyrostat (2) with
p then q); here it is the tangent state (δθ, ω, params, Δ) about a reference
attitude R_n kept outside filterpy (g = R_n exp(δθ)), scaled componentwise by the prior
standard deviations so that the covariance handed to its Cholesky factorization is O(1).
After each update the attitude part is reset into R_n (δθ = 0). The process function maps
node n to node n + 1 and re-expresses the attitude about R_{n+1}: the predicted reference
while filtering, the updated one in the smoother (so the smoother's residuals are taken in the
frame of the stored states). filterpy's ``dt`` argument carries the node index n.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from estimator.astro.frames import matrix_to_rotvec, rotvec_to_matrix
from estimator.dynamics.models import MotionModel, flow
from estimator.environment.grid import Environment
from estimator.estimation.kalman import (
    KalmanResult,
    NoiseSettings,
    Prior,
    _check_inputs,
    _reset_jacobian,
    _residuals,
    field_at_grid,
    layout_of,
)
from estimator.estimation.layout import StateLayout


class _TangentModel:
    """fx/hx of filterpy on the scaled tangent state about the references R_n."""

    def __init__(
        self,
        model: MotionModel,
        env: Environment,
        t_grid: np.ndarray,
        field: np.ndarray,
        scale: np.ndarray,
    ) -> None:
        self.model, self.env, self.t, self.field, self.scale = model, env, t_grid, field, scale
        self.layout = layout_of(model)  # of the tangent state
        self.refs = np.empty((len(t_grid), 3, 3))  # R_n: attitude of the δθ = 0 state
        self.targets = np.empty_like(self.refs)  # frame of the sigma points propagated to n
        self.node = 0  # node of the measurement being processed by hx

    def unscale(self, z: np.ndarray) -> np.ndarray:
        return z * self.scale

    def fx(self, z: np.ndarray, n: float) -> np.ndarray:
        """F_{n+1} of (11): the scaled state at node n about R_n → at n + 1 about targets[n+1]."""
        n = int(n)
        x = self.unscale(z)
        lay = self.layout
        g = self.refs[n] @ rotvec_to_matrix(x[lay.attitude])
        g1, w1, _ = flow(
            self.model, self.env, self.t[n], self.t[n + 1], g, x[lay.omega], x[lay.params],
            jacobian=False,
        )  # fmt: skip
        out = x.copy()
        out[lay.attitude] = matrix_to_rotvec(self.targets[n + 1].T @ g1)
        out[lay.omega] = w1
        return out / self.scale

    def hx(self, z: np.ndarray) -> np.ndarray:
        """G_n(x) = gᵀH(t_n) + Δ at the current node, g = targets[n] exp(δθ)."""
        x = self.unscale(z)
        g = self.targets[self.node] @ rotvec_to_matrix(x[self.layout.attitude])
        return g.T @ self.field[self.node] + x[self.layout.bias]


def ukf_smoother(
    model: MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    prior: Prior,
    noise: NoiseSettings,
    alpha: float = 1.0,
    beta: float = 2.0,
    kappa: float = 0.0,
) -> tuple[KalmanResult, KalmanResult]:
    """UKF forwards and filterpy's unscented RTS smoother backwards: (filtered, smoothed).

    Arguments as :func:`estimator.estimation.kalman.ekf` (a prior with a mounting or gyro-bias
    block is refused: ``ValueError``); ``alpha``, ``beta``, ``kappa`` are those of filterpy's
    ``MerweScaledSigmaPoints`` (the defaults keep every weight of the covariance non-negative).
    Measurements with NIS above ``noise.nis_gate`` are rejected as in
    :func:`estimator.estimation.kalman.ekf` (at most ``noise.max_rejected_run`` in a row).
    """
    if prior.mounting_cov is not None or prior.gyro_bias_cov is not None:
        raise ValueError("the UKF estimates no mounting and no gyro bias: use ekf for those")
    g0, omega0, params0, bias0, P0 = prior.g0, prior.omega0, prior.params0, prior.bias0, prior.p0
    t_grid, h = _check_inputs(model, t_grid, h, g0, omega0, params0, bias0, P0)
    field = field_at_grid(env, t_grid)
    p0 = 0.5 * (np.asarray(P0, dtype=float) + np.asarray(P0, dtype=float).T)
    scale = np.sqrt(np.diag(p0))
    if not np.all(scale > 0):
        raise ValueError("P0 must have a positive diagonal")
    inv_s = 1.0 / scale
    k_n = len(t_grid)
    tm = _TangentModel(model, env, t_grid, field, scale)
    lay = tm.layout
    n_st = lay.size
    points = MerweScaledSigmaPoints(n_st, alpha=alpha, beta=beta, kappa=kappa)
    ukf = UnscentedKalmanFilter(n_st, 3, 1.0, tm.hx, tm.fx, points)
    ukf.Q = noise.process_noise(model.n_params) * np.outer(inv_s, inv_s)
    ukf.R = noise.measurement_noise()
    x0 = np.zeros(n_st)
    x0[lay.omega], x0[lay.params], x0[lay.bias] = omega0, params0, bias0
    ukf.x = x0 * inv_s
    ukf.P = p0 * np.outer(inv_s, inv_s)

    xs = np.empty((k_n, n_st))
    ps = np.empty((k_n, n_st, n_st))
    nis = np.full(k_n, np.nan)
    rejected = np.zeros(k_n, dtype=bool)
    innov = np.full((k_n, 3), np.nan)
    tm.refs[0] = tm.targets[0] = np.asarray(g0, dtype=float)
    run = 0  # consecutive rejections
    for n in range(k_n):
        if n > 0:
            x = ukf.x * scale
            tm.targets[n], _, _ = flow(
                model, env, t_grid[n - 1], t_grid[n], tm.refs[n - 1], x[lay.omega],
                x[lay.params], False,
            )  # fmt: skip
            ukf.predict(dt=n - 1)
        else:
            ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)  # predict() does this for n > 0
        tm.node = n
        if np.all(np.isfinite(h[n])):
            x_prior, p_prior = ukf.x.copy(), ukf.P.copy()
            ukf.update(h[n])
            innov[n] = ukf.y
            nis[n] = float(ukf.y @ ukf.SI @ ukf.y)
            if nis[n] > noise.nis_gate and run < noise.max_rejected_run:
                rejected[n] = True
                run += 1
                ukf.x, ukf.P = x_prior, p_prior
            else:
                run = 0
        x = ukf.x * scale
        tm.refs[n] = tm.targets[n] @ rotvec_to_matrix(x[lay.attitude])
        reset = _reset_jacobian(x[lay.attitude], lay) * np.outer(inv_s, scale)  # scaled coordinates
        ukf.x[lay.attitude] = 0.0
        ukf.P = reset @ ukf.P @ reset.T
        ukf.P = 0.5 * (ukf.P + ukf.P.T)
        xs[n], ps[n] = ukf.x, ukf.P

    filtered = _result(env, t_grid, h, tm.refs, xs, ps, scale, lay, nis, rejected, innov)
    tm.targets = tm.refs
    sx, sp, _ = ukf.rts_smoother(xs, ps, dts=np.arange(k_n))
    sp = 0.5 * (sp + np.swapaxes(sp, 1, 2))
    smoothed = _result(env, t_grid, h, tm.refs, sx, sp, scale, lay, nis, rejected, innov)
    return filtered, smoothed


def _result(
    env: Environment,
    t: np.ndarray,
    h: np.ndarray,
    refs: np.ndarray,
    xs: np.ndarray,
    ps: np.ndarray,
    scale: np.ndarray,
    layout: StateLayout,
    nis: np.ndarray,
    rejected: np.ndarray,
    innov: np.ndarray,
) -> KalmanResult:
    """KalmanResult from filterpy's scaled tangent states about the references ``refs``."""
    x = xs * scale
    th = layout.attitude
    g = refs @ rotvec_to_matrix(x[:, th])
    reset = np.stack([_reset_jacobian(d, layout) for d in x[:, th]])
    cov = ps * np.outer(scale, scale)
    cov = reset @ cov @ np.swapaxes(reset, 1, 2)
    return KalmanResult(
        t=t.copy(),
        g=g,
        omega=x[:, layout.omega].copy(),
        params=x[:, layout.params].copy(),
        bias=x[:, layout.bias].copy(),
        cov=0.5 * (cov + np.swapaxes(cov, 1, 2)),
        nis=nis.copy(),
        rejected=rejected.copy(),
        innovations=innov.copy(),
        residuals=_residuals(env, t, h, g, x[:, layout.bias]),
        measurements=h,
        layout=layout,
    )
