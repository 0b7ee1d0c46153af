"""The estimator's method and model choices and its default noise factors.

Kept apart from :mod:`estimator.estimation.pipeline` so that the command line can show them in
``--help`` without importing the numerics (numba, scipy).
"""

from __future__ import annotations

from typing import Literal

Method = Literal["ekf", "lsq", "ukf"]
ModelChoice = Literal[
    "auto", "uncontrolled", "gyrostat", "orbital", "solar", "generic", "orbital-pd"
]
METHODS = ("ekf", "lsq", "ukf")
#: "auto" and the values of ``estimator.dynamics.models.ModelKind`` (tested equal).
MODELS = ("auto", "uncontrolled", "gyrostat", "orbital", "solar", "generic", "orbital-pd")
#: ``--noise``: K_n, L_n tuned by the innovation likelihood, or the paper's
#: (docs/method.md §8, §10.8).
NoisePolicy = Literal["tuned", "paper"]
NOISE_POLICIES = ("tuned", "paper")

#: Factor on the paper's ε variance of L_n for the controlled models (4), (5) and the generic
#: one: σ_ε per 60 s step 10⁻⁹ → 10⁻⁷ s⁻², the control-acceleration variations the reduced
#: models leave out (scan on the bundled samples in docs/estimate.md).
EPS_FACTOR = 1e4
#: Further factor on ε along the axis the control leaves free (docs/method.md §10.5).
FREE_AXIS_FACTOR = 1.0
