"""``replay export``: a flight MCAP back to CSV or Parquet files (telemetry, orbit, results).

CSV times are ISO-8601 ``...Z`` with the input's sub-second digits, floats are written with
``repr`` (shortest text that parses back to the same float64), so exporting a converted file
reproduces the raw values exactly. The original input files come back byte for byte from
the MCAP attachments into ``DIR/inputs/`` (their CRC and sha256 checked on read). Everything
is written atomically, and no name taken from the file can lead outside DIR
(docs/reliability.md).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from replay import console
from replay.atomic import atomic_directory, atomic_file, check_output, safe_relative_name
from replay.formats.csvwrite import write_csv
from replay.mcapfile.flight import Flight, McapFileError, Table, TruncatedMcapError
from replay.mcapfile.reader import read_flight
from replay.mcapfile.schema import (
    ANGLES,
    ATTITUDE,
    ENVIRONMENT,
    FILTERED,
    GYRO_UNIT,
    MAG_UNIT,
    MODEL_FIELD,
    OMEGA_DOT,
    ORBIT,
    PROVENANCE_METADATA,
    PSEUDO,
    RESIDUALS,
    SMOOTHED,
    SPACECRAFT_METADATA,
    SUMMARY_METADATA,
    TORQUER_UNIT,
    TableSchema,
    k_unit,
    microaccel_point,
    microaccel_table,
)

FORMATS = ("csv", "parquet", "aem", "aem-xml", "foxglove-layout")
#: the one file of each single-file format: its name in DIR; an ``-o`` with its suffix names
#: the file itself
_SINGLE_FILES = {
    "aem": "attitude.aem",
    "aem-xml": "attitude.xml",
    "foxglove-layout": "foxglove-layout.json",
}


def _format(flight: Flight, role: str) -> tuple[int | None, str | None]:
    """(sub-second digits, value format spec) of the input file, from the provenance."""
    prov = flight.metadata.get(PROVENANCE_METADATA, {})
    digits = prov.get(f"{role}.time_digits", "")
    return (int(digits) if digits.isdigit() else None), prov.get(f"{role}.value_format") or None


Exported = tuple[Table, dict[str, list[str]], int | None, str | None]

#: /estimate/* tables exported under their own file name (what they hold: README.txt)
_ESTIMATE_FILES = {
    FILTERED.topic: "filtered",
    PSEUDO.topic: "pseudo",
    MODEL_FIELD.topic: "model_field",
    ANGLES.topic: "angles",
    OMEGA_DOT.topic: "omega_dot",
    ENVIRONMENT.topic: "environment",
}
#: topics whose content is already in another file (no duplicates)
_COVERED = {SMOOTHED.topic, ATTITUDE, RESIDUALS.topic}
#: the column groups of /estimate/smoothed in attitude.csv and parameters.csv
_ATTITUDE_GROUPS = ("q", "omega", "sig_theta", "sig_omega")
_PARAMETER_GROUPS = ("k", "bias", "gyrostat_q", "sig_k", "sig_bias", "sig_gyrostat_q")


def export_tables(flight: Flight) -> dict[str, Exported]:
    """Output file stem → (table, extra string columns, time digits, value format); one file
    per quantity (docs/ingest.md, README.txt of the export)."""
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
    smoothed = flight.tables.get(SMOOTHED.topic)
    if smoothed is not None:

        def present(keys: tuple[str, ...]) -> list[str]:
            groups = [SMOOTHED.group(k) for k in keys if SMOOTHED.has(smoothed, k)]
            return [c for g in groups for c in g.columns]

        att = present(_ATTITUDE_GROUPS)
        out["attitude"] = (Table(smoothed.t, {c: smoothed.columns[c] for c in att}), {}, None, None)
        par = present(_PARAMETER_GROUPS)
        out["parameters"] = (
            Table(smoothed.t, {c: smoothed.columns[c] for c in par}),
            {},
            None,
            None,
        )
    residuals = flight.tables.get(RESIDUALS.topic)
    if residuals is not None:
        out["residuals"] = (residuals, {}, None, None)
    micro = {k: v for k, v in flight.tables.items() if microaccel_point(k) is not None}
    if micro:
        names = list(next(iter(micro.values())).columns)
        ts, points, cols = [], [], {c: [] for c in names}
        for topic, table in micro.items():
            if list(table.columns) != names:
                raise McapFileError(f"{flight.path}: {topic} columns differ from the other points")
            ts.append(table.t)
            points += [microaccel_point(topic)] * len(table)
            for c in names:
                cols[c].append(table.columns[c])
        t = np.concatenate(ts)
        order = np.argsort(t, kind="stable")
        table = Table(t[order], {c: np.concatenate(v)[order] for c, v in cols.items()})
        out["microaccel"] = (table, {"point": [points[k] for k in order]}, None, None)
    for topic, table in flight.tables.items():
        if topic in _COVERED or topic in micro or topic == ORBIT.topic:
            continue
        stem = _ESTIMATE_FILES.get(topic) or topic.strip("/").replace("/", "_")
        out[_new_stem(flight, out, stem, topic)] = (table, {}, None, None)
    for topic, tr in flight.transforms.items():
        if topic in _COVERED:
            continue
        cols = dict(zip(("qw", "qx", "qy", "qz"), tr.q_wxyz.T, strict=True))
        cols.update(zip(("tx", "ty", "tz"), tr.translation.T, strict=True))
        stem = _new_stem(flight, out, topic.strip("/").replace("/", "_"), topic)
        out[stem] = (Table(tr.t, cols), {}, None, None)
    return out


def _new_stem(flight: Flight, out: dict[str, Exported], stem: str, topic: str) -> str:
    """``stem`` if no other file has it (``/a/b`` and ``/a_b`` would share ``a_b``)."""
    if stem.casefold() in {s.casefold() for s in out}:
        raise McapFileError(
            f"{flight.path}: topic {topic!r} would be exported as {stem!r} like another "
            "topic (refused: one would replace the other)"
        )
    return stem


#: what each file holds (README.txt of the export)
FILE_DESCRIPTIONS = {
    "mag": "magnetometer samples, sensor frame (the converted input)",
    "gyro": "gyro samples, body frame",
    "orbit": "orbit on its sampling grid, Greenwich frame, velocity relative to the Earth",
    "attitude": "attitude of the smoother (13): quaternion body -> Greenwich (scalar first), "
    "absolute angular velocity in body axes, 1-sigma of the body-frame attitude error and of w",
    "parameters": "parameters of the smoother (13): k = p of models (2), (3) or eps of (4), (5), "
    "generic; d = magnetometer biases Delta of (7); q = gyrostat q of (2); 1-sigma",
    "residuals": "pseudo-measurement residuals h - h_model - Delta, body frame",
    "microaccel": "quasi-static microacceleration (1) at each point, body frame, 1-sigma",
    "filtered": "the forward filter (12): attitude, angular velocity, parameters and 1-sigma",
    "pseudo": "pseudo-measurements h of (6), body frame",
    "model_field": "model field h_model of (7), body frame",
    "angles": "angles gamma, delta, beta of docs/method.md section 3 (delta_prime = delta + u), "
    "and the Greenwich-frame angles *_g",
    "omega_dot": "angular acceleration of the model, body axes",
    "environment": "e = r/|r|, b_a = c rho |v| v, Sun direction s, body axes",
    "reference_attitude": "reference attitude read by `replay convert --attitude` (CCSDS AEM): "
    "quaternion body -> Greenwich, absolute angular velocity in body axes",
}


#: the MCAP table behind each export file whose units the schema gives
_FILE_SCHEMAS: dict[str, TableSchema] = {
    "attitude": SMOOTHED,
    "parameters": SMOOTHED,
    "residuals": RESIDUALS,
    "microaccel": microaccel_table("point"),
    "filtered": FILTERED,
    "pseudo": PSEUDO,
    "model_field": MODEL_FIELD,
    "angles": ANGLES,
    "omega_dot": OMEGA_DOT,
    "environment": ENVIRONMENT,
}


def column_units(stem: str, columns: list[str], model: str) -> dict[str, str]:
    """The unit of each column of the export file ``stem`` (``1``: dimensionless): from
    ``replay.mcapfile.schema`` for the estimate tables; the orbit is exported in km, km/s."""
    schema = _FILE_SCHEMAS.get(stem)
    known = {} if schema is None else schema.units()
    k_names = set(SMOOTHED.group("k").columns) if schema in (SMOOTHED, FILTERED) else set()
    fixed = {"mag": MAG_UNIT, "gyro": GYRO_UNIT, "torquer": TORQUER_UNIT}
    units = {}
    for c in columns:
        if c == "time":
            unit = "UTC"
        elif c == "point":
            unit = "name"
        elif stem == "orbit":
            unit = "km/s" if c.startswith("v") else "km"
        elif c in known:
            base = c[4:] if c.startswith("sig_") else c
            unit = k_unit(model) if base in k_names else known[c]
        elif c in ("qw", "qx", "qy", "qz"):
            unit = "1"  # transforms and the reference attitude
        elif c in ("wx", "wy", "wz"):
            unit = "rad/s"
        elif c in ("tx", "ty", "tz"):
            unit = "m"
        else:
            unit = fixed.get(stem, "")
        units[c] = unit
    return units


def _readme(files: dict[str, dict[str, str]]) -> str:
    lines = [
        "Export of a flight-replay MCAP (`replay export`). Times are UTC (ISO-8601 in CSV,",
        "timestamp[ns, UTC] in Parquet); quaternions are scalar first [w, x, y, z], body ->",
        "Greenwich; body-frame attitude errors use g_true = g_est exp([dtheta]x).",
        "units.json holds the same units as this list (and Parquet files in their field",
        "metadata, key 'unit').",
        "",
    ]
    for name, units in files.items():
        stem = name.split(".")[0]
        lines.append(f"{name}: {FILE_DESCRIPTIONS.get(stem, 'MCAP topic ' + stem)}")
        lines += [f"  {c} [{u}]" if u else f"  {c}" for c, u in units.items()]
    lines += [
        "inputs/: the original input files, byte for byte (MCAP attachments)",
        "metadata.json: the MCAP metadata records (spacecraft, provenance, estimate summary)",
        "",
    ]
    return "\n".join(lines)


def run_export(
    flight_path: Path,
    out_dir: Path,
    fmt: str = "csv",
    recover: bool = False,
    force: bool = False,
    aem_version: str = "2.0",
) -> tuple[list[Path], list[str]]:
    """Write every table of the flight into ``out_dir``; returns (files, warnings).

    The files are built in a private temporary directory and moved in
    (:func:`replay.atomic.atomic_directory`): a new ``out_dir`` appears whole, an existing one
    keeps every file this export does not write. Names taken from the file (attachments,
    topics) are checked before anything is written (:func:`export_names`)."""
    if fmt not in FORMATS:
        raise ValueError(f"--format {fmt!r}: expected {', '.join(FORMATS)}")
    check_aem_version(fmt, aem_version)
    flight_path, out_dir = Path(flight_path), Path(out_dir)
    if flight_path.is_dir():
        raise McapFileError(f"{flight_path}: is a directory, expected an MCAP file")
    # -o NAME.aem (aem), NAME.xml (aem-xml), NAME.json (foxglove-layout): that file
    single = fmt in _SINGLE_FILES and out_dir.suffix.lower() == Path(_SINGLE_FILES[fmt]).suffix
    check_output(
        out_dir, force=force, directory=not single, inputs=[flight_path], replaced_whole=True
    )
    flight = read_flight(flight_path, recover=recover, attachments=fmt != "foxglove-layout")
    if fmt in _SINGLE_FILES:
        target = out_dir if single else out_dir / _SINGLE_FILES[fmt]
        if fmt == "foxglove-layout":
            return [write_foxglove_layout(flight, target, force)], flight.warnings
        version = "xml" if fmt == "aem-xml" else aem_version
        return [write_attitude_aem(flight, target, force, version)], flight.warnings
    tables = export_tables(flight)
    inputs = export_names(flight, tables)
    files = [f"{stem}.{fmt}" for stem in tables]
    files += [f"inputs/{name}" for name in inputs]
    files += ["metadata.json", "units.json", "README.txt"]
    model = str(flight.metadata.get(SUMMARY_METADATA, {}).get("model", "uncontrolled"))
    units: dict[str, dict[str, str]] = {}
    for stem, (table, extra, _, _) in tables.items():
        units[f"{stem}.{fmt}"] = column_units(stem, ["time", *extra, *table.columns], model)

    def check_inputs(tmp: Path) -> None:
        for name, data in inputs.items():
            if (tmp / "inputs" / name).read_bytes() != data:
                raise ValueError(f"inputs/{name}: read back different from the attachment")

    with atomic_directory(out_dir, files, force=force, verify=check_inputs) as tmp:
        for stem, (table, extra, digits, value_format) in tables.items():
            path = tmp / f"{stem}.{fmt}"
            if fmt == "csv":
                write_csv(path, table.t, table.columns, digits, extra, value_format)
            else:
                _write_parquet(path, table, extra, units[path.name])
        for name, data in inputs.items():
            path = tmp / "inputs" / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)  # a fresh name in the private temporary directory
        meta = json.dumps(flight.metadata, indent=1, sort_keys=True, ensure_ascii=False) + "\n"
        (tmp / "metadata.json").write_text(meta, encoding="utf-8")
        text = json.dumps(units, indent=1, ensure_ascii=False) + "\n"
        (tmp / "units.json").write_text(text, encoding="utf-8")
        (tmp / "README.txt").write_text(_readme(units), encoding="utf-8")
    return [out_dir / name for name in files], flight.warnings


def export_names(flight: Flight, tables: dict[str, Exported]) -> dict[str, bytes]:
    """The attachments read with their bytes as {relative name under inputs/: bytes}, after
    checking every name taken from the file (also of attachments checked but not kept):
    table stems one plain file name, attachment names ``ROLE/NAME`` or
    ``NAME`` (:func:`replay.atomic.safe_relative_name`: no absolute path, ``..``, NUL,
    backslash), none twice (also not differing in case only). Raises :class:`McapFileError`
    naming the offending name, before anything is written."""
    where = flight.path
    try:
        for stem in tables:
            safe_relative_name(stem, max_parts=1, what=f"{where}: topic file name")
        for a in flight.attachments:
            safe_relative_name(a.name, max_parts=2, what=f"{where}: attachment name")
    except ValueError as exc:
        raise McapFileError(str(exc)) from None
    inputs: dict[str, bytes] = {}
    seen: set[str] = set()
    for a in flight.attachments:
        if a.name.casefold() in seen:
            raise McapFileError(
                f"{where}: attachment name {a.name!r} appears twice (refused: one would "
                "replace the other in the export)"
            )
        seen.add(a.name.casefold())
        if a.data is not None:  # None: checked as read, not kept (read_flight "verify")
            inputs[a.name] = a.data
    return inputs


def object_id(flight: Flight) -> str:
    """The international designator (``2007-029A``) from line 1 of a TLE input, else ''."""
    for a in flight.attachments:
        if a.name.lower().endswith(".tle"):
            for line in a.content().decode(errors="replace").splitlines():
                if line.startswith("1 ") and len(line) >= 17 and line[9:11].strip().isdigit():
                    yy, rest = int(line[9:11]), line[11:17].strip()
                    return f"{1900 + yy if yy >= 57 else 2000 + yy}-{rest}"
    return ""


def check_aem_version(fmt: str, aem_version: str) -> None:
    """``--aem-version``: 2.0 or 1.0, and 2.0 for XML (:class:`replay.console.UserError`)."""
    from replay.formats.aem import VERSIONS

    if aem_version not in VERSIONS:
        raise console.UserError(
            f"expected {' or '.join(VERSIONS)}", option="--aem-version", value=aem_version
        )
    if fmt == "aem-xml" and aem_version != "2.0":
        raise console.UserError(
            "the XML AEM is written as version 2.0 only (1.0 is written as KVN: --format aem)",
            option="--aem-version",
            value=aem_version,
        )


def write_attitude_aem(
    flight: Flight, path: Path, force: bool = False, version: str = "2.0"
) -> Path:
    """The smoothed attitude (13) as a CCSDS AEM (``replay.formats.aem``): KVN of ``version``
    2.0 or 1.0, or ``"xml"`` (NDM/XML, 2.0); read back before it is published."""
    from replay.formats import aem

    smoothed = flight.tables.get("/estimate/smoothed")
    if smoothed is None:
        raise ValueError(
            f"{flight.path}: --format aem needs /estimate/smoothed (run `replay estimate` first)"
        )
    check_output(path, force=force)
    name = flight.metadata.get(SPACECRAFT_METADATA, {}).get("name", "")
    args = (
        smoothed.t,
        smoothed.array(["qw", "qx", "qy", "qz"]),
        smoothed.array(["wx", "wy", "wz"]),
        name,
        object_id(flight),
        np.datetime64("now", "ns"),
    )
    comments = (f"Attitude of {flight.path.name} (smoother (13) of flight-replay).",)
    if version == "xml":
        text = aem.aem_xml(*args, comments=comments)
    else:
        text = aem.aem_text(*args, comments=comments, version=version)
    rows = len(smoothed)

    def check(written: Path) -> None:
        found = len(aem.read_aem(written).t)
        if found != rows:
            raise ValueError(f"{written}: {found} attitude lines read back, {rows} written")

    with atomic_file(path, force=force, verify=check, text=True) as out:
        out.file.write(text)
    return path


def write_foxglove_layout(flight: Flight, path: Path, force: bool = False) -> Path:
    """The Foxglove layout of an estimate MCAP (``replay.mcapfile.foxglove_layout``) as JSON."""
    from replay.mcapfile.foxglove_layout import foxglove_layout

    if SMOOTHED.topic not in flight.tables:
        raise ValueError(
            f"{flight.path}: --format foxglove-layout needs /estimate/smoothed "
            "(run `replay estimate` first)"
        )
    check_output(path, force=force)
    topics = [*flight.tables, *flight.vectors, *flight.transforms, *flight.poses]
    model = str(flight.metadata.get(SUMMARY_METADATA, {}).get("model", ""))
    layout = foxglove_layout(topics, orbital=model in ("orbital", "orbital-pd"))

    def check(written: Path) -> None:
        json.loads(written.read_text(encoding="utf-8"))

    with atomic_file(path, force=force, verify=check, text=True) as out:
        out.file.write(json.dumps(layout, indent=1, ensure_ascii=False) + "\n")
    return path


def _write_parquet(
    path: Path, table: Table, extra: dict[str, list[str]], units: dict[str, str]
) -> None:
    import pyarrow as pa  # only here: `replay estimate` imports this module for export_names
    import pyarrow.parquet as pq

    arrays = {"time": pa.array(table.t.astype("datetime64[ns]"), pa.timestamp("ns", tz="UTC"))}
    arrays.update({k: pa.array(v, pa.string()) for k, v in extra.items()})
    arrays.update({k: pa.array(np.asarray(v, float)) for k, v in table.columns.items()})
    schema = pa.schema(
        [pa.field(k, a.type, metadata={"unit": units[k]}) for k, a in arrays.items()]
    )
    rows = len(table)

    def check(written: Path) -> None:
        found = pq.read_metadata(written).num_rows
        if found != rows:
            raise ValueError(f"{written}: {found} rows read back, {rows} written")

    with atomic_file(path, verify=check) as out:
        pq.write_table(pa.Table.from_arrays(list(arrays.values()), schema=schema), out.file)


def export(
    flight: Annotated[
        Path, typer.Argument(help="Flight MCAP file.", metavar="FLIGHT", show_default=False)
    ],
    output: Annotated[
        Path,
        typer.Option(
            "-o",
            "--output",
            help="Directory to write into (single-file formats: a directory, or the file itself).",
        ),
    ],
    fmt: Annotated[
        str,
        typer.Option(
            "--format",
            help="csv | parquet | aem | aem-xml | foxglove-layout (aem: the attitude as a "
            "CCSDS AEM in KVN, DIR/attitude.aem or the file itself when -o ends in .aem; "
            "aem-xml: NDM/XML, DIR/attitude.xml or -o NAME.xml; foxglove-layout: the Foxglove "
            "layout of the estimate's panels, DIR/foxglove-layout.json or -o NAME.json).",
        ),
    ] = "csv",
    aem_version: Annotated[
        str,
        typer.Option(
            "--aem-version",
            help="CCSDS AEM version of --format aem: 2.0 (504.0-B-2) or 1.0 (504.0-B-1).",
        ),
    ] = "2.0",
    recover: Annotated[
        bool,
        typer.Option(
            "--recover", help="Read a truncated MCAP, keeping the messages before the cut."
        ),
    ] = False,
    force: console.Force = False,
) -> None:
    """Export telemetry, orbit and estimation results of a flight MCAP as CSV or Parquet files,
    the attitude as a CCSDS AEM (KVN or XML), or a Foxglove layout of its panels."""
    if fmt not in FORMATS:
        raise console.UserError(
            f"expected one of {', '.join(FORMATS)}", option="--format", value=fmt
        )
    try:
        written, warnings = run_export(flight, output, fmt, recover, force, aem_version)
    except TruncatedMcapError as exc:
        console.fail(f"{exc}; use --recover to keep the messages before the cut")
    except (McapFileError, FileExistsError, ValueError) as exc:
        console.fail(exc if isinstance(exc, console.UserError) else str(exc))  # as typed
    for w in warnings:
        console.warn(w)
    if written == [output]:  # a single-file format with -o naming the file
        console.result(f"wrote {output}")
        return
    names = ", ".join(str(p.relative_to(output)) for p in written)
    console.result(f"wrote {len(written)} files to {output}: {names}")
