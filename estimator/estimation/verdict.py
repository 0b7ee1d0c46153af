"""A verdict on an estimate from its own statistics, without a truth (docs/method.md §10.10).

``good``, ``suspect`` or ``unreliable``, with one reason per test that is not passed (a
:class:`~estimator.estimation.summary.Reason`: a stable code and a sentence). The tests and
their thresholds (named constants below; "suspect" / "unreliable" levels):

* **field magnitude**: the median |h| of the pseudo-measurements (6) against the median |H| of
  the model field along the orbit: a ratio far from 1 means wrong units, a wrong scale factor
  or the wrong orbit, and no attitude can fit;
* **residual σ** of h − ĥ − Δ against |H|, as an angle (σ/|H| rad): the misfit the attitude
  would need to explain;
* **mean NIS** of the forward filter against χ²(3) (mean 3): far above, the filter is
  inconsistent with its own noise; far below, its covariances are inflated;
* **gyro** (when one is used): the mean NIS of its innovations against χ²(3), the same upper
  bands (no lower one: with a gyro the ω process noise is raised on purpose, so that ω follows
  the gyro, and the gyro's NIS lies well below 3; docs/kalman.md, *The gyro*);
  and its estimated bias (suspect beyond GYRO_BIAS_SUSPECT: a gyro with swapped axes or signs
  in a held attitude looks like a bias of the orbital rate's size);
* **outliers**: the share of grid nodes rejected by the NIS gate;
* **filter vs smoother**: the share of nodes (after the first tenth, the start from the prior)
  where the forward filter's attitude lies outside 3σ of its own covariance from the smoothed
  one (they differ by less than the filter's σ when the model holds; with the mounting μ in
  the state, the sensor frames g R(μ) and their σ, since the filter's μ is still learning);
* **least squares**: convergence and the condition number of the correlation matrix of K_z;
* **attitude σ**: the smoothed standard deviations of the attitude given the magnetometer
  mounting (``attitude_std_sensor``: what the data determine, the sensor-frame attitude; their
  RMS over the interval, and the largest), so that a mounting tolerance alone never makes an
  estimate unreliable;
* **mounting**: the part of the body attitude σ that the mounting tolerance (``[magnetometer]
  mounting_sd_deg``) contributes — unobservable in controlled flight, weakly determined on some
  uncontrolled ones — when it exceeds the data's part and MOUNTING_DOMINANT_DEG (beyond the
  paper; docs/estimate.md, *The magnetometer mounting*).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np

from estimator.astro.frames import matrix_to_rotvec, rotvec_to_matrix
from estimator.astro.timescale import seconds_since
from estimator.estimation.summary import LEVELS, Reason, Verdict

if TYPE_CHECKING:  # kalman and lsq load the numba kernels: types only here
    from estimator.estimation.kalman import KalmanResult, NoiseSettings
    from estimator.estimation.lsq import LsqResult
    from estimator.estimation.reconstruction import Reconstruction

#: |h|/|H| outside [1/x, x]: suspect (1.25) / unreliable (2).
FIELD_RATIO = (1.25, 2.0)
#: residual σ/|H| in degrees: suspect above 0.7°, unreliable above 2°.
RESIDUAL_ANGLE_DEG = (0.7, 2.0)
#: mean NIS (χ²(3) mean 3): suspect outside [0.1, 9], unreliable above 30.
NIS_SUSPECT = (0.1, 9.0)
NIS_UNRELIABLE = 30.0
#: largest |b_g| component of a gyro's estimated bias, rad/s (0.03 °/s, ~100 °/h): suspect
#: above. The bias state absorbs whatever constant the rates do not share with the motion: in
#: a held attitude a gyro read with swapped axes or a wrong sign shows up as a bias of the
#: order of the orbital rate, 10⁻³ rad/s (drawn orbital flight 2034, x and y swapped: 1.2·10⁻³).
GYRO_BIAS_SUSPECT = 5e-4
#: share of nodes rejected by the NIS gate: suspect / unreliable.
OUTLIER_SHARE = (0.05, 0.2)
#: share of nodes with the filtered attitude outside 3σ_filter of the smoothed: suspect /
#: unreliable.
DISAGREEMENT_SHARE = (0.1, 0.3)
#: condition number of the correlation matrix of K_z: suspect above.
LSQ_CONDITION = 1e12
#: largest attitude σ (degrees, any axis, the first and last tenth left out): suspect.
ATTITUDE_SD_DEG = 1.0
#: RMS over the interval of |σ_θ| (the three axes together), degrees: unreliable. An attitude
#: known to no better than a degree does not give a usable microacceleration (1).
ATTITUDE_SD_RMS_DEG = 1.0
#: RMS of |σ_θ| (degrees) the mounting adds to the body attitude σ: suspect above this when it
#: also exceeds the data's part (the controlled-flight attitude target is 0.2°).
MOUNTING_DOMINANT_DEG = 0.2


def judge(
    rec: Reconstruction,
    filtered: KalmanResult | None = None,
    smoothed: KalmanResult | None = None,
    lsq_res: LsqResult | None = None,
    noise: NoiseSettings | None = None,
    sigma: float | None = None,
    notes: Iterable[Reason] = (),
    white_share: float = 1.0,
) -> tuple[Verdict, dict[str, float]]:
    """The verdict on a :class:`~estimator.estimation.reconstruction.Reconstruction` (module
    docstring) and the statistics it tested (summary fields by name); ``filtered``/``smoothed``
    the Kalman results (None for least squares), ``lsq_res`` the least squares if one ran,
    ``sigma`` the residual σ (nT); ``notes`` the caller's own reasons; ``white_share`` the
    share of K_n the innovations can show (σ1² less the field-model floor, over σ1²): the
    lower NIS bound is NIS_SUSPECT[0] × it, as a floor the innovations do not show lowers the
    NIS by design (docs/estimate.md, *The field-model floor*)."""
    reasons: list[Reason] = list(notes)
    figures: dict[str, float] = {}

    def flag(severity: int, code: str, text: str) -> None:
        reasons.append(Reason(code, LEVELS[severity], text))

    nodes = rec.environment.nodes(seconds_since(rec.t, rec.environment.t0), "t")
    h_med = float(np.median(np.linalg.norm(rec.pseudo.h, axis=1)))
    big_h = float(np.median(np.linalg.norm(rec.environment.field[nodes], axis=1)))
    ratio = h_med / big_h
    figures["field_ratio"] = ratio
    spread = max(ratio, 1.0 / ratio) if ratio > 0 else np.inf
    if spread > FIELD_RATIO[0]:
        sev = 2 if spread > FIELD_RATIO[1] else 1
        flag(
            sev,
            "field_magnitude_mismatch",
            f"measured |h| median {h_med:.4g} nT against the model field |H| {big_h:.4g} nT "
            f"(ratio {ratio:.3g}): wrong units (µT read as nT?), scale or orbit",
        )
    if sigma is None:
        sigma = float(np.sqrt(np.mean(rec.residuals**2)))
    angle = float(np.degrees(sigma / big_h))
    figures["residual_angle_deg"] = angle
    if angle > RESIDUAL_ANGLE_DEG[0]:
        sev = 2 if angle > RESIDUAL_ANGLE_DEG[1] else 1
        flag(
            sev,
            "residual_large",
            f"residual σ {sigma:.0f} nT is {angle:.2f}° of |H| (limit {RESIDUAL_ANGLE_DEG})",
        )
    if filtered is not None:
        nis = filtered.nis[np.isfinite(filtered.nis)]
        mean_nis = float(np.mean(nis)) if nis.size else float("nan")
        if not np.isfinite(mean_nis) or mean_nis > NIS_UNRELIABLE:
            flag(
                2,
                "nis_diverged",
                f"mean NIS {mean_nis:.3g} (expected 3): the filter diverged from its noise",
            )
        elif not NIS_SUSPECT[0] * white_share <= mean_nis <= NIS_SUSPECT[1]:
            band = (NIS_SUSPECT[0] * white_share, NIS_SUSPECT[1])
            flag(
                1,
                "nis_out_of_band",
                f"mean NIS {mean_nis:.3g} outside [{band[0]:.3g}, {band[1]:.3g}] (expected "
                f"{3 * white_share:.3g})",
            )
        share = filtered.n_rejected / max(nis.size, 1)
        figures["outlier_fraction"] = share
        if share > OUTLIER_SHARE[0]:
            sev = 2 if share > OUTLIER_SHARE[1] else 1
            flag(sev, "outliers_many", f"{100 * share:.1f} % of the nodes rejected by the NIS gate")
    if filtered is not None and filtered.gyro_nis is not None:
        gyro_nis = filtered.gyro_nis[np.isfinite(filtered.gyro_nis)]
        mean_gyro = float(np.mean(gyro_nis)) if gyro_nis.size else float("nan")
        figures["gyro_nis_mean"] = mean_gyro
        if not np.isfinite(mean_gyro) or mean_gyro > NIS_UNRELIABLE:
            flag(
                2,
                "gyro_nis_diverged",
                f"gyro mean NIS {mean_gyro:.3g} (expected 3): the gyro's rates contradict the "
                "magnetometer's motion (units? rad/s expected, or a gyro not in body axes)",
            )
        elif mean_gyro > NIS_SUSPECT[1]:
            flag(
                1,
                "gyro_nis_high",
                f"gyro mean NIS {mean_gyro:.3g} above {NIS_SUSPECT[1]} (expected ≤ 3)",
            )
    if smoothed is not None and smoothed.gyro_bias is not None:
        bias_max = float(np.max(np.abs(smoothed.gyro_bias)))
        figures["gyro_bias_max_rad_s"] = bias_max
        if not bias_max <= GYRO_BIAS_SUSPECT:
            flag(
                1,
                "gyro_bias_large",
                f"gyro bias estimated up to {bias_max:.3g} rad/s (limit {GYRO_BIAS_SUSPECT:g}): "
                "are the gyro's axes, signs and units the body's (rad/s)? A constant the rates "
                "do not share with the motion is taken for bias, and the gyro adds little",
            )
    if smoothed is not None and smoothed.smoother_stopped_at is not None:
        flag(
            2,
            "smoother_diverged",
            f"the smoother diverged at node {smoothed.smoother_stopped_at} of "
            f"{len(smoothed.t)}: the filter's estimate is kept up to there",
        )
    if filtered is not None and smoothed is not None:
        k = len(filtered.t)
        tail = slice(k // 10, k)
        g_s, g_f = smoothed.g[tail], filtered.g[tail]
        if filtered.mounting is not None and smoothed.mounting is not None:
            # the sensor frames g R(μ): the filter's μ still learns, the smoother's is final
            g_s = g_s @ rotvec_to_matrix(smoothed.mounting[tail])
            g_f = g_f @ rotvec_to_matrix(filtered.mounting[tail])
        d = matrix_to_rotvec(np.einsum("kji,kjl->kil", g_s, g_f))
        sd = filtered.attitude_sigma_sensor[tail]
        share = float(np.mean(np.any(np.abs(d) > 3 * sd, axis=1)))
        figures["filter_smoother_outside_3sigma_fraction"] = share
        if share > DISAGREEMENT_SHARE[0]:
            sev = 2 if share > DISAGREEMENT_SHARE[1] else 1
            flag(
                sev,
                "filter_smoother_disagree",
                f"filter and smoother differ by more than 3σ at {100 * share:.0f} % of nodes",
            )
    if lsq_res is not None:
        cov = lsq_res.cov
        sd = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
        cond = float(np.linalg.cond(cov / np.outer(sd, sd)))
        figures["lsq_condition"] = cond
        if not lsq_res.converged:
            flag(
                1,
                "lsq_not_converged",
                f"least squares not converged after {lsq_res.iterations} iterations",
            )
        if not np.isfinite(cond) or cond > LSQ_CONDITION:
            flag(
                1,
                "lsq_ill_conditioned",
                f"least-squares correlation matrix ill-conditioned (condition {cond:.3g})",
            )
    k = len(rec.t)
    inner = slice(k // 10, k - k // 10) if k >= 10 else slice(0, k)
    body = rec.smoothed.std[inner, rec.smoothed.layout.attitude]
    given = rec.smoothed.attitude_std_sensor
    sd = body if given is None else given[inner]
    sd_max = float(np.degrees(np.max(sd)))
    sd_rms = float(np.degrees(np.sqrt(np.mean(np.sum(sd**2, axis=1)))))
    body_rms = float(np.degrees(np.sqrt(np.mean(np.sum(body**2, axis=1)))))
    mount_rms = float(np.degrees(np.sqrt(max(np.mean(np.sum(body**2 - sd**2, axis=1)), 0.0))))
    figures["attitude_sigma_sensor_axis_max_deg"] = sd_max
    figures["attitude_sigma_sensor_rms_deg"] = sd_rms
    figures["attitude_sigma_body_rms_deg"] = body_rms
    figures["attitude_sigma_mounting_rms_deg"] = mount_rms
    if not np.isfinite(sd_rms) or sd_rms > ATTITUDE_SD_RMS_DEG:
        flag(
            2,
            "attitude_sigma_large",
            f"attitude σ {sd_rms:.3g}° RMS over the interval (limit {ATTITUDE_SD_RMS_DEG}°)",
        )
    elif sd_max > ATTITUDE_SD_DEG:
        flag(
            1,
            "attitude_sigma_peak",
            f"attitude σ up to {sd_max:.3g}° on one axis (limit {ATTITUDE_SD_DEG}°)",
        )
    if mount_rms > max(sd_rms, MOUNTING_DOMINANT_DEG):
        controlled = rec.model.kind.controlled
        why = "unobservable in controlled flight" if controlled else "poorly determined here"
        flag(
            1,
            "mounting_unobservable" if controlled else "mounting_poorly_determined",
            f"the stated magnetometer mounting tolerance ([magnetometer] mounting_sd_deg in "
            f"spacecraft.toml) makes {mount_rms:.3g}° of the body attitude σ (RMS |σ_θ|), more "
            f"than the data's {sd_rms:.3g}° (the sensor-frame attitude): the mounting is {why}. "
            "If the mounting has been calibrated to X°, state mounting_sd_deg = X; the "
            "sensor-frame attitude and its σ hold either way",
        )
    return Verdict().with_reasons(reasons), figures
