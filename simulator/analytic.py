"""Analytic environments for tests and benchmarks: a circular Keplerian orbit and a dipole field.

Independent of the external models (SGP4, IGRF, NRLMSIS), so tests of the motion models and
estimators can compare with closed-form geometry.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from estimator.astro import frames
from estimator.astro.constants import MU_EARTH, OMEGA_EARTH, R_EARTH
from estimator.environment.grid import Environment


def circular_environment(
    t0: str | np.datetime64,
    duration_s: float,
    dt_s: float,
    altitude_m: float = 400e3,
    inclination_rad: float = np.radians(51.6),
    raan_rad: float = 0.0,
    rho: float = 5e-12,
    sun_G: npt.ArrayLike = (1.0, 0.0, 0.0),
    dipole_nT: float = 30000.0,
) -> Environment:
    """A synthetic analytic Environment for tests and demos (no external models).

    Keplerian circular orbit (inertial, starting at the ascending node at ``t0``) turned into
    the Greenwich frame by the Earth rotation angle ``OMEGA_EARTH * t`` (Greenwich = inertial at
    ``t0``); constant density; fixed Sun direction in Greenwich; an axial dipole field
    ``B = (B0 (R/|r|)³) (3 (m·r̂) r̂ − m)``, m = −e3, R = 6371.2 km.
    """
    n = round(duration_s / dt_s)
    tau = np.arange(n + 1) * dt_s
    a = R_EARTH + altitude_m
    w0 = np.sqrt(MU_EARTH / a**3)
    u = w0 * tau
    ci, si = np.cos(inclination_rad), np.sin(inclination_rad)
    co, so = np.cos(raan_rad), np.sin(raan_rad)
    node = np.array([co, so, 0.0])
    perp = np.array([-so * ci, co * ci, si])
    r_I = a * (np.cos(u)[:, None] * node + np.sin(u)[:, None] * perp)
    v_I = a * w0 * (-np.sin(u)[:, None] * node + np.cos(u)[:, None] * perp)
    rot = frames.rotation_z(OMEGA_EARTH * tau)
    r = np.einsum("kij,kj->ki", rot, r_I)
    v = np.einsum("kij,kj->ki", rot, v_I) - np.cross(OMEGA_EARTH * np.array([0, 0, 1.0]), r)
    rn = np.linalg.norm(r, axis=1, keepdims=True)
    rhat = r / rn
    m = np.array([0.0, 0.0, -1.0])
    field = dipole_nT * (6371.2e3 / rn) ** 3 * (3 * (rhat @ m)[:, None] * rhat - m)
    s = np.asarray(sun_G, dtype=float)
    return Environment(
        # numpy stubs lack the datetime64(datetime64, unit) overload that numpy accepts
        t0=np.datetime64(t0, "ns"),  # type: ignore[call-overload]
        dt=float(dt_s),
        r=r,
        v=v,
        rho=np.full(n + 1, float(rho)),
        sun=np.tile(s / np.linalg.norm(s), (n + 1, 1)),
        field=field,
        orbital=frames.orbital_frame(r, v),
        omega0=float(w0),
    )
