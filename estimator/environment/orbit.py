"""Orbit sources for the centre-of-mass motion (docs/method.md §4).

Every source has ``.state(t) -> (r, v)``: Greenwich position (m) and velocity relative to the
rotating Earth (m/s), what formula (1) and systems (2)–(5) need. A scalar instant gives (3,)
arrays, an (N,) array of instants (N, 3) arrays.

* :class:`TleOrbit` — SGP4 from TLEs (nearest epoch per instant), TEME → Greenwich by GMST.
* :class:`EphemerisOrbit` — a table of states, sliding 8-point Lagrange interpolation.
* :func:`propagate` — numerical integration in the Greenwich frame: EGM2008 n = m = 16
  (:mod:`estimator.environment.gravity`), drag −c ρa |v| v with NRLMSIS 2.1 density, Coriolis and
  centrifugal terms (the paper's §4 model with NRLMSIS in place of GOST R 25645.166-2004).
* :func:`elements_to_state`, :func:`section7_orbit`, :func:`circular_like_state`,
  :func:`tle_from_state` — initial conditions for simulated scenarios.

Approximations: polar motion neglected, UT1 = UTC (``estimator.astro.timescale``); Keplerian
elements
are referred to TEME, taken as the mean equator and equinox of date (they differ by nutation,
≲ 20″).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, cast

import numpy as np
import numpy.typing as npt
from sgp4.api import SGP4_ERRORS, WGS72, Satrec
from sgp4.exporter import export_tle

from estimator.astro.constants import MU_EARTH, OMEGA_EARTH, WGS84_A
from estimator.astro.frames import greenwich_to_teme, teme_to_greenwich
from estimator.astro.timescale import (
    NS,
    add_seconds,
    format_iso,
    from_julian_date,
    julian_date,
    parse_iso,
    seconds_since,
    unix_ns,
)
from estimator.environment.atmosphere import AtmosphereIndices, density

_OMEGA = np.array([0.0, 0.0, OMEGA_EARTH])


class OrbitSource(Protocol):
    """What every orbit source offers: Greenwich r (m) and Earth-relative v (m/s) at ``t``."""

    def state(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]: ...


def _instants(t: npt.ArrayLike) -> tuple[np.ndarray, bool]:
    arr = np.asarray(t, dtype=NS)
    return np.atleast_1d(arr), arr.ndim == 0


def _shape(r: np.ndarray, v: np.ndarray, scalar: bool) -> tuple[np.ndarray, np.ndarray]:
    return (r[0], v[0]) if scalar else (r, v)


# --------------------------------------------------------------------------- TLE


def _checksum(line: str) -> int:
    return sum(int(c) if c.isdigit() else (c == "-") for c in line[:68]) % 10


def parse_tle_text(text: str) -> list[tuple[str, str]]:
    """TLE sets (2-line, or 3-line with a name line) from text; blank lines are ignored.

    Checks line numbers, length, checksums and the matching catalogue number; raises
    ``ValueError`` naming the (1-based) line of the text.
    """
    lines = [(k + 1, s.rstrip()) for k, s in enumerate(text.splitlines()) if s.strip()]
    out: list[tuple[str, str]] = []
    k = 0
    while k < len(lines):
        number, line = lines[k]
        if not line.startswith("1 "):
            if k + 1 < len(lines) and lines[k + 1][1].startswith("1 "):
                k += 1  # a name line
                continue
            raise ValueError(f"TLE line {number}: expected line 1 of a TLE set ('1 ...')")
        if k + 1 >= len(lines) or not lines[k + 1][1].startswith("2 "):
            raise ValueError(f"TLE line {number}: line 1 is not followed by line 2 ('2 ...')")
        pair = (lines[k], lines[k + 1])
        for num, s in pair:
            if len(s) != 69:
                raise ValueError(f"TLE line {num}: expected 69 characters, got {len(s)}")
            if not s[68].isdigit() or int(s[68]) != _checksum(s):
                raise ValueError(
                    f"TLE line {num}: checksum {s[68]!r} does not match computed {_checksum(s)}"
                )
        if pair[0][1][2:7] != pair[1][1][2:7]:
            raise ValueError(
                f"TLE line {pair[1][0]}: catalogue number {pair[1][1][2:7]!r} differs from "
                f"line 1's {pair[0][1][2:7]!r}"
            )
        out.append((pair[0][1], pair[1][1]))
        k += 2
    return out


class TleOrbit:
    """SGP4 orbit from TLEs; each instant uses the TLE whose epoch is nearest to it."""

    def __init__(self, tles: list[tuple[str, str]]):
        if not tles:
            raise ValueError("TleOrbit: no TLE given")
        sats = [Satrec.twoline2rv(l1, l2) for l1, l2 in tles]
        for (l1, _), sat in zip(tles, sats, strict=True):
            if sat.error:
                raise ValueError(f"TLE {l1[:24]!r}: {SGP4_ERRORS.get(sat.error, sat.error)}")
        epochs = from_julian_date(
            np.array([s.jdsatepoch for s in sats]), np.array([s.jdsatepochF for s in sats])
        )
        order = np.argsort(epochs, kind="stable")
        self._sats = [sats[k] for k in order]
        self._epochs = epochs[order]
        ns = unix_ns(self._epochs)
        self._bounds = (ns[:-1] + ns[1:]) // 2

    @property
    def epochs(self) -> np.ndarray:
        """TLE epochs, sorted, ``datetime64[ns]``."""
        return self._epochs.copy()

    def select(self, t: npt.ArrayLike) -> np.ndarray:
        """Index (into :attr:`epochs`) of the TLE used at each instant."""
        times, _ = _instants(t)
        return np.searchsorted(self._bounds, unix_ns(times), side="left")

    def state(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Greenwich r (m) and Earth-relative v (m/s) at ``t``; ValueError if SGP4 fails."""
        times, scalar = _instants(t)
        index = self.select(times)
        r = np.empty((len(times), 3))
        v = np.empty((len(times), 3))
        jd, fr = julian_date(times)
        for k in np.unique(index):
            sel = index == k
            err, rk, vk = self._sats[k].sgp4_array(jd[sel], fr[sel])
            if np.any(err):
                bad = int(np.flatnonzero(err)[0])
                raise ValueError(
                    f"SGP4 failed for the TLE of epoch {format_iso(self._epochs[k])} at "
                    f"{format_iso(times[sel][bad])}: {SGP4_ERRORS.get(int(err[bad]), err[bad])}"
                )
            r[sel], v[sel] = rk * 1e3, vk * 1e3
        return _shape(*teme_to_greenwich(times, r, v), scalar)


# --------------------------------------------------------------------------- ephemeris


class EphemerisOrbit:
    """A table of Greenwich states interpolated by sliding 8-point Lagrange polynomials.

    With ``v`` given, r and v are interpolated separately; without it, v is the derivative of
    the position interpolant. Times must be strictly increasing.
    """

    WINDOW = 8

    def __init__(self, t: npt.ArrayLike, r: npt.ArrayLike, v: npt.ArrayLike | None = None) -> None:
        self._t = np.atleast_1d(np.asarray(t, dtype=NS))
        self._r = np.asarray(r, dtype=float).reshape(-1, 3)
        self._v = None if v is None else np.asarray(v, dtype=float).reshape(-1, 3)
        n = len(self._t)
        if n == 0 or len(self._r) != n or (self._v is not None and len(self._v) != n):
            raise ValueError(
                f"EphemerisOrbit: {n} instants, {len(self._r)} positions"
                + ("" if self._v is None else f", {len(self._v)} velocities")
            )
        if n > 1 and np.any(np.diff(unix_ns(self._t)) <= 0):
            k = int(np.flatnonzero(np.diff(unix_ns(self._t)) <= 0)[0]) + 1
            raise ValueError(
                f"EphemerisOrbit: instant {k} ({format_iso(self._t[k])}) is not after the previous"
            )
        self._s = seconds_since(self._t, self._t[0])

    @property
    def start(self) -> np.datetime64:
        """First instant of the table."""
        return self._t[0]

    @property
    def end(self) -> np.datetime64:
        """Last instant of the table."""
        return self._t[-1]

    @property
    def times(self) -> np.ndarray:
        """The table's instants."""
        return self._t.copy()

    def state(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated Greenwich r (m), v (m/s); ValueError naming ``t`` outside the table."""
        times, scalar = _instants(t)
        ns = unix_ns(times)
        outside = (ns < unix_ns(self.start)) | (ns > unix_ns(self.end))
        if np.any(outside):
            bad = times[np.flatnonzero(outside)[0]]
            raise ValueError(
                f"ephemeris requested at {format_iso(bad)}, outside the table span "
                f"{format_iso(self.start)} .. {format_iso(self.end)}"
            )
        s = seconds_since(times, self._t[0])
        n = len(self._s)
        w = min(self.WINDOW, n)
        first = np.clip(np.searchsorted(self._s, s, side="right") - w // 2, 0, n - w)
        idx = first[:, None] + np.arange(w)
        nodes = self._s[idx]
        scale = max(self._s[-1], 1.0) / max(n - 1, 1)
        x = (s[:, None] - nodes[:, :1]) / scale
        xn = (nodes - nodes[:, :1]) / scale
        lag, dlag = _lagrange_weights(x[:, 0], xn)
        r = np.einsum("mj,mjk->mk", lag, self._r[idx])
        if self._v is not None:
            v = np.einsum("mj,mjk->mk", lag, self._v[idx])
        else:
            v = np.einsum("mj,mjk->mk", dlag, self._r[idx]) / scale
        return _shape(r, v, scalar)


def _lagrange_weights(x: np.ndarray, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lagrange basis l_j(x) and l_j'(x) for M points x (M,) and node sets (M, w)."""
    m, w = nodes.shape
    diff = x[:, None] - nodes  # x − x_k
    denom = nodes[:, :, None] - nodes[:, None, :]  # x_j − x_k
    denom[:, np.arange(w), np.arange(w)] = 1.0
    lag = np.empty((m, w))
    dlag = np.zeros((m, w))
    for j in range(w):
        others = [k for k in range(w) if k != j]
        factors = diff[:, others] / denom[:, j, others]
        lag[:, j] = np.prod(factors, axis=1)
        for q in range(len(others)):
            rest = np.prod(np.delete(factors, q, axis=1), axis=1)
            dlag[:, j] += rest / denom[:, j, others[q]]
    return lag, dlag


# --------------------------------------------------------------------------- integration


def _rhs_factory(
    t0: npt.ArrayLike, c: float, indices: AtmosphereIndices, degree: int | None, order: int | None
) -> Callable[[float, np.ndarray], np.ndarray]:
    from estimator.environment import gravity  # numba: only the numerical propagation needs it

    if degree is None:
        degree = gravity.MAX_DEGREE

    def rhs(s: float, y: np.ndarray) -> np.ndarray:
        r, v = y[:3], y[3:]
        a = gravity.acceleration(r, degree, order)
        a = a - 2.0 * np.cross(_OMEGA, v) - np.cross(_OMEGA, np.cross(_OMEGA, r))
        if c:
            rho = density(add_seconds(t0, s), r[None], indices)[0]
            a = a - c * rho * np.linalg.norm(v) * v
        return np.concatenate([v, a])

    return rhs


def propagate(
    t0: npt.ArrayLike,
    r0: npt.ArrayLike,
    v0: npt.ArrayLike,
    t: npt.ArrayLike,
    ballistic_coefficient: float,
    indices: AtmosphereIndices,
    *,
    degree: int | None = None,
    order: int | None = None,
    rtol: float = 1e-10,
) -> EphemerisOrbit:
    """Integrate the centre-of-mass motion from (t0, r0, v0) (Greenwich, Earth-relative v) and
    sample it at the instants ``t`` (before and/or after t0) → :class:`EphemerisOrbit`.

    r̈ = ∇U(r) − 2ωe × ṙ − ωe × (ωe × r) − c ρa |ṙ| ṙ in the rotating Greenwich frame, with U
    the EGM2008 geopotential to ``degree``/``order`` (None: the whole model, 16/16) and ρa
    NRLMSIS 2.1 evaluated at every stage (c = ``ballistic_coefficient`` m²/kg of formula (1);
    0 switches drag off).
    DOP853, relative tolerance ``rtol``. Sample ``t`` at ≤ 60 s for metre-level interpolation.
    """
    from scipy.integrate import solve_ivp  # only the numerical propagation needs it

    times = np.unique(np.atleast_1d(np.asarray(t, dtype=NS)))
    s = seconds_since(times, t0)
    y0 = np.concatenate([np.asarray(r0, dtype=float), np.asarray(v0, dtype=float)])
    rhs = _rhs_factory(
        np.asarray(t0, dtype=NS), float(ballistic_coefficient), indices, degree, order
    )
    y = np.empty((len(times), 6))
    for mask in (s > 0, s < 0):
        if not np.any(mask):
            continue
        span = s[mask]
        end = span.max() if span[0] > 0 else span.min()
        sol = solve_ivp(
            rhs,
            (0.0, end),
            y0,
            method="DOP853",
            t_eval=span if span[0] > 0 else span[::-1],
            rtol=rtol,
            atol=1e-6,
        )
        if not sol.success:
            raise ValueError(f"orbit integration failed: {sol.message}")
        y[mask] = sol.y.T if span[0] > 0 else sol.y.T[::-1]
    y[s == 0] = y0
    return EphemerisOrbit(times, y[:, :3], y[:, 3:])


# --------------------------------------------------------------------------- elements


def elements_to_state(
    epoch: npt.ArrayLike,
    a_m: float,
    e: float,
    i: float,
    raan: float,
    argp: float,
    nu: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Osculating Keplerian elements (m, –, rad ×4; referred to the mean equator and equinox of
    date, taken ≈ TEME) at ``epoch`` → Greenwich r (m) and Earth-relative v (m/s), μ = MU_EARTH.
    """
    p = a_m * (1.0 - e * e)
    if not (a_m > 0 and 0 <= e < 1):
        raise ValueError(f"elements: need a > 0 and 0 <= e < 1, got a = {a_m} m, e = {e}")
    rad = p / (1.0 + e * np.cos(nu))
    r_pf = rad * np.array([np.cos(nu), np.sin(nu), 0.0])
    v_pf = np.sqrt(MU_EARTH / p) * np.array([-np.sin(nu), e + np.cos(nu), 0.0])
    co, so = np.cos(raan), np.sin(raan)
    cw, sw = np.cos(argp), np.sin(argp)
    ci, si = np.cos(i), np.sin(i)
    rot = np.array(
        [
            [co * cw - so * sw * ci, -co * sw - so * cw * ci, so * si],
            [so * cw + co * sw * ci, -so * sw + co * cw * ci, -co * si],
            [sw * si, cw * si, ci],
        ]
    )
    return teme_to_greenwich(np.asarray(epoch, dtype=NS), rot @ r_pf, rot @ v_pf)


def circular_like_state(
    epoch: npt.ArrayLike,
    perigee_alt: float,
    apogee_alt: float,
    inclination: float,
    raan: float,
    argp: float,
    nu: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Greenwich state of the orbit with the given perigee/apogee heights (m above the WGS-84
    equatorial radius) and angles (rad), see :func:`elements_to_state`."""
    rp, ra = WGS84_A + perigee_alt, WGS84_A + apogee_alt
    if ra < rp:
        raise ValueError(f"apogee height {apogee_alt} m is below perigee height {perigee_alt} m")
    return elements_to_state(
        epoch, (rp + ra) / 2, (ra - rp) / (ra + rp), inclination, raan, argp, nu
    )


def section7_orbit() -> tuple[np.datetime64, np.ndarray, np.ndarray]:
    """(t0, r0, v0) of the paper's §7 simulation: i = 99°, perigee 800 km, apogee 1000 km,
    2007-03-21 12:00:00 UTC at the ascending node, RAAN 90° (mean equinox of date), ω = 0.

    Perigee and apogee lie on the equator (ω = 0), so their heights are taken above WGS84_A.
    """
    t0 = cast("np.datetime64", parse_iso("2007-03-21T12:00:00"))  # one string: a scalar
    r0, v0 = circular_like_state(t0, 800e3, 1000e3, np.radians(99.0), np.radians(90.0), 0.0, 0.0)
    return t0, r0, v0


# --------------------------------------------------------------------------- TLE export


def _nonsingular(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n rad/s, e cos ω, e sin ω, i, Ω, ω + M) of an inertial state: mean motion, eccentricity
    vector in the node frame, inclination, node, mean argument of latitude (all osculating)."""
    h = np.cross(r, v)
    i = np.arctan2(np.hypot(h[0], h[1]), h[2])
    node = np.arctan2(h[0], -h[1])
    ev = np.cross(v, h) / MU_EARTH - r / np.linalg.norm(r)
    a = 1.0 / (2.0 / np.linalg.norm(r) - v @ v / MU_EARTH)
    n_hat = np.array([np.cos(node), np.sin(node), 0.0])
    m_hat = np.cross(h / np.linalg.norm(h), n_hat)
    ex, ey = ev @ n_hat, ev @ m_hat
    u = np.arctan2(r @ m_hat, r @ n_hat)
    e = np.hypot(ex, ey)
    nu = u - np.arctan2(ey, ex)
    ecc_anom = 2 * np.arctan(np.sqrt((1 - e) / (1 + e)) * np.tan(nu / 2))
    mean_u = np.arctan2(ey, ex) + ecc_anom - e * np.sin(ecc_anom)
    return np.array([np.sqrt(MU_EARTH / a**3), ex, ey, i, node, mean_u])


def tle_from_state(
    epoch: npt.ArrayLike,
    r_G: npt.ArrayLike,
    v_G: npt.ArrayLike,
    satnum: int = 99999,
    bstar: float = 0.0,
    iterations: int = 8,
) -> tuple[str, str]:
    """A TLE whose SGP4 state at ``epoch`` reproduces the Greenwich state (r_G, v_G).

    SGP4 mean elements are adjusted by fixed-point iteration on non-singular elements until the
    SGP4 osculating state at epoch matches; the TLE's rounding leaves ~10 m at epoch. Away from
    epoch SGP4's theory (not our numerical model) takes over: km-level after an orbit.
    """
    epoch = np.asarray(epoch, dtype=NS)
    r_I, v_I = greenwich_to_teme(epoch, np.asarray(r_G, float), np.asarray(v_G, float))
    target = _nonsingular(r_I, v_I)
    jd, fr = julian_date(epoch)
    days = float(jd - 2433281.5) + float(fr)
    elements = target.copy()

    def satrec(el: np.ndarray) -> Satrec:
        n, ex, ey, i, node, mean_u = el
        e = float(np.hypot(ex, ey))
        argp = float(np.arctan2(ey, ex))
        sat = Satrec()
        sat.sgp4init(
            WGS72, "i", satnum, days, bstar, 0.0, 0.0, e, argp % (2 * np.pi), float(i),
            (mean_u - argp) % (2 * np.pi), float(n) * 60.0, float(node) % (2 * np.pi),
        )  # fmt: skip
        return sat

    for _ in range(iterations):
        sat = satrec(elements)
        err, r, v = sat.sgp4(float(jd), float(fr))
        if err:
            raise ValueError(f"tle_from_state: SGP4 failed: {SGP4_ERRORS.get(err, err)}")
        delta = target - _nonsingular(np.array(r) * 1e3, np.array(v) * 1e3)
        delta[3:] = np.angle(np.exp(1j * delta[3:]))
        elements = elements + delta
    sat = satrec(elements)
    return export_tle(sat)
