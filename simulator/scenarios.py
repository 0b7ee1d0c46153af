"""The five simulated flight scenarios (``replay simulate SCENARIO``), see docs/simulator.md.

* ``foton-uncontrolled``: a Foton-M-like capsule tumbling slowly (≈ 0.1°/s) in a
  262 × 281 km, 62.9° orbit (TLE), no internal rotor momentum (q = 0: the paper's filter
  model (3) assumes it);
* ``foton-gyrostat``: the same capsule, orbit and start with internal rotors of the Foton M-3
  size, h = (0.5, 0.6, −0.3) N·m·s (``RigidBody.rotor_momentum``; q = h/I1 of model (2));
* ``foton-orbital``: the same spacecraft holding the Foton nominal orbital orientation
  (Ox1, Ox2, Ox3 along OX1, OX3, −OX2) with three reaction wheels, ξ = 0.01 s⁻¹, a gyro and a
  rotated magnetometer mounting;
* ``solar-flywheel``: the paper's §7 — its orbit (numerically propagated, ephemeris file),
  λ = 0.16, μ = −0.45, one-axis solar orientation (Ox2 to the Sun) with four flywheels,
  ξ = 0.01 s⁻¹, 200 nT noise, F10.7 = F81 = 150, Ap = 12, point d = (−0.06, 0, −0.29) m;
* ``platform-orbital``: foton-orbital without the gyro, carrying a platform magnetometer
  (docs/calibration.md): a ≈ 1 µT bias, scale-factor errors of 1–1.5 %, ≈ 0.5°
  non-orthogonality and three magnetorquer coils switched by a B-dot law (torquer.csv).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from sgp4.api import WGS72, Satrec
from sgp4.earth_gravity import wgs72
from sgp4.exporter import export_tle

from estimator.astro.frames import quat_to_matrix
from estimator.astro.timescale import add_seconds, julian_date, parse_iso
from estimator.environment.atmosphere import AtmosphereIndices
from estimator.environment.orbit import TleOrbit, propagate, section7_orbit
from estimator.spacecraft import (
    MOUNTING_SD_DEFAULT_DEG,
    FlightMode,
    Mode,
    Point,
    Spacecraft,
    inertia_ratios,
)
from simulator.simulate import Controller, FieldError, RigidBody, Wheels
from simulator.tle_history import ChunkedOrbit, tle_history


@dataclass(frozen=True)
class TleOrbitSpec:
    """An orbit given as a TLE with epoch at the scenario start, from SGP4 mean elements.

    Perigee/apogee heights above the equatorial radius (km); angles in degrees; ``nu`` the
    (mean-element) true anomaly at epoch.
    """

    perigee_km: float
    apogee_km: float
    inclination_deg: float
    raan_deg: float
    argp_deg: float
    nu_deg: float
    bstar: float
    satnum: int


@dataclass(frozen=True)
class Section7OrbitSpec:
    """The paper's §7 orbit (``orbit.section7_orbit``), propagated numerically (EGM2008 16×16 +
    drag) and written as an ephemeris table every ``step_s``."""

    step_s: float = 10.0


@dataclass(frozen=True)
class TleHistoryOrbitSpec:
    """The orbit of ``tle`` propagated numerically as the truth, observed as a TLE history.

    The truth: the SGP4 state of ``tle`` at the scenario start, integrated with EGM2008 16×16
    and drag at the scenario's ballistic coefficient and indices (``orbit.propagate``) and
    sampled every ``step_s``. The orbit file: one TLE every ``every_s`` from the start,
    each fitted to the truth over the ``span_s`` before its epoch (:mod:`simulator.tle_history`).
    """

    tle: TleOrbitSpec
    every_s: float = 86400.0
    span_s: float = 86400.0
    step_s: float = 30.0


@dataclass(frozen=True)
class MagnetometerSpec:
    """Nominal mounting (quaternion sensor → body, scalar first; what spacecraft.toml says), the
    true mounting's error (rotation vector in the sensor frame, rad: true = nominal ∘ error),
    bias (sensor frame, nT), noise σ (nT), sampling gaps (s) and optional outages
    ((start s, length s), ...). ``mounting_sd_deg``: the mounting tolerance spacecraft.toml
    states (1σ per axis, degrees; what an operator knows, never the error itself), None: not
    stated (the estimator's default)."""

    sensor_to_body: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    mounting_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mounting_sd_deg: float | None = 0.0
    bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise: float = 200.0
    gap_min: float = 1.0
    gap_max: float = 12.0
    gap_mean: float = 5.0
    outages: tuple[tuple[float, float], ...] = ()
    #: D of h = (I + D) R H + b + Σ_k c_k i_k (docs/calibration.md): [D11 D22 D33 D12 D13 D23]
    scale: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    #: c_k of each magnetorquer coil k (along body axis k), sensor frame, nT/A
    coils: tuple[tuple[float, ...], ...] = ()
    #: current of a coil switched on, A
    coil_current_a: float = 0.2


@dataclass(frozen=True)
class GyroSpec:
    """Rate gyro in the body frame: a sample every ``period_s``, white noise and bias (rad/s)."""

    period_s: float = 5
    noise: float = 5e-6
    bias: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Scenario:
    """A complete simulated flight segment: orbit, spacecraft, control, sensors, start state.

    Initial state: the ``initial_reference`` attitude (``"orbital"``: the nominal orbital
    orientation; ``"solar"``: Ox2 to the Sun) turned by ``initial_rotvec`` (rad, body frame);
    ω0 = ``initial_omega`` (rad/s, body) plus, in orbital mode, the orbital-frame rate.
    """

    name: str
    description: str
    start: str
    orbit: TleOrbitSpec | Section7OrbitSpec | TleHistoryOrbitSpec
    body: RigidBody
    controller: Controller
    wheels: Wheels | None
    atmosphere: AtmosphereIndices
    points: tuple[Point, ...]
    initial_reference: str
    initial_rotvec: tuple[float, float, float]
    initial_omega: tuple[float, float, float]
    magnetometer: MagnetometerSpec = field(default_factory=MagnetometerSpec)
    gyro: GyroSpec | None = None
    inertia_in_toml: bool = True
    """spacecraft.toml gives ``inertia`` (True) or ``lambda`` and ``mu`` (False)."""
    sample_seed: int = 1
    """The seed of the bundled sample (``python -m replay.commands.samples``)."""
    field_error: FieldError | None = None
    """The simulated field's deviation from IGRF (None: the field is IGRF-14)."""

    def spacecraft(self) -> Spacecraft:
        """What spacecraft.toml describes (the estimator's view of this spacecraft)."""
        lam, mu = inertia_ratios(self.body.inertia)
        sensor_q = np.asarray(self.magnetometer.sensor_to_body, dtype=float)
        sd = self.magnetometer.mounting_sd_deg
        mode = Mode(
            type=FlightMode(self.controller.mode),
            xi=None if self.controller.mode == "uncontrolled" else self.controller.xi,
            nominal=self.controller.nominal,
        )
        return Spacecraft(
            name=self.name,
            lam=lam,
            mu=mu,
            ballistic_coefficient=self.body.ballistic_coefficient,
            mode=mode,
            atmosphere=self.atmosphere,
            points=self.points,
            inertia=np.asarray(self.body.inertia, dtype=float) if self.inertia_in_toml else None,
            sensor_to_body=quat_to_matrix(sensor_q),
            mounting_sd=float(np.radians(MOUNTING_SD_DEFAULT_DEG if sd is None else sd)),
        )


def _pyramid(beta_deg: float) -> np.ndarray:
    """Four wheel axes on a cone of half-angle β about Ox2, 90° apart."""
    beta = np.radians(beta_deg)
    alpha = np.radians([45.0, 135.0, 225.0, 315.0])
    return np.column_stack(
        [np.sin(beta) * np.cos(alpha), np.full(4, np.cos(beta)), np.sin(beta) * np.sin(alpha)]
    )


# A Foton-M-like capsule: 6,400 kg, nearly axisymmetric about Ox1 (λ ≈ 0.63, μ ≈ −0.074),
# c = Cd·A/(2m) ≈ 0.0017 m²/kg, centre of pressure ~ 7 cm from the centre of mass.
FOTON_BODY = RigidBody(
    inertia=np.array([2700.0, 4100.0, 4300.0]),
    mass=6400.0,
    ballistic_coefficient=0.0017,
    cp_offset=np.array([0.07, -0.03, 0.04]),
)
FOTON_POINTS = (
    Point("P1", np.array([-0.06, 0.0, -0.29])),
    Point("P2", np.array([1.1, -0.35, 0.25])),
)
SEPTEMBER_2007 = AtmosphereIndices(f107=67.0, f107a=68.0, ap=6.0)

FOTON_UNCONTROLLED = Scenario(
    name="foton-uncontrolled",
    description="Foton-like capsule tumbling slowly (~0.1 deg/s), 262 x 281 km, 62.9 deg",
    start="2007-09-22T06:00:00",
    orbit=TleOrbitSpec(262.0, 281.0, 62.9, 117.0, 65.0, 20.0, bstar=2.7e-4, satnum=99001),
    body=FOTON_BODY,
    controller=Controller("uncontrolled"),
    wheels=None,
    atmosphere=SEPTEMBER_2007,
    points=FOTON_POINTS,
    initial_reference="orbital",
    initial_rotvec=(0.7, -1.2, 2.0),
    initial_omega=(0.0004, -0.0011, 0.0012),
    magnetometer=MagnetometerSpec(bias=(180.0, -250.0, 120.0)),
    sample_seed=101,
)

#: Internal rotor momentum of the Foton M-3 size (N·m·s, body): q = h/I1 ≈ (0.19, 0.22, −0.11)
#: ·10⁻³ s⁻¹, next to the paper's published q ≈ (0.179, 0.222, −0.108)·10⁻³ s⁻¹.
FOTON_ROTOR_MOMENTUM = (0.5, 0.6, -0.3)

FOTON_GYROSTAT = dataclasses.replace(
    FOTON_UNCONTROLLED,
    name="foton-gyrostat",
    description="foton-uncontrolled with internal rotors (h = 0.5, 0.6, -0.3 N m s): model (2)",
    body=dataclasses.replace(FOTON_BODY, rotor_momentum=np.array(FOTON_ROTOR_MOMENTUM)),
    sample_seed=104,
)

FOTON_ORBITAL = Scenario(
    name="foton-orbital",
    description="Foton-like capsule in orbital orientation (3 reaction wheels, xi = 0.01 1/s)",
    start="2007-09-14T15:00:00",
    orbit=TleOrbitSpec(262.0, 281.0, 62.9, 166.0, 80.0, 300.0, bstar=2.7e-4, satnum=99002),
    body=FOTON_BODY,
    controller=Controller("orbital", xi=0.01),
    wheels=Wheels(axes=np.eye(3), torque_limit=0.1),
    atmosphere=SEPTEMBER_2007,
    points=FOTON_POINTS,
    initial_reference="orbital",
    initial_rotvec=(0.04, -0.03, 0.01),
    initial_omega=(2e-5, -1e-5, 1.5e-5),
    magnetometer=MagnetometerSpec(sensor_to_body=(0.5, 0.5, 0.5, 0.5), bias=(-140.0, 210.0, 90.0)),
    gyro=GyroSpec(period_s=5, noise=5e-6, bias=(1e-5, -2e-5, 5e-6)),
    sample_seed=102,
)

SOLAR_FLYWHEEL = Scenario(
    name="solar-flywheel",
    description="The paper's section 7: one-axis solar orientation with four flywheels",
    start="2007-03-21T12:00:00",
    orbit=Section7OrbitSpec(step_s=10.0),
    body=RigidBody(
        inertia=np.array([400.0, 2320.0, 2500.0]),  # λ = 0.16, μ = −0.45
        mass=1800.0,
        ballistic_coefficient=0.004,
        cp_offset=np.array([0.1, 0.05, -0.2]),
    ),
    controller=Controller("solar", xi=0.01),
    wheels=Wheels(axes=_pyramid(54.7356), torque_limit=0.05),
    atmosphere=AtmosphereIndices(f107=150.0, f107a=150.0, ap=12.0),
    points=(Point("P1", np.array([-0.06, 0.0, -0.29])),),
    initial_reference="solar",
    initial_rotvec=(0.03, 0.5, -0.04),
    initial_omega=(1e-5, 2e-5, -1e-5),
    magnetometer=MagnetometerSpec(bias=(90.0, -160.0, 230.0)),
    inertia_in_toml=False,
    sample_seed=103,
)

#: D of the platform magnetometer [D11 D22 D33 D12 D13 D23]: scale factors +1.2 %, −1.0 %,
#: +1.5 %; non-orthogonality 0.5°, −0.4°, 0.6° per axis pair (D_ij = angle/2).
PLATFORM_SCALE = (0.012, -0.010, 0.015, *(float(np.radians(a) / 2) for a in (0.5, -0.4, 0.6)))
#: the field of each coil per ampere in the sensor frame, nT/A (coil k along body axis k)
PLATFORM_COILS = ((1800.0, -600.0, 400.0), (-300.0, 2200.0, 700.0), (500.0, 300.0, -1500.0))

PLATFORM_ORBITAL = dataclasses.replace(
    FOTON_ORBITAL,
    name="platform-orbital",
    description="foton-orbital with a platform magnetometer: 1 uT bias, 1-1.5 % scale, "
    "0.5 deg non-orthogonality, 3 switched magnetorquers (torquer.csv)",
    magnetometer=dataclasses.replace(
        FOTON_ORBITAL.magnetometer,
        bias=(-820.0, 640.0, 450.0),
        scale=PLATFORM_SCALE,
        coils=PLATFORM_COILS,
        coil_current_a=0.3,
        noise=20.0,
    ),
    gyro=None,
    sample_seed=105,
)

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (FOTON_UNCONTROLLED, FOTON_GYROSTAT, FOTON_ORBITAL, SOLAR_FLYWHEEL, PLATFORM_ORBITAL)
}


def get(name: str) -> Scenario:
    """The scenario called ``name``; ValueError listing the known ones otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        known = ", ".join(sorted(SCENARIOS))
        raise ValueError(f"unknown scenario {name!r}: expected one of {known}") from None


def start_time(scenario: Scenario) -> np.datetime64:
    """The scenario's start instant, ``datetime64[ns]``."""
    t0 = parse_iso(scenario.start)
    assert isinstance(t0, np.datetime64)  # a single string gives a scalar
    return t0


def tle_lines(scenario: Scenario) -> tuple[str, str]:
    """The TLE of a ``TleOrbitSpec`` scenario, epoch at the start: SGP4 (WGS-72) mean elements
    with the spec's perigee/apogee heights (above the WGS-72 equatorial radius), angles, B*
    (of a ``TleHistoryOrbitSpec``: its ``tle``, the truth's initial state)."""
    spec = scenario.orbit
    if isinstance(spec, TleHistoryOrbitSpec):
        spec = spec.tle
    if not isinstance(spec, TleOrbitSpec):
        raise ValueError(f"scenario {scenario.name!r} has no TLE orbit")
    jd, fr = julian_date(start_time(scenario))
    radius_km = wgs72.radiusearthkm
    a_km = radius_km + 0.5 * (spec.perigee_km + spec.apogee_km)
    e = (spec.apogee_km - spec.perigee_km) / (2 * radius_km + spec.perigee_km + spec.apogee_km)
    n_rad_min = np.sqrt(wgs72.mu / a_km**3) * 60.0
    nu = np.radians(spec.nu_deg)
    ecc_anomaly = 2 * np.arctan(np.sqrt((1 - e) / (1 + e)) * np.tan(nu / 2))
    mean_anomaly = (ecc_anomaly - e * np.sin(ecc_anomaly)) % (2 * np.pi)
    sat = Satrec()
    sat.sgp4init(
        WGS72, "i", spec.satnum, float(jd - 2433281.5) + float(fr), spec.bstar, 0.0, 0.0, e,
        np.radians(spec.argp_deg), np.radians(spec.inclination_deg), mean_anomaly, n_rad_min,
        np.radians(spec.raan_deg),
    )  # fmt: skip
    return export_tle(sat)


def section7_ephemeris(
    scenario: Scenario, duration_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, r m, v m/s) of the §7 orbit every ``step_s`` over [start, start + duration] (Greenwich),
    integrated with EGM2008 16×16 and drag at the scenario's ballistic coefficient and indices."""
    spec = scenario.orbit
    if not isinstance(spec, Section7OrbitSpec):
        raise ValueError(f"scenario {scenario.name!r} has no ephemeris orbit")
    t0, r0, v0 = section7_orbit()
    if t0 != start_time(scenario):
        raise ValueError(f"scenario {scenario.name!r} must start at the §7 epoch")
    n = int(np.ceil(duration_s / spec.step_s - 1e-9))
    seconds = np.minimum(np.arange(n + 1) * spec.step_s, duration_s)
    t = add_seconds(t0, seconds)
    eph = propagate(t0, r0, v0, t, scenario.body.ballistic_coefficient, scenario.atmosphere)
    r, v = eph.state(t)
    return t, r, v


def tle_history_orbit(
    scenario: Scenario, duration_s: float
) -> tuple[list[tuple[str, str]], ChunkedOrbit]:
    """(TLE history, truth) of a ``TleHistoryOrbitSpec`` scenario over [start, start +
    duration]: the truth propagated over [start − span, start + duration + every] so that
    every set's fit span and the last set's epoch are covered (the class docstring), as an
    ``EphemerisOrbit`` evaluated in chunks."""
    spec = scenario.orbit
    if not isinstance(spec, TleHistoryOrbitSpec):
        raise ValueError(f"scenario {scenario.name!r} has no TLE history orbit")
    t0 = start_time(scenario)
    r0, v0 = TleOrbit([tle_lines(scenario)]).state(t0)
    last = np.ceil(duration_s / spec.every_s - 1e-9) * spec.every_s
    seconds = np.arange(-spec.span_s, last + spec.step_s / 2, spec.step_s)
    truth = propagate(
        t0,
        r0,
        v0,
        add_seconds(t0, seconds),
        scenario.body.ballistic_coefficient,
        scenario.atmosphere,
    )
    tles = tle_history(
        truth,
        t0,
        add_seconds(t0, duration_s),
        every_s=spec.every_s,
        span_s=spec.span_s,
        satnum=spec.tle.satnum,
        bstar=spec.tle.bstar,
    )
    return tles, ChunkedOrbit(truth)


def with_tle_history(scenario: Scenario, every_s: float = 86400.0) -> Scenario:
    """``scenario`` (with a ``TleOrbitSpec`` orbit) with its orbit propagated numerically and
    written as a TLE history of one set every ``every_s`` (``TleHistoryOrbitSpec``)."""
    if not isinstance(scenario.orbit, TleOrbitSpec):
        raise ValueError(f"scenario {scenario.name!r} has no TLE orbit")
    return dataclasses.replace(scenario, orbit=TleHistoryOrbitSpec(scenario.orbit, every_s))
