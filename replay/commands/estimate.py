"""``replay estimate``: flight MCAP → attitude reconstruction → estimate MCAP (docs/estimate.md).

The output holds every input topic, metadata record and attachment of the flight file (earlier
/estimate/* results excepted) plus the /estimate/* topics of docs/ARCHITECTURE.md and the run
summary as the metadata record ``estimate_summary``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from estimator.astro.timescale import parse_iso
from estimator.estimation.pipeline import (
    EPS_FACTOR,
    FREE_AXIS_FACTOR,
    METHODS,
    MODELS,
    Options,
    Reconstruction,
    reconstruct,
)
from estimator.estimation.pseudo import DataGapError
from replay.formats.spacecraft_toml import spacecraft_from_toml
from replay.mcapfile.flight import McapFileError
from replay.mcapfile.reader import read_flight
from replay.mcapfile.writer import FlightWriter

SUMMARY_NAME = "estimate_summary"
_STATE = "qw qx qy qz wx wy wz k1 k2 k3 d1 d2 d3".split()
_SIGMA = [f"sig_{a}{i}" for a in ("th", "w", "k", "d") for i in (1, 2, 3)]
#: extra columns of the gyrostat model (2): its q (s⁻¹) and their standard deviations
_GYROSTAT = ["q1", "q2", "q3", "sig_q1", "sig_q2", "sig_q3"]
_ANGLES = "gamma delta beta delta_prime gamma_g delta_g beta_g".split()
#: stages reported by the pipeline, plus reading and writing
_STAGES = 7


def _columns(names: list[str], values: np.ndarray) -> dict[str, np.ndarray]:
    return {n: values[:, i] for i, n in enumerate(names)}


def _state_columns(state) -> dict[str, np.ndarray]:
    """The state table; q1..q3, sig_q1..3 appended when the model is the gyrostat (2)."""
    values = np.hstack([state.q, state.omega, state.k, state.bias, state.std])
    columns = _columns(_STATE + _SIGMA, values)
    if state.gyrostat is not None:
        columns |= _columns(_GYROSTAT, np.hstack([state.gyrostat, state.gyrostat_std]))
    return columns


def summary_metadata(summary: dict[str, object]) -> dict[str, str]:
    """The summary as MCAP metadata: strings as they are, everything else as JSON."""
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in summary.items()}


def write_estimate(source: Path, output: Path, rec: Reconstruction, force: bool = False) -> None:
    """Copy ``source`` (minus earlier /estimate/* results) and add the /estimate/* topics."""
    old = read_flight(source)
    topics = {*old.tables, *old.vectors, *old.transforms}
    previous = sorted(t for t in topics if t.startswith("/estimate/"))
    with FlightWriter(output, force=force) as w:
        w.copy_from(source, exclude_topics=[*previous, SUMMARY_NAME])
        t = rec.t
        w.add_table("/estimate/pseudo", t, _columns(["h1", "h2", "h3"], rec.pseudo.h))
        w.add_table("/estimate/filtered", t, _state_columns(rec.filtered))
        w.add_table("/estimate/smoothed", t, _state_columns(rec.smoothed))
        w.add_frame_transforms("/estimate/attitude", t, rec.smoothed.q, "greenwich", "body")
        w.add_table("/estimate/angles", t, _columns(_ANGLES, rec.angles))
        w.add_table("/estimate/model_field", t, _columns(["h1", "h2", "h3"], rec.model_field))
        w.add_table("/estimate/residuals", t, _columns(["r1", "r2", "r3"], rec.residuals))
        w.add_table("/estimate/omega_dot", t, _columns(["x", "y", "z"], rec.omega_dot))
        for name, b in rec.microaccel.items():
            values = np.hstack([b, rec.microaccel_std[name]])
            names = ["b1", "b2", "b3", "sig_b1", "sig_b2", "sig_b3"]
            w.add_table(f"/estimate/microaccel/{name}", t, _columns(names, values))
        env_names = [f"{x}{i}" for x in ("e", "ba", "s") for i in (1, 2, 3)]
        w.add_table(
            "/estimate/environment", t, _columns(env_names, np.hstack([rec.e, rec.ba, rec.sun]))
        )
        w.add_metadata(SUMMARY_NAME, summary_metadata(rec.summary))


def _summary_table(rec: Reconstruction) -> Table:
    table = Table(title=f"estimate: {rec.summary['method']}, model {rec.model.kind}")
    table.add_column("quantity")
    table.add_column("value", overflow="fold")
    for key, value in rec.summary.items():
        if isinstance(value, float):
            text = f"{value:.6g}"
        elif isinstance(value, list):
            text = ", ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in value)
        else:
            text = str(value)
        table.add_row(key, text)
    return table


def run_estimate(
    flight_path: Path,
    output: Path,
    options: Options,
    force: bool = False,
    progress: bool = False,
) -> Reconstruction:
    """Read, reconstruct and write; raises ValueError (bad input) or FileExistsError."""
    if output.exists() and not force:
        raise FileExistsError(f"{output} exists (use --force to overwrite)")
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TimeElapsedColumn(),
        disable=not progress,
        transient=True,
    ) as bar:
        task = bar.add_task(f"reading {flight_path.name}", total=_STAGES)
        flight = read_flight(
            flight_path, topics=["/mag", "/orbit"], parse_spacecraft=spacecraft_from_toml
        )
        if flight.spacecraft is None or flight.mag is None or flight.orbit is None:
            raise ValueError(
                f"{flight_path}: needs /mag, /orbit and the spacecraft metadata "
                "(a file written by `replay convert`)"
            )
        from estimator.environment.orbit import EphemerisOrbit

        orbit = EphemerisOrbit(flight.orbit.t, flight.orbit.r, flight.orbit.v)

        def stage(name: str) -> None:
            bar.update(task, description=name, advance=1)

        rec = reconstruct(flight.spacecraft, orbit, flight.mag.t, flight.mag.xyz, options, stage)
        bar.update(task, description=f"writing {output.name}", advance=1)
        write_estimate(flight_path, output, rec, force=force)
        bar.update(task, advance=1)
    return rec


_METHOD = typer.Option("ekf", "--method", help=f"{' | '.join(METHODS)}.")
_MODEL = typer.Option(
    "auto",
    "--model",
    help=f"{' | '.join(MODELS)} (auto: spacecraft.toml; for uncontrolled flight the filter "
    "uses the gyrostat (2) if the least squares finds a significant q, else (3)).",
)


_FLIGHT = typer.Argument(..., help="Flight MCAP written by `replay convert`.")
_OUTPUT = typer.Option(..., "-o", "--output", help="Estimate MCAP to write.")
_START = typer.Option(None, "--start", help="ISO-8601 start (default: the data's).")
_END = typer.Option(None, "--end", help="ISO-8601 end (default: the data's).")
_STEP = typer.Option(60.0, "--step", help="Pseudo-measurement step T/N, s.")
_FORCE = typer.Option(False, "--force", help="Overwrite an existing output file.")
_SIGMA_MEAS = typer.Option(None, "--sigma-meas", help="K_n = σ1² I, nT (default: the paper's).")
_EPS = typer.Option(
    EPS_FACTOR, "--eps-factor", help="× the paper's ε variance of L_n (models (4), (5), generic)."
)
_FREE = typer.Option(
    FREE_AXIS_FACTOR, "--free-axis-factor", help="× more ε variance on the free axis of (4), (5)."
)


def estimate(
    flight: Path = _FLIGHT,
    output: Path = _OUTPUT,
    method: str = _METHOD,
    model: str = _MODEL,
    start: str | None = _START,
    end: str | None = _END,
    step: float = _STEP,
    force: bool = _FORCE,
    sigma_meas: float | None = _SIGMA_MEAS,
    eps_factor: float = _EPS,
    free_axis_factor: float = _FREE,
) -> None:
    """Reconstruct the attitude motion (pseudo-measurements (6), least squares (7), Kalman
    filter (12) and smoother (13)) and the microacceleration (1); write the /estimate/* topics."""
    console = Console(stderr=True)
    try:
        if method not in METHODS:
            raise typer.BadParameter(f"{method!r}: expected one of {', '.join(METHODS)}")
        if model not in MODELS:
            raise typer.BadParameter(f"{model!r}: expected one of {', '.join(MODELS)}")
        options = Options(
            method=method,
            model=model,
            start=None if start is None else parse_iso(start),
            end=None if end is None else parse_iso(end),
            step_s=step,
            sigma_meas=sigma_meas,
            eps_factor=eps_factor,
            free_axis_factor=free_axis_factor,
        )
        rec = run_estimate(flight, output, options, force=force, progress=console.is_terminal)
    except (DataGapError, McapFileError, FileExistsError, FileNotFoundError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    Console().print(_summary_table(rec))
    typer.echo(
        f"wrote {output}: {len(rec.t)} grid points {rec.summary['start']} .. {rec.summary['end']}, "
        f"σ = {rec.summary['sigma_nT']:.0f} nT"
    )
