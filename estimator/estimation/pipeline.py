"""The reconstruction pipeline (docs/method.md §5–§7, §2, §10): magnetometer samples → motion → (1).

Pure functions, no I/O. :func:`reconstruct` runs named steps:

1. ``_pseudo``: sensor → body rotation (``spacecraft.sensor_to_body``) and the
   pseudo-measurements (6) on t_n = t0 + n·step (:mod:`estimator.estimation.pseudo`);
2. the environment along the orbit (``build_environment`` with dt = step/6, so every grid
   step is three RK4 steps of 2·dt);
3. ``_initial_state`` (the :class:`Prior` of the filter):
   * uncontrolled flight: least squares (7) of model (2) with no prior attitude (coarse search,
     then Gauss–Newton), dim z = 12, with the magnetometer mounting μ and its prior
     N(0, σ_m² I) from the second window of the continuation on (``lsq.solve(...,
     mounting_sd=)``, the MAP estimate; the pseudo-measurements are turned by μ before the
     filter); the filter runs the gyrostat (2) (15-state) when the fit
     finds a significant q (some |q_i| > 3σ_i) and model (3) (q = 0, 12-state) otherwise;
     x̂0 = (z*, Δ*), P0 = the joint covariance of (z*, Δ*) (without q for (3));
   * orbital (4), solar (5), orbital-pd (and generic on a controlled flight): the nominal
     orientation (orbital g = Oᵀ a_nom, ω = ω0·u; solar Ox2 along the Sun) turned by the
     rotation ψ about the free axis that best fits the first 30 min, P0 large on that axis;
     generic on an uncontrolled flight: least squares with constant ε, dim z = 9;
4. ``_estimate``: ``method`` ``ekf`` — filter (12) + smoother (13)
   (:mod:`estimator.estimation.kalman`); ``ukf`` — filterpy's UKF + unscented RTS
   (:mod:`estimator.estimation.ukf`); ``lsq`` — least squares only (uncontrolled: the paper's
   §3 form, model (2) with q, dim z = 12), the state along the grid with covariance J_n K J_nᵀ.
   Its steps: the states beyond the paper's on controlled flight (wheel momentum, the
   aerodynamic p: :mod:`estimator.estimation.augment`); the noise policy
   (``Options.noise_policy``, :mod:`estimator.estimation.noise_policy`): ``tuned`` (default)
   chooses K_n and L_n by the innovation likelihood (:mod:`estimator.estimation.tuning`,
   docs/method.md §10.8) and, for a controlled flight with ``model="auto"``, the model among
   (4)/(5), the PD variant with gains fitted from the data, and generic by BIC
   (:mod:`estimator.estimation.model_choice`, docs/method.md §10.9); ``paper`` keeps the
   paper's K_n, L_n (× the ε factor for the controlled models); then the filter and smoother;
   the EKF carries the magnetometer mounting μ in its state whenever σ_m > 0 (prior: the
   least squares' posterior on uncontrolled flight, σ_m² I on controlled flight; docs/kalman.md,
   *The mounting in the state*); ``_with_mounting`` adds to the body attitude covariance the
   mounting's covariance an estimate leaves out (the UKF: the least squares' posterior, or
   σ_m² I where μ is not fitted; nothing for the least squares, whose marginal holds it, nor
   for the EKF; docs/estimate.md, *The magnetometer mounting*);
5. ``_derived``: derived quantities on the grid with standard deviations from the covariances;
6. ``_summary`` and the verdict (:mod:`estimator.estimation.verdict`, docs/method.md §10.10).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from estimator.astro.frames import (
    angles_from_matrix,
    argument_of_latitude,
    matrix_to_quat,
    matrix_to_rotvec,
    quat_to_matrix,
    rotation_between,
    rotvec_to_matrix,
)
from estimator.astro.timescale import NS, format_iso, seconds_since
from estimator.dynamics import models
from estimator.dynamics.microaccel import drag_term, microacceleration, radial_unit
from estimator.dynamics.models import ModelKind
from estimator.environment.grid import Environment, build_environment
from estimator.environment.orbit import OrbitSource
from estimator.estimation import augment, gyro, kalman, lsq, noise_policy, verdict
from estimator.estimation.choices import (
    METHODS,
    MODELS,
    NOISE_POLICIES,
    Options,
)
from estimator.estimation.kalman import Prior
from estimator.estimation.layout import StateLayout
from estimator.estimation.model_choice import free_axis
from estimator.estimation.pseudo import PseudoMeasurements, pseudo_measurements
from estimator.estimation.reconstruction import Reconstruction, StateSeries
from estimator.estimation.summary import EstimateSummary, Reason
from estimator.estimation.tuning import (
    PRIOR_BIAS_SD,
    PRIOR_EPS_SD,
    PRIOR_FREE_AXIS_SD,
    PRIOR_OMEGA_SD,
    PRIOR_TILT_SD,
)
from estimator.spacecraft import Spacecraft

#: For uncontrolled flight (``model="auto"``) the filter uses the gyrostat (2) when some
#: |q_i| of the dim-12 least squares exceeds this many standard deviations, else (3).
GYROSTAT_SIGNIFICANCE = 3.0

#: With a gyro, the final filter's ω process noise is the tuned one × this factor, so that ω
#: follows the gyro, not the reduced control law (docs/kalman.md, *The gyro*). Through that
#: law ω̇ depends on the attitude, and a gyro that pins ω̇ then pulls the body attitude by
#: whatever the model lacks: with the tuned noise (× 1) or the factor chosen by the joint
#: innovation likelihood (× 1 to × 100), drawn orbital flights 2019 and 2024 ended 5° off in
#: the body frame (0.45° and 1.4° without the gyro). Scan over 10³–10⁶ on the 30 tuning
#: flights with a gyro (orbital 2001–2039, solar 3000–3024): sensor-frame p90 0.255°, 0.244°,
#: 0.260°, 0.256° at 10³, 10^3.5, 10⁴, 10⁵ (0.390° without the gyro), body p90 2.26–2.39°
#: (2.36° without).
GYRO_OMEGA_NOISE_FACTOR = 10.0**3.5
#: Euler's equations (2), (3) have no control law to couple ω̇ to the attitude: with a gyro
#: their filter keeps the tuned ω noise and the model's ω̇ in (1). Drawn uncontrolled flights
#: with a gyro forced on, 3 h (tuning 1000–1007 / hold-out 11000–11007): body p90 0.081° /
#: 0.111° at × 1, 0.124° / 0.163° at × 10^3.5, 0.343° / 0.384° without the gyro; |ω err| p90
#: 1.8e-6 / 1.0e-6 s⁻¹ at × 1, 7.7e-6 / 3.2e-6 at × 10^3.5.
GYRO_FOLLOWS_DYNAMICS = (ModelKind.UNCONTROLLED, ModelKind.GYROSTAT)

#: The magnetometer mounting (docs/estimate.md, *The magnetometer mounting*): the mounting of
#: spacecraft.toml is taken as given. A stated tolerance σ_m = ``spacecraft.mounting_sd`` > 0 is
#: estimated only where the flight resolves it — a trial fit with μ in the model (the least
#: squares on uncontrolled flight, the EKF on controlled flight) whose posterior σ of μ is
#: below MOUNTING_RESOLVED_FRACTION of σ_m on every axis — and is otherwise a *consider*
#: parameter: the estimate is the one with μ = 0 and σ_m² I is added to the body attitude
#: covariance (``_with_mounting``), so that it widens σ and never moves the estimate.
MOUNTING_RESOLVED_FRACTION = 0.5


def sensor_rotation(spacecraft: Spacecraft) -> np.ndarray:
    """sensor → body matrix (a quaternion w, x, y, z is accepted too)."""
    m = np.asarray(spacecraft.sensor_to_body, dtype=float)
    return quat_to_matrix(m) if m.shape == (4,) else m


def nominal_state(model: models.MotionModel, env: Environment) -> tuple[np.ndarray, np.ndarray]:
    """(g0, ω0) of the nominal controlled orientation at env.t0: orbital g = Oᵀ a_nom,
    ω = ω0·u; solar: Ox2 along the Sun (rotation about it arbitrary), ω = 0."""
    if model.kind.orbital:
        return env.orbital[0].T @ model.nominal, env.omega0 * np.asarray(model.nominal[1])
    if model.kind == ModelKind.SOLAR:
        return rotation_between(np.array([0.0, 1.0, 0.0]), env.sun[0]), np.zeros(3)
    raise ValueError(f"the {model.kind} model has no nominal orientation")


def free_axis_search(
    model: models.MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    g_nominal: np.ndarray,
    omega0: np.ndarray,
    window_s: float = 1800.0,
) -> tuple[np.ndarray, float]:
    """The rotation ψ about the free axis that best fits the first ``window_s`` of h:
    a 10° scan, then 1° around the best; returns (g0, ψ rad)."""
    axis = free_axis(model)
    sub = t_grid <= t_grid[0] + window_s
    params = np.zeros(model.n_params)

    def cost(psi: float) -> float:
        g0 = g_nominal @ rotvec_to_matrix(psi * axis)
        return lsq.misfit(model, env, t_grid[sub], h[sub], g0, omega0, params, False)

    coarse = np.radians(np.arange(0.0, 360.0, 10.0))
    best = coarse[int(np.argmin([cost(psi) for psi in coarse]))]
    fine = best + np.radians(np.arange(-10.0, 10.5, 1.0))
    best = float(fine[int(np.argmin([cost(psi) for psi in fine]))])
    return g_nominal @ rotvec_to_matrix(best * axis), best


def _series_from_kalman(res: kalman.KalmanResult, gyrostat: bool) -> StateSeries:
    """``gyrostat``: the parameters are (p, q) of (2), else ε (and the wheel momentum); with
    the mounting μ in the state, the sensor-frame attitude σ is that of δθ + δμ (first order
    in μ)."""
    sigma = res.sigma
    lay = res.layout
    sensor = None if res.mounting is None else res.attitude_sigma_sensor
    return StateSeries(
        g=res.g,
        q=matrix_to_quat(res.g),
        omega=res.omega,
        k=res.params[:, lay.in_params(lay.k)],
        bias=res.bias,
        std=_series_std(sigma, lay),
        gyrostat=res.params[:, lay.in_params(lay.momentum)] if gyrostat else None,
        gyrostat_std=sigma[:, lay.momentum] if gyrostat else None,
        attitude_std_sensor=sensor,
    )


def _series_std(sigma: np.ndarray, layout: StateLayout) -> np.ndarray:
    """The columns of ``StateSeries.std`` (δθ, ω, k, Δ) from σ (K, n) on ``layout``."""
    blocks = (layout.attitude, layout.omega, layout.k, layout.bias)
    return np.concatenate([sigma[:, block] for block in blocks], axis=1)


def _lsq_covariances(res: lsq.LsqResult, given_mounting: bool = False) -> np.ndarray:
    """(K, D+3, D+3) covariance of (δθ_n, ω_n, params, Δ) along the grid: J_n K J_nᵀ, with K
    the joint covariance of (z*, Δ*) times the residual-correlation ``inflation`` — the
    marginal over a fitted mounting μ, or (``given_mounting``) the conditional given μ,
    K − K_zμ K_μμ⁻¹ K_μz."""
    lay = res.layout
    z, bias = lay.dynamics, lay.bias  # z = (δθ, ω, params), then Δ
    jac = np.zeros((len(res.jacobians), lay.size, lay.size))
    jac[:, z, z] = res.jacobians
    jac[:, bias, bias] = np.eye(3)
    joint = res.cov_bias
    if given_mounting and res.mounting_cov is not None and res.mounting_cross is not None:
        cross = res.mounting_cross
        joint = joint - cross @ np.linalg.solve(res.mounting_cov, cross.T)
    return np.einsum("kij,jl,kml->kim", jac, res.inflation * joint, jac)


def _series_from_lsq(res: lsq.LsqResult) -> tuple[StateSeries, np.ndarray]:
    cov = _lsq_covariances(res)
    lay = res.layout
    std_all = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None))
    std = _series_std(std_all, lay)
    sensor = None
    if res.mounting is not None:
        given = np.diagonal(_lsq_covariances(res, given_mounting=True), axis1=1, axis2=2)
        sensor = np.sqrt(np.clip(given[:, lay.attitude], 0.0, None))
    n_nodes = len(res.t)
    gyrostat = lay.n_params == 6
    series = StateSeries(
        g=res.g,
        q=matrix_to_quat(res.g),
        omega=res.omega,
        k=np.tile(res.params[lay.in_params(lay.k)], (n_nodes, 1)),
        bias=np.tile(res.bias, (n_nodes, 1)),
        std=std,
        gyrostat=np.tile(res.params[lay.in_params(lay.momentum)], (n_nodes, 1))
        if gyrostat
        else None,
        gyrostat_std=std_all[:, lay.momentum] if gyrostat else None,
        attitude_std_sensor=sensor,
    )
    return series, cov


def _microaccel_and_std(
    model: models.MotionModel,
    env: Environment,
    nodes: np.ndarray,
    g: np.ndarray,
    omega: np.ndarray,
    params: np.ndarray,
    cov: np.ndarray,
    layout: StateLayout,
    d: npt.ArrayLike,
    c: float,
    omega_dot: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Formula (1) at point d along the grid, its std from cov (K,n,n) on ``layout``.
    ``omega_dot``: (ω̇ (K,3), its variance per axis (K,)) measured instead of the model's (the
    gyro's :func:`gyro.rate_slope`), its variance added as that of d × δω̇."""
    r_G, v_G, rho = env.r[nodes], env.v[nodes], env.rho[nodes]

    def b_of(gg: np.ndarray, ww: np.ndarray, pp: np.ndarray) -> np.ndarray:
        if omega_dot is not None:
            wd = omega_dot[0]
        else:
            wd = models.angular_acceleration(model, env, nodes, gg, ww, pp)
        r_B = np.einsum("kji,kj->ki", gg, r_G)
        v_B = np.einsum("kji,kj->ki", gg, v_G)
        return microacceleration(d, ww, wd, r_B, v_B, rho, c)

    base = b_of(g, omega, params)
    dyn = layout.dynamics  # (δθ, ω, params): what (1) depends on
    n_tan = dyn.stop
    std_diag = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2)[:, dyn], 0.0, None))
    steps = np.maximum(1e-3 * np.median(std_diag, axis=0), 1e-15)
    jac = np.empty((len(nodes), 3, n_tan))
    for i in range(n_tan):

        def perturbed(sign: float, i: int = i) -> np.ndarray:
            dx = np.zeros(n_tan)
            dx[i] = sign * steps[i]
            return b_of(
                g @ rotvec_to_matrix(dx[layout.attitude]),
                omega + dx[layout.omega],
                params + dx[layout.params],
            )

        jac[:, :, i] = (perturbed(1.0) - perturbed(-1.0)) / (2 * steps[i])
    var = np.einsum("kai,kij,kaj->ka", jac, cov[:, dyn, dyn], jac)
    if omega_dot is not None:  # cov(d × δω̇) = σ² (|d|² I − d dᵀ) for δω̇ ~ N(0, σ² I)
        d = np.asarray(d, dtype=float)
        var = var + omega_dot[1][:, None] * (d @ d - d**2)[None, :]
    return base, np.sqrt(np.clip(var, 0.0, None))


def reconstruct(
    spacecraft: Spacecraft,
    orbit: OrbitSource,
    t_mag: npt.ArrayLike,
    mag_sensor: npt.ArrayLike,
    options: Options | None = None,
    progress: Callable[[str], None] | None = None,
    t_gyro: npt.ArrayLike | None = None,
    gyro_B: npt.ArrayLike | None = None,
) -> Reconstruction:
    """Run the whole pipeline (module docstring). ``t_mag`` (M,) datetime64[ns], ``mag_sensor``
    (M,3) nT in the sensor frame; ``orbit`` any source with ``.state(t)``. ``progress`` is
    called with the name of each stage as it starts. ``t_gyro`` (G,) datetime64[ns] and
    ``gyro_B`` (G,3) rad/s in body axes: a rate gyro, measurements of ω for the EKF
    (``Options.use_gyro``; docs/kalman.md, *The gyro*)."""
    options = _check_options(options or Options())

    def stage(name: str) -> None:
        if progress is not None:
            progress(name)

    stage("pseudo-measurements (6)")
    pm = _pseudo(spacecraft, t_mag, mag_sensor, options)
    t_grid = seconds_since(pm.t, pm.t[0])
    stage("environment (orbit, IGRF, NRLMSIS, Sun)")
    env = build_environment(orbit, pm.t[0], t_grid[-1], options.step_s / 6.0, spacecraft)
    stage("initial state")
    init = _initial_state(spacecraft, env, pm, t_grid, options)
    if init.lsq is not None and init.lsq.mounting is not None:
        pm = replace(pm, h=pm.h @ rotvec_to_matrix(init.lsq.mounting).T)  # sensor → body
    stage(
        {"ekf": "filter (12) and smoother (13)", "ukf": "UKF + RTS"}.get(
            options.method, "least squares (7)"
        )
    )
    gyro_grid = _gyro(t_gyro, gyro_B, pm.t[0], t_grid, options, init.summary)
    est = _estimate(spacecraft, env, t_grid, pm.h, init, options, gyro_grid)
    est = _with_mounting(est, init.lsq, spacecraft.mounting_sd)
    stage("derived quantities (1)")
    rec = _derived(spacecraft, env, pm, t_grid, est, options)
    rec.summary = _summary(rec, est, options)
    return rec


def _gyro(
    t_gyro: npt.ArrayLike | None,
    gyro_B: npt.ArrayLike | None,
    t0: np.datetime64,
    t_grid: np.ndarray,
    options: Options,
    summary: dict[str, object],
) -> gyro.GyroMeasurements | None:
    """The gyro on the grid for the EKF, or None (no gyro, ``use_gyro`` off, another method,
    too few samples); what was decided goes to ``summary["gyro"]``."""
    if t_gyro is None or gyro_B is None:
        return None
    if not options.use_gyro:
        summary["gyro"] = "not used (use_gyro off)"
        return None
    if options.method != "ekf":
        summary["gyro"] = f"not used by the {options.method} method (only the EKF uses it)"
        return None
    t_s = seconds_since(np.asarray(t_gyro, dtype=NS), t0)
    on_grid = gyro.on_grid(t_grid, t_s, gyro_B, options.step_s)
    if on_grid is None:
        summary["gyro"] = (
            f"not used: fewer than {gyro.MIN_SAMPLES} samples in the interval, or no white noise"
        )
        return None
    summary["gyro"] = "used"
    summary["gyro_samples"] = on_grid.samples
    summary["gyro_nodes"] = on_grid.nodes
    summary["gyro_sigma_rad_s"] = on_grid.sigma.tolist()
    return on_grid


def _mounting_covariance(
    est: _Estimate, fit: lsq.LsqResult | None, mounting_sd: float
) -> np.ndarray:
    """The mounting's covariance (3,3) rad², body axes, that the attitude σ of ``est`` leaves
    out: none for the least squares with μ fitted (its marginal holds it) and for the filter
    with μ in its state (its covariance holds it), μ's posterior (× inflation) for a filter
    without μ after that fit (the UKF), else the prior σ_m² I unreduced."""
    if est.kalman_smoothed is not None and est.kalman_smoothed.mounting is not None:
        return np.zeros((3, 3))
    if fit is not None and fit.mounting_cov is not None:
        if est.kalman_smoothed is None:
            return np.zeros((3, 3))
        return fit.inflation * fit.mounting_cov
    return mounting_sd**2 * np.eye(3)


def _add_attitude_covariance(series: StateSeries, cov: np.ndarray) -> StateSeries:
    """``series`` with ``cov`` (3,3) added to its attitude covariance (σ_θ from the diagonal);
    the σ before the addition kept as ``attitude_std_sensor``."""
    th = series.layout.attitude
    sensor = series.std[:, th] if series.attitude_std_sensor is None else series.attitude_std_sensor
    std = series.std.copy()
    std[:, th] = np.sqrt(std[:, th] ** 2 + np.diag(cov))
    return replace(series, std=std, attitude_std_sensor=sensor)


def _with_mounting(est: _Estimate, fit: lsq.LsqResult | None, mounting_sd: float) -> _Estimate:
    """The estimate with the body attitude covariance (``_mounting_covariance`` added to the
    filtered and smoothed series and to the smoothed covariance behind (1)); the summary gets
    ``mounting_sd_deg`` and, where no trial fit decided it, ``mounting_treatment``."""
    summary = dict(est.summary, mounting_sd_deg=float(np.degrees(mounting_sd)))
    if not mounting_sd > 0:
        summary["mounting_treatment"] = "given"
        summary["mounting_reason"] = "mounting_sd_deg = 0: the stated mounting is taken as exact"
    elif "mounting_treatment" not in summary:  # no trial fit: the UKF, generic, estimation off
        summary["mounting_treatment"] = "consider"
        summary["mounting_reason"] = "not estimated by this method: its σ widens the body σ"
    extra = _mounting_covariance(est, fit, mounting_sd)
    if not np.any(extra):
        return replace(est, summary=summary)
    cov = est.cov.copy()
    th = est.layout.attitude
    cov[:, th, th] += extra
    return replace(
        est,
        filtered=_add_attitude_covariance(est.filtered, extra),
        smoothed=_add_attitude_covariance(est.smoothed, extra),
        cov=cov,
        summary=summary,
    )


def _check_options(options: Options) -> Options:
    if options.method not in METHODS:
        raise ValueError(f"method {options.method!r}: expected one of {', '.join(METHODS)}")
    if options.model not in MODELS:
        raise ValueError(f"model {options.model!r}: expected one of {', '.join(MODELS)}")
    if options.noise_policy not in NOISE_POLICIES:
        raise ValueError(
            f"noise policy {options.noise_policy!r}: expected one of {', '.join(NOISE_POLICIES)}"
        )
    return options


def _pseudo(
    spacecraft: Spacecraft, t_mag: npt.ArrayLike, mag_sensor: npt.ArrayLike, options: Options
) -> PseudoMeasurements:
    """Step 1: samples to body axes, then the pseudo-measurements (6). A sensor along the
    body axes (the identity rotation) takes the samples as they are, no rotated copy: x·I is
    x to the bit."""
    h_B = np.asarray(mag_sensor, dtype=float)
    rotation = sensor_rotation(spacecraft)
    if not np.array_equal(rotation, np.eye(3)):
        h_B = h_B @ rotation.T
    return pseudo_measurements(
        np.asarray(t_mag, dtype=NS),
        h_B,
        options.start,
        options.end,
        options.step_s,
        options.max_gap_s,
    )


@dataclass
class _Init:
    """The initial state: the filter model, its prior, and the least squares if one ran."""

    model: models.MotionModel
    prior: Prior
    lsq: lsq.LsqResult | None
    fit_model: models.MotionModel | None
    summary: dict[str, object]
    choose: bool  # controlled flight with model "auto": choose the model by BIC
    max_harmonics: int = 0  # of the pseudo-measurements (6): their error correlation


def _initial_state(
    spacecraft: Spacecraft,
    env: Environment,
    pm: PseudoMeasurements,
    t_grid: np.ndarray,
    options: Options,
) -> _Init:
    """Step 3 (module docstring)."""
    flight = ModelKind(spacecraft.mode.type)
    kind = flight if options.model == "auto" else ModelKind(options.model)
    summary: dict[str, object] = {}
    uncontrolled = kind in (ModelKind.UNCONTROLLED, ModelKind.GYROSTAT)
    if uncontrolled or (kind == ModelKind.GENERIC and not flight.controlled):
        # (2) with the gyrostat q (dim 12) for the uncontrolled flight, constant ε for generic
        fit_model = models.model_for(
            spacecraft, ModelKind.GYROSTAT if uncontrolled else ModelKind.GENERIC
        )
        h_dot0 = pm.fit(pm.t[:1], derivative=1)[0]
        trial = spacecraft.mounting_sd > 0 and options.estimate_mounting and uncontrolled
        mounting_sd = spacecraft.mounting_sd if trial else 0.0
        res = lsq.solve(fit_model, env, t_grid, pm.h, h_dot0=h_dot0, mounting_sd=mounting_sd)
        if trial:
            assert res.mounting_cov is not None  # solve fitted μ
            ratio = np.sqrt(res.inflation * np.diag(res.mounting_cov)) / spacecraft.mounting_sd
            _mounting_decision(summary, ratio)
            if summary["mounting_treatment"] == "estimated":
                _mounting_summary(res, summary)
            else:  # not resolved: the estimate with the stated mounting (μ = 0)
                res = lsq.solve(fit_model, env, t_grid, pm.h, h_dot0=h_dot0)
        model = models.model_for(spacecraft, kind)
        if uncontrolled:
            z_q = gyrostat_significance(res)
            summary["lsq_q_over_sigma"] = z_q.tolist()
            if options.model == "auto":
                kind = (
                    ModelKind.GYROSTAT
                    if np.max(z_q) > GYROSTAT_SIGNIFICANCE
                    else ModelKind.UNCONTROLLED
                )
                model = models.model_for(spacecraft, kind)
        keep = _prior_rows(res, model)
        prior = Prior(
            g0=res.g0,
            omega0=res.omega0,
            params0=res.params[: model.n_params],
            bias0=res.bias,
            p0=res.inflation * res.cov_bias[np.ix_(keep, keep)],
        )
        return _Init(model, prior, res, fit_model, summary, False, int(np.max(pm.fit.harmonics)))
    # controlled: the nominal orientation of the flight's mode, ψ about the free axis searched
    model = models.model_for(spacecraft, kind)
    ref = model if kind.controlled else models.model_for(spacecraft, flight)
    g_nom, omega0 = nominal_state(ref, env)
    g0, psi = free_axis_search(ref, env, t_grid, pm.h, g_nom, omega0)
    summary["free_axis_rotation_deg"] = float(np.degrees(psi))
    axis = free_axis(ref)
    lay = kalman.layout_of(model)  # (δθ, ω, ε, Δ)
    p0 = np.zeros((lay.size, lay.size))
    th = lay.attitude
    p0[th, th] = PRIOR_TILT_SD**2 * np.eye(3) + PRIOR_FREE_AXIS_SD**2 * np.outer(axis, axis)
    p0[lay.omega, lay.omega] = np.eye(3) * PRIOR_OMEGA_SD**2
    p0[lay.params, lay.params] = np.eye(3) * PRIOR_EPS_SD**2
    p0[lay.bias, lay.bias] = np.eye(3) * PRIOR_BIAS_SD**2
    prior = Prior(g0=g0, omega0=omega0, params0=np.zeros(3), bias0=np.zeros(3), p0=p0)
    choose = options.model == "auto" and options.noise_policy == "tuned" and options.noise is None
    return _Init(model, prior, None, None, summary, choose, int(np.max(pm.fit.harmonics)))


@dataclass
class _Estimate:
    """Step 4's result: the model, the filtered and smoothed series and their figures."""

    model: models.MotionModel
    filtered: StateSeries
    smoothed: StateSeries
    cov: np.ndarray
    params: np.ndarray
    lsq: lsq.LsqResult | None
    kalman_filtered: kalman.KalmanResult | None
    kalman_smoothed: kalman.KalmanResult | None
    noise: kalman.NoiseSettings | None
    summary: dict[str, object]
    mounting: np.ndarray | None = None  # μ estimated by the filter (rad, body axes)

    @property
    def layout(self) -> StateLayout:
        """The layout of ``cov``: the smoother's state, else the least squares' (z, Δ)."""
        if self.kalman_smoothed is not None:
            return self.kalman_smoothed.layout
        assert self.lsq is not None  # an estimate is the filter's or the least squares'
        return self.lsq.layout


def _prior_rows(fit: lsq.LsqResult, model: models.MotionModel) -> np.ndarray:
    """The rows of the fit's (z, Δ) that the filter's prior on ``model`` takes: (δθ, ω, the
    model's parameters: p[, q] or ε) and Δ."""
    bias = fit.layout.bias
    return np.r_[0 : kalman.layout_of(model).dynamics.stop, bias.start : bias.stop]


def _mounting_prior(
    init: _Init, mounting_sd: float, options: Options
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Prior of the mounting μ in the filter's state (rad², body axes; docs/kalman.md, *The
    mounting in the state*): (covariance, cross-covariance with the filter's prior state).
    When the least squares resolved μ (the measurements are then already turned by it): its
    posterior and its cross-covariance with (z, Δ), × inflation, as the filter's prior is its
    (z, Δ) block; on controlled flight the trial prior σ_m² I (σ_m = ``mounting_sd``) and no
    cross-covariance; (None, None) — no μ in the state — for an exact mounting (σ_m = 0), with
    ``estimate_mounting`` off, and where the least squares did not resolve μ."""
    fit = init.lsq
    if fit is not None and fit.mounting is not None and fit.mounting_cov is not None:
        cross = None
        if fit.mounting_cross is not None:
            keep = _prior_rows(fit, init.model)  # as the prior's P0
            cross = fit.inflation * fit.mounting_cross[keep]
        return fit.inflation * fit.mounting_cov, cross
    if fit is not None or not options.estimate_mounting or not mounting_sd > 0:
        return None, None
    return mounting_sd**2 * np.eye(3), None


def _mounting_decision(summary: dict[str, object], ratio: np.ndarray) -> None:
    """``summary["mounting_treatment"]`` after a trial fit with μ (docs/estimate.md, *The
    magnetometer mounting*): ``estimated`` where its posterior σ of μ is below
    MOUNTING_RESOLVED_FRACTION of the stated σ_m on every axis (``ratio`` (3,) = posterior σ /
    σ_m), else ``consider``; the reason in ``mounting_reason``."""
    summary["mounting_posterior_ratio"] = np.asarray(ratio, dtype=float).tolist()
    worst = float(np.max(ratio))
    if worst < MOUNTING_RESOLVED_FRACTION:
        summary["mounting_treatment"] = "estimated"
        summary["mounting_reason"] = (
            f"resolved by the flight: posterior σ ≤ {worst:.2f} of the stated σ on every axis"
        )
    else:
        summary["mounting_treatment"] = "consider"
        summary["mounting_reason"] = (
            f"not resolved by the flight (posterior σ up to {worst:.2f} of the stated σ, "
            f"estimated below {MOUNTING_RESOLVED_FRACTION:g}): kept as stated, its σ widens "
            "the body attitude σ"
        )


def _estimate(
    spacecraft: Spacecraft,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    init: _Init,
    options: Options,
    gyro_grid: gyro.GyroMeasurements | None = None,
) -> _Estimate:
    """Step 4, in named steps: the least squares (7) alone (``method="lsq"``,
    :func:`_least_squares_estimate`); else the augmented model and prior
    (:func:`augment.augmented`), K_n and L_n by the noise policy (chosen on the magnetometer
    alone, :func:`noise_policy.choose_noise`), the filter (12) and smoother (13)
    (:func:`_filter_and_smooth`, with ``gyro_grid`` the final filter takes the gyro too) or the
    UKF (:func:`_unscented`), and their figures (:func:`_filter_summary`)."""
    summary = dict(init.summary)
    if options.method == "lsq":
        return _least_squares_estimate(env, t_grid, h, init, options, summary)
    model, prior = augment.augmented(init.model, init.prior, env, spacecraft, options)
    model, noise, filt = noise_policy.choose_noise(
        model, spacecraft, env, t_grid, h, prior, init.lsq, options, init.max_harmonics,
        init.choose, summary,
    )  # fmt: skip
    mounting = None
    if options.method == "ekf":
        filt, smooth, noise, mounting = _filter_and_smooth(
            spacecraft, env, t_grid, h, init, model, prior, noise, filt, options, gyro_grid,
            summary,
        )  # fmt: skip
    else:
        filt, smooth = _unscented(model, env, t_grid, h, prior, noise)
    _filter_summary(summary, filt, smooth, noise, model, init.lsq)
    gyrostat = model.kind == ModelKind.GYROSTAT
    return _Estimate(
        model,
        _series_from_kalman(filt, gyrostat),
        _series_from_kalman(smooth, gyrostat),
        smooth.cov,
        smooth.params,
        init.lsq,
        filt,
        smooth,
        noise,
        summary,
        mounting,
    )


def _least_squares_estimate(
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    init: _Init,
    options: Options,
    summary: dict[str, object],
) -> _Estimate:
    """``method="lsq"``: the least squares (7) of the initial state (or a fit from its prior),
    the state along the grid with covariance J_n K J_nᵀ, × (1 + σ_f²/σ²) for the field model's
    own error σ_f (σ² + σ_f²; the fit's inflation counts the correlation: lsq.py)."""
    res = init.lsq
    if res is None:
        model = init.model
        res = lsq.solve(model, env, t_grid, h, g0=init.prior.g0, omega0=init.prior.omega0)
    else:
        assert init.fit_model is not None  # _initial_state sets both or neither
        model = init.fit_model
    smoothed, cov = _series_from_lsq(res)
    floor_var = options.field_model_sd_nt**2
    if floor_var > 0:  # σ² + σ_f² (the fit's inflation counts the correlation: lsq.py)
        scale = 1.0 + floor_var / res.sigma**2
        cov = cov * scale
        sensor = smoothed.attitude_std_sensor
        smoothed = replace(
            smoothed,
            std=smoothed.std * np.sqrt(scale),
            gyrostat_std=None
            if smoothed.gyrostat_std is None
            else smoothed.gyrostat_std * np.sqrt(scale),
            attitude_std_sensor=None if sensor is None else sensor * np.sqrt(scale),
        )
        summary["noise_field_model_floor_nT"] = float(np.sqrt(floor_var))
    summary.update(_lsq_summary(res))
    params = np.tile(res.params, (len(t_grid), 1))
    return _Estimate(model, smoothed, smoothed, cov, params, res, None, None, None, summary)


def _filter_and_smooth(
    spacecraft: Spacecraft,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    init: _Init,
    model: models.MotionModel,
    prior: Prior,
    noise: kalman.NoiseSettings,
    filt: kalman.KalmanResult | None,
    options: Options,
    gyro_grid: gyro.GyroMeasurements | None,
    summary: dict[str, object],
) -> tuple[kalman.KalmanResult, kalman.KalmanResult, kalman.NoiseSettings, np.ndarray | None]:
    """The EKF (12) and the RTS smoother (13) (docs/kalman.md): with the mounting μ in the
    state where σ_m > 0 (:func:`_mounting_prior`; on controlled flight a trial, kept where the
    flight resolves μ, :func:`_mounting_decision`), with the gyro (its ω process noise ×
    GYRO_OMEGA_NOISE_FACTOR unless the model is one of GYRO_FOLLOWS_DYNAMICS). ``filt``: the
    tuning's forward pass at ``noise``, reused when neither μ nor the gyro is added. Returns
    (filtered, smoothed, the noise they ran with, μ estimated or None)."""
    mounting_cov, mounting_cross = _mounting_prior(init, spacecraft.mounting_sd, options)
    lay = kalman.layout_of(model)
    if mounting_cross is not None and len(mounting_cross) < lay.size:
        # the parameters the least squares had not (q0, p): uncorrelated with μ, before Δ
        n_fit = len(mounting_cross) - 3  # the prior's (δθ, ω, params), then its Δ
        cross = np.zeros((lay.size, 3))
        cross[:n_fit] = mounting_cross[:n_fit]
        cross[lay.bias] = mounting_cross[n_fit:]
        mounting_cross = cross
    if gyro_grid is not None and model.kind not in GYRO_FOLLOWS_DYNAMICS:
        noise = replace(noise, q_omega=noise.q_omega * GYRO_OMEGA_NOISE_FACTOR)
    tuned_filt = filt if gyro_grid is None else None  # the tuning's run: no μ, no gyro
    if filt is None or mounting_cov is not None or gyro_grid is not None:
        with_mounting = replace(prior, mounting_cov=mounting_cov, mounting_cross=mounting_cross)
        filt = kalman.ekf(model, env, t_grid, h, with_mounting, noise, gyro=gyro_grid)
    if mounting_cov is not None and init.lsq is None:  # the trial on controlled flight
        mounting_block = filt.layout.mounting
        ratio = np.sqrt(np.diag(filt.cov[-1])[mounting_block]) / spacecraft.mounting_sd
        _mounting_decision(summary, ratio)
        if summary["mounting_treatment"] != "estimated":  # consider: the run with μ = 0
            filt = tuned_filt
            if filt is None:
                filt = kalman.ekf(model, env, t_grid, h, prior, noise, gyro=gyro_grid)
    smooth = kalman.smooth(model, env, filt, noise)
    _gyro_summary(summary, filt, smooth, model)
    return filt, smooth, noise, _filter_mounting(summary, smooth, init.lsq)


def _gyro_summary(
    summary: dict[str, object],
    filt: kalman.KalmanResult,
    smooth: kalman.KalmanResult,
    model: models.MotionModel,
) -> None:
    """The gyro's figures of a filter run that took it (docs/kalman.md, *The gyro*): its bias
    (smoothed, at the start) and σ, the mean NIS of its updates, the rejected samples and the
    factor on the ω process noise."""
    if smooth.gyro_bias is None or filt.gyro_nis is None or filt.gyro_rejected is None:
        return
    summary["gyro_bias_rad_s"] = smooth.gyro_bias[0].tolist()
    summary["gyro_bias_std_rad_s"] = smooth.sigma[0, smooth.layout.gyro_bias].tolist()
    gyro_nis = filt.gyro_nis[np.isfinite(filt.gyro_nis)]
    summary["gyro_nis_mean"] = float(np.mean(gyro_nis)) if gyro_nis.size else np.nan
    summary["gyro_rejected"] = int(np.count_nonzero(filt.gyro_rejected))
    summary["gyro_omega_noise_factor"] = (
        1.0 if model.kind in GYRO_FOLLOWS_DYNAMICS else GYRO_OMEGA_NOISE_FACTOR
    )


def _filter_mounting(
    summary: dict[str, object], smooth: kalman.KalmanResult, fit: lsq.LsqResult | None
) -> np.ndarray | None:
    """μ the smoother (13) estimated (rad, body axes; None when not in the state) and its
    figures: the total mounting error, composed with the least squares' μ where the
    measurements were already turned by it, exp([μ_total]×) = exp([μ]×) exp([μ_lsq]×)."""
    if smooth.mounting is None:
        return None
    summary["mounting_fitted"] = True
    mounting = smooth.mounting[0]
    mu_std = np.sqrt(np.clip(np.diag(smooth.cov[0])[smooth.layout.mounting], 0.0, None))
    total = mounting
    if fit is not None and fit.mounting is not None:
        total = matrix_to_rotvec(rotvec_to_matrix(mounting) @ rotvec_to_matrix(fit.mounting))
    summary["mounting_rotvec_deg"] = np.degrees(total).tolist()
    summary["mounting_std_deg"] = np.degrees(mu_std).tolist()
    return mounting


def _unscented(
    model: models.MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    prior: Prior,
    noise: kalman.NoiseSettings,
) -> tuple[kalman.KalmanResult, kalman.KalmanResult]:
    """``method="ukf"``: filterpy's unscented filter and RTS smoother on the state of (12)
    (:mod:`estimator.estimation.ukf`)."""
    from estimator.estimation import ukf  # filterpy and scipy.stats load only for the UKF

    return ukf.ukf_smoother(model, env, t_grid, h, prior, noise)


def _filter_summary(
    summary: dict[str, object],
    filt: kalman.KalmanResult,
    smooth: kalman.KalmanResult,
    noise: kalman.NoiseSettings,
    model: models.MotionModel,
    fit: lsq.LsqResult | None,
) -> None:
    """The filter's figures (NIS, σ ranges: :func:`_kalman_summary`), the gains ξ, the smoothed
    wheel momentum q0 and aerodynamic p with their σ (at the end of the grid), and those of
    the least squares ``fit`` that started the filter."""
    summary.update(_kalman_summary(filt, noise, model))
    if model.kind.controlled:
        summary["xi_per_axis"] = model.gains.tolist()
    lay = smooth.layout
    if model.wheels:
        summary["wheel_momentum_q"] = smooth.params[-1, lay.in_params(lay.momentum)].tolist()
        summary["wheel_momentum_q_std"] = smooth.sigma[-1, lay.momentum].tolist()
    if model.aero:
        summary["aero_p"] = smooth.params[-1, lay.in_params(lay.aero)].tolist()
        summary["aero_p_std"] = smooth.sigma[-1, lay.aero].tolist()
    if fit is not None:
        summary.update(_lsq_summary(fit))


def _derived(
    spacecraft: Spacecraft,
    env: Environment,
    pm: PseudoMeasurements,
    t_grid: np.ndarray,
    est: _Estimate,
    options: Options,
) -> Reconstruction:
    """Step 5: angles, ĥ, residuals, ω̇, e, b_a, s and (1) with standard deviations."""
    nodes = env.nodes(t_grid, "t_grid")
    model, smoothed = est.model, est.smoothed
    g = smoothed.g
    r_G, v_G = env.r[nodes], env.v[nodes]
    gt = np.swapaxes(g, 1, 2)
    hhat = np.einsum("kij,kj->ki", gt, env.field[nodes])
    if est.mounting is None:
        residuals = pm.h - hhat - smoothed.bias
    else:  # the filter's measurement model with μ: h = R(μ)ᵀ ĥ + Δ
        residuals = pm.h - hhat @ rotvec_to_matrix(est.mounting) - smoothed.bias
    a = env.orbital[nodes] @ g
    gamma, delta, beta = angles_from_matrix(a)
    delta_prime = np.angle(np.exp(1j * (delta + argument_of_latitude(r_G, v_G))))
    gamma_g, delta_g, beta_g = angles_from_matrix(g)
    angles = np.column_stack([gamma, delta, beta, delta_prime, gamma_g, delta_g, beta_g])
    measured = None
    driven = est.kalman_smoothed is not None and est.kalman_smoothed.gyro_bias is not None
    if driven and model.kind not in GYRO_FOLLOWS_DYNAMICS:
        # ω follows the gyro: ω̇ is the slope of the smoothed ω (gyro.rate_slope), not the model's
        half = max(gyro.SLOPE_HALF_WINDOW_S, 1.01 * options.step_s)  # the neighbours at least
        slope, factor = gyro.rate_slope(t_grid, smoothed.omega, half)
        var_omega = np.mean(smoothed.std[:, smoothed.layout.omega] ** 2, axis=1)
        measured = (slope, factor * var_omega)
        omega_dot = slope
    else:
        omega_dot = models.angular_acceleration(model, env, nodes, g, smoothed.omega, est.params)
    r_B = np.einsum("kij,kj->ki", gt, r_G)
    v_B = np.einsum("kij,kj->ki", gt, v_G)
    c = float(spacecraft.ballistic_coefficient)
    micro, micro_std = {}, {}
    for point in spacecraft.points:
        micro[point.name], micro_std[point.name] = _microaccel_and_std(
            model,
            env,
            nodes,
            g,
            smoothed.omega,
            est.params,
            est.cov,
            est.layout,
            point.d,
            c,
            measured,
        )
    return Reconstruction(
        t=pm.t,
        method=options.method,
        model=model,
        pseudo=pm,
        environment=env,
        filtered=est.filtered,
        smoothed=smoothed,
        angles=angles,
        model_field=hhat,
        residuals=residuals,
        omega_dot=omega_dot,
        e=radial_unit(r_B),
        ba=drag_term(v_B, env.rho[nodes], c),
        sun=np.einsum("kij,kj->ki", gt, env.sun[nodes]),
        microaccel=micro,
        microaccel_std=micro_std,
        lsq=est.lsq,
    )


def _summary(rec: Reconstruction, est: _Estimate, options: Options) -> EstimateSummary:
    """Step 6: the run's figures (named as the fields of :mod:`estimator.estimation.summary`)
    and the verdict with its reasons."""
    pm = rec.pseudo
    if options.method == "lsq":
        assert est.lsq is not None  # the least-squares method always carries its fit
        dim = est.lsq.dim
    else:
        dim = kalman.tangent_size(est.model) + (0 if est.mounting is None else 3)
    res = rec.residuals
    sigma = float(np.sqrt(np.sum(res**2) / max(res.size - dim, 1)))
    given = rec.smoothed.attitude_std_sensor
    sensor = np.degrees(
        rec.smoothed.std[:, rec.smoothed.layout.attitude] if given is None else given
    )
    figures: dict[str, object] = {
        "method": options.method,
        "model": est.model.kind.value,
        "start_utc": str(format_iso(pm.t[0])),
        "end_utc": str(format_iso(pm.t[-1])),
        "step_s": options.step_s,
        "grid_points": len(rec.t),
        "residual_sigma_nT": sigma,
        "pseudo_fit_rms_nT": pm.rms.tolist(),
        "pseudo_harmonics": pm.fit.harmonics.tolist(),
        "pseudo_trend_degree": pm.fit.degrees.tolist(),
        "samples_used": pm.fit.n_used,
        "samples_rejected": pm.fit.n_rejected,
        **_std_ranges(rec.smoothed),
        "attitude_sigma_sensor_min_deg": float(np.min(sensor)),
        "attitude_sigma_sensor_max_deg": float(np.max(sensor)),
        **est.summary,
    }
    notes = []
    if options.method == "lsq" and est.model.kind not in (
        ModelKind.UNCONTROLLED,
        ModelKind.GYROSTAT,
    ):
        notes.append(
            Reason(
                "lsq_controlled_model",
                "suspect",
                f"least squares of the {est.model.kind} model with constant ε: the "
                "control does not obey it and σ are too small (use the filter)",
            )
        )
    floor = est.summary.get("noise_field_model_floor_nT")
    white = 1.0
    if isinstance(floor, float) and est.noise is not None:
        white = 1.0 - floor**2 / est.noise.sigma_meas**2
    v, tested = verdict.judge(
        rec, est.kalman_filtered, est.kalman_smoothed, est.lsq, est.noise, sigma, notes, white
    )
    return EstimateSummary.from_figures({**figures, **tested}, v)


def _mounting_summary(res: lsq.LsqResult, summary: dict[str, object]) -> None:
    """The summary's figures of the magnetometer mounting error μ that the least squares fitted
    with its prior N(0, σ_m² I) (the MAP estimate, ``lsq.solve(..., mounting_sd=)``;
    docs/estimate.md, *The magnetometer mounting*)."""
    summary["mounting_fitted"] = True
    assert res.mounting is not None and res.mounting_cov is not None  # solve fitted it
    std = np.sqrt(res.inflation * np.diag(res.mounting_cov))
    summary["mounting_rotvec_deg"] = np.degrees(res.mounting).tolist()
    summary["mounting_std_deg"] = np.degrees(std).tolist()


def gyrostat_significance(res: lsq.LsqResult) -> np.ndarray:
    """|q_i| / σ_i of a least-squares fit of (2) (σ from the inflated covariance)."""
    if res.dim != 12:
        raise ValueError(f"expected a fit of the gyrostat model (2), dim z = 12, got {res.dim}")
    lay = res.layout
    std_q = np.sqrt(res.inflation * np.diag(res.cov)[lay.momentum])
    return np.abs(res.params[lay.in_params(lay.momentum)]) / std_q


def _std_ranges(state: StateSeries) -> dict[str, object]:
    """The smallest and largest σ of one axis over the grid, by summary field name."""
    std, lay = state.std, state.layout
    ranges = {
        "attitude_sigma_body": (std[:, lay.attitude] * np.degrees(1.0), "_deg"),
        "omega_sigma": (std[:, lay.omega], "_rad_s"),
        "params_sigma": (std[:, lay.k], ""),
        "bias_sigma": (std[:, lay.bias], "_nT"),
    }
    if state.gyrostat_std is not None:
        ranges["gyrostat_q_sigma"] = (state.gyrostat_std, "_1_s")
    out: dict[str, object] = {}
    for name, (x, unit) in ranges.items():
        out[f"{name}_min{unit}"], out[f"{name}_max{unit}"] = float(np.min(x)), float(np.max(x))
    if state.gyrostat is not None:
        out["gyrostat_q_final_1_s"] = state.gyrostat[-1].tolist()
    return out


def _kalman_summary(
    filt: kalman.KalmanResult, noise: kalman.NoiseSettings, model: models.MotionModel
) -> dict[str, object]:
    nis = filt.nis[np.isfinite(filt.nis)]
    extra = {}  # the variance of the last three parameters: q of (2), or the wheel momentum q0
    if model.n_params >= 6:
        key = "noise_q_wheel_momentum" if model.wheels else "noise_q_gyrostat"
        extra = {key: list(noise.q_gyrostat)}
    if model.aero:
        extra["noise_q_aero"] = list(noise.q_aero)
    return {
        "noise_sigma_meas_nT": noise.sigma_meas,
        "noise_q_attitude": noise.q_attitude,
        "noise_q_omega": noise.q_omega,
        "noise_q_params": list(noise.q_params),
        **extra,
        "noise_q_bias": noise.q_bias,
        "nis_mean": float(np.mean(nis)) if nis.size else float("nan"),
        "nis_p95": float(np.percentile(nis, 95)) if nis.size else float("nan"),
        "nis_expected": 3.0,
        "outliers_rejected": filt.n_rejected,
    }


def _lsq_summary(res: lsq.LsqResult) -> dict[str, object]:
    """The least-squares figures (the solution itself, or the filter's starting point)."""
    std = np.sqrt(np.diag(res.cov))
    lay = res.layout
    return {
        "lsq_dim_z": res.dim,
        "lsq_iterations": res.iterations,
        "lsq_converged": res.converged,
        "lsq_sigma_nT": res.sigma,
        "lsq_covariance_inflation": res.inflation,
        "lsq_angles0_deg": np.degrees(res.angles0).tolist(),
        "lsq_angles0_std_deg": np.degrees(res.angles0_std).tolist(),
        "lsq_omega0": res.omega0.tolist(),
        "lsq_omega0_std": std[lay.omega].tolist(),
        "lsq_params": res.params.tolist(),
        "lsq_params_std": std[lay.params].tolist(),
        "lsq_bias_nT": res.bias.tolist(),
        "lsq_bias_std_nT": np.sqrt(np.diag(res.cov_bias))[lay.bias].tolist(),
    }
