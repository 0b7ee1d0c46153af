"""The result of a reconstruction: the state series on the grid and everything ``replay estimate``
writes (:func:`estimator.estimation.pipeline.reconstruct`). Below the pipeline and the verdict,
which both use these types.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from estimator.dynamics import models
from estimator.environment.grid import Environment
from estimator.estimation import lsq
from estimator.estimation.layout import StateLayout
from estimator.estimation.pseudo import PseudoMeasurements
from estimator.estimation.summary import EstimateSummary


@dataclass
class StateSeries:
    """A state on the grid: g (K,3,3) body → Greenwich, q (K,4), ω (K,3) rad/s, k (K,3) = p
    (m/kg) or ε (s⁻²), Δ (K,3) nT, ``std`` (K,12) on (δθ rad, ω, k, Δ); for the gyrostat (2)
    also its q (``gyrostat``, (K,3) s⁻¹) and their standard deviations (``gyrostat_std``),
    None for the other models. δθ is the body attitude, its σ with the magnetometer mounting's
    uncertainty; ``attitude_std_sensor`` (K,3) rad: the attitude σ given the mounting (what
    the data determine: the sensor-frame attitude), None when equal to the attitude
    columns of ``std``. ``layout``: the columns of ``std``."""

    layout: ClassVar[StateLayout] = StateLayout(3)

    g: np.ndarray
    q: np.ndarray
    omega: np.ndarray
    k: np.ndarray
    bias: np.ndarray
    std: np.ndarray
    gyrostat: np.ndarray | None = None
    gyrostat_std: np.ndarray | None = None
    attitude_std_sensor: np.ndarray | None = None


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
    summary: EstimateSummary = field(default_factory=EstimateSummary)
    lsq: lsq.LsqResult | None = None
