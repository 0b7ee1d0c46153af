"""The model choice on a controlled flight (docs/method.md §10.9): the flight's (4) or (5), its
three-axis variant with the given and with fitted gains, and generic, ranked by BIC.
"""

from __future__ import annotations

from dataclasses import replace
from typing import cast

import numpy as np

from estimator.dynamics import models
from estimator.dynamics.models import ModelKind
from estimator.environment.grid import Environment
from estimator.estimation import tuning
from estimator.estimation.kalman import Prior

#: Start of the generic model's noise search, decades above the flight model's tuned factor:
#: generic carries the whole control acceleration in ε.
FACTOR_GENERIC = 2.0


def free_axis(model: models.MotionModel) -> np.ndarray:
    """Body axis the control leaves free: +OX2 (orbital) or Ox2 (solar, the Sun line)."""
    if model.kind.orbital:
        return np.asarray(model.nominal[1], dtype=float)
    return np.array([0.0, 1.0, 0.0])


def choose_model(
    env: Environment, t_grid: np.ndarray, h: np.ndarray, prior: Prior, first: tuning.Tuned
) -> tuple[tuning.Tuned, list[dict[str, object]]]:
    """Model choice by BIC (docs/method.md §10.9) on a controlled flight: the flight's (4) or (5)
    (already tuned: ``first``), the three-axis variant (orbital-pd, or (5) with its own gain per
    axis) with the given ξ and with the per-axis gains chosen by likelihood (three more
    parameters in the BIC), and generic. Returns the
    winner and the table of candidates (best first). The candidates share their decimated
    filter runs (``tuning.Memo``): many are the same run."""
    base_model = first.model
    axis = int(np.argmax(np.abs(free_axis(base_model))))
    kind = ModelKind.ORBITAL_PD if base_model.kind.orbital else base_model.kind
    start = float(np.log10(first.factor))
    three_axis_nominal = replace(base_model, kind=kind)
    memo: tuning.Memo = {}
    three_axis, _ = tuning.best_gains(
        three_axis_nominal, env, t_grid, h, prior, first, axis, memo=memo
    )
    k = first.decimation
    generic = models.MotionModel(
        ModelKind.GENERIC,
        base_model.lam,
        base_model.mu,
        wheels=base_model.wheels,
        wheel_rate=base_model.wheel_rate,
        aero=base_model.aero,
    )
    candidates = [(first, 0)]
    for model, log_f, extra in (
        (three_axis_nominal, start, 0),  # the given ξ on every axis
        (three_axis, start, 3),  # its three fitted gains
        (generic, start + FACTOR_GENERIC, 0),
    ):
        if extra == 3 and np.allclose(three_axis.gains, three_axis_nominal.gains):
            continue  # the fit kept the given gains: the same candidate
        try:
            tuned = tuning.tune_noise(
                model, env, t_grid, h, prior, first.base, log_f, k, first.scale, memo=memo
            )
        except np.linalg.LinAlgError:  # diverged even at its best noise: not a candidate
            continue
        candidates.append((tuned, extra))
    rows = [
        {
            "model": tuned.model.kind.value,
            "xi_per_axis": tuned.model.gains.tolist(),
            "loglik": tuned.loglik,
            "bic": float(tuned.bic(extra)),
            "noise_factor": tuned.factor,
            "sigma_meas_nT": tuned.noise.sigma_meas,
            "consistent": tuned.consistent,
        }
        for tuned, extra in candidates
    ]
    # a candidate whose full-grid filter diverged from its tuning runs is ranked last
    order = np.lexsort(([r["bic"] for r in rows], [not r["consistent"] for r in rows]))
    return candidates[int(order[0])][0], [rows[i] for i in order]


def choice_text(row: dict[str, object]) -> str:
    """One candidate of the model choice as text: model, ξ, ℓ, BIC, σ1."""
    xi = ", ".join(f"{x:.4g}" for x in cast("list[float]", row["xi_per_axis"]))
    text = (
        f"{row['model']} ξ ({xi}) s⁻¹: ℓ {row['loglik']:.1f}, BIC {row['bic']:.1f}, "
        f"σ1 {row['sigma_meas_nT']:.0f} nT"
    )
    return text if row["consistent"] else text + " (diverged)"
