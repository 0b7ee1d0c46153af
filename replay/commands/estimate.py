"""``replay estimate``: flight MCAP → attitude reconstruction → estimate MCAP (docs/estimate.md).

The output holds every input topic, metadata record and attachment of the flight file (earlier
/estimate/* results excepted) plus the /estimate/* topics of docs/ARCHITECTURE.md and the run
summary as the metadata record ``estimate_summary``.
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import typer

from estimator.estimation.choices import (
    EPS_FACTOR,
    FIELD_MODEL_CORRELATION_S,
    FIELD_MODEL_SD_NT,
    FREE_AXIS_FACTOR,
    METHODS,
    MODELS,
    NOISE_POLICIES,
    Method,
    ModelChoice,
    NoisePolicy,
    Options,
)
from replay import checks, console
from replay.atomic import check_output
from replay.console import UserError

if TYPE_CHECKING:  # the numerics load when the command runs, not for --help
    import numpy as np

    from estimator.environment.orbit import EphemerisOrbit
    from estimator.estimation.reconstruction import Reconstruction, StateSeries
    from estimator.estimation.sanity import OrbitCheck, Reason, SampleScreen
    from estimator.estimation.summary import EstimateSummary
    from estimator.spacecraft import Spacecraft
    from replay.mcapfile.flight import Vectors

#: stages reported by the pipeline, plus writing
_STAGES = 6


def _state_columns(state: StateSeries) -> dict[str, np.ndarray]:
    """The state table (``replay.mcapfile.schema.SMOOTHED``, the same columns as FILTERED);
    q1..q3, sig_q1..3 when the model is the gyrostat (2)."""
    import numpy as np

    from replay.mcapfile.schema import SMOOTHED

    sig_theta, sig_omega, sig_k, sig_bias = np.split(state.std, 4, axis=1)
    return SMOOTHED.columns(
        {
            "q": state.q,
            "omega": state.omega,
            "k": state.k,
            "bias": state.bias,
            "sig_theta": sig_theta,
            "sig_omega": sig_omega,
            "sig_k": sig_k,
            "sig_bias": sig_bias,
            "gyrostat_q": state.gyrostat,
            "sig_gyrostat_q": state.gyrostat_std,
        }
    )


def summary_metadata(summary: EstimateSummary) -> dict[str, str]:
    """The summary as the MCAP metadata record ``estimate_summary``: the ``--json`` object's
    keys, text as it is, everything else as JSON."""
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in summary.to_json().items()}


def summary_from_metadata(record: Mapping[str, str], where: str) -> EstimateSummary:
    """The :class:`EstimateSummary` of an ``estimate_summary`` metadata record (``where``:
    the file, for the message of a record it cannot read)."""
    from estimator.estimation.summary import BY_NAME, EstimateSummary

    values: dict[str, Any] = {}
    for key, text in record.items():
        info = BY_NAME.get(key)
        values[key] = text if info is not None and info.kind == "text" else json.loads(text)
    try:
        return EstimateSummary.from_json(values)
    except (ValueError, TypeError, KeyError) as exc:
        raise ValueError(f"{where}: metadata estimate_summary: {exc}") from None


def write_estimate(source: Path, output: Path, rec: Reconstruction, force: bool = False) -> None:
    """Copy ``source`` (minus earlier /estimate/* results) and add the /estimate/* topics.
    ``source`` was read and checked whole before (:func:`_read_checked`): here only its
    orbit is read again; its messages and attachments are copied record by record."""
    from estimator.environment.orbit import EphemerisOrbit
    from replay.mcapfile import schema as s
    from replay.mcapfile.reader import Source, read_flight
    from replay.mcapfile.writer import FlightWriter

    results: dict[str, np.ndarray | dict[str, np.ndarray]] = {
        "pseudo-measurements": rec.pseudo.h,
        "filtered state": _state_columns(rec.filtered),
        "smoothed state": _state_columns(rec.smoothed),
        "angles": rec.angles,
        "model field": rec.model_field,
        "residuals": rec.residuals,
        "angular acceleration": rec.omega_dot,
        **{f"microacceleration at {checks.terminal_text(n)}": b for n, b in rec.microaccel.items()},
        **{f"σ of the microacceleration at {checks.terminal_text(n)}": b
           for n, b in rec.microaccel_std.items()},
    }  # fmt: skip
    checks.finite_tables(str(output), results)
    old = read_flight(source, topics=s.ORBIT_TOPICS, attachments=False)
    topics = {c.topic for c in Source(source).channels.values()}
    previous = sorted(t for t in topics if t.startswith(s.ESTIMATE_PREFIX))
    angles = {"orbital": rec.angles[:, 0:3], "delta_prime": rec.angles[:, 3:4]}
    angles["greenwich"] = rec.angles[:, 4:7]
    r_on_grid = None  # the spacecraft's position for the pose on /estimate/attitude
    if old.orbit is not None:
        r_on_grid = EphemerisOrbit(old.orbit.t, old.orbit.r, old.orbit.v).state(rec.t)[0]
    with FlightWriter(output, force=force) as w:
        w.copy_from(source, exclude_topics=[*previous, s.SCENE, s.SUMMARY_METADATA])
        t = rec.t
        w.add_table(s.PSEUDO.topic, t, s.PSEUDO.columns({"h": rec.pseudo.h}))
        w.add_table(s.FILTERED.topic, t, _state_columns(rec.filtered))
        w.add_table(s.SMOOTHED.topic, t, _state_columns(rec.smoothed))
        w.add_frame_transforms(
            s.ATTITUDE, t, rec.smoothed.q, s.ATTITUDE_PARENT, s.ATTITUDE_CHILD, r_on_grid
        )
        if r_on_grid is not None:
            w.add_earth_scene(t[0], r_on_grid[:: max(1, len(t) // 5000)])
        w.add_table(s.ANGLES.topic, t, s.ANGLES.columns(angles))
        w.add_table(s.MODEL_FIELD.topic, t, s.MODEL_FIELD.columns({"h": rec.model_field}))
        w.add_table(s.RESIDUALS.topic, t, s.RESIDUALS.columns({"r": rec.residuals}))
        w.add_table(s.OMEGA_DOT.topic, t, s.OMEGA_DOT.columns({"omega_dot": rec.omega_dot}))
        for name, b in rec.microaccel.items():
            point = s.microaccel_table(name)
            values = {"b": b, "sig_b": rec.microaccel_std[name]}
            w.add_table(point.topic, t, point.columns(values))
        env = {"e": rec.e, "ba": rec.ba, "sun": rec.sun}
        w.add_table(s.ENVIRONMENT.topic, t, s.ENVIRONMENT.columns(env))
        w.add_metadata(s.SUMMARY_METADATA, summary_metadata(rec.summary))


def check_window(
    options: Options,
    t: np.ndarray,
    typed: Mapping[str, str | None] | None = None,
    orbit_t: np.ndarray | None = None,
) -> None:
    """``--start``/``--end`` must overlap the magnetometer data ``t`` and lie within the orbit
    states ``orbit_t`` (the grid needs the orbit at every node); else a :class:`UserError`
    that gives the span. ``typed``: the options as the user typed them (``{"--start": ...}``),
    shown in the message instead of the parsed time."""
    from estimator.astro.timescale import format_iso

    first, last = t[0], t[-1]
    span = f"the data span {format_iso(first, 'ms')} .. {format_iso(last, 'ms')}"
    start, end = options.start, options.end
    check_order(start, end, typed)
    if start is not None and start >= last:
        shown = _shown(typed, "--start", start)
        raise UserError(f"after the end of the data ({span})", option="--start", value=shown)
    if end is not None and end <= first:
        shown = _shown(typed, "--end", end)
        raise UserError(f"before the start of the data ({span})", option="--end", value=shown)
    if orbit_t is None or not len(orbit_t):
        return
    orbit = f"the orbit spans {format_iso(orbit_t[0], 'ms')} .. {format_iso(orbit_t[-1], 'ms')}"
    if start is not None and start < orbit_t[0]:
        shown = _shown(typed, "--start", start)
        raise UserError(f"before the first orbit state ({orbit})", option="--start", value=shown)
    if end is not None and end > orbit_t[-1]:
        shown = _shown(typed, "--end", end)
        raise UserError(f"after the last orbit state ({orbit})", option="--end", value=shown)


def check_order(
    start: np.datetime64 | None,
    end: np.datetime64 | None,
    typed: Mapping[str, str | None] | None = None,
) -> None:
    """``--start`` before ``--end`` (when both are given), or a :class:`UserError`."""
    if start is not None and end is not None and start >= end:
        raise UserError(
            f"not before --end {_shown(typed, '--end', end)}",
            option="--start",
            value=_shown(typed, "--start", start),
        )


def _shown(typed: Mapping[str, str | None] | None, option: str, t: np.datetime64) -> str:
    """The option as typed, else the time as ISO-8601 to the millisecond."""
    text = (typed or {}).get(option)
    if text is not None:
        return text
    from estimator.astro.timescale import format_iso

    return str(format_iso(t, "ms"))


@dataclass(frozen=True)
class _Input:
    """A flight read and checked by :func:`_read_checked`."""

    spacecraft: Spacecraft
    orbit: EphemerisOrbit
    t_mag: np.ndarray  # the samples kept by the screen
    b_mag: np.ndarray
    screen: SampleScreen
    orbit_check: OrbitCheck
    reasons: list[Reason]
    gyro: Vectors | None = None  # /gyro, rad/s body axes
    calibration: str | None = None  # the magnetometer calibration applied (one line)


def _read_checked(
    flight_path: Path,
    options: Options,
    typed: Mapping[str, str | None] | None,
    allow_implausible_field: bool,
    allow_implausible_orbit: bool,
) -> _Input:
    """Read the flight and check it against the options before any work: the topics a
    converted flight has, the attachment names, ``--start``/``--end`` against the data, the
    magnetometer units, stuck/clipped samples, the window of (6) (``pseudo.interval``) and the
    orbit (``replay.checks``); the warnings are printed. The estimator's modules (scipy, numba)
    load only for the checks that need them, after the file's own checks."""
    from replay.commands.export import export_names
    from replay.formats.spacecraft_toml import spacecraft_from_toml
    from replay.mcapfile.reader import read_flight

    # every topic (all are copied to the output: none may hold NaN); the attachments checked
    # a few MiB at a time, not kept
    flight = read_flight(flight_path, parse_spacecraft=spacecraft_from_toml, attachments="verify")
    if flight.spacecraft is None or flight.mag is None or flight.orbit is None:
        raise ValueError(
            f"{flight_path}: needs /mag, /orbit and the spacecraft metadata "
            "(a file written by `replay convert`)"
        )
    export_names(flight, {})  # attachment names unsafe to export: refused, not passed on
    check_window(options, flight.mag.t, typed, flight.orbit.t)
    read_as = flight.metadata.get("provenance", {}).get("mag.units_in", "nT")
    where = flight_path.name
    notes = [
        checks.mag_units(
            where, flight.mag.xyz, read_as, allow=allow_implausible_field, at_convert=False
        )
    ]
    screen = checks.screen_mag(where, flight.mag.t, flight.mag.xyz)
    t_mag, b_mag = flight.mag.t[screen.keep], flight.mag.xyz[screen.keep]
    notes += checks.screen_notes(screen)
    from replay.commands.calibrate import apply_to_flight

    spacecraft, b_mag, calibration = apply_to_flight(flight, t_mag, b_mag)
    from estimator.environment.orbit import EphemerisOrbit
    from estimator.estimation.pseudo import interval
    from replay.memory import available_memory

    # the window of the pseudo-measurements (6): 4 steps at least, no long gap, a grid not too big
    interval(
        t_mag, options.start, options.end, options.step_s, options.max_gap_s, available_memory()
    )
    orbit = EphemerisOrbit(flight.orbit.t, flight.orbit.r, flight.orbit.v)
    orbit_check = checks.check_orbit(where, orbit, t_mag, b_mag, allow=allow_implausible_orbit)
    reasons = checks.input_reasons(screen, orbit_check)
    if calibration is None:
        from replay.commands.calibrate import need_reasons

        reasons += need_reasons(t_mag, b_mag, orbit, options.start, options.end)
    for note in [*notes, *(f"{r.level}: {r.text}" for r in reasons)]:
        if note:
            console.warn(note)
    gyro = flight.gyro if flight.gyro is not None and len(flight.gyro) else None
    return _Input(spacecraft, orbit, t_mag, b_mag, screen, orbit_check, reasons, gyro, calibration)


def run_estimate(
    flight_path: Path,
    output: Path,
    options: Options,
    force: bool = False,
    progress: bool = False,
    allow_implausible_field: bool = False,
    allow_implausible_orbit: bool = False,
    typed: Mapping[str, str | None] | None = None,
) -> Reconstruction:
    """Check the output, read and check the input (``--start``/``--end`` against the data,
    magnetometer units, stuck/clipped samples left out, the orbit against the data:
    ``replay.checks``, the window of (6)), then reconstruct and write. Nothing but the input's
    warnings is printed before the input is checked; then the compile notice and the progress
    bar, before the first numba kernel runs.
    Raises ValueError (bad input), :class:`UserError` (a ``--start``/``--end`` outside the
    data, an implausible input) or FileExistsError. ``typed``: ``--start``/``--end`` as typed,
    for the messages."""
    flight_path, output = Path(flight_path), Path(output)
    if flight_path.is_dir():
        raise ValueError(f"{flight_path}: is a directory, expected an MCAP file")
    # -o FLIGHT --force updates the flight in place: the input is replaced only by the whole,
    # checked estimate, which keeps every input topic (replay.atomic)
    check_output(output, force=force, inputs=[flight_path], same_as_input_ok=True)
    given = _read_checked(
        flight_path, options, typed, allow_implausible_field, allow_implausible_orbit
    )
    bar, stage = _progress_bar(progress)
    from estimator.dynamics import models
    from estimator.estimation import kalman_kernels
    from estimator.estimation.pipeline import reconstruct

    # the input is checked: the work (and numba) begins; the estimate calls these kernels
    console.announce_compilation(kernels=(*models.ENTRY_KERNELS, *kalman_kernels.ENTRY_KERNELS))
    with bar:
        gyro = given.gyro
        rec = reconstruct(
            given.spacecraft, given.orbit, given.t_mag, given.b_mag, options, stage,
            t_gyro=None if gyro is None else gyro.t, gyro_B=None if gyro is None else gyro.xyz,
        )  # fmt: skip
        checked = {**given.screen.summary(), **given.orbit_check.summary()}
        if given.calibration is not None:
            checked["magnetometer_calibration"] = given.calibration
        rec.summary = rec.summary.with_input(checked, given.reasons)
        stage(f"writing {output.name}")
        write_estimate(flight_path, output, rec, force=force)
        stage(None)
    return rec


def _progress_bar(
    shown: bool,
) -> tuple[contextlib.AbstractContextManager[object], Callable[[str | None], None]]:
    """The progress bar of the stages on stderr (transient) and the function that advances it
    by one stage (with its new description, or None to keep it); rich's bar only when
    ``shown``, else nothing at all."""
    if not shown:
        return contextlib.nullcontext(), lambda name: None
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TimeElapsedColumn(),
        console=console.err(),
        transient=True,
    )
    task = bar.add_task("estimating", total=_STAGES)
    return bar, lambda name: bar.update(task, description=name, advance=1)


_METHOD = typer.Option("ekf", "--method", help=f"{' | '.join(METHODS)}.")
_MODEL = typer.Option(
    "auto",
    "--model",
    help=f"{' | '.join(MODELS)} (auto: spacecraft.toml; for uncontrolled flight the filter "
    "uses the gyrostat (2) if the least squares finds a significant q, else (3)).",
)


_FLIGHT = typer.Argument(
    ..., help="Flight MCAP written by `replay convert`.", metavar="FLIGHT", show_default=False
)
_OUTPUT = typer.Option(..., "-o", "--output", help="Estimate MCAP to write.")
_START = typer.Option(None, "--start", help="ISO-8601 start (default: the data's).")
_END = typer.Option(None, "--end", help="ISO-8601 end (default: the data's).")
_STEP = typer.Option(60.0, "--step", help="Pseudo-measurement step T/N, s.")
_SIGMA_MEAS = typer.Option(
    None,
    "--sigma-meas",
    help="K_n = σ1² I, nT (default: the paper's; with --noise tuned the start).",
)
_FIELD_MODEL_SD = typer.Option(
    FIELD_MODEL_SD_NT,
    "--field-model-sd",
    help="The field model's own error σ_f, nT per component, added to the tuned K_n over "
    f"{FIELD_MODEL_CORRELATION_S:g} s of orbit (0: none; docs/estimate.md, The field-model floor).",
)
_NOISE = typer.Option(
    "tuned",
    "--noise",
    help="tuned: K_n, L_n (and, with --model auto on a controlled flight, the model and its "
    "gains) chosen by the innovation likelihood; paper: the paper's K_n, L_n (× --eps-factor).",
)
_ALLOW_UNRELIABLE = typer.Option(
    False,
    "--allow-unreliable",
    help="Exit 0 when the verdict is unreliable (the estimate is written either way).",
)
_EPS = typer.Option(
    EPS_FACTOR, "--eps-factor", help="× the paper's ε variance of L_n (models (4), (5), generic)."
)
_FREE = typer.Option(
    FREE_AXIS_FACTOR, "--free-axis-factor", help="× more ε variance on the free axis of (4), (5)."
)
_IGNORE_GYRO = typer.Option(
    False,
    "--ignore-gyro",
    help="Ignore the flight's /gyro (by default the EKF takes it as measurements of ω).",
)
_ALLOW_FIELD = typer.Option(
    False,
    checks.ALLOW_FIELD,
    help="Estimate even when the median |B| is outside 1,000–100,000 nT (wrong units?).",
)
_ALLOW_ORBIT = typer.Option(
    False,
    checks.ALLOW_ORBIT,
    help="Estimate even when the orbit does not fit the data (altitude, |B| against IGRF).",
)


def estimate(
    flight: Path = _FLIGHT,
    output: Path = _OUTPUT,
    method: str = _METHOD,
    model: str = _MODEL,
    start: str | None = _START,
    end: str | None = _END,
    step: float = _STEP,
    force: console.Force = False,
    sigma_meas: float | None = _SIGMA_MEAS,
    field_model_sd: float = _FIELD_MODEL_SD,
    eps_factor: float = _EPS,
    free_axis_factor: float = _FREE,
    json_output: console.Json = False,
    allow_implausible_field: bool = _ALLOW_FIELD,
    allow_implausible_orbit: bool = _ALLOW_ORBIT,
    noise: str = _NOISE,
    allow_unreliable: bool = _ALLOW_UNRELIABLE,
    ignore_gyro: bool = _IGNORE_GYRO,
) -> None:
    """Reconstruct the attitude motion (pseudo-measurements (6), least squares (7), Kalman
    filter (12) and smoother (13)) and the microacceleration (1); write the /estimate/* topics."""
    console.set_json(json_output)
    if method not in METHODS:
        raise UserError(f"expected one of {', '.join(METHODS)}", option="--method", value=method)
    if model not in MODELS:
        raise UserError(f"expected one of {', '.join(MODELS)}", option="--model", value=model)
    if noise not in NOISE_POLICIES:
        raise UserError(
            f"expected one of {', '.join(NOISE_POLICIES)}", option="--noise", value=noise
        )
    _positive("--step", step, "a positive number of seconds")
    checks.number("--step", step, low=1e-3, low_open=False, unit=" s")
    _positive("--sigma-meas", sigma_meas, "a positive σ1 in nT")
    checks.number("--field-model-sd", field_model_sd, low=0.0, low_open=False, unit=" nT")
    _positive("--eps-factor", eps_factor, "a positive factor")
    _positive("--free-axis-factor", free_axis_factor, "a positive factor")
    typed = {"--start": start, "--end": end}
    t_start, t_end = _time("--start", start), _time("--end", end)
    check_order(t_start, t_end, typed)
    try:
        options = Options(
            method=cast("Method", method),  # each checked against its tuple above
            model=cast("ModelChoice", model),
            start=t_start,
            end=t_end,
            step_s=step,
            sigma_meas=sigma_meas,
            field_model_sd_nt=field_model_sd,
            eps_factor=eps_factor,
            free_axis_factor=free_axis_factor,
            noise_policy=cast("NoisePolicy", noise),
            use_gyro=not ignore_gyro,
        )
        rec = run_estimate(
            flight,
            output,
            options,
            force=force,
            progress=console.progress_enabled(),
            allow_implausible_field=allow_implausible_field,
            allow_implausible_orbit=allow_implausible_orbit,
            typed=typed,
        )
    # ValueError: also McapFileError, pseudo.DataGapError and UserError (no import needed here)
    except (FileExistsError, FileNotFoundError, ValueError) as exc:
        console.fail(exc if isinstance(exc, UserError) else str(exc))  # as typed
    summary = rec.summary
    if json_output:
        console.emit_json({"output": str(output), **summary.to_json()})
    if not console.quiet():
        console.out().print(
            console.summary_view(summary, f"estimate of {flight.name}", full=console.verbose())
        )
    console.result(
        f"wrote {output}: {summary.grid_points} grid points {summary.start_utc} .. "
        f"{summary.end_utc}, σ = {summary.residual_sigma_nT:.0f} nT"
    )
    if summary.verdict.level == "unreliable":
        reasons = "; ".join(r.text for r in summary.verdict.reasons)
        console.warn(
            f"the estimate is unreliable (written to {output}): {reasons or 'see the summary'}"
        )
        if not allow_unreliable:
            raise typer.Exit(int(console.ExitCode.UNRELIABLE))


def _positive(option: str, value: float | None, expected: str) -> None:
    if value is not None and not (value > 0 and math.isfinite(value)):
        raise UserError(f"expected {expected}", option=option, value=value)


def _time(option: str, text: str | None) -> np.datetime64 | None:
    """An ISO-8601 option as typed, or a :class:`UserError` naming it."""
    if text is None:
        return None
    from estimator.astro.timescale import parse_iso

    try:
        return cast("np.datetime64", parse_iso(text))  # one string: a scalar datetime64
    except ValueError as exc:
        reason = str(exc)
        if "outside" in reason:
            expected = (
                "expected an ISO-8601 UTC time between 1677-09-21 and 2262-04-11 "
                "(the span of nanosecond time stamps)"
            )
        elif "leap second" in reason:
            expected = "expected an ISO-8601 UTC time outside a leap second (23:59:60)"
        else:
            expected = "expected an ISO-8601 UTC time, e.g. 2007-03-21T12:00:00Z"
        raise UserError(expected, option=option, value=text) from None
