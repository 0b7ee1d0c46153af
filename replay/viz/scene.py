"""Everything the Rerun replay shows, as numpy arrays (the estimate MCAP layout → one dataclass).

The scene keeps the physical quantities of the estimate in the project's frames (Greenwich
position and Earth-relative velocity, attitude quaternion g body → Greenwich, vectors in the
body frame, SI units); ``replay.viz.rerunlog`` does the presentation (inertial frame, km, degrees).
Built from a read estimate MCAP by :func:`scene_from_flight` (topics of docs/ARCHITECTURE.md),
or synthesized for tests and benchmarks by :func:`example_scene`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimator.astro.constants import MU_EARTH
from estimator.astro.frames import (
    angles_from_matrix,
    argument_of_latitude,
    matrix_to_quat,
    matrix_to_rotvec,
    orbital_frame,
    quat_to_matrix,
    rotation_z,
    rotvec_to_matrix,
    teme_to_greenwich,
)
from estimator.astro.timescale import NS, add_seconds, gmst, parse_iso, seconds_since
from estimator.dynamics.microaccel import drag_term, microacceleration, radial_unit
from estimator.environment.sun import sun_direction_greenwich
from replay.formats.truth import Truth
from replay.mcapfile.flight import Flight, Table, Vectors
from replay.mcapfile.schema import (
    ANGLES,
    ENVIRONMENT,
    FILTERED,
    MODEL_FIELD,
    OMEGA_DOT,
    PSEUDO,
    RESIDUALS,
    SMOOTHED,
    SUMMARY_METADATA,
    TORQUER,
    TableSchema,
    microaccel_point,
    microaccel_table,
)
from replay.viz.spline import cubic_spline

ESTIMATE_TOPICS = tuple(s.topic for s in (PSEUDO, SMOOTHED, MODEL_FIELD, RESIDUALS))


@dataclass
class ReplayScene:
    """The arrays of one replayed segment on the estimate grid t_n (N points).

    Frames: ``r`` (m) and ``v`` (m/s, Earth-relative) in the Greenwich frame; ``q`` scalar-first,
    body → Greenwich (the matrix g); every other vector in body axes. ``k`` is p (m/kg) of
    model (3) or ε (s⁻²) of (4)/(5), named by ``k_name``; ``bias`` is Δ (nT) of (7).
    """

    t: np.ndarray
    r: np.ndarray
    v: np.ndarray
    q: np.ndarray
    omega: np.ndarray
    k: np.ndarray
    bias: np.ndarray
    sig_theta: np.ndarray
    sig_omega: np.ndarray
    sig_k: np.ndarray
    sig_bias: np.ndarray
    angles: np.ndarray
    """(N,4) γ, δ, δ′, β (rad) of docs/method.md §3."""
    pseudo: np.ndarray
    """h⁽ⁿ⁾ of (6), nT."""
    model_field: np.ndarray
    """ĥ(t_n) of (7), nT."""
    residuals: np.ndarray
    """h − ĥ − Δ, nT."""
    omega_dot: np.ndarray
    e: np.ndarray
    ba: np.ndarray
    sun_body: np.ndarray
    sun_g: np.ndarray
    """Unit Earth → Sun, Greenwich frame."""
    gmst: np.ndarray
    microaccel: dict[str, np.ndarray] = field(default_factory=dict)
    """b of formula (1) at each configured point, m/s²."""
    sig_microaccel: dict[str, np.ndarray] = field(default_factory=dict)
    """Standard deviations of ``microaccel`` where the estimate gives them."""
    model: str = "uncontrolled"
    """The motion model of the estimate: gyrostat (2), uncontrolled (3), orbital (4), solar (5),
    generic."""
    gyro_t: np.ndarray | None = None
    gyro: np.ndarray | None = None
    mag_t: np.ndarray | None = None
    mag_body: np.ndarray | None = None
    """Raw magnetometer samples in body axes (nT)."""
    torquer_t: np.ndarray | None = None
    torquer: np.ndarray | None = None
    """Magnetorquer currents (``/torquer``), (M, K) A, one column per coil of ``coils``."""
    coils: tuple[str, ...] = ()
    truth: Truth | None = None
    name: str = "flight"
    k_lsq: np.ndarray | None = None
    """p* of the least-squares fit (7) that started the filter (uncontrolled model), (3,)."""
    bias_lsq: np.ndarray | None = None
    """Δ* of the least-squares fit (7), (3,) nT."""
    gyrostat_q: np.ndarray | None = None
    """q (s⁻¹) of model (2) on the grid when the estimate used the gyrostat, (N,3)."""
    sig_gyrostat_q: np.ndarray | None = None

    @property
    def orbital(self) -> bool:
        """Orbital orientation ((4) or its three-axis PD variant): δ′ = δ + u grows with the
        orbit, so the plots show δ."""
        return self.model in ("orbital", "orbital-pd")

    @property
    def k_name(self) -> str:
        """p (m/kg) for the uncontrolled models (2), (3), ε (s⁻²) for the controlled ones."""
        return "p" if self.model in ("uncontrolled", "gyrostat") else "ε"

    def __len__(self) -> int:
        return len(self.t)

    def check(self) -> None:
        """Raise ValueError naming the first array whose shape does not match the grid."""
        n = len(self.t)
        for name in (
            "r v q omega k bias sig_theta sig_omega sig_k sig_bias angles pseudo model_field "
            "residuals omega_dot e ba sun_body sun_g gmst"
        ).split():
            arr = getattr(self, name)
            if arr.shape[:1] != (n,):
                raise ValueError(f"scene.{name}: expected {n} rows (the grid), got {arr.shape}")
        for name in ("microaccel", "sig_microaccel"):
            for point, b in getattr(self, name).items():
                if b.shape != (n, 3):
                    raise ValueError(f"scene.{name}[{point!r}]: expected ({n}, 3), got {b.shape}")


def _table(flight: Flight, schema: TableSchema) -> Table:
    if schema.topic not in flight.tables:
        raise ValueError(f"the MCAP has no topic {schema.topic} (run `replay estimate` first)")
    return flight.tables[schema.topic]


def _on_grid(flight: Flight, schema: TableSchema, key: str, grid: np.ndarray) -> np.ndarray:
    """The column group ``key`` of a table that must lie on the estimation grid."""
    table = _table(flight, schema)
    t = np.asarray(table.t, dtype=NS)
    if t.shape != grid.shape or np.any(t != grid):
        raise ValueError(
            f"topic {schema.topic}: {len(t)} time stamps that differ from the "
            f"{len(grid)} of /estimate/smoothed (expected the same grid t_n)"
        )
    return schema.values(table, key)


def has_estimate(flight: Flight) -> bool:
    """True when the flight holds the /estimate/* tables the scene needs."""
    return all(topic in flight.tables for topic in ESTIMATE_TOPICS)


def interpolate(t_from: np.ndarray, x: np.ndarray, t_to: np.ndarray) -> np.ndarray:
    """Cubic-spline interpolation of samples x(t_from) at t_to (datetime64[ns]): the not-a-knot
    spline of scipy's ``CubicSpline`` (:func:`replay.viz.spline.cubic_spline`)."""
    s_from = seconds_since(t_from, t_from[0])
    s_to = seconds_since(t_to, t_from[0])
    if s_to[0] < s_from[0] - 1e-6 or s_to[-1] > s_from[-1] + 1e-6:
        raise ValueError("interpolation outside the span of the samples")
    return cubic_spline(s_from, x, s_to)


def _vector(series: Vectors | None) -> tuple[np.ndarray, np.ndarray] | None:
    """(t, xyz) of a flight series, None if absent or empty."""
    if series is None or not len(series.t):
        return None
    return np.asarray(series.t, dtype=NS), np.asarray(series.xyz, dtype=float)


def _from_flight(flight: Flight, t: np.ndarray) -> dict[str, Any]:
    """The scene fields that come from the flight itself: orbit on the grid, raw samples."""
    orbit = flight.orbit
    if orbit is None:
        raise ValueError("the MCAP has no /orbit topic")
    orbit_t = np.asarray(orbit.t, dtype=NS)
    gyro, mag = _vector(flight.gyro), _vector(flight.mag)
    spacecraft = flight.spacecraft
    mag_body = None
    if mag is not None:
        sensor_to_body = np.eye(3) if spacecraft is None else spacecraft.sensor_to_body
        mag_body = mag[1] @ np.asarray(sensor_to_body, dtype=float).T
    torquer = flight.tables.get(TORQUER)
    if torquer is not None and not (len(torquer) and torquer.columns):
        torquer = None
    return {
        "t": t,
        "r": interpolate(orbit_t, np.asarray(orbit.r, dtype=float), t),
        "v": interpolate(orbit_t, np.asarray(orbit.v, dtype=float), t),
        "sun_g": sun_direction_greenwich(t),
        "gmst": gmst(t),
        "gyro_t": None if gyro is None else gyro[0],
        "gyro": None if gyro is None else gyro[1],
        "mag_t": None if mag is None else mag[0],
        "mag_body": mag_body,
        "torquer_t": None if torquer is None else np.asarray(torquer.t, dtype=NS),
        "torquer": None if torquer is None else torquer.array(),
        "coils": () if torquer is None else tuple(torquer.columns),
        "name": "flight" if spacecraft is None else spacecraft.name,
    }


def _summary_vector(summary: dict[str, Any], key: str) -> np.ndarray | None:
    """The first three numbers of a summary entry (a list, or its JSON text in MCAP metadata)."""
    value = summary.get(key)
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except json.JSONDecodeError:
            return None
    if not isinstance(value, list | tuple) or len(value) < 3:
        return None
    return np.asarray(value[:3], dtype=float)


def scene_from_flight(
    flight: Flight, truth: Truth | None = None, smoothed: bool = True
) -> ReplayScene:
    """Build the scene from a read estimate MCAP (``replay.mcapfile.reader.read_flight``).

    ``smoothed`` picks /estimate/smoothed (13) or /estimate/filtered (12) for the state.
    """
    schema = SMOOTHED if smoothed else FILTERED
    t = np.asarray(_table(flight, schema).t, dtype=NS)

    def state(key: str) -> np.ndarray:
        return _on_grid(flight, schema, key, t)

    q = state("q") / np.linalg.norm(state("q"), axis=1, keepdims=True)
    context = _from_flight(flight, t)
    r, v = context["r"], context["v"]

    if ANGLES.topic in flight.tables:
        gamma, delta, beta = _on_grid(flight, ANGLES, "orbital", t).T
        delta_prime = _on_grid(flight, ANGLES, "delta_prime", t)[:, 0]
        angles = np.stack([gamma, delta, delta_prime, beta], axis=-1)
    else:
        a = orbital_frame(r, v) @ quat_to_matrix(q)
        gamma, delta, beta = angles_from_matrix(a)
        angles = np.stack([gamma, delta, delta + argument_of_latitude(r, v), beta], axis=-1)

    microaccel, sig_microaccel = {}, {}
    for topic in sorted(flight.tables):
        point = microaccel_point(topic)
        if point is not None:
            at = microaccel_table(point)
            microaccel[point] = _on_grid(flight, at, "b", t)
            if at.has(flight.tables[topic], "sig_b"):
                sig_microaccel[point] = _on_grid(flight, at, "sig_b", t)
    summary = flight.metadata.get(SUMMARY_METADATA, {})
    gyrostat_q = sig_gyrostat_q = None
    if schema.has(flight.tables[schema.topic], "gyrostat_q"):
        gyrostat_q, sig_gyrostat_q = state("gyrostat_q"), state("sig_gyrostat_q")
    scene = ReplayScene(
        **context,
        q=q,
        omega=state("omega"),
        k=state("k"),
        bias=state("bias"),
        sig_theta=state("sig_theta"),
        sig_omega=state("sig_omega"),
        sig_k=state("sig_k"),
        sig_bias=state("sig_bias"),
        angles=angles,
        pseudo=_on_grid(flight, PSEUDO, "h", t),
        model_field=_on_grid(flight, MODEL_FIELD, "h", t),
        residuals=_on_grid(flight, RESIDUALS, "r", t),
        omega_dot=_on_grid(flight, OMEGA_DOT, "omega_dot", t),
        e=_on_grid(flight, ENVIRONMENT, "e", t),
        ba=_on_grid(flight, ENVIRONMENT, "ba", t),
        sun_body=_on_grid(flight, ENVIRONMENT, "sun", t),
        microaccel=microaccel,
        sig_microaccel=sig_microaccel,
        model=str(summary.get("model", "uncontrolled")),
        truth=truth,
        k_lsq=_summary_vector(summary, "lsq_params"),
        bias_lsq=_summary_vector(summary, "lsq_bias_nT"),
        gyrostat_q=gyrostat_q,
        sig_gyrostat_q=sig_gyrostat_q,
    )
    scene.check()
    return scene


def example_scene(
    n_points: int = 181,
    step_s: float = 60.0,
    n_mag: int = 0,
    t0: str = "2007-03-21T12:00:00Z",
    seed: int = 0,
) -> ReplayScene:
    """A self-consistent synthetic scene for tests and benchmarks (no estimator involved).

    Circular orbit (7000 km, inclination 60°), a body spinning uniformly in inertial space,
    an axial dipole field, Gaussian noise on the pseudo-measurements; the other quantities are
    computed from these with the project's formulas ((1), §3 frames), ``n_mag`` raw samples.
    """

    rng = np.random.default_rng(seed)
    k_lsq = np.array([-0.023, -0.034, -0.026]) * 1e-2  # the paper's Foton M-3 p, cm/kg → m/kg
    start = parse_iso(t0)
    s = np.arange(n_points) * step_s
    t = add_seconds(start, s)
    theta = gmst(t)
    radius, incl = 7.0e6, np.radians(60.0)
    n0 = np.sqrt(MU_EARTH / radius**3)
    u = n0 * s
    r_i = radius * np.stack([np.cos(u), np.sin(u) * np.cos(incl), np.sin(u) * np.sin(incl)], -1)
    v_i = (
        radius * n0 * np.stack([-np.sin(u), np.cos(u) * np.cos(incl), np.cos(u) * np.sin(incl)], -1)
    )
    r, v = teme_to_greenwich(t, r_i, v_i)
    to_g = rotation_z(theta)
    spin = np.array([1.0e-3, -2.0e-3, 1.5e-3])
    g = to_g @ rotvec_to_matrix(np.array([0.3, -0.2, 0.5])) @ rotvec_to_matrix(s[:, None] * spin)
    q = matrix_to_quat(g)
    gt = np.swapaxes(g, -1, -2)

    def body(x: np.ndarray) -> np.ndarray:
        return np.einsum("nij,nj->ni", gt, x)

    rhat = r / np.linalg.norm(r, axis=1, keepdims=True)
    m = np.array([0.0, 0.0, -1.0])
    dipole = 3.0e4 * (radius / 7.0e6) ** -3 * (3 * (rhat @ m)[:, None] * rhat - m)
    model_field = body(dipole)
    bias = np.tile([120.0, -80.0, 40.0], (n_points, 1))
    noise = rng.normal(0.0, 200.0, (n_points, 3))
    pseudo = model_field + bias + noise
    rho = np.full(n_points, 5.0e-12)
    c = 0.01
    omega = np.tile(spin, (n_points, 1))
    omega_dot = np.zeros((n_points, 3))
    r_b, v_b = body(r), body(v)
    a = orbital_frame(r, v) @ g
    gamma, delta, beta = angles_from_matrix(a)
    sun_g = sun_direction_greenwich(t)
    sigma = np.ones((n_points, 3))
    mag_t = mag_body = None
    if n_mag:
        s_mag = np.sort(rng.uniform(0.0, s[-1], n_mag))
        mag_t = add_seconds(start, s_mag)
        mag_body = interpolate(t, pseudo, mag_t) + rng.normal(0.0, 200.0, (n_mag, 3))
    return ReplayScene(
        t=t,
        r=r,
        v=v,
        q=q,
        omega=omega,
        k=np.tile(k_lsq, (n_points, 1)),
        bias=bias,
        sig_theta=sigma * np.radians(0.1),
        sig_omega=sigma * 1e-5,
        sig_k=sigma * 1e-5,
        sig_bias=sigma * 40.0,
        angles=np.stack([gamma, delta, delta + argument_of_latitude(r, v), beta], axis=-1),
        pseudo=pseudo,
        model_field=model_field,
        residuals=pseudo - model_field - bias,
        omega_dot=omega_dot,
        e=radial_unit(r_b),
        ba=drag_term(v_b, rho, c),
        sun_body=body(sun_g),
        sun_g=sun_g,
        gmst=theta,
        microaccel={
            "P1": microacceleration(
                np.array([-0.06, 0.0, -0.29]), omega, omega_dot, r_b, v_b, rho, c
            )
        },
        model="uncontrolled",
        mag_t=mag_t,
        mag_body=mag_body,
        name="synthetic",
        k_lsq=k_lsq,
        bias_lsq=bias[0],
    )


def _continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternion signs so that consecutive ones lie in the same hemisphere."""
    dots = np.einsum("ni,ni->n", q[1:], q[:-1])
    signs = np.concatenate([[1.0], np.cumprod(np.where(dots < 0, -1.0, 1.0))])
    return q * signs[:, None]


@dataclass
class TruthOnGrid:
    """The truth at the grid points it covers (``inside``), linearly interpolated."""

    inside: np.ndarray
    q: np.ndarray
    omega: np.ndarray | None
    microaccel_mean: dict[str, np.ndarray]
    attitude_error: np.ndarray
    """δθ (rad, body axes) with g_true = g_est · exp([δθ]×), the project's error convention."""


def truth_on_grid(scene: ReplayScene) -> TruthOnGrid:
    """Interpolate ``scene.truth`` to the grid t_n and form the attitude error."""
    truth = scene.truth
    if truth is None:
        raise ValueError("the scene has no truth")
    s_grid = seconds_since(scene.t, scene.t[0])
    s_truth = seconds_since(truth.t, scene.t[0])
    inside = (s_grid >= s_truth[0]) & (s_grid <= s_truth[-1])
    s = s_grid[inside]

    def at(x: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(s, s_truth, x[:, j]) for j in range(x.shape[1])], axis=-1)

    q = at(_continuous(truth.q))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    g_est = quat_to_matrix(scene.q[inside])
    error = matrix_to_rotvec(np.swapaxes(g_est, -1, -2) @ quat_to_matrix(q))
    return TruthOnGrid(
        inside=inside,
        q=q,
        omega=None if truth.omega is None else at(truth.omega),
        microaccel_mean={p: at(b) for p, b in truth.microaccel_mean.items()},
        attitude_error=error,
    )


#: a step longer than this many times the median step of a series is a data gap
GAP_FACTOR = 1.5


def gap_starts(t: np.ndarray, factor: float = GAP_FACTOR) -> np.ndarray:
    """Indices i where the step t[i+1] − t[i] exceeds ``factor`` × the median step: the data
    stop after t[i] and resume at t[i+1] (a gap in the telemetry, or between the segments of a
    batch timeline). Empty for fewer than three times."""
    if len(t) < 3:
        return np.empty(0, dtype=np.int64)
    dt = np.diff(np.asarray(t, dtype=NS).view("int64"))
    return np.flatnonzero(dt > factor * float(np.median(dt)))


def runs(t: np.ndarray, factor: float = GAP_FACTOR) -> list[slice]:
    """The stretches of ``t`` between the gaps of :func:`gap_starts`, as slices."""
    ends = [*(int(i) + 1 for i in gap_starts(t, factor)), len(t)]
    return [slice(a, b) for a, b in zip([0, *ends[:-1]], ends, strict=True)]


def gap_breaks(t: np.ndarray, factor: float = GAP_FACTOR) -> np.ndarray:
    """The instants at which a line through samples at ``t`` is broken: one median step after
    the last sample before each gap (``datetime64[ns]``)."""
    gaps = gap_starts(t, factor)
    if not gaps.size:
        return np.empty(0, dtype=NS)
    ns = np.asarray(t, dtype=NS).view("int64")
    step = int(np.median(np.diff(ns)))
    return (ns[gaps] + step).view(NS)


def plot_angles(scene: ReplayScene) -> dict[str, np.ndarray]:
    """The angles of the paper's figure (docs/method.md §3), deg, each stretch between gaps
    (:func:`runs`) unwrapped from its own start and γ with its own linear trend removed:
    ``gamma_detrended``, ``delta`` (δ′, or δ for the orbital orientation, where δ′ = δ + u
    grows with the orbit), ``beta``; and ``gamma``, ``delta_raw``, ``delta_prime`` unwrapped."""
    out = np.full((len(scene.t), 4), np.nan)
    detrended = np.full(len(scene.t), np.nan)
    s = seconds_since(scene.t, scene.t[0])
    for run in runs(scene.t):
        out[run] = np.degrees(np.unwrap(scene.angles[run], axis=0))
        gamma = out[run, 0]
        if len(gamma) > 1:
            detrended[run] = gamma - np.polyval(np.polyfit(s[run], gamma, 1), s[run])
        else:
            detrended[run] = 0.0
    gamma, delta, delta_prime, beta = out.T
    return {
        "gamma_detrended": detrended,
        "delta": delta if scene.orbital else delta_prime,
        "beta": beta,
        "gamma": gamma,
        "delta_raw": delta,
        "delta_prime": delta_prime,
    }


#: seconds at the start of a segment left out of the plots' y-ranges (the filter's start-up)
STARTUP_S = 600.0
#: percentiles of a plot's data that bound its central part (:func:`robust_range`)
ROBUST_PERCENTILES = (1.0, 99.0)
#: how far beyond the central part, in its widths, data still count (beyond: spikes, cut)
OUTLIER_WIDTHS = 0.5


def robust_range(values: np.ndarray) -> tuple[float, float] | None:
    """A y-range of ``values`` (finite ones; None when there are none): the central part
    between the :data:`ROBUST_PERCENTILES`, reaching beyond it to the extremes of the data but
    at most :data:`OUTLIER_WIDTHS` of its width, so smooth data are shown whole and isolated
    spikes do not flatten them."""
    data = np.asarray(values, dtype=float).ravel()
    data = data[np.isfinite(data)]
    if not data.size:
        return None
    low, high = np.percentile(data, ROBUST_PERCENTILES)
    width = high - low
    lo = max(float(data.min()), low - OUTLIER_WIDTHS * width)
    hi = min(float(data.max()), high + OUTLIER_WIDTHS * width)
    return lo, hi
