"""Central differences of the step map F (``estimator.dynamics.models.flow``) for the tests of
its Jacobian Φ: on the tangent state (δθ body right perturbation, ω, params)."""

from __future__ import annotations

import numpy as np

from estimator.astro.frames import matrix_to_rotvec, rotvec_to_matrix
from estimator.dynamics.models import MotionModel, flow


def flow_jacobians(
    model: MotionModel, env, span, g0: np.ndarray, w0: np.ndarray, params: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(Φ of ``flow``, its central differences), both (n, n); steps 1e-6 rad, 1e-9 s⁻¹ and
    1e-4 of each parameter. The flows without Φ must return None for it."""
    g1, w1, phi = flow(model, env, *span, g0, w0, params)
    n = phi.shape[0]
    steps = np.r_[np.full(3, 1e-6), np.full(3, 1e-9), 1e-4 * np.abs(params)]
    numeric = np.empty_like(phi)
    for k in range(n):
        outs = []
        for sign in (1.0, -1.0):
            d = np.zeros(n)
            d[k] = sign * steps[k]
            g, w, none = flow(
                model, env, *span, g0 @ rotvec_to_matrix(d[:3]), w0 + d[3:6], params + d[6:], False
            )
            assert none is None
            outs.append(np.r_[matrix_to_rotvec(g1.T @ g), w - w1, d[6:]])
        numeric[:, k] = (outs[0] - outs[1]) / (2 * steps[k])
    return phi, numeric
