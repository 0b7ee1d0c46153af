"""``replay calibrate``: a magnetometer calibration from a flight MCAP → ``magcal.toml``.

The model h_meas = (I + D) R H + b + Σ_k c_k i_k (docs/method.md, "Beyond the paper:
magnetometer calibration"; docs/calibration.md): H is IGRF-14 along the flight's /orbit, i_k the
/torquer currents (when the flight has them). With a /reference/attitude (``replay convert
--attitude``, a star tracker) the fit is the linear one with the mounting rotation R; without,
the attitude-independent TWOSTEP (R not seen: identity). The numerics are
:mod:`estimator.estimation.calibration`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, cast

import numpy as np
import typer

from replay import console
from replay.atomic import atomic_file, check_output
from replay.console import UserError

if TYPE_CHECKING:
    from estimator.environment.orbit import EphemerisOrbit
    from estimator.estimation.calibration import Calibration
    from estimator.estimation.sanity import Reason
    from estimator.spacecraft import Spacecraft
    from replay.formats.magcal import MagCalibrationFile
    from replay.mcapfile.flight import Flight


@dataclass
class CalibrateResult:
    """What ``replay calibrate`` wrote and the fit behind it."""

    path: Path
    file: MagCalibrationFile
    fit: Calibration


def _time(text: str | None, option: str) -> np.datetime64 | None:
    if text is None:
        return None
    from estimator.astro.timescale import parse_iso

    try:
        return cast("np.datetime64", parse_iso(text))
    except ValueError:
        raise UserError(
            "expected an ISO-8601 UTC time, e.g. 2020-01-01T00:15:00Z", option=option, value=text
        ) from None


def _read(flight_path: Path) -> Flight:
    from replay.formats.spacecraft_toml import spacecraft_from_toml
    from replay.mcapfile.reader import read_flight
    from replay.mcapfile.schema import ORBIT_TOPICS, REFERENCE, TORQUER

    if not flight_path.is_file():
        raise UserError("no such file", option="FLIGHT", value=str(flight_path))
    flight = read_flight(
        flight_path,
        topics=["/mag", *ORBIT_TOPICS, TORQUER, REFERENCE.topic],
        parse_spacecraft=spacecraft_from_toml,
        attachments=False,
    )
    if flight.spacecraft is None or flight.mag is None or flight.orbit is None:
        raise UserError(
            "needs /mag, /orbit and the spacecraft metadata (a file written by `replay convert`)",
            option="FLIGHT",
            value=str(flight_path),
        )
    return flight


def flight_currents(flight: Flight, t: np.ndarray) -> tuple[tuple[str, ...], np.ndarray | None]:
    """(coil names, currents (N, K) A at the times ``t``) from /torquer; ((), None) without."""
    from estimator.astro.timescale import seconds_since
    from estimator.estimation.calibration import currents_at
    from replay.mcapfile.schema import TORQUER

    table = flight.tables.get(TORQUER)
    if table is None or not len(table):
        return (), None
    coils = tuple(table.columns)
    origin = table.t[0]
    i = currents_at(seconds_since(t, origin), seconds_since(table.t, origin), table.array())
    return coils, i


def run_calibrate(
    flight_path: Path,
    output: Path,
    *,
    start: str | None = None,
    end: str | None = None,
    use_reference: bool = True,
    force: bool = False,
) -> CalibrateResult:
    """Fit the calibration on the /mag samples in [start, end] and write ``output``
    atomically. Raises :class:`UserError` for a bad option or input, ``FileExistsError``."""
    from estimator.astro.frames import quat_to_matrix
    from estimator.astro.timescale import format_iso
    from estimator.environment.geomag import igrf_greenwich
    from estimator.environment.orbit import EphemerisOrbit
    from estimator.estimation import calibration as cal
    from replay.formats.magcal import MagCalibrationFile, magcal_text
    from replay.mcapfile.schema import REFERENCE

    flight_path, output = Path(flight_path), Path(output)
    t0, t1 = _time(start, "--start"), _time(end, "--end")
    check_output(output, force=force, inputs=[flight_path])
    flight = _read(flight_path)
    assert flight.mag is not None and flight.orbit is not None and flight.spacecraft is not None
    t, h = flight.mag.t, flight.mag.xyz
    keep = np.ones(len(t), bool)
    if t0 is not None:
        keep &= t >= t0
    if t1 is not None:
        keep &= t <= t1
    orbit = EphemerisOrbit(flight.orbit.t, flight.orbit.r, flight.orbit.v)
    keep &= (t >= orbit.start) & (t <= orbit.end)
    reference = flight.tables.get(REFERENCE.topic) if use_reference else None
    if reference is not None and len(reference) > 1:
        keep &= (t >= reference.t[0]) & (t <= reference.t[-1])
    t, h = t[keep], h[keep]
    if len(t) < 30:
        window = f"{start or 'the start'} .. {end or 'the end'}"
        raise UserError(
            f"{len(t)} magnetometer samples in {window} (with the orbit"
            + (" and the reference attitude" if reference is not None else "")
            + "): at least 30 are needed",
            option="--start" if start else "--end" if end else "FLIGHT",
        )
    coils, currents = flight_currents(flight, t)
    r, _ = orbit.state(t)
    h_model_G = igrf_greenwich(t, r)
    try:
        if reference is not None and len(reference) > 1:
            g = quat_to_matrix(reference_at(reference.t, REFERENCE.values(reference, "q"), t))
            s = flight.spacecraft.sensor_to_body
            h_model_s = np.einsum("ji,nj->ni", s, np.einsum("nji,nj->ni", g, h_model_G))
            fit = cal.fit_with_attitude(h, h_model_s, currents)
            method = "reference attitude"
        else:
            fit = cal.twostep(h, np.linalg.norm(h_model_G, axis=1), currents)
            method = "attitude-independent"
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise UserError(f"{flight_path}: the calibration cannot be fitted ({exc})") from None
    from estimator.astro.frames import matrix_to_quat

    file = MagCalibrationFile(
        method=method,
        d=fit.d,
        bias_nt=fit.bias_nt,
        rotation_q=matrix_to_quat(fit.rotation),
        coils=coils,
        coupling_nt_per_a=fit.coupling_nt_per_a,
        parameters=fit.parameters,
        covariance=fit.covariance,
        start=str(format_iso(t[0], "ms")),
        end=str(format_iso(t[-1], "ms")),
        samples=len(t),
        flight=flight_path.name,
        residual_rms_nt=tuple(float(x) for x in fit.residual_rms_nt),
        correlation_samples=fit.correlation,
        consistency_factor=fit.consistency,
        source=str(output),
    )
    comments = (
        f"Magnetometer calibration of {flight.spacecraft.name} by `replay calibrate` "
        "(docs/calibration.md).",
        "h_meas = (I + D) R H + b + sum_k c_k i_k; calibrated h = (I + D)^-1 (h_meas - b - "
        "sum_k c_k i_k).",
        "rotation R: the stated sensor axes (sensor_to_body) to the fitted ones, [w, x, y, z].",
    )
    text = magcal_text(file, comments)
    file.text = text
    with atomic_file(output, force=force, text=True) as out:
        out.file.write(text)
    return CalibrateResult(output, file, fit)


def reference_at(t_ref: np.ndarray, q_ref: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The reference quaternion at ``t`` (spherical linear interpolation)."""
    from scipy.spatial.transform import Rotation, Slerp

    from estimator.astro.timescale import seconds_since

    rot = Rotation.from_quat(q_ref, scalar_first=True)
    s = seconds_since(t, t_ref[0])
    return np.asarray(Slerp(seconds_since(t_ref, t_ref[0]), rot)(s).as_quat(scalar_first=True))


def _pm(values: np.ndarray, sds: list[float], digits: int, unit: str = "") -> str:
    """``x ± σ`` pairs joined by commas, with ``digits`` decimals and a unit."""
    pairs = (f"{x:.{digits}f} ± {s:.{digits}f}" for x, s in zip(values, sds, strict=True))
    return ", ".join(pairs) + (f" {unit}" if unit else "")


def _figures(result: CalibrateResult) -> list[tuple[str, str]]:
    """The human table: each parameter with its σ, the residual, the span."""
    fit, f = result.fit, result.file
    sd = dict(zip(fit.parameters, fit.sd.tolist(), strict=True))
    diag = [f"D{i}{i}" for i in (1, 2, 3)]
    off = ["D12", "D13", "D23"]
    rows = [
        ("method", f.method),
        ("span (UTC)", f"{f.start} .. {f.end}"),
        ("samples", str(f.samples)),
        ("residual RMS", ", ".join(f"{x:.2f}" for x in fit.residual_rms_nt) + " nT"),
        ("correlation time τ (samples per independent one)", f"{fit.correlation:.1f}"),
        ("covariance × κ, the halves' disagreement", f"{fit.consistency:.1f}"),
        ("scale factors 1 + D_ii", _pm(1 + np.diag(fit.d), [sd[n] for n in diag], 5)),
        (
            "non-orthogonality D12, D13, D23",
            _pm(fit.d[[0, 0, 1], [1, 2, 2]], [sd[n] for n in off], 5),
        ),
        ("bias b", _pm(fit.bias_nt, [sd[f"b{a}"] for a in (1, 2, 3)], 1, "nT")),
    ]
    for k, coil in enumerate(f.coils):
        sds = [sd[f"c{k + 1}_{a}"] for a in (1, 2, 3)]
        rows.append((f"coupling of {coil}", _pm(fit.coupling_nt_per_a[k], sds, 0, "nT/A")))
    if fit.with_attitude:
        from estimator.astro.frames import matrix_to_rotvec

        phi = np.degrees(matrix_to_rotvec(fit.rotation))
        sds = [float(np.degrees(sd[f"phi{a}"])) for a in (1, 2, 3)]
        rows.append(("mounting rotation R (rotation vector)", _pm(phi, sds, 4, "°")))
    return rows


def calibrate(
    flight: Annotated[
        Path,
        typer.Argument(
            help="Flight MCAP (`replay convert` output).", metavar="FLIGHT", show_default=False
        ),
    ],
    output: Annotated[
        Path, typer.Option("-o", "--output", help="Calibration file to write (magcal.toml).")
    ],
    start: Annotated[
        str | None, typer.Option("--start", help="ISO-8601 start (default: the data's).")
    ] = None,
    end: Annotated[
        str | None, typer.Option("--end", help="ISO-8601 end (default: the data's).")
    ] = None,
    attitude_independent: Annotated[
        bool,
        typer.Option(
            "--attitude-independent",
            help="Attitude-independent fit (TWOSTEP) even when the flight has a "
            "/reference/attitude (then no mounting rotation).",
        ),
    ] = False,
    force: console.Force = False,
    json_output: console.Json = False,
) -> None:
    """Fit a magnetometer calibration (bias, scale, non-orthogonality, coil coupling, and the
    mounting with a reference attitude) → magcal.toml, for spacecraft.toml's magnetometer
    `calibration` key."""
    console.set_json(json_output)
    try:
        result = run_calibrate(
            flight,
            output,
            start=start,
            end=end,
            use_reference=not attitude_independent,
            force=force,
        )
    except (FileExistsError, ValueError) as exc:
        console.fail(exc if isinstance(exc, UserError) else str(exc))
    if json_output:
        fit = result.fit
        console.emit_json(
            {
                "output": str(result.path),
                "method": result.file.method,
                "start_utc": result.file.start,
                "end_utc": result.file.end,
                "samples": result.file.samples,
                "residual_rms_nT": fit.residual_rms_nt.tolist(),
                "correlation_samples": fit.correlation,
                "consistency_factor": fit.consistency,
                "parameters": dict(zip(fit.parameters, fit.vector.tolist(), strict=True)),
                "sd": dict(zip(fit.parameters, fit.sd.tolist(), strict=True)),
            }
        )
    elif not console.quiet():
        from rich.table import Table

        table = Table(title=f"{flight.name}: magnetometer calibration")
        table.add_column("quantity")
        table.add_column("value")
        for label, value in _figures(result):
            table.add_row(label, value)
        console.out().print(table)
    console.result(f"wrote {result.path}")


def apply_to_flight(
    flight: Flight, t: np.ndarray, b_nt: np.ndarray
) -> tuple[Spacecraft, np.ndarray, str | None]:
    """The flight's stored calibration (``[magnetometer] calibration`` at convert) applied to
    the magnetometer samples ``t``, ``b_nt``: (spacecraft, calibrated field (C2), one line
    naming it); unchanged with None when the flight has none. A calibration fitted against a
    reference attitude also gives the mounting: ``sensor_to_body`` S Rᵀ and
    ``mounting_sd`` its σ (RMS per axis)."""
    import dataclasses

    from estimator.astro.frames import quat_to_matrix
    from estimator.estimation.calibration import calibrated_field, resolved
    from replay.formats.magcal import parse_magcal
    from replay.mcapfile.schema import CALIBRATION_METADATA

    assert flight.spacecraft is not None
    record = flight.metadata.get(CALIBRATION_METADATA)
    if record is None or "toml" not in record:
        return flight.spacecraft, b_nt, None
    name = record.get("file", "magcal.toml")
    cal = parse_magcal(record["toml"], f"{flight.path}: {name}")
    cal.source = name  # named by its file alone from here on (the summary)
    coils, currents = flight_currents(flight, t)
    if cal.coils:
        missing = [c for c in cal.coils if c not in coils]
        if missing:
            raise ValueError(
                f"{flight.path}: the calibration couples the coils {', '.join(missing)}, "
                "which /torquer lacks"
            )
        assert currents is not None
        currents = currents[:, [coils.index(c) for c in cal.coils]]
    else:
        currents = None
    d, bias, coupling, _ = resolved(
        cal.d, cal.bias_nt, cal.coupling_nt_per_a, cal.parameters, cal.covariance
    )
    h = calibrated_field(b_nt, currents, d, bias, coupling)
    sc = flight.spacecraft
    if cal.method == "stated":
        rot = quat_to_matrix(cal.rotation_q)
        sc = dataclasses.replace(sc, sensor_to_body=sc.sensor_to_body @ rot.T)
    elif cal.method == "reference attitude":
        rot = quat_to_matrix(cal.rotation_q)
        sd = cal.sd[[cal.parameters.index(f"phi{a}") for a in (1, 2, 3)]]
        sc = dataclasses.replace(
            sc,
            sensor_to_body=sc.sensor_to_body @ rot.T,
            mounting_sd=float(np.sqrt(np.mean(sd**2))),
        )
    return sc, h, cal.describe()


def need_reasons(
    t: np.ndarray,
    b_nt: np.ndarray,
    orbit: EphemerisOrbit,
    start: np.datetime64 | None = None,
    end: np.datetime64 | None = None,
) -> list[Reason]:
    """``suspect`` when, over [start, end], the |B| misfit to IGRF-14 that a constant bias
    leaves is one a scale and non-orthogonality calibration removes (:func:`calibration_need`):
    the estimate of an uncalibrated magnetometer."""
    from estimator.environment.geomag import igrf_greenwich
    from estimator.estimation import calibration as cal
    from estimator.estimation.sanity import Reason

    inside = (t >= max(orbit.start, start or orbit.start)) & (t <= min(orbit.end, end or orbit.end))
    if inside.sum() < 30:
        return []
    pick = np.flatnonzero(inside)
    pick = pick[np.unique(np.linspace(0, len(pick) - 1, min(len(pick), 3000)).astype(int))]
    t, b_nt = t[pick], b_nt[pick]  # evenly spaced: IGRF on a 10⁶-sample flight costs seconds
    r, _ = orbit.state(t)
    try:
        bias, full = cal.calibration_need(b_nt, np.linalg.norm(igrf_greenwich(t, r), axis=1))
    except (ValueError, np.linalg.LinAlgError):
        return []
    if not cal.needs_calibration(bias, full):
        return []
    return [
        Reason(
            "calibration_needed",
            "suspect",
            f"the magnetometer needs a calibration: its |B| misfit to IGRF-14 is {bias:.0f} nT "
            f"RMS after a constant bias and {full:.0f} nT after scale factors and "
            "non-orthogonality too (`replay calibrate`, docs/calibration.md)",
        )
    ]
