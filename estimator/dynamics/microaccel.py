"""Quasi-static microacceleration, formula (1) of Glotov & Sazonov (2010), docs/method.md §2.

    b = d × ω̇ + (ω × d) × ω + (μe/|r|³)·[3(d·r) r/|r|² − d] + c·ρ·|v|·v

All vectors in body axes, SI units. ``b`` is what a proof mass fixed at the point d "feels"
(the reaction force on it is −m·b), the role g plays on the ground.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from estimator.astro.constants import MU_EARTH
from estimator.astro.timescale import unix_ns


def radial_unit(r_body: np.ndarray) -> np.ndarray:
    """e = r/|r|: unit geocentric radius vector, (N,3) (diagnostic plotted in the paper)."""
    r = np.asarray(r_body, dtype=float)
    return r / np.linalg.norm(r, axis=-1, keepdims=True)


def drag_term(v_body: np.ndarray, rho: npt.ArrayLike, c: float) -> np.ndarray:
    """b_a = c·ρ·|v|·v, the drag term of (1), (N,3) m/s².

    v_body (N,3) m/s relative to the rotating atmosphere (Greenwich-relative velocity),
    rho (N,) kg/m³, c ballistic coefficient m²/kg.
    """
    v = np.asarray(v_body, dtype=float)
    rho = np.asarray(rho, dtype=float)
    return (c * rho * np.linalg.norm(v, axis=-1))[..., None] * v


def microacceleration(
    d: npt.ArrayLike,
    omega: np.ndarray,
    omega_dot: np.ndarray,
    r_body: np.ndarray,
    v_body: np.ndarray,
    rho: npt.ArrayLike,
    c: float,
) -> np.ndarray:
    """Formula (1) at one point d (3,) → (N,3), or at P points d (P,3) → (N,P,3), m/s².

    omega, omega_dot (N,3): absolute angular velocity (rad/s) and its derivative (rad/s²);
    r_body (N,3) m geocentric position of the centre of mass and v_body (N,3) m/s its
    Earth-relative velocity, both in body axes; rho (N,) kg/m³; c m²/kg.
    """
    d = np.asarray(d, dtype=float)
    if d.shape[-1:] != (3,) or d.ndim > 2:
        raise ValueError(f"d must have shape (3,) or (P,3), got {d.shape}")
    w = np.asarray(omega, dtype=float)
    wd = np.asarray(omega_dot, dtype=float)
    r = np.asarray(r_body, dtype=float)
    v = np.asarray(v_body, dtype=float)
    for name, arr in (("omega", w), ("omega_dot", wd), ("r_body", r), ("v_body", v)):
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise ValueError(f"{name} must have shape (N,3), got {arr.shape}")
    if d.ndim == 2:  # broadcast (N,1,3) against (P,3)
        w, wd, r = w[:, None, :], wd[:, None, :], r[:, None, :]
    e = radial_unit(r)
    r_norm = np.linalg.norm(r, axis=-1, keepdims=True)
    d_dot_e = np.sum(d * e, axis=-1, keepdims=True)
    gravity_gradient = MU_EARTH / r_norm**3 * (3.0 * d_dot_e * e - d)
    rotation = np.cross(d, wd) + np.cross(np.cross(w, d), w)
    drag = drag_term(v, rho, c)
    if d.ndim == 2:
        drag = drag[:, None, :]
    return rotation + gravity_gradient + drag


def moving_mean(t: npt.ArrayLike, x: np.ndarray, window_s: float = 200.0) -> np.ndarray:
    """Centred moving mean of x over a time window: the quasi-static value (docs/method.md §1).

    t (N,) ``datetime64[ns]``, non-decreasing, uniform or irregular; x (N,) or (N,...).
    At each t_i the mean is over all samples with |t_j − t_i| ≤ window_s/2. Within window_s/2
    of either end the window is truncated to the available samples (it shrinks and is no
    longer centred), so end values follow any trend less closely.
    """
    ns = unix_ns(t)
    x = np.asarray(x, dtype=float)
    if ns.ndim != 1 or x.shape[:1] != ns.shape:
        raise ValueError(f"t must be (N,) and x (N,...); got t {ns.shape}, x {x.shape}")
    if not window_s > 0:
        raise ValueError(f"window_s must be positive, got {window_s}")
    if np.any(np.diff(ns) < 0):
        raise ValueError("t must be non-decreasing")
    half = round(window_s * 0.5e9)
    lo = np.searchsorted(ns, ns - half, side="left")
    hi = np.searchsorted(ns, ns + half, side="right")
    offset = x.mean(axis=0) if len(x) else 0.0  # keeps the cumulative sums small
    csum = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x - offset, axis=0)])
    count = (hi - lo).reshape((-1,) + (1,) * (x.ndim - 1))
    return (csum[hi] - csum[lo]) / count + offset
