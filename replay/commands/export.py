"""``replay export``: a flight MCAP back to CSV or Parquet files (telemetry, orbit, results).

CSV times are ISO-8601 ``...Z`` with the input's sub-second digits, floats are written with
``repr`` (shortest text that parses back to the same float64), so exporting a converted file
reproduces the raw values exactly. The original input files come back byte for byte from
the MCAP attachments into ``DIR/inputs/``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import typer

from replay.formats.csvwrite import write_csv
from replay.mcapfile.flight import Flight, McapFileError, Table
from replay.mcapfile.reader import read_flight

FORMATS = ("csv", "parquet")


def _format(flight: Flight, role: str) -> tuple[int | None, str | None]:
    """(sub-second digits, value format spec) of the input file, from the provenance."""
    prov = flight.metadata.get("provenance", {})
    digits = prov.get(f"{role}.time_digits", "")
    return (int(digits) if digits.isdigit() else None), prov.get(f"{role}.value_format") or None


Exported = tuple[Table, dict[str, list[str]], int | None, str | None]


def export_tables(flight: Flight) -> dict[str, Exported]:
    """Output file stem → (table, extra string columns, time digits, value format)."""
    out: dict[str, Exported] = {}
    if flight.mag is not None:
        xyz = flight.mag.xyz
        out["mag"] = (
            Table(flight.mag.t, dict(zip(("bx", "by", "bz"), xyz.T, strict=True))),
            {},
            *_format(flight, "mag"),
        )
    if flight.gyro is not None:
        w = flight.gyro.xyz
        out["gyro"] = (
            Table(flight.gyro.t, dict(zip(("wx", "wy", "wz"), w.T, strict=True))),
            {},
            *_format(flight, "gyro"),
        )
    if flight.orbit is not None:
        km = np.hstack([flight.orbit.r, flight.orbit.v]) * 1e-3
        cols = dict(zip(("x", "y", "z", "vx", "vy", "vz"), km.T, strict=True))
        out["orbit"] = (Table(flight.orbit.t, cols), {}, None, None)
    smoothed = flight.tables.get("/estimate/smoothed")
    if smoothed is not None:
        att = [c for c in ("qw", "qx", "qy", "qz", "wx", "wy", "wz") if c in smoothed.columns]
        att += [c for c in smoothed.columns if c.startswith(("sig_th", "sig_w"))]
        out["attitude"] = (Table(smoothed.t, {c: smoothed.columns[c] for c in att}), {}, None, None)
        par = [c for c in smoothed.columns if c[:1] in "kdq" and c[1:].isdigit()]
        par += [c for c in smoothed.columns if c.startswith(("sig_k", "sig_d", "sig_q"))]
        out["parameters"] = (
            Table(smoothed.t, {c: smoothed.columns[c] for c in par}),
            {},
            None,
            None,
        )
    residuals = flight.tables.get("/estimate/residuals")
    if residuals is not None:
        out["residuals"] = (residuals, {}, None, None)
    micro = {k: v for k, v in flight.tables.items() if k.startswith("/estimate/microaccel/")}
    if micro:
        names = list(next(iter(micro.values())).columns)
        ts, points, cols = [], [], {c: [] for c in names}
        for topic, table in micro.items():
            if list(table.columns) != names:
                raise McapFileError(f"{flight.path}: {topic} columns differ from the other points")
            ts.append(table.t)
            points += [topic.rsplit("/", 1)[1]] * len(table)
            for c in names:
                cols[c].append(table.columns[c])
        t = np.concatenate(ts)
        order = np.argsort(t, kind="stable")
        table = Table(t[order], {c: np.concatenate(v)[order] for c, v in cols.items()})
        out["microaccel"] = (table, {"point": [points[k] for k in order]}, None, None)
    for topic, table in flight.tables.items():
        if topic.startswith("/estimate/") and topic != "/estimate/residuals":  # residuals.csv
            out[topic.strip("/").replace("/", "_")] = (table, {}, None, None)
    for topic, tr in flight.transforms.items():
        cols = dict(zip(("qw", "qx", "qy", "qz"), tr.q_wxyz.T, strict=True))
        cols.update(zip(("tx", "ty", "tz"), tr.translation.T, strict=True))
        out[topic.strip("/").replace("/", "_")] = (Table(tr.t, cols), {}, None, None)
    return out


def run_export(
    flight_path: Path, out_dir: Path, fmt: str = "csv", recover: bool = False, force: bool = False
) -> tuple[list[Path], list[str]]:
    """Write every table of the flight into ``out_dir``; returns (files, warnings)."""
    if fmt not in FORMATS:
        raise ValueError(f"--format {fmt!r}: expected csv or parquet")
    flight = read_flight(flight_path, recover=recover)
    tables = export_tables(flight)
    targets = [out_dir / f"{stem}.{fmt}" for stem in tables]
    targets += [out_dir / "inputs" / a.name for a in flight.attachments]
    targets.append(out_dir / "metadata.json")
    if not force:
        existing = [p for p in targets if p.exists()]
        if existing:
            raise FileExistsError(f"{existing[0]} exists (use --force to overwrite)")
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for stem, (table, extra, digits, value_format) in tables.items():
        path = out_dir / f"{stem}.{fmt}"
        if fmt == "csv":
            write_csv(path, table.t, table.columns, digits, extra, value_format)
        else:
            _write_parquet(path, table, extra)
        written.append(path)
    for a in flight.attachments:
        path = out_dir / "inputs" / a.name
        if path.resolve().parent != (out_dir / "inputs").resolve() / Path(a.name).parent:
            raise McapFileError(f"{flight_path}: attachment name {a.name!r} leaves the directory")
        path.parent.mkdir(parents=True, exist_ok=True)
        _atomic_write(path, a.data)
        written.append(path)
    meta = json.dumps(flight.metadata, indent=1, sort_keys=True, ensure_ascii=False) + "\n"
    _atomic_write(out_dir / "metadata.json", meta.encode())
    written.append(out_dir / "metadata.json")
    return written, flight.warnings


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_bytes(data)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _write_parquet(path: Path, table: Table, extra: dict[str, list[str]]) -> None:
    arrays = {"time": pa.array(table.t.astype("datetime64[ns]"), pa.timestamp("ns", tz="UTC"))}
    arrays.update({k: pa.array(v, pa.string()) for k, v in extra.items()})
    arrays.update({k: pa.array(np.asarray(v, float)) for k, v in table.columns.items()})
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        pq.write_table(pa.table(arrays), tmp)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def export(
    flight: Annotated[Path, typer.Argument(help="Flight MCAP file.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Directory to write into.")],
    fmt: Annotated[str, typer.Option("--format", help="csv | parquet.")] = "csv",
    recover: Annotated[
        bool,
        typer.Option(
            "--recover", help="Read a truncated MCAP, keeping the messages before the cut."
        ),
    ] = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite existing files.")] = False,
) -> None:
    """Export telemetry, orbit and estimation results of a flight MCAP as CSV or Parquet."""
    try:
        written, warnings = run_export(flight, output, fmt, recover, force)
    except (McapFileError, FileExistsError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    for w in warnings:
        typer.echo(f"warning: {w}", err=True)
    names = ", ".join(str(p.relative_to(output)) for p in written)
    typer.echo(f"wrote {len(written)} files to {output}: {names}")
