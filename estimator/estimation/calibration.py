"""Magnetometer calibration from the flight itself (docs/method.md, "Beyond the paper:
magnetometer calibration"): numerics only.

Measurement model, components in the magnetometer's stated frame (``sensor_to_body``)::

    h_meas = (I + D) R H + b + Σ_k c_k i_k(t) + ε                                   (C1)

D symmetric (three scale-factor errors on the diagonal, three non-orthogonality terms off it),
R the rotation of the true sensor axes from the stated ones (the mounting error), b the bias
(nT), c_k the field coil k adds per ampere (nT/A), i_k(t) its current (A), H the model field.
The calibrated field handed to the estimator is

    h = (I + D)⁻¹ (h_meas − b − Σ_k c_k i_k) = R H + (I + D)⁻¹ ε                      (C2)

* :func:`twostep` needs no attitude: |H| from the model field along the orbit against
  |h_meas|. TWOSTEP (Alonso & Shuster 2002): a centred linear first estimate of
  z = |h_meas|² − |H|² (C4), then Gauss–Newton on the exact scalar measurement

      |(I + D)⁻¹ (h_meas − b − Σ_k c_k i_k)| = |H| + ν                               (C3)

  with the coil currents as a time-varying bias (Springmann & Cutler 2012). R is not seen.
* :func:`fit_with_attitude` takes H in the stated sensor frame from a reference attitude (a
  star tracker): (C1) is linear in A = (I + D) R, b and c_k; the polar decomposition A = P U
  (P symmetric positive definite, U a rotation) gives I + D = P and R = U.

Both return a :class:`Calibration` with the covariance of the parameter vector
``[D11 D22 D33 D12 D13 D23, b1 b2 b3, c_1 (3) … c_K (3), (φ1 φ2 φ3)]`` (φ the rotation vector
of R, with an attitude only). A weak prior (:data:`PRIOR_SD`) keeps directions the flight
does not resolve at their prior σ instead of a singular matrix. The residuals (mostly the
field model's own error, smooth along the orbit) are not white: the covariance is that of
least squares with the noise variance multiplied by the residuals' integrated
autocorrelation time τ (samples per independent sample, :func:`correlation_factor`), then
widened by κ ≥ 1 when the fits on the two halves of the span disagree beyond their own σ
(:func:`consistency_factor`): a field-model error correlated over the whole span, or a
direction the orbit covers in one half only, shows there and nowhere else.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from estimator.astro.frames import matrix_to_rotvec, rotvec_to_matrix

#: prior 1σ of a scale/non-orthogonality term of D, of a bias component (nT) and of a coupling
#: component (nT/A): far wider than any platform sensor's (issue: 0.5–2 %, ≤ a few µT, ≤ a few
#: µT/A), so that only directions the data do not resolve are held by it
PRIOR_SD = {"d": 0.1, "bias_nt": 50_000.0, "coupling_nt_per_a": 1.0e6}
_D_INDEX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
_D_NAMES = ("D11", "D22", "D33", "D12", "D13", "D23")


@dataclass(frozen=True)
class Calibration:
    """The parameters of (C1), their covariance (order: :attr:`parameters`) and the fit.

    ``rotation`` is R (stated sensor axes → true sensor axes); identity when not fitted.
    ``residual_rms_nt`` per axis (with an attitude) or of the magnitude (3,) repeated;
    ``correlation`` the factor τ applied to the noise variance; ``consistency`` the factor κ
    the covariance was widened by so that the two halves of the span agree
    (:func:`consistency_factor`)."""

    d: np.ndarray
    bias_nt: np.ndarray
    coupling_nt_per_a: np.ndarray
    rotation: np.ndarray
    covariance: np.ndarray
    parameters: tuple[str, ...]
    residual_rms_nt: np.ndarray
    samples: int
    with_attitude: bool
    correlation: float = 1.0
    consistency: float = 1.0

    @property
    def sd(self) -> np.ndarray:
        """1σ of each parameter (same order as :attr:`parameters`)."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    @property
    def vector(self) -> np.ndarray:
        """The parameter vector in the order of :attr:`parameters`."""
        return parameter_vector(self.d, self.bias_nt, self.coupling_nt_per_a, self.rotation,
                                self.with_attitude)  # fmt: skip

    def rotation_sd_rad(self) -> float:
        """RMS per axis of the 1σ of φ (rad): 0 when R was not fitted."""
        if not self.with_attitude:
            return 0.0
        return float(np.sqrt(np.mean(np.diag(self.covariance)[-3:])))


def parameter_names(coils: int, with_attitude: bool) -> tuple[str, ...]:
    """Names of the parameter vector: D, b, c_k (``c{k}_{axis}``, k from 1), φ."""
    names = [*_D_NAMES, "b1", "b2", "b3"]
    names += [f"c{k + 1}_{a}" for k in range(coils) for a in (1, 2, 3)]
    return tuple(names + (["phi1", "phi2", "phi3"] if with_attitude else []))


def parameter_vector(
    d: np.ndarray,
    bias_nt: np.ndarray,
    coupling_nt_per_a: np.ndarray,
    rotation: np.ndarray | None = None,
    with_attitude: bool = False,
) -> np.ndarray:
    """D (6 terms), b, c_k, and φ = log R when ``with_attitude``."""
    parts = [np.array([d[i, j] for i, j in _D_INDEX]), np.asarray(bias_nt, float)]
    parts.append(np.asarray(coupling_nt_per_a, float).reshape(-1))
    if with_attitude:
        parts.append(matrix_to_rotvec(np.eye(3) if rotation is None else rotation))
    return np.concatenate(parts)


def symmetric(terms: npt.ArrayLike) -> np.ndarray:
    """D from its six terms ``[D11 D22 D33 D12 D13 D23]``."""
    t = np.asarray(terms, float)
    d = np.zeros((3, 3))
    for value, (i, j) in zip(t, _D_INDEX, strict=True):
        d[i, j] = d[j, i] = value
    return d


def coil_currents(currents_a: npt.ArrayLike | None, n: int) -> np.ndarray:
    """Currents as an (n, K) array (K = 0 without coils)."""
    if currents_a is None:
        return np.zeros((n, 0))
    i = np.asarray(currents_a, float)
    return i.reshape(n, -1)


def calibrated_field(
    h_meas_nt: npt.ArrayLike,
    currents_a: npt.ArrayLike | None,
    d: np.ndarray,
    bias_nt: np.ndarray,
    coupling_nt_per_a: np.ndarray,
) -> np.ndarray:
    """(C2): h = (I + D)⁻¹ (h_meas − b − Σ_k c_k i_k), (N, 3) nT (R H in the stated frame)."""
    h = np.asarray(h_meas_nt, float).reshape(-1, 3)
    i = coil_currents(currents_a, len(h))
    c = np.asarray(coupling_nt_per_a, float).reshape(-1, 3)
    if i.shape[1] != len(c):
        raise ValueError(f"{i.shape[1]} coil currents for {len(c)} coupling vectors")
    y = h - np.asarray(bias_nt, float) - i @ c
    return np.linalg.solve(np.eye(3) + d, y.T).T


#: The spread of these errors on platform magnetometers, 1σ (issue 20: scale 0.5–2 %,
#: non-orthogonality 0.1–1°, couplings of hundreds to a few thousand nT/A): the prior under
#: which a calibration is applied (:func:`resolved`).
PLATFORM_SD = {"d": 0.02, "coupling_nt_per_a": 3000.0}


def resolved(
    d: np.ndarray,
    bias_nt: np.ndarray,
    coupling_nt_per_a: np.ndarray,
    parameters: tuple[str, ...],
    covariance: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """D, b and the couplings as applied to another segment (docs/calibration.md, *Applying a
    calibration*): each term of D and of the couplings times w = s²/(s² + σ²), σ its fitted 1σ
    and s the platform spread :data:`PLATFORM_SD` — its posterior mean under that prior, so a
    term the flight resolves (σ ≪ s) is applied as fitted and one it does not (σ ≳ s) falls
    back towards 0, where a wrong value would cost more than the error it removes; the other
    terms (b, and φ, which is not returned) move to their conditional mean given the shrunk
    ones, b + C_bS C_SS⁻¹ (p_S′ − p_S), so that the magnitude the fit matched stays matched.
    Returns (D, b, c, the smallest w)."""
    c_in = np.asarray(coupling_nt_per_a, dtype=float).reshape(-1, 3)
    p = parameter_vector(d, bias_nt, c_in, None, False)
    n = len(p)  # D, b, c_k: the leading parameters (φ, if fitted, follows them)
    cov = np.asarray(covariance, dtype=float)[:n, :n]
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    spread = np.array(
        [
            PLATFORM_SD["d"] if name.startswith("D") else PLATFORM_SD["coupling_nt_per_a"]
            for name in parameters[:n]
        ]
    )
    shrunk = np.array([name.startswith(("D", "c")) for name in parameters[:n]])
    w = np.where(shrunk, spread**2 / (spread**2 + sd**2), 1.0)
    p_new = p * w
    kept = ~shrunk
    moved = shrunk & (w < 1.0)
    if np.any(moved) and np.any(kept):
        c_ss = cov[np.ix_(moved, moved)]
        c_bs = cov[np.ix_(kept, moved)]
        shift = c_bs @ np.linalg.lstsq(c_ss, p_new[moved] - p[moved], rcond=None)[0]
        p_new[kept] = p[kept] + shift
    d_out = symmetric(p_new[:6])
    return d_out, p_new[6:9], p_new[9:].reshape(-1, 3), float(np.min(w[shrunk], initial=1.0))


def correlation_factor(residuals: np.ndarray) -> float:
    """Integrated autocorrelation time τ = 1 + 2 Σ_{k≥1} ρ_k of residuals (N,) or (N, m)
    (columns averaged), the sum stopped at the first ρ_k ≤ 0 (at most N/4 lags): N/τ is the
    number of independent samples. 1 for white noise."""
    r = np.asarray(residuals, float)
    r = r.reshape(len(r), -1) - r.reshape(len(r), -1).mean(axis=0)
    n = len(r)
    var = float(np.sum(r * r))
    if n < 8 or var <= 0:
        return 1.0
    size = 1 << int(np.ceil(np.log2(2 * n)))
    spectrum = np.fft.rfft(r, size, axis=0)
    acf = np.fft.irfft(np.abs(spectrum) ** 2, size, axis=0)[:n].sum(axis=1) / var
    tau = 1.0
    for k in range(1, n // 4):
        if acf[k] <= 0:
            break
        tau += 2.0 * acf[k]
    return float(tau)


def consistency_factor(p1: np.ndarray, cov1: np.ndarray, p2: np.ndarray, cov2: np.ndarray) -> float:
    """κ = max(1, δᵀ (Σ1 + Σ2)⁻¹ δ / n), δ = p1 − p2: the χ² per degree of freedom of the
    difference of two independent fits of the same parameters (the Birge ratio, squared).
    Near 1 when the two agree within their σ; the whole covariance is scaled by it."""
    fitted = np.diag(cov1 + cov2) > 0  # parameters held fixed (zero variance) left out
    delta = (np.asarray(p1, float) - np.asarray(p2, float))[fitted]
    chi2 = float(delta @ np.linalg.solve((cov1 + cov2)[np.ix_(fitted, fitted)], delta))
    return max(1.0, chi2 / max(len(delta), 1))


def _split_halves(fit: Callable[..., Calibration], n: int, *arrays: np.ndarray | None) -> float:
    """κ of :func:`consistency_factor` between ``fit`` on the first and the second half of
    the samples (``arrays`` cut alike; None stays None); 1 when a half is too short."""
    half = n // 2
    try:
        first_half = fit(*(None if x is None else x[:half] for x in arrays))
        second_half = fit(*(None if x is None else x[half:] for x in arrays))
    except (ValueError, np.linalg.LinAlgError):
        return 1.0
    return consistency_factor(
        first_half.vector, first_half.covariance, second_half.vector, second_half.covariance
    )


# ---------------------------------------------------------------------------------------------
# attitude-independent: TWOSTEP with currents
# ---------------------------------------------------------------------------------------------


def _linear_first_step(
    h: np.ndarray, h_norm: np.ndarray, i: np.ndarray, fit_d: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TWOSTEP's centred estimate of (C4) z = |h|² − |H|² = −hᵀE h + 2hᵀQ w − wᵀQ w, with
    Q = (I + D)⁻² = I + E and w = b + Σ c_k i_k: linear in E, Qb, Qc_k, with the terms
    wᵀQw = bᵀQb + 2 Σ i_k bᵀQc_k (+ terms quadratic in the currents, left out: (Σ|c_k i_k|)²
    is far below the noise of z, ≈ 2|H|σ) as extra unknowns; the constant bᵀQb is what the
    centring removes. Returns (D, b, C) (normalized units)."""
    n, k = i.shape
    z = np.sum(h * h, axis=1) - h_norm**2
    cols = []
    if fit_d:
        cols += [-(h[:, 0] ** 2), -(h[:, 1] ** 2), -(h[:, 2] ** 2)]
        cols += [-2 * h[:, 0] * h[:, 1], -2 * h[:, 0] * h[:, 2], -2 * h[:, 1] * h[:, 2]]
    cols += [2 * h[:, a] for a in range(3)]
    cols += [2 * i[:, j] * h[:, a] for j in range(k) for a in range(3)]
    cols += [-np.ones(n)] + [-i[:, j] for j in range(k)]
    x = np.column_stack(cols)
    sol = np.linalg.lstsq(x, z, rcond=1e-10)[0]
    e = symmetric(sol[:6]) if fit_d else np.zeros((3, 3))
    rest = sol[6:] if fit_d else sol
    q = np.eye(3) + e
    w, v = np.linalg.eigh(q)
    if np.any(w <= 0.5) or np.any(w >= 2.0):  # not a plausible calibration: start from zero
        return np.zeros((3, 3)), np.zeros(3), np.zeros((k, 3))
    d = v @ np.diag(w**-0.5) @ v.T - np.eye(3)
    qinv = np.linalg.inv(q)
    b = qinv @ rest[:3]
    c = (qinv @ rest[3 : 3 + 3 * k].reshape(k, 3).T).T
    return d, b, c


def magnitude_residuals(
    p: np.ndarray, h: np.ndarray, h_norm: np.ndarray, i: np.ndarray, fit_d: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """(C3) residuals r = |(I + D)⁻¹ y| − |H|, y = h − b − Σ c_k i_k, and their Jacobian in
    p = [D terms (if ``fit_d``), b, c_k]: with u = P y, v = P u, P = (I + D)⁻¹ (symmetric),
    ∂r/∂b = −v/|u|, ∂r/∂c_k = −i_k v/|u|, ∂r/∂D_ii = −u_i v_i/|u|,
    ∂r/∂D_ij = −(u_i v_j + u_j v_i)/|u| (from ∂P = −P ∂D P)."""
    k = i.shape[1]
    off = 6 if fit_d else 0
    d = symmetric(p[:6]) if fit_d else np.zeros((3, 3))
    b, c = p[off : off + 3], p[off + 3 : off + 3 + 3 * k].reshape(k, 3)
    pm = np.linalg.inv(np.eye(3) + d)
    y = h - b - i @ c
    u = y @ pm
    v = u @ pm
    norm = np.linalg.norm(u, axis=1)
    r = norm - h_norm
    jb = -v / norm[:, None]
    blocks = []
    if fit_d:
        jd = [
            -(u[:, row] * v[:, col] + (u[:, col] * v[:, row] if row != col else 0.0))
            for row, col in _D_INDEX
        ]
        blocks.append(np.column_stack(jd) / norm[:, None])
    blocks.append(jb)
    blocks += [jb * i[:, [j]] for j in range(k)]
    return r, np.column_stack(blocks)


def _cost(
    p: np.ndarray,
    h: np.ndarray,
    h_norm: np.ndarray,
    i: np.ndarray,
    fit_d: bool,
    prior_sd: np.ndarray,
    sigma2: float,
) -> float:
    """The penalized least-squares cost of (C3): |r|²/σ² + |p/σ_prior|²."""
    r, _ = magnitude_residuals(p, h, h_norm, i, fit_d)
    return float(r @ r / sigma2 + np.sum((p / prior_sd) ** 2))


def _levenberg_marquardt(
    p: np.ndarray,
    h: np.ndarray,
    h_norm: np.ndarray,
    i: np.ndarray,
    fit_d: bool,
    prior_sd: np.ndarray,
    sigma2: float,
    iterations: int,
) -> np.ndarray:
    """Gauss–Newton on (C3) with the prior, damped (Levenberg–Marquardt): a step is taken
    only when it lowers :func:`_cost`."""
    cost = _cost(p, h, h_norm, i, fit_d, prior_sd, sigma2)
    lam = 1e-3
    for _ in range(iterations):
        r, jac = magnitude_residuals(p, h, h_norm, i, fit_d)
        normal = jac.T @ jac / sigma2 + np.diag(prior_sd**-2)
        grad = jac.T @ r / sigma2 + p / prior_sd**2
        while lam < 1e12:
            trial = p - np.linalg.solve(normal + lam * np.diag(np.diag(normal)), grad)
            new = _cost(trial, h, h_norm, i, fit_d, prior_sd, sigma2)
            if new < cost:
                break
            lam *= 10.0
        else:
            return p
        done = cost - new < 1e-12 * cost
        p, cost, lam = trial, new, max(lam / 10.0, 1e-9)
        if done:
            break
    return p


def twostep(
    h_meas_nt: npt.ArrayLike,
    h_model_norm_nt: npt.ArrayLike,
    currents_a: npt.ArrayLike | None = None,
    *,
    fit_d: bool = True,
    iterations: int = 20,
    split: bool = True,
) -> Calibration:
    """Attitude-independent calibration (TWOSTEP with currents): D, b, c_k from |h_meas|
    against the model |H| (N,), currents (N, K) A or None. ``fit_d`` False: bias and
    couplings only (D = 0, its covariance rows zero). R is identity (not seen by |H|).
    ``split``: the covariance widened by the halves' κ (:func:`consistency_factor`)."""
    h_raw = np.asarray(h_meas_nt, float).reshape(-1, 3)
    n = len(h_raw)
    i_raw = coil_currents(currents_a, n)
    k = i_raw.shape[1]
    h_norm_raw = np.asarray(h_model_norm_nt, float).reshape(n)
    count = (9 if fit_d else 3) + 3 * k
    if n < count:
        raise ValueError(f"{n} samples cannot determine {count} calibration parameters")
    scale = float(np.median(h_norm_raw))
    i_scale = np.array([max(float(np.sqrt(np.mean(x * x))), 1e-12) for x in i_raw.T])
    h, h_norm, i = h_raw / scale, h_norm_raw / scale, i_raw / i_scale
    d0, b0, c0 = _linear_first_step(h, h_norm, i, fit_d)
    p = np.concatenate([[d0[row, col] for row, col in _D_INDEX] if fit_d else [], b0, c0.ravel()])
    units = np.concatenate([np.ones(6 if fit_d else 0), np.full(3, scale)])
    units = np.concatenate([units, np.repeat(scale / i_scale, 3)])
    prior_sd = np.concatenate(
        [np.full(6 if fit_d else 0, PRIOR_SD["d"]), np.full(3, PRIOR_SD["bias_nt"])]
        + [np.full(3 * k, PRIOR_SD["coupling_nt_per_a"])]
    ) / units  # fmt: skip
    sigma2 = 1e-8  # weight of the fit: (normalized noise)² ≈ (4 nT at 40 µT)²
    starts = [p, np.zeros_like(p)]  # TWOSTEP's first estimate, and no calibration
    fits = [
        _levenberg_marquardt(x, h, h_norm, i, fit_d, prior_sd, sigma2, iterations) for x in starts
    ]
    p = min(fits, key=lambda x: _cost(x, h, h_norm, i, fit_d, prior_sd, sigma2))
    r, jac = magnitude_residuals(p, h, h_norm, i, fit_d)
    sigma2 = max(float(np.mean(r * r)), 1e-16)
    tau = correlation_factor(r)
    cov_norm = np.linalg.inv(jac.T @ jac / (sigma2 * tau) + np.diag(prior_sd**-2))
    p_si = p * units
    cov = cov_norm * np.outer(units, units)
    if not fit_d:
        p_si = np.concatenate([np.zeros(6), p_si])
        full = np.zeros((len(p_si), len(p_si)))
        full[6:, 6:] = cov
        cov = full
    d = symmetric(p_si[:6])
    rms = float(np.sqrt(sigma2)) * scale
    kappa = 1.0
    if split:

        def half_fit(h_: np.ndarray, n_: np.ndarray, i_: np.ndarray | None) -> Calibration:
            return twostep(h_, n_, i_, fit_d=fit_d, iterations=iterations, split=False)

        kappa = _split_halves(half_fit, n, h_raw, h_norm_raw, i_raw if k else None)
    cov = cov * kappa
    return Calibration(
        d=d,
        bias_nt=p_si[6:9],
        coupling_nt_per_a=p_si[9:].reshape(k, 3),
        rotation=np.eye(3),
        covariance=cov,
        parameters=parameter_names(k, False),
        residual_rms_nt=np.full(3, rms),
        samples=n,
        with_attitude=False,
        correlation=tau,
        consistency=kappa,
    )


# ---------------------------------------------------------------------------------------------
# with a reference attitude: linear least squares, polar decomposition
# ---------------------------------------------------------------------------------------------


def polar(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A = P U: P symmetric positive definite, U a rotation (via the SVD A = W S Vᵀ: P = W S Wᵀ,
    U = W Vᵀ); ValueError when det A ≤ 0 (no rotation fits)."""
    w, s, vt = np.linalg.svd(a)
    if np.linalg.det(a) <= 0:
        raise ValueError("the fitted sensor matrix has det ≤ 0: axes swapped or reversed")
    return w @ np.diag(s) @ w.T, w @ vt


def _from_matrix(x: np.ndarray) -> np.ndarray:
    """[A (9, rows), b, C] → the parameter vector [D terms, b, c_k, φ]."""
    stretch, rot = polar(x[:9].reshape(3, 3))
    d = stretch - np.eye(3)
    return np.concatenate([[d[row, col] for row, col in _D_INDEX], x[9:], matrix_to_rotvec(rot)])


def fit_with_attitude(
    h_meas_nt: npt.ArrayLike,
    h_model_sensor_nt: npt.ArrayLike,
    currents_a: npt.ArrayLike | None = None,
    *,
    split: bool = True,
) -> Calibration:
    """(C1) with H known in the stated sensor frame (N, 3), from a reference attitude: per
    axis a linear least squares h_a = A_a·H + b_a + Σ c_ka i_k (weak prior :data:`PRIOR_SD`
    about A = I), then A = (I + D) R by :func:`polar`; the covariance of [D, b, c_k, φ] is
    the least-squares one (noise variance × τ per axis) through the Jacobian of the polar
    decomposition (central differences), widened by the halves' κ when ``split``."""
    h = np.asarray(h_meas_nt, float).reshape(-1, 3)
    n = len(h)
    hm = np.asarray(h_model_sensor_nt, float).reshape(n, 3)
    i = coil_currents(currents_a, n)
    k = i.shape[1]
    if n < 4 + k + 1:
        raise ValueError(f"{n} samples cannot determine {3 * (4 + k)} calibration parameters")
    x = np.column_stack([hm, np.ones(n), i])
    prior_sd = np.concatenate(
        [
            np.full(3, PRIOR_SD["d"]),
            [PRIOR_SD["bias_nt"]],
            np.full(k, PRIOR_SD["coupling_nt_per_a"]),
        ]
    )
    m = x.shape[1]
    sol = np.zeros((m, 3))
    cov_axes = np.zeros((3, m, m))
    rms, taus = np.zeros(3), np.zeros(3)
    for a in range(3):
        mean = np.zeros(m)
        mean[a] = 1.0
        sigma2 = 100.0  # nT², a start: refined from the residuals
        for _ in range(3):
            normal = x.T @ x / sigma2 + np.diag(prior_sd**-2)
            sol[:, a] = np.linalg.solve(normal, x.T @ h[:, a] / sigma2 + mean / prior_sd**2)
            res = h[:, a] - x @ sol[:, a]
            sigma2 = max(float(np.mean(res * res)), 1e-12)
        taus[a] = correlation_factor(res)
        rms[a] = np.sqrt(sigma2)
        cov_axes[a] = np.linalg.inv(x.T @ x / (sigma2 * taus[a]) + np.diag(prior_sd**-2))
    # [A by rows (9), b (3), c_1 … c_K (3 each)] and their covariance (axes independent)
    size = 12 + 3 * k
    xm = np.zeros(size)
    cov_x = np.zeros((size, size))
    for a in range(3):
        pos = [3 * a, 3 * a + 1, 3 * a + 2, 9 + a, *(12 + 3 * j + a for j in range(k))]
        xm[pos] = sol[:, a]
        cov_x[np.ix_(pos, pos)] = cov_axes[a]
    p0 = _from_matrix(xm)
    jac = np.zeros((len(p0), size))
    for col in range(9):
        dx = np.zeros(size)
        dx[col] = 1e-7
        jac[:, col] = (_from_matrix(xm + dx) - _from_matrix(xm - dx)) / 2e-7
    jac[6 : 9 + 3 * k, 9:] = np.eye(3 + 3 * k)
    cov = jac @ cov_x @ jac.T
    kappa = 1.0
    if split:

        def half_fit(h_: np.ndarray, m_: np.ndarray, i_: np.ndarray | None) -> Calibration:
            return fit_with_attitude(h_, m_, i_, split=False)

        kappa = _split_halves(half_fit, n, h, hm, i if k else None)
    cov = cov * kappa
    return Calibration(
        d=symmetric(p0[:6]),
        bias_nt=p0[6:9],
        coupling_nt_per_a=p0[9 : 9 + 3 * k].reshape(k, 3),
        rotation=rotvec_to_matrix(p0[-3:]),
        covariance=cov,
        parameters=parameter_names(k, True),
        residual_rms_nt=rms,
        samples=n,
        with_attitude=True,
        correlation=float(np.max(taus)),
        consistency=kappa,
    )


def currents_at(
    t_s: npt.ArrayLike, t_currents_s: npt.ArrayLike, currents_a: np.ndarray
) -> np.ndarray:
    """Coil currents (M, K) at the times ``t_s`` (s, same origin as ``t_currents_s``): linear
    interpolation, held at the ends; ValueError for a time more than one current step outside."""
    t = np.asarray(t_s, float)
    tc = np.asarray(t_currents_s, float)
    i = np.asarray(currents_a, float).reshape(len(tc), -1)
    step = float(np.median(np.diff(tc))) if len(tc) > 1 else 0.0
    if len(t) and (t.min() < tc[0] - step or t.max() > tc[-1] + step):
        raise ValueError(
            f"the coil currents span {tc[0]:.1f} .. {tc[-1]:.1f} s, the samples "
            f"{t.min():.1f} .. {t.max():.1f} s"
        )
    return (
        np.column_stack([np.interp(t, tc, i[:, j]) for j in range(i.shape[1])])
        if i.shape[1]
        else np.zeros((len(t), 0))
    )


#: a calibration is needed when D (TWOSTEP) explains e = √(misfit_bias² − misfit_D²) of the
#: |B| misfit a constant bias leaves with e ≥ 20 nT (0.03° of a 40,000 nT field) and e at least
#: the misfit it leaves, or e ≥ 40 nT and at least half of it. On drawn flights (1.5 h, seeds 1–8
#: of each mode; 2–3 h, the six of bench/calibration_population.py) this flags all 30 with
#: calibration errors and none of the 30 without.
NEED_MISFIT_NT = (20.0, 40.0)
NEED_RATIO = (1.0, 0.5)


def calibration_need(
    h_meas_nt: npt.ArrayLike, h_model_norm_nt: npt.ArrayLike, max_samples: int = 3000
) -> tuple[float, float]:
    """(|B| misfit RMS after a constant bias, after the bias and D), nT, by :func:`twostep`
    without currents on at most ``max_samples`` evenly spaced samples. The estimator fits a
    constant bias itself; a misfit that D removes (scale factors, non-orthogonality) is one it
    cannot: :func:`needs_calibration` decides."""
    h = np.asarray(h_meas_nt, float).reshape(-1, 3)
    norm = np.asarray(h_model_norm_nt, float).reshape(len(h))
    pick = np.unique(np.linspace(0, len(h) - 1, min(len(h), max_samples)).astype(int))
    bias = twostep(h[pick], norm[pick], fit_d=False, split=False)
    full = twostep(h[pick], norm[pick], split=False)
    return float(bias.residual_rms_nt[0]), float(full.residual_rms_nt[0])


def needs_calibration(misfit_bias_nt: float, misfit_d_nt: float) -> bool:
    """True when D explains e = √(b² − d²) ≥ :data:`NEED_MISFIT_NT` [j] and ≥
    :data:`NEED_RATIO` [j] × d for j = 0 or 1, of the |B| misfits ``b`` (bias only) and ``d``
    (bias and D) of :func:`calibration_need`."""
    explained = float(np.sqrt(max(misfit_bias_nt**2 - misfit_d_nt**2, 0.0)))
    return any(
        explained >= floor and explained >= ratio * misfit_d_nt
        for floor, ratio in zip(NEED_MISFIT_NT, NEED_RATIO, strict=True)
    )
