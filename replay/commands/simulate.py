"""``replay simulate SCENARIO -o DIR``: a simulated flight segment as raw telemetry files.

Writes ``mag.csv``, ``gyro.csv`` (when the scenario has a gyro), the orbit file (``orbit.tle``
or ``orbit.csv``), ``spacecraft.toml`` and ``truth.csv`` into DIR (built in a temporary
directory, then moved in: replay.atomic); ``replay simulate random --seed N`` draws the flight
from the population of :mod:`simulator.population` and adds ``truth.toml`` (every drawn
parameter). The physics is :mod:`simulator.simulate`; the scenarios are
:mod:`simulator.scenarios`; docs/simulator.md describes them. The same seed gives the same bytes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated

import numpy as np
import tomli_w
import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from estimator.astro.timescale import format_iso, parse_iso
from estimator.environment.orbit import EphemerisOrbit, OrbitSource, TleOrbit, parse_tle_text
from estimator.spacecraft import FlightMode
from replay import __version__, console
from replay.atomic import OutputError, atomic_directory, check_output
from replay.console import UserError
from simulator import scenarios, tle_history
from simulator.population import (
    MODES,
    DrawnFlight,
    draw_flight,
    scenario_of,
    with_calibration_errors,
)
from simulator.scenarios import Scenario, TleHistoryOrbitSpec, TleOrbitSpec
from simulator.simulate import Truth, run

RANDOM = "random"
"""The scenario name that draws a flight from the population (simulator.population)."""
MAX_HOURS = 48.0
"""Longest segment of a named scenario, h."""
MAX_RANDOM_HOURS = 168.0
"""Longest drawn segment, h (7 days, for the batch engine)."""

TRUTH_STEP_S = 10
"""truth.csv has a row every TRUTH_STEP_S seconds."""


def _rows(times: np.ndarray, values: np.ndarray, fmt: str) -> list[str]:
    stamps = format_iso(times, "ms").tolist()
    return [
        stamp + "," + ",".join(format(x, fmt) for x in row)
        for stamp, row in zip(stamps, values.tolist(), strict=True)
    ]


def _csv(header: list[str], rows: list[str]) -> str:
    return ",".join(header) + "\n" + "".join(row + "\n" for row in rows)


def orbit_file(scenario: Scenario, duration_s: float) -> tuple[str, str, OrbitSource]:
    """(file name, text, orbit) — the orbit used for the truth is parsed from that text, but
    for a TLE history: the text holds the fitted sets, the truth is the propagated orbit."""
    if isinstance(scenario.orbit, TleHistoryOrbitSpec):
        tles, truth_orbit = scenarios.tle_history_orbit(scenario, duration_s)
        text = tle_history.tle_text(f"{scenario.name.upper()} (simulated)", tles)
        return "orbit.tle", text, truth_orbit
    if isinstance(scenario.orbit, TleOrbitSpec):
        line1, line2 = scenarios.tle_lines(scenario)
        text = f"{scenario.name.upper()} (simulated)\n{line1}\n{line2}\n"
        return "orbit.tle", text, TleOrbit(parse_tle_text(text))
    t, r, v = scenarios.section7_ephemeris(scenario, duration_s)
    table = np.hstack([r, v]) * 1e-3
    stamps = format_iso(t, "ms").tolist()
    rows = [
        ",".join([stamp, *(f"{x:.6f}" for x in row[:3]), *(f"{x:.9f}" for x in row[3:])])
        for stamp, row in zip(stamps, table.tolist(), strict=True)
    ]
    text = _csv(["time", "x", "y", "z", "vx", "vy", "vz"], rows)
    parsed = np.array([[float(x) for x in row.split(",")[1:]] for row in rows]) * 1e3
    times = parse_iso([row.split(",", 1)[0] for row in rows])
    return "orbit.csv", text, EphemerisOrbit(times, parsed[:, :3], parsed[:, 3:])


def _toml_list(values: Iterable[float]) -> str:
    return "[" + ", ".join(repr(float(x)) for x in values) + "]"


def spacecraft_toml(scenario: Scenario, seed: int, hours: float, command: str | None = None) -> str:
    """The spacecraft.toml text (the format of docs/ingest.md); ``command`` the command line
    named in its header (default ``replay simulate NAME --seed N --hours H``)."""
    sc = scenario.spacecraft()
    command = command or f"replay simulate {scenario.name} --seed {seed} --hours {hours!r}"
    lines = [
        f"# {scenario.description}",
        f"# Simulated by flight-replay {__version__}: {command}",
        "",
        "[spacecraft]",
        f'name = "{sc.name}"',
    ]
    if sc.inertia is not None:
        lines.append(f"inertia = {_toml_list(sc.inertia)}")
    else:
        lines += [f"lambda = {sc.lam!r}", f"mu = {sc.mu!r}"]
    lines += [
        f"ballistic_coefficient = {sc.ballistic_coefficient!r}",
        "",
        "[mode]",
        f'type = "{sc.mode.type}"',
    ]
    if sc.mode.xi is not None:
        xi = sc.mode.xi
        lines.append(f"xi = {list(xi)!r}" if isinstance(xi, tuple) else f"xi = {xi!r}")
    if sc.mode.type == "orbital":
        lines.append("nominal = [" + ", ".join(f'"{a}"' for a in sc.mode.nominal) + "]")
    lines += [
        "",
        "[atmosphere]",
        f"f107 = {sc.atmosphere.f107!r}",
        f"f107a = {sc.atmosphere.f107a!r}",
        f"ap = {sc.atmosphere.ap!r}",
    ]
    for p in sc.points:
        lines += ["", "[[points]]", f'name = "{p.name}"', f"d = {_toml_list(p.d)}"]
    lines += [
        "",
        "[magnetometer]",
        f"sensor_to_body = {_toml_list(scenario.magnetometer.sensor_to_body)}",
        'units = "nT"',
    ]
    if scenario.magnetometer.mounting_sd_deg is not None:
        lines.append(f"mounting_sd_deg = {scenario.magnetometer.mounting_sd_deg!r}")
    return "\n".join(lines) + "\n"


def truth_csv(truth: Truth) -> str:
    """truth.csv: q (body → Greenwich), ω, ω̇, and per point b (1) and its 200 s mean."""
    stride = round(TRUTH_STEP_S / truth.history.tick_s)
    idx = np.arange(0, len(truth.history.omega), stride)
    h = truth.history
    parts = [h.q[idx], h.omega[idx], h.omega_dot[idx]]
    header = ["time", "qw", "qx", "qy", "qz", "wx", "wy", "wz", "wdx", "wdy", "wdz"]
    for k, name in enumerate(truth.point_names):
        parts += [truth.microaccel[idx, k], truth.microaccel_mean[idx, k]]
        header += [f"{name}_b1", f"{name}_b2", f"{name}_b3"]
        header += [f"{name}_m1", f"{name}_m2", f"{name}_m3"]
    return _csv(header, _rows(truth.tick_times[idx], np.hstack(parts), ".10e"))


def simulation_files(
    scenario: Scenario,
    seed: int,
    hours: float,
    progress: Progress | None = None,
    command: str | None = None,
) -> dict[str, str]:
    """Simulate and return {file name: text} (deterministic for a given seed)."""
    duration = hours * 3600.0
    task = progress.add_task(scenario.name, total=3) if progress else None

    def advance(what: str) -> None:
        if progress is not None and task is not None:  # task is None only without progress
            progress.update(task, advance=1, description=f"{scenario.name}: {what}")

    name, orbit_text, orbit = orbit_file(scenario, duration)
    advance("attitude")
    truth = run(scenario, orbit, duration, seed)
    advance("files")
    files = {
        "mag.csv": _csv(["time", "bx", "by", "bz"], _rows(truth.mag_t, truth.mag, ".3f")),
        name: orbit_text,
        "spacecraft.toml": spacecraft_toml(scenario, seed, hours, command),
        "truth.csv": truth_csv(truth),
    }
    if truth.torquer is not None:
        coils = [f"coil{k + 1}" for k in range(truth.torquer.shape[1])]
        files["torquer.csv"] = _csv(["time", *coils], _rows(truth.mag_t, truth.torquer, ".3f"))
    if truth.gyro is not None:
        assert truth.gyro_t is not None  # set with gyro
        files["gyro.csv"] = _csv(["time", "wx", "wy", "wz"], _rows(truth.gyro_t, truth.gyro, ".9e"))
    advance("done")
    return dict(sorted(files.items()))


def random_command(flight: DrawnFlight, gaps: int, mode_given: bool, hours_given: bool) -> str:
    """The ``replay simulate random`` command line that reproduces ``flight``."""
    words = ["replay simulate random", f"--seed {flight.seed}"]
    if mode_given:
        words.append(f"--mode {flight.mode}")
    if hours_given:
        words.append(f"--hours {flight.hours!r}")
    if gaps:
        words.append(f"--gaps {gaps}")
    if any(flight.mag_scale):
        words.append("--calibration-errors")
    return " ".join(words)


def truth_toml(flight: DrawnFlight, command: str) -> str:
    """truth.toml: every drawn parameter (docs/simulator.md), SI units unless named."""
    values = dataclasses.asdict(flight)
    values["points"] = [{"name": n, "d": list(d)} for n, d in flight.points]
    values["outages"] = [list(o) for o in flight.outages]
    values["xi_axes"] = list(flight.xi_axes)
    values["mounting_error_deg"] = flight.mounting_error_deg
    header = (
        f"# Drawn flight (simulator.population), flight-replay {__version__}: {command}\n"
        "# The truth: what spacecraft.toml does not say. Units SI unless the name says.\n\n"
    )
    return header + tomli_w.dumps({"flight": values})


def random_files(
    flight: DrawnFlight,
    progress: Progress | None = None,
    command: str | None = None,
) -> dict[str, str]:
    """Simulate a drawn flight: {file name: text} as ``replay simulate random`` writes it (the
    scenario files plus truth.toml)."""
    command = command or random_command(flight, 0, True, True)
    scenario = scenario_of(flight)
    files = simulation_files(scenario, flight.seed, flight.hours, progress, command)
    files["truth.toml"] = truth_toml(flight, command)
    return dict(sorted(files.items()))


def check_directory(out: Path, force: bool) -> Path:
    """Refuse ``out`` before simulating: not empty without ``force``, not a directory, or not
    writable (``FileExistsError``, :class:`replay.atomic.OutputError`)."""
    out = check_output(Path(out), force=force, directory=True, replaced_whole=True)
    if out.exists() and not force and any(out.iterdir()):
        raise FileExistsError(f"{out} exists and is not empty (use --force to replace it)")
    return out


def write_directory(out: Path, files: dict[str, str], force: bool) -> None:
    """Write ``files`` into ``out`` atomically (:func:`replay.atomic.atomic_directory`): a new
    directory appears whole; an existing one (``force``) gets these names replaced and keeps
    every other file."""
    out = check_directory(out, force)
    with atomic_directory(out, list(files), force=force) as tmp:
        for name, text in files.items():
            with open(tmp / name, "x", newline="\n", encoding="utf-8") as f:
                f.write(text)


def progress_bar() -> Progress:
    """The rich progress bar used by ``replay simulate`` and ``replay.commands.samples``."""
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TimeElapsedColumn(),
        console=console.err(),
        disable=not console.progress_enabled(),
        transient=True,
    )


def _drawn(seed: int, hours: float | None, mode: str | None, gaps: int) -> DrawnFlight:
    """The flight ``replay simulate random`` draws; a UserError naming the option."""
    if mode is not None and mode not in MODES:
        raise UserError(f"expected one of {', '.join(MODES)}", option="--mode", value=mode)
    if hours is not None and not 0 < hours <= MAX_RANDOM_HOURS:
        raise UserError(
            f"expected 0 < hours <= {MAX_RANDOM_HOURS:g}", option="--hours", value=hours
        )
    if gaps < 0:
        raise UserError("expected N >= 0", option="--gaps", value=gaps)
    try:
        return draw_flight(seed, None if mode is None else FlightMode(mode), hours, gaps)
    except ValueError as exc:
        raise UserError(str(exc), option="--gaps") from None


def simulate(
    scenario: Annotated[
        str,
        typer.Argument(
            help=f"Scenario: {', '.join(sorted(scenarios.SCENARIOS))}, or {RANDOM} (a flight "
            "drawn from the population of docs/simulator.md, seeded by --seed).",
            metavar="SCENARIO",
            show_default=False,
        ),
    ],
    output: Annotated[Path, typer.Option("-o", "--output", help="Output directory.")],
    seed: Annotated[
        int,
        typer.Option(
            "--seed", help="Seed of the sensor noise and sampling (random: of the whole draw)."
        ),
    ] = 0,
    hours: Annotated[
        float | None,
        typer.Option(
            "--hours", help="Length of the segment, hours (default 3; random: drawn 40 min–24 h)."
        ),
    ] = None,
    mode: Annotated[
        str | None,
        typer.Option(
            "--mode", help=f"random only: {' | '.join(MODES)} (default: drawn).", show_default=False
        ),
    ] = None,
    gaps: Annotated[
        int,
        typer.Option("--gaps", help="random only: cut N gaps of 15–90 min from the magnetometer."),
    ] = 0,
    calibration_errors: Annotated[
        bool,
        typer.Option(
            "--calibration-errors",
            help="random only: a platform magnetometer (scale, non-orthogonality, 0–3 "
            "magnetorquer coils in torquer.csv; docs/calibration.md).",
        ),
    ] = False,
    force: Annotated[bool, typer.Option("--force", help="Replace OUTPUT if it exists.")] = False,
) -> None:
    """Simulate a flight segment: mag.csv, gyro.csv, orbit file, spacecraft.toml, truth.csv
    (random: and truth.toml, every drawn parameter)."""
    if seed < 0:
        raise UserError("expected a seed >= 0", option="--seed", value=seed)
    flight = None
    if scenario == RANDOM:
        flight = _drawn(seed, hours, mode, gaps)
        if calibration_errors:
            flight = with_calibration_errors(flight)
        hours, name = flight.hours, f"{RANDOM} ({flight.mode})"
    else:
        if scenario not in scenarios.SCENARIOS:
            known = ", ".join(sorted(scenarios.SCENARIOS))
            raise UserError(
                f"unknown scenario: expected one of {known}, or {RANDOM}",
                option="SCENARIO",
                value=scenario,
            )
        sc = scenarios.get(scenario)
        only_random = (
            (mode is not None, "--mode"),
            (gaps != 0, "--gaps"),
            (calibration_errors, "--calibration-errors"),
        )
        for given, option in only_random:
            if given:
                raise UserError(f"only with the scenario {RANDOM}, not {scenario}", option=option)
        hours = 3.0 if hours is None else hours
        if not 0 < hours <= MAX_HOURS:
            raise UserError(f"expected 0 < hours <= {MAX_HOURS:g}", option="--hours", value=hours)
        name = sc.name
    try:
        check_directory(output, force)
        console.announce_compilation(("estimator", "simulator"))
        with progress_bar() as progress:
            if flight is None:
                files = simulation_files(sc, seed, hours, progress)
            else:
                command = random_command(flight, gaps, mode is not None, hours is not None)
                files = random_files(flight, progress, command)
        write_directory(output, files, force)
    except FileExistsError as exc:
        raise UserError(str(exc)) from None
    except OutputError as exc:
        console.fail(exc)
    sizes = ", ".join(f"{n} {len(t.encode()) / 1e3:.0f} kB" for n, t in files.items())
    console.result(f"{name}: {hours:g} h, seed {seed} → {output} ({sizes})")
