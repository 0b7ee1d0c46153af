"""Noise self-tuning and control-gain estimation from the data (docs/method.md §10.8, §10.9).

Beyond the paper, which picks ξ, K_n, L_n by trial (docs/method.md §8):

* **Noise.** K_n = σ1² I and L_n (per grid step) are those of the paper's preset for the model
  times two factors: a common ``scale`` c on K_n and L_n, and a ``factor`` f on the block of
  L_n the reduced model leaves to the process noise (the ε random walk of (4), (5), orbital-pd
  and generic; the attitude, ω and p(, q) entries of the uncontrolled (2), (3)). Both maximize
  the innovation log-likelihood ℓ of the forward filter (12)
  (:meth:`estimator.estimation.kalman.KalmanResult.loglik`). The common scale is concentrated
  out: with K_n, L_n and P0 all × c the innovations ν_n are unchanged and S_n × c, so
  ĉ = Σ NIS_n / (3 × measurements) from every run. f is searched on a one-decade grid in
  log10 f (walking while the best point is at an edge), then refined by the vertex of the
  parabola through the best point and its two neighbours.
* **Correlated errors.** The pseudo-measurement errors are correlated over a few grid steps
  (the Fourier series (6) smooths the noise), and a white-noise likelihood on every node would
  prefer a filter that follows them. The tuning runs therefore use every k-th node
  (:func:`decimation`), and the full-grid filter gets K_n and L_n × k: the estimates of the
  tuned (f, c), the covariances of k-fold fewer independent errors.
* **Gains.** The per-axis gains of the three-axis variant (docs/method.md §10.7) are chosen the
  same way (:func:`best_gains`): first the best common multiple of the nominal gains, then
  coordinate ascent over the axes among a few multiples of the nominal ξ: the nominal ξ of
  spacecraft.toml is rarely the controller's.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from estimator.dynamics.models import ModelKind, MotionModel
from estimator.environment.grid import Environment
from estimator.estimation import kalman
from estimator.estimation.kalman import KalmanResult, NoiseSettings, Prior

#: Step of the coarse search in log10 of the process-noise factor (one decade).
FACTOR_STEP = 1.0
#: Largest number of forward-filter runs of one noise tuning (3 to 4 are typical).
MAX_TUNING_RUNS = 6
#: Range of the process-noise factor searched, in decades from the preset (log10 f). For (2),
#: (3) down to 10⁻²: at 10⁻⁴ the samples gained (0.037° → 0.019°) but the drawn flights' σ
#: stopped covering the field-model error (median NEES 14 against 6.9, uncontrolled seeds
#: 1000–1011). For the controlled models and generic the same two decades below the preset
#: (the paper's ε variance × EPS_FACTOR): with the wheel momentum in the state the likelihood
#: of most drawn flights peaks there (orbital seeds 2000–2011: attitude p90 0.242° → 0.202°,
#: median NEES 1.1 → 2.0; with the preset as the floor, as before, σ shrank below it at
#: f = 10⁻⁴ on the samples: NEES 25).
FACTOR_RANGE = (-2.0, 5.0)
#: Candidate gains per axis, × the nominal ξ: steps of √2 over ξ/8…ξ (the range of the drawn
#: flights' gains; a controller's gains are rarely known better than a factor of two).
GAIN_RATIOS = tuple(float(2.0 ** (-k / 2)) for k in range(7))
#: Largest factor between the full-grid filter's best common scale and 1/k of a consistent
#: tuning (:attr:`Tuned.consistent`).
CONSISTENT_SCALE = 10.0
#: Passes of the coordinate ascent over the three axes.
GAIN_PASSES = 2


# Prior of the controlled models (docs/method.md §7: "x̂0 the nominal state, the parameters and P0
# close to typical uncontrolled values"; §10.6):
#: σ of the attitude across the free axis: the control holds the nominal to a few degrees.
PRIOR_TILT_SD = np.radians(3.0)
#: σ about the free axis after the 10°/1° search of ψ (a wrong 10° cell is still covered).
PRIOR_FREE_AXIS_SD = np.radians(30.0)
#: σ of ω (rad/s): rates of a held attitude are ~1e-5 s⁻¹, one decade of room.
PRIOR_OMEGA_SD = 1e-4
#: σ of ε (s⁻²): the control accelerations of a ξ = 0.01 s⁻¹ law at a 1° error are ~2e-6.
PRIOR_EPS_SD = 1e-6
#: σ of the magnetometer biases Δ (nT): the population draws constant biases up to 500 nT.
PRIOR_BIAS_SD = 500.0


@dataclass(frozen=True)
class Tuned:
    """A tuned filter run: the noise chosen, its figures and the forward pass at that noise.

    ``factor`` f and ``scale`` c relative to ``base`` (see the module docstring); ``loglik``
    ℓ of the forward pass at the chosen noise; ``evaluations`` (log10 f, ℓ at its best c) of
    every run; ``filtered`` the forward pass with ``noise``.
    """

    model: MotionModel
    base: NoiseSettings
    noise: NoiseSettings
    factor: float
    scale: float
    loglik: float
    n_measurements: int
    runs: int
    filtered: KalmanResult
    evaluations: list[tuple[float, float]] = field(default_factory=list)
    decimation: int = 1

    @property
    def consistent(self) -> bool:
        """The full-grid forward pass agrees with the tuning runs: its best common scale is
        within CONSISTENT_SCALE of 1/k (K_n × k), i.e. it did not diverge from them."""
        ratio = self.filtered.best_scale() * self.decimation
        return bool(np.isfinite(ratio) and 1 / CONSISTENT_SCALE <= ratio <= CONSISTENT_SCALE)

    def bic(self, extra_parameters: int = 0) -> float:
        """−2ℓ + k ln(3M): k = the two tuned factors + ``extra_parameters`` (e.g. gains)."""
        k = 2 + extra_parameters
        return -2.0 * self.loglik + k * np.log(3 * max(self.n_measurements, 1))


def scaled_noise(
    base: NoiseSettings,
    kind: ModelKind,
    factor: float,
    scale: float,
    r_mult: float = 1.0,
    l_mult: float = 1.0,
) -> NoiseSettings:
    """``base`` with the model's free block of L_n × ``factor``, then K_n and all of L_n ×
    ``scale``; K_n × ``r_mult`` and L_n × ``l_mult`` more (σ1 × √(scale·r_mult))."""
    kind = ModelKind(kind)
    q_att, q_om = base.q_attitude, base.q_omega
    q_par = np.asarray(base.q_params, dtype=float)
    q_gyr = np.asarray(base.q_gyrostat, dtype=float)
    if kind in (ModelKind.UNCONTROLLED, ModelKind.GYROSTAT):
        q_att, q_om, q_par, q_gyr = q_att * factor, q_om * factor, q_par * factor, q_gyr * factor
    else:
        q_par = q_par * factor
    q_scale = scale * l_mult
    return replace(
        base,
        sigma_meas=float(base.sigma_meas * np.sqrt(scale * r_mult)),
        q_attitude=float(q_att * q_scale),
        q_omega=float(q_om * q_scale),
        q_params=_triple(q_par * q_scale),
        q_gyrostat=_triple(q_gyr * q_scale),
        q_aero=_triple(np.asarray(base.q_aero, dtype=float) * l_mult),
        q_bias=float(base.q_bias * q_scale),
    )


def _triple(values: np.ndarray) -> tuple[float, float, float]:
    """A 3-vector as the tuple of floats NoiseSettings and MotionModel hold."""
    x, y, z = (float(v) for v in values)
    return x, y, z


def decimation(duration_s: float, step_s: float, max_harmonics: int) -> int:
    """Grid nodes per independent pseudo-measurement error: a Fourier series of K harmonics
    over T smooths the noise with a correlation time ≈ T/(2K) (the first zero of its kernel);
    1…MAX_DECIMATION."""
    if max_harmonics <= 0:
        return MAX_DECIMATION
    k = round(duration_s / (2.0 * max_harmonics) / step_s)
    return int(np.clip(k, 1, MAX_DECIMATION))


#: Largest decimation of the tuning runs.
MAX_DECIMATION = 10


#: ℓ and best common scale of decimated runs already made (:func:`profile`), by run: the
#: candidates of one model choice revisit many (the start of each tuning, the second pass of
#: the gain search), and a run depends on nothing but its key (:attr:`_Runner.key`).
Memo = dict[tuple[object, ...], tuple[float, float]]


class _Runner:
    """Forward filters (12) of one model on the grid decimated by ``k`` (L_n × k per node);
    ``memo`` (optional) keeps the results of :func:`profile` across runners."""

    def __init__(
        self,
        model: MotionModel,
        env: Environment,
        t_grid: np.ndarray,
        h: np.ndarray,
        prior: Prior,
        base: NoiseSettings,
        k: int,
        memo: Memo | None = None,
    ) -> None:
        self.model, self.env, self.prior, self.base, self.k = model, env, prior, base, k
        self.t, self.h = t_grid[::k], h[::k]
        self.runs = 0
        self.memo = memo
        # everything a run depends on but (f, c): the data, prior and environment by identity
        # (a memo lives within one reconstruction, while they do), the rest by value
        self.key = (
            *(id(x) for x in (env, t_grid, h, prior)),
            base,
            k,
            model.kind,
            model.lam,
            model.mu,
            tuple(model.gains.tolist()),
            model.nominal.tobytes(),
            model.wheels,
            model.wheel_rate,
            model.aero,
        )

    def __call__(self, log_f: float, scale: float) -> KalmanResult:
        self.runs += 1
        noise = scaled_noise(self.base, self.model.kind, 10.0**log_f, scale, l_mult=self.k)
        with np.errstate(over="ignore", invalid="ignore"):  # a candidate may diverge: ℓ says so
            return kalman.ekf(self.model, self.env, self.t, self.h, self.prior, noise)


def profile(runner: _Runner, log_f: float, scale: float) -> tuple[float, float]:
    """(ℓ at the run's best common scale, that scale × ``scale``) of one decimated run (from
    ``runner.memo`` if it was made before: counted in ``runner.runs`` all the same)."""
    key = (*runner.key, float(log_f), float(scale))
    if runner.memo is not None and key in runner.memo:
        runner.runs += 1
        return runner.memo[key]
    try:
        res = runner(log_f, scale)
    except np.linalg.LinAlgError:  # the filter diverged to a singular S_n
        out = (-np.inf, scale)
    else:
        c = res.best_scale()
        ell = res.loglik(c)
        out = ((ell if np.isfinite(ell) else -np.inf), scale * c)
    if runner.memo is not None:
        runner.memo[key] = out
    return out


def tune_noise(
    model: MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    prior: Prior,
    base: NoiseSettings,
    start_log10: float = 0.0,
    k: int = 1,
    scale0: float = 1.0,
    max_runs: int = MAX_TUNING_RUNS,
    memo: Memo | None = None,
) -> Tuned:
    """Maximize the innovation likelihood over (scale, factor) of ``base`` (module docstring);
    LinAlgError when even the best factor's full-grid filter diverges to a singular S_n.

    The runs use every ``k``-th node (:func:`decimation`: nearly independent pseudo-measurement
    errors, so that the white-noise likelihood is not fooled by their correlation) with L_n × k
    per node. The first run (f = 10^start_log10, c = ``scale0``) fixes the common scale for the
    next ones, so that P0, which is not scaled, keeps its weight; each run's ℓ is taken at its
    own best c. The noise returned is for the full grid: K_n and L_n of (f, c) both × k, so
    the same gains as (f, c) and covariances × k (k correlated nodes carry the information of
    one independent error); ``filtered`` is the forward pass on the full grid. ``memo``: the
    decimated runs already made (:data:`Memo`), shared by the tunings of one model choice.
    """
    t_grid, h = np.asarray(t_grid, dtype=float), np.asarray(h, dtype=float)
    run = _Runner(model, env, t_grid, h, prior, base, k, memo)
    lo, hi = FACTOR_RANGE
    start_log10 = float(np.clip(start_log10, lo, hi))
    evals: dict[float, tuple[float, float]] = {start_log10: profile(run, start_log10, scale0)}
    scale = evals[start_log10][1]
    for log_f in (start_log10 - FACTOR_STEP, start_log10 + FACTOR_STEP):
        if lo <= log_f <= hi:
            evals[log_f] = profile(run, log_f, scale)
    while run.runs < max_runs:
        xs = sorted(evals)
        best = max(xs, key=lambda x: evals[x][0])
        if best == xs[0] and best - FACTOR_STEP >= lo:
            evals[best - FACTOR_STEP] = profile(run, best - FACTOR_STEP, scale)
        elif best == xs[-1] and best + FACTOR_STEP <= hi:
            evals[best + FACTOR_STEP] = profile(run, best + FACTOR_STEP, scale)
        else:
            break
    xs = sorted(evals)
    best = max(xs, key=lambda x: evals[x][0])
    i = xs.index(best)
    log_f, c, ell = best, evals[best][1], evals[best][0]
    if 0 < i < len(xs) - 1 and all(np.isfinite(evals[x][0]) for x in xs[i - 1 : i + 2]):
        x3 = np.array(xs[i - 1 : i + 2])
        y3 = np.array([evals[x][0] for x in x3])
        a, b, _ = np.polyfit(x3, y3, 2)
        if a < 0:
            log_f = float(np.clip(-b / (2 * a), x3[0], x3[2]))
            c = float(np.exp(np.interp(log_f, x3, [np.log(evals[x][1]) for x in x3])))
            ell = float(np.polyval([a, b, _], log_f))
    noise = scaled_noise(base, model.kind, 10.0**log_f, c, r_mult=k, l_mult=k)
    with np.errstate(over="ignore", invalid="ignore"):  # judged by Tuned.consistent
        final = kalman.ekf(model, env, t_grid, h, prior, noise)
    return Tuned(
        model=model,
        base=base,
        noise=noise,
        factor=float(10.0**log_f),
        scale=float(c),
        loglik=ell,
        n_measurements=len(run.t),
        runs=run.runs,
        filtered=final,
        evaluations=sorted((x, evals[x][0]) for x in evals),
        decimation=k,
    )


def best_gains(
    model: MotionModel,
    env: Environment,
    t_grid: np.ndarray,
    h: np.ndarray,
    prior: Prior,
    tuned: Tuned,
    free: int,
    passes: int = GAIN_PASSES,
    memo: Memo | None = None,
) -> tuple[MotionModel, int]:
    """The per-axis gains of the three-axis ``model`` by the likelihood (module docstring):
    the best common multiple GAIN_RATIOS × the nominal gains, then coordinate ascent over the
    body axes, each gain among GAIN_RATIOS × the largest nominal ξ (and 0 on the ``free``
    axis, the paper's (4)/(5)), with the noise of ``tuned`` (common scale concentrated).
    Returns the model with those gains and the number of filter runs (evaluations; those
    found in ``memo``, :data:`Memo`, are not run again)."""
    nominal = float(np.max(model.gains))
    t_grid, h = np.asarray(t_grid, float), np.asarray(h, float)
    log_f = float(np.log10(tuned.factor))

    def loglik(gains: np.ndarray) -> float:
        cand = replace(model, xi=_triple(gains))
        run = _Runner(cand, env, t_grid, h, prior, tuned.base, tuned.decimation, memo)
        return profile(run, log_f, tuned.scale)[0]

    gains = model.gains
    best = loglik(gains)
    runs = 1
    for ratio in GAIN_RATIOS[1:]:  # a common scale first: the nominal ξ is often off by it
        ell = loglik(model.gains * ratio)
        runs += 1
        if ell > best:
            best, gains = ell, model.gains * ratio
    for _ in range(passes):
        moved = False
        for axis in range(3):
            ratios = (0.0, *GAIN_RATIOS) if axis == free else GAIN_RATIOS
            for ratio in ratios:
                trial = gains.copy()
                trial[axis] = ratio * nominal
                if np.isclose(trial[axis], gains[axis]):
                    continue
                ell = loglik(trial)
                runs += 1
                if ell > best:
                    best, gains, moved = ell, trial, True
        if not moved:
            break
    return replace(model, xi=_triple(gains)), runs
