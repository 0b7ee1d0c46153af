"""A TLE history of a simulated orbit: one element set a day, fitted as an archive's would be.

A real archive's daily TLEs are least-squares fits of SGP4 mean elements to the tracking of the
days before each epoch, so consecutive sets differ (drag, the geopotential SGP4 lacks) and each
drifts from the true orbit away from its fit span. Here the "tracking" is the simulator's own
orbit truth (a numerical propagation, :func:`estimator.environment.orbit.propagate`):

* :func:`fit_tle` — SGP4 (WGS-72) mean elements and B* by least squares on the TEME positions of
  the truth every ``step_s`` over [epoch − ``span_s``, epoch], started from the set that
  reproduces the truth's state at the epoch (``orbit.tle_from_state``);
* :func:`tle_history` — one fitted set every ``every_s`` from a start to an end (both covered);
* :class:`ChunkedOrbit` — an orbit source evaluated a chunk of instants at a time (the
  simulator asks for the state on its whole half-step grid: 5 million instants a month).

Residuals are the position differences SGP4 − truth in TEME (km), unweighted; the seven
parameters are the non-singular elements (n, e cos ω, e sin ω, i, Ω, ω + M) and B*.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares
from sgp4.api import WGS72, Satrec
from sgp4.exporter import export_tle

from estimator.astro.frames import greenwich_to_teme
from estimator.astro.timescale import NS, add_seconds, julian_date
from estimator.environment.orbit import OrbitSource, tle_from_state


class ChunkedOrbit:
    """``orbit.state(t)`` in chunks of ``chunk`` instants, concatenated: the same states with
    the interpolation's temporaries (≈ 1 kB per instant for ``EphemerisOrbit``) bounded."""

    def __init__(self, orbit: OrbitSource, chunk: int = 100_000) -> None:
        self._orbit, self._chunk = orbit, chunk

    def state(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Greenwich r (m) and Earth-relative v (m/s) at ``t`` (scalar or (N,))."""
        times = np.asarray(t, dtype=NS)
        if times.ndim == 0 or len(times) <= self._chunk:
            return self._orbit.state(times)
        parts = [
            self._orbit.state(times[k : k + self._chunk]) for k in range(0, len(times), self._chunk)
        ]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


#: days of the sgp4init epoch argument: Julian date − 2433281.5 (1949-12-31 00:00 UT)
_SGP4_EPOCH_JD = 2433281.5


def _satrec(x: np.ndarray, satnum: int, epoch_days: float) -> Satrec:
    """SGP4 set of the parameters x = (n rad/min, e cos ω, e sin ω, i, Ω, ω + M, B*)."""
    n, ex, ey, i, node, mean_u, bstar = (float(a) for a in x)
    e = min(float(np.hypot(ex, ey)), 0.99)
    argp = float(np.arctan2(ey, ex))
    sat = Satrec()
    sat.sgp4init(
        WGS72, "i", satnum, epoch_days, bstar, 0.0, 0.0, e, argp % (2 * np.pi), i,
        (mean_u - argp) % (2 * np.pi), n, node % (2 * np.pi),
    )  # fmt: skip
    return sat


def _parameters(sat: Satrec) -> np.ndarray:
    """Inverse of :func:`_satrec` for a set read from TLE lines."""
    ex, ey = sat.ecco * np.cos(sat.argpo), sat.ecco * np.sin(sat.argpo)
    return np.array(
        [sat.no_kozai, ex, ey, sat.inclo, sat.nodeo, sat.argpo + sat.mo, sat.bstar], dtype=float
    )


def fit_tle(
    orbit: OrbitSource,
    epoch: npt.ArrayLike,
    *,
    span_s: float = 86400.0,
    step_s: float = 600.0,
    satnum: int = 99999,
    bstar: float = 1e-4,
) -> tuple[str, str]:
    """The TLE (line 1, line 2) of epoch ``epoch`` fitted to ``orbit`` over the ``span_s``
    before it (module docstring); ``bstar`` (1/earth radii) starts the fit.

    Raises ``ValueError`` when the fit does not converge or SGP4 fails on the result.
    """
    epoch = np.asarray(epoch, dtype=NS)
    seconds = np.arange(-span_s, 0.0 + 1e-9, step_s)
    t = add_seconds(epoch, seconds)
    r_G, v_G = orbit.state(t)
    r_teme, _ = greenwich_to_teme(t, r_G, v_G)
    target_km = r_teme * 1e-3
    jd, fr = julian_date(t)
    jd0, fr0 = julian_date(epoch)
    epoch_days = float(jd0 - _SGP4_EPOCH_JD) + float(fr0)
    r0, v0 = orbit.state(epoch)
    start = _parameters(Satrec.twoline2rv(*tle_from_state(epoch, r0, v0, satnum, bstar)))

    def residual(x: np.ndarray) -> np.ndarray:
        err, r, _ = _satrec(x, satnum, epoch_days).sgp4_array(jd, fr)
        if np.any(err):
            return np.full(target_km.size, 1e4)
        return (r - target_km).ravel()

    scale = np.array([1e-6, 1e-5, 1e-5, 1e-5, 1e-5, 1e-5, 1e-5])
    fit = least_squares(residual, start, x_scale=scale, method="lm", xtol=1e-12, ftol=1e-12)
    if not fit.success:
        raise ValueError(f"fit_tle at epoch {epoch}: {fit.message}")
    lines = export_tle(_satrec(fit.x, satnum, epoch_days))
    check = Satrec.twoline2rv(*lines)
    err, _, _ = check.sgp4_array(jd, fr)
    if np.any(err) or check.error:
        raise ValueError(f"fit_tle at epoch {epoch}: SGP4 fails on the fitted set")
    return lines


def tle_history(
    orbit: OrbitSource,
    start: npt.ArrayLike,
    end: npt.ArrayLike,
    *,
    every_s: float = 86400.0,
    span_s: float = 86400.0,
    satnum: int = 99999,
    bstar: float = 1e-4,
) -> list[tuple[str, str]]:
    """Fitted TLEs (:func:`fit_tle`) at epochs start + k·``every_s``, k = 0 … ⌈(end − start) /
    ``every_s``⌉, so the nearest epoch of any instant of [start, end] is ≤ ``every_s`` / 2
    away; ``orbit`` must cover [start − ``span_s``, end + ``every_s``]."""
    start = np.asarray(start, dtype=NS)
    duration_s = float((np.asarray(end, dtype=NS) - start) / np.timedelta64(1, "s"))
    count = int(np.ceil(duration_s / every_s - 1e-9)) + 1
    return [
        fit_tle(orbit, add_seconds(start, k * every_s), span_s=span_s, satnum=satnum, bstar=bstar)
        for k in range(count)
    ]


def tle_text(name: str, tles: list[tuple[str, str]]) -> str:
    """A 3-line TLE file: ``name`` line, line 1, line 2 per set."""
    return "".join(f"{name}\n{l1}\n{l2}\n" for l1, l2 in tles)
