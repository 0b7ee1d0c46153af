"""The reconstruction pipeline (method.md §5–§7, §2): magnetometer samples → motion → (1).

Pure functions, no I/O. Given the spacecraft, an orbit source and the magnetometer samples:

1. sensor → body rotation (``spacecraft.sensor_to_body``);
2. pseudo-measurements (6) on t_n = t0 + n·step (:mod:`estimator.estimation.pseudo`);
3. the environment along the orbit (``build_environment`` with dt = step/6, so every grid
   step is three RK4 steps of 2·dt);
4. the initial state:
   * uncontrolled flight: least squares (7) of model (2) with no prior attitude (coarse search,
     then Gauss–Newton), dim z = 12; the filter runs the gyrostat (2) (15-state) when the fit
     finds a significant q (some |q_i| > 3σ_i) and model (3) (q = 0, 12-state) otherwise;
     x̂0 = (z*, Δ*), P0 = the joint covariance of (z*, Δ*) (without q for (3));
     generic: the same with constant ε, dim z = 9;
   * orbital (4): the nominal orientation g = Oᵀ a_nom with ω = ω0·u (u = +OX2 in body axes);
     solar (5): Ox2 along the Sun; in both the rotation ψ about the free axis is searched
     (misfit over the first 30 min), and P0 is large on that axis;
5. ``method``: ``ekf`` — filter (12) + smoother (13) (:mod:`estimator.estimation.kalman`); ``ukf`` —
   filterpy's UKF + unscented RTS (:mod:`estimator.estimation.ukf`); ``lsq`` — least squares only
   (for
   the uncontrolled model the paper's §3 form: model (2) with the gyrostat q, dim z = 12,
   started from the dim-9 solution), the state along the grid with covariance J_n K J_nᵀ;
6. derived quantities on the grid with standard deviations from the covariances.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from estimator.astro.frames import (
    angles_from_matrix,
    argument_of_latitude,
    matrix_to_quat,
    quat_to_matrix,
    rotation_between,
    rotvec_to_matrix,
)
from estimator.astro.timescale import NS, format_iso, seconds_since
from estimator.dynamics import models
from estimator.dynamics.microaccel import drag_term, microacceleration, radial_unit
from estimator.environment.grid import Environment, build_environment
from estimator.estimation import kalman, lsq
from estimator.estimation.choices import (
    EPS_FACTOR,
    FREE_AXIS_FACTOR,
    METHODS,
    MODELS,
    Method,
    ModelChoice,
)
from estimator.estimation.pseudo import PseudoMeasurements, pseudo_measurements
from estimator.spacecraft import Spacecraft

#: For uncontrolled flight (``model="auto"``) the filter uses the gyrostat (2) when some
#: |q_i| of the dim-12 least squares exceeds this many standard deviations, else (3).
GYROSTAT_SIGNIFICANCE = 3.0


@dataclass(frozen=True)
class Options:
    """Run options. ``model``: ``auto`` = ``[mode] type`` of spacecraft.toml (for uncontrolled
    flight the filter model (2) or (3) by the significance of the least-squares q);
    ``uncontrolled`` forces the filter model (3), ``gyrostat`` the filter model (2) (both with
    the dim-12 least squares of (2)). ``start``/``end`` (datetime64 or None: the data's span),
    ``step_s`` = T/N;
    ``noise`` None → the paper's K_n, L_n for the model (σ1 = ``sigma_meas`` nT if given) with
    the ε variance × ``eps_factor`` (× ``free_axis_factor`` more on the free axis);
    ``max_gap_s``: longest magnetometer gap accepted (see ``pseudo``)."""

    method: Method = "ekf"
    model: ModelChoice = "auto"
    start: np.datetime64 | None = None
    end: np.datetime64 | None = None
    step_s: float = 60.0
    noise: kalman.NoiseSettings | None = None
    sigma_meas: float | None = None
    eps_factor: float = EPS_FACTOR
    free_axis_factor: float = FREE_AXIS_FACTOR
    max_gap_s: float = 600.0


@dataclass
class StateSeries:
    """A state on the grid: g (K,3,3) body → Greenwich, q (K,4), ω (K,3) rad/s, k (K,3) = p
    (m/kg) or ε (s⁻²), Δ (K,3) nT, ``std`` (K,12) on (δθ rad, ω, k, Δ); for the gyrostat (2)
    also its q (``gyrostat``, (K,3) s⁻¹) and their standard deviations (``gyrostat_std``),
    None for the other models."""

    g: np.ndarray
    q: np.ndarray
    omega: np.ndarray
    k: np.ndarray
    bias: np.ndarray
    std: np.ndarray
    gyrostat: np.ndarray | None = None
    gyrostat_std: np.ndarray | None = None


@dataclass
class Reconstruction:
    """Everything ``replay estimate`` writes. Vectors in body axes, SI, fields in nT.

    ``angles`` (K,7): γ, δ, β (body vs orbital), δ′ = δ + u, γg, δg, βg (vs Greenwich), rad.
    ``microaccel``/``microaccel_std``: point name → (K,3) m/s² (formula (1)).
    """

    t: np.ndarray
    method: str
    model: models.MotionModel
    pseudo: PseudoMeasurements
    environment: Environment
    filtered: StateSeries
    smoothed: StateSeries
    angles: np.ndarray
    model_field: np.ndarray
    residuals: np.ndarray
    omega_dot: np.ndarray
    e: np.ndarray
    ba: np.ndarray
    sun: np.ndarray
    microaccel: dict[str, np.ndarray]
    microaccel_std: dict[str, np.ndarray]
    summary: dict[str, object] = field(default_factory=dict)
    lsq: lsq.LsqResult | None = None


def sensor_rotation(spacecraft: Spacecraft) -> np.ndarray:
    """sensor → body matrix (a quaternion w, x, y, z is accepted too)."""
    m = np.asarray(spacecraft.sensor_to_body, dtype=float)
    return quat_to_matrix(m) if m.shape == (4,) else m


def default_noise(
    model: models.MotionModel,
    eps_factor: float = EPS_FACTOR,
    free_axis_factor: float = FREE_AXIS_FACTOR,
    sigma_meas: float | None = None,
) -> kalman.NoiseSettings:
    """The paper's K_n, L_n for the model (§5–§7); for (4), (5) and generic the ε variance
    × eps_factor, and × free_axis_factor more on the free axis of (4), (5)."""
    if model.kind in ("orbital", "generic"):
        noise = kalman.NoiseSettings.paper_orbital()
    elif model.kind == "solar":
        noise = kalman.NoiseSettings.paper_solar()
    else:
        noise = kalman.NoiseSettings.paper_uncontrolled()
    if sigma_meas is not None:
        noise = replace(noise, sigma_meas=float(sigma_meas))
    if model.kind not in ("orbital", "solar", "generic"):
        return noise
    q = np.asarray(noise.q_params, dtype=float) * eps_factor
    if model.kind != "generic":
        q = q * (1.0 + (free_axis_factor - 1.0) * free_axis(model) ** 2)
    return replace(noise, q_params=tuple(float(x) for x in q))


def free_axis(model: models.MotionModel) -> np.ndarray:
    """Body axis the control leaves free: +OX2 (orbital) or Ox2 (solar, the Sun line)."""
    if model.kind == "orbital":
        return np.asarray(model.nominal[1], dtype=float)
    return np.array([0.0, 1.0, 0.0])


def nominal_state(model: models.MotionModel, env: Environment) -> tuple[np.ndarray, np.ndarray]:
    """(g0, ω0) of the nominal controlled orientation at env.t0: orbital g = Oᵀ a_nom,
    ω = ω0·u; solar: Ox2 along the Sun (rotation about it arbitrary), ω = 0."""
    if model.kind == "orbital":
        return env.orbital[0].T @ model.nominal, env.omega0 * np.asarray(model.nominal[1])
    if model.kind == "solar":
        return rotation_between(np.array([0.0, 1.0, 0.0]), env.sun[0]), np.zeros(3)
    raise ValueError(f"the {model.kind} model has no nominal orientation")


def free_axis_search(
    model, env, t_grid, h, g_nominal, omega0, window_s: float = 1800.0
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
    best = coarse[int(np.argmin([cost(p) for p in coarse]))]
    fine = best + np.radians(np.arange(-10.0, 10.5, 1.0))
    best = float(fine[int(np.argmin([cost(p) for p in fine]))])
    return g_nominal @ rotvec_to_matrix(best * axis), best


def _series_from_kalman(res: kalman.KalmanResult) -> StateSeries:
    sigma = res.sigma
    npar = res.params.shape[1]
    gyro = npar == 6
    return StateSeries(
        g=res.g,
        q=matrix_to_quat(res.g),
        omega=res.omega,
        k=res.params[:, :3],
        bias=res.bias,
        std=np.concatenate([sigma[:, :9], sigma[:, 6 + npar :]], axis=1),
        gyrostat=res.params[:, 3:6] if gyro else None,
        gyrostat_std=sigma[:, 9:12] if gyro else None,
    )


def _lsq_covariances(res: lsq.LsqResult) -> np.ndarray:
    """(K, D+3, D+3) covariance of (δθ_n, ω_n, params, Δ) along the grid: J_n K J_nᵀ, with K
    the joint covariance of (z*, Δ*) times the residual-correlation ``inflation``."""
    k, d = res.jacobians.shape[:2]
    jac = np.zeros((k, d + 3, d + 3))
    jac[:, :d, :d] = res.jacobians
    jac[:, d:, d:] = np.eye(3)
    return np.einsum("kij,jl,kml->kim", jac, res.inflation * res.cov_bias, jac)


def _series_from_lsq(res: lsq.LsqResult) -> tuple[StateSeries, np.ndarray]:
    cov = _lsq_covariances(res)
    d = res.dim
    std_all = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None))
    std = np.concatenate([std_all[:, :9], std_all[:, d : d + 3]], axis=1)
    k = len(res.t)
    gyro = len(res.params) == 6
    series = StateSeries(
        g=res.g,
        q=matrix_to_quat(res.g),
        omega=res.omega,
        k=np.tile(res.params[:3], (k, 1)),
        bias=np.tile(res.bias, (k, 1)),
        std=std,
        gyrostat=np.tile(res.params[3:6], (k, 1)) if gyro else None,
        gyrostat_std=std_all[:, 9:12] if gyro else None,
    )
    return series, cov


def _microaccel_and_std(model, env, nodes, g, omega, params, cov, d, c):
    """Formula (1) at point d along the grid, its std from cov (K,n,n) on (δθ, ω, params, …)."""
    r_g, v_g, rho = env.r[nodes], env.v[nodes], env.rho[nodes]
    n_par = params.shape[1]

    def b_of(gg, ww, pp):
        wd = models.angular_acceleration(model, env, nodes, gg, ww, pp)
        rb = np.einsum("kji,kj->ki", gg, r_g)
        vb = np.einsum("kji,kj->ki", gg, v_g)
        return microacceleration(d, ww, wd, rb, vb, rho, c)

    base = b_of(g, omega, params)
    n_tan = 6 + n_par
    std_diag = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2)[:, :n_tan], 0.0, None))
    steps = np.maximum(1e-3 * np.median(std_diag, axis=0), 1e-15)
    jac = np.empty((len(nodes), 3, n_tan))
    for i in range(n_tan):

        def perturbed(sign, i=i):
            dx = np.zeros(n_tan)
            dx[i] = sign * steps[i]
            return b_of(g @ rotvec_to_matrix(dx[:3]), omega + dx[3:6], params + dx[6:])

        jac[:, :, i] = (perturbed(1.0) - perturbed(-1.0)) / (2 * steps[i])
    var = np.einsum("kai,kij,kaj->ka", jac, cov[:, :n_tan, :n_tan], jac)
    return base, np.sqrt(np.clip(var, 0.0, None))


def reconstruct(
    spacecraft: Spacecraft,
    orbit,
    t_mag,
    mag_sensor,
    options: Options | None = None,
    progress: Callable[[str], None] | None = None,
) -> Reconstruction:
    """Run the whole pipeline (module docstring). ``t_mag`` (M,) datetime64[ns], ``mag_sensor``
    (M,3) nT in the sensor frame; ``orbit`` any source with ``.state(t)``. ``progress`` is
    called with the name of each stage as it starts."""
    options = options or Options()
    if options.method not in METHODS:
        raise ValueError(f"method {options.method!r}: expected one of {', '.join(METHODS)}")
    if options.model not in MODELS:
        raise ValueError(f"model {options.model!r}: expected one of {', '.join(MODELS)}")

    def stage(name: str) -> None:
        if progress is not None:
            progress(name)

    stage("pseudo-measurements (6)")
    h_body = np.asarray(mag_sensor, dtype=float) @ sensor_rotation(spacecraft).T
    pm = pseudo_measurements(
        np.asarray(t_mag, dtype=NS),
        h_body,
        options.start,
        options.end,
        options.step_s,
        options.max_gap_s,
    )
    t_grid = seconds_since(pm.t, pm.t[0])

    stage("environment (orbit, IGRF, NRLMSIS, Sun)")
    env = build_environment(orbit, pm.t[0], t_grid[-1], options.step_s / 6.0, spacecraft)

    kind = spacecraft.mode.type if options.model == "auto" else options.model
    uncontrolled_flight = kind in ("uncontrolled", "gyrostat")
    model = models.model_for(spacecraft, kind)

    stage("initial state")
    lsq_res = None
    summary: dict[str, object] = {}
    if uncontrolled_flight or kind == "generic":
        # (2) with the gyrostat q (dim 12) for the uncontrolled flight, constant ε for generic
        fit_model = models.model_for(spacecraft, "gyrostat" if uncontrolled_flight else kind)
        h_dot0 = pm.fit(pm.t[:1], derivative=1)[0]
        lsq_res = lsq.solve(fit_model, env, t_grid, pm.h, h_dot0=h_dot0)
        if uncontrolled_flight:
            z_q = gyrostat_significance(lsq_res)
            summary["lsq_q_over_sigma"] = z_q.tolist()
            if options.model == "auto":
                kind = "gyrostat" if np.max(z_q) > GYROSTAT_SIGNIFICANCE else "uncontrolled"
                model = models.model_for(spacecraft, kind)
        d = lsq_res.dim
        n_keep = 6 + model.n_params  # (δθ, ω, p[, q]) or (δθ, ω, ε)
        keep = np.r_[0:n_keep, d : d + 3]  # … and Δ
        g0, omega0 = lsq_res.g0, lsq_res.omega0
        params0, bias0 = lsq_res.params[: model.n_params], lsq_res.bias
        p0 = lsq_res.inflation * lsq_res.cov_bias[np.ix_(keep, keep)]
    else:
        g_nom, omega0 = nominal_state(model, env)
        g0, psi = free_axis_search(model, env, t_grid, pm.h, g_nom, omega0)
        summary["free_axis_rotation_deg"] = np.degrees(psi)
        params0 = np.zeros(3)
        bias0 = np.zeros(3)
        axis = free_axis(model)
        p0 = np.zeros((12, 12))
        p0[:3, :3] = np.radians(3.0) ** 2 * np.eye(3) + np.radians(30.0) ** 2 * np.outer(axis, axis)
        p0[3:6, 3:6] = np.eye(3) * 1e-4**2
        p0[6:9, 6:9] = np.eye(3) * 1e-6**2
        p0[9:, 9:] = np.eye(3) * 500.0**2
    noise = options.noise or default_noise(
        model, options.eps_factor, options.free_axis_factor, options.sigma_meas
    )
    if options.noise is None and kind == "uncontrolled":
        noise = _uncontrolled_noise(spacecraft, env, lsq_res, options.step_s, options.sigma_meas)

    if options.method == "lsq":
        stage("least squares (7)")
        if lsq_res is None:
            lsq_res = lsq.solve(model, env, t_grid, pm.h, g0=g0, omega0=omega0)
        else:
            model = fit_model
        smoothed, primary_cov = _series_from_lsq(lsq_res)
        filtered = smoothed
        params_series = np.tile(lsq_res.params, (len(t_grid), 1))
        summary.update(_lsq_summary(lsq_res))
    else:
        stage("filter (12) and smoother (13)" if options.method == "ekf" else "UKF + RTS")
        if options.method == "ekf":
            runner = kalman.ekf_smoother
        else:
            from estimator.estimation import ukf  # filterpy and scipy.stats load only for the UKF

            runner = ukf.ukf_smoother
        filt, smooth = runner(model, env, t_grid, pm.h, g0, omega0, params0, bias0, p0, noise)
        filtered, smoothed = _series_from_kalman(filt), _series_from_kalman(smooth)
        primary_cov = smooth.cov
        params_series = smooth.params
        summary.update(_kalman_summary(filt, noise))
        if lsq_res is not None:
            summary.update(_lsq_summary(lsq_res))

    stage("derived quantities (1)")
    nodes = np.rint(t_grid / env.dt).astype(np.int64)
    g = smoothed.g
    r_g, v_g = env.r[nodes], env.v[nodes]
    gt = np.swapaxes(g, 1, 2)
    hhat = np.einsum("kij,kj->ki", gt, env.field[nodes])
    residuals = pm.h - hhat - smoothed.bias
    a = env.orbital[nodes] @ g
    gamma, delta, beta = angles_from_matrix(a)
    delta_prime = np.angle(np.exp(1j * (delta + argument_of_latitude(r_g, v_g))))
    gamma_g, delta_g, beta_g = angles_from_matrix(g)
    angles = np.column_stack([gamma, delta, beta, delta_prime, gamma_g, delta_g, beta_g])
    omega_dot = models.angular_acceleration(model, env, nodes, g, smoothed.omega, params_series)
    r_b = np.einsum("kij,kj->ki", gt, r_g)
    v_b = np.einsum("kij,kj->ki", gt, v_g)
    c = float(spacecraft.ballistic_coefficient)
    micro, micro_std = {}, {}
    for point in spacecraft.points:
        micro[point.name], micro_std[point.name] = _microaccel_and_std(
            model, env, nodes, g, smoothed.omega, params_series, primary_cov, point.d, c
        )

    dim = lsq_res.dim if options.method == "lsq" else kalman.tangent_size(model)
    sigma = float(np.sqrt(np.sum(residuals**2) / max(residuals.size - dim, 1)))
    summary = {
        "method": options.method,
        "model": model.kind,
        "start": str(format_iso(pm.t[0])),
        "end": str(format_iso(pm.t[-1])),
        "step_s": options.step_s,
        "grid_points": len(t_grid),
        "sigma_nT": sigma,
        "pseudo_rms_nT": pm.rms.tolist(),
        "pseudo_harmonics": pm.fit.harmonics.tolist(),
        "pseudo_trend_degree": pm.fit.degrees.tolist(),
        "pseudo_samples_used": pm.fit.n_used,
        "pseudo_samples_rejected": pm.fit.n_rejected,
        **_std_ranges(smoothed),
        **summary,
    }
    return Reconstruction(
        t=pm.t,
        method=options.method,
        model=model,
        pseudo=pm,
        environment=env,
        filtered=filtered,
        smoothed=smoothed,
        angles=angles,
        model_field=hhat,
        residuals=residuals,
        omega_dot=omega_dot,
        e=radial_unit(r_b),
        ba=drag_term(v_b, env.rho[nodes], c),
        sun=np.einsum("kij,kj->ki", gt, env.sun[nodes]),
        microaccel=micro,
        microaccel_std=micro_std,
        summary=summary,
        lsq=lsq_res,
    )


def _uncontrolled_noise(spacecraft, env, res: lsq.LsqResult, step_s: float, sigma_meas):
    """The paper's L_n for (3), with the ω variance raised to cover, per step, the gyrostatic
    acceleration that (3) leaves out: q_ω ≥ (max_n |ω̇_(2) − ω̇_(3)| · step)², evaluated along
    the least-squares solution of (2)."""
    base = default_noise(models.model_for(spacecraft, "uncontrolled"), sigma_meas=sigma_meas)
    nodes = np.rint(res.t / env.dt).astype(np.int64)
    full = models.angular_acceleration(
        models.model_for(spacecraft, "gyrostat"), env, nodes, res.g, res.omega, res.params
    )
    reduced = models.angular_acceleration(
        models.model_for(spacecraft, "uncontrolled"), env, nodes, res.g, res.omega, res.params[:3]
    )
    missing = float(np.max(np.linalg.norm(full - reduced, axis=1)))
    return replace(base, q_omega=max(base.q_omega, (missing * step_s) ** 2))


def gyrostat_significance(res: lsq.LsqResult) -> np.ndarray:
    """|q_i| / σ_i of a least-squares fit of (2) (σ from the inflated covariance)."""
    if res.dim != 12:
        raise ValueError(f"expected a fit of the gyrostat model (2), dim z = 12, got {res.dim}")
    std_q = np.sqrt(res.inflation * np.diag(res.cov)[9:12])
    return np.abs(res.params[3:6]) / std_q


def _std_ranges(state: StateSeries) -> dict[str, object]:
    def rng(x, scale=1.0):
        return [float(np.min(x) * scale), float(np.max(x) * scale)]

    std = state.std
    out = {
        "std_attitude_deg": rng(std[:, 0:3], np.degrees(1.0)),
        "std_omega": rng(std[:, 3:6]),
        "std_k": rng(std[:, 6:9]),
        "std_bias_nT": rng(std[:, 9:12]),
    }
    if state.gyrostat_std is not None:
        out["std_gyrostat_q"] = rng(state.gyrostat_std)
        out["gyrostat_q_final"] = state.gyrostat[-1].tolist()
    return out


def _kalman_summary(filt: kalman.KalmanResult, noise: kalman.NoiseSettings) -> dict[str, object]:
    nis = filt.nis[np.isfinite(filt.nis)]
    gyro = {"noise_q_gyrostat": list(noise.q_gyrostat)} if filt.params.shape[1] == 6 else {}
    return {
        "noise_sigma_meas_nT": noise.sigma_meas,
        "noise_q_attitude": noise.q_attitude,
        "noise_q_omega": noise.q_omega,
        "noise_q_params": list(noise.q_params),
        **gyro,
        "noise_q_bias": noise.q_bias,
        "nis_mean": float(np.mean(nis)) if nis.size else float("nan"),
        "nis_p95": float(np.percentile(nis, 95)) if nis.size else float("nan"),
        "nis_expected": 3.0,
        "outliers_rejected": filt.n_rejected,
    }


def _lsq_summary(res: lsq.LsqResult) -> dict[str, object]:
    """The least-squares figures (the solution itself, or the filter's starting point)."""
    std = np.sqrt(np.diag(res.cov))
    return {
        "lsq_dim_z": res.dim,
        "lsq_iterations": res.iterations,
        "lsq_converged": res.converged,
        "lsq_sigma_nT": res.sigma,
        "lsq_covariance_inflation": res.inflation,
        "lsq_angles0_deg": np.degrees(res.angles0).tolist(),
        "lsq_angles0_std_deg": np.degrees(res.angles0_std).tolist(),
        "lsq_omega0": res.omega0.tolist(),
        "lsq_omega0_std": std[3:6].tolist(),
        "lsq_params": res.params.tolist(),
        "lsq_params_std": std[6:].tolist(),
        "lsq_bias_nT": res.bias.tolist(),
        "lsq_bias_std_nT": np.sqrt(np.diag(res.cov_bias))[res.dim :].tolist(),
    }
