"""``replay export`` against the original files: exporting a converted flight gives back the
raw telemetry byte for byte (TLE and OEM cases, every bundled sample), the input files
unchanged, Parquet with the same float64 bits, and the estimate tables in their layouts."""

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from replay.cli import app
from replay.mcapfile.reader import read_flight
from replay.mcapfile.writer import FlightWriter

runner = CliRunner()
SAMPLES = Path(__file__).resolve().parent.parent / "samples"
L1 = "1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927"
L2 = "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537"
TOML = """[spacecraft]
name = "x"
lambda = 0.16
mu = -0.45
ballistic_coefficient = 0.004
"""


def write_series(path: Path, t, values, digits: int, fmt) -> None:
    iso = np.datetime_as_string(t, unit={3: "ms", 6: "us", 9: "ns"}[digits])
    rows = (
        f"{s}Z," + ",".join(map(fmt, row)) + "\n"
        for s, row in zip(iso, values.tolist(), strict=True)
    )
    path.write_text("time," + ",".join(names(path)) + "\n" + "".join(rows))


def names(path: Path) -> list[str]:
    return ["bx", "by", "bz"] if path.name.startswith("mag") else ["wx", "wy", "wz"]


def run(*args: str):
    result = runner.invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result


def convert_and_export(d: Path, orbit: Path, gyro: bool = True, fmt: str = "csv") -> Path:
    args = ["convert", "--mag", str(d / "mag.csv"), "--orbit", str(orbit)]
    args += ["--spacecraft", str(d / "spacecraft.toml"), "-o", str(d / "flight.mcap")]
    if gyro:
        args += ["--gyro", str(d / "gyro.csv")]
    run(*args)
    run("export", str(d / "flight.mcap"), "-o", str(d / "out"), "--format", fmt)
    return d / "out"


def inputs(d: Path, start: str, digits: int, fmt) -> None:
    rng = np.random.default_rng(3)
    n = 400
    unit = {3: "ms", 6: "us", 9: "ns"}[digits]
    step = rng.integers(1, 12 * 10**digits, n)
    t = np.datetime64(start, unit) + np.cumsum(step).astype(f"m8[{unit}]")
    write_series(d / "mag.csv", t, rng.uniform(-45000, 45000, (n, 3)), digits, fmt)
    write_series(d / "gyro.csv", t[::2], rng.normal(0, 0.01, (n // 2, 3)), digits, fmt)
    (d / "spacecraft.toml").write_text(TOML)


def test_tle_case_round_trip_is_byte_exact(tmp_path):
    inputs(tmp_path, "2008-09-20T12:00:00", 3, repr)
    (tmp_path / "orbit.tle").write_text(f"{L1}\n{L2}\n")
    out = convert_and_export(tmp_path, tmp_path / "orbit.tle")
    for name in ("mag.csv", "gyro.csv"):
        assert (out / name).read_bytes() == (tmp_path / name).read_bytes(), name
    for name, role in (
        ("mag.csv", "mag"),
        ("orbit.tle", "orbit"),
        ("spacecraft.toml", "spacecraft"),
    ):
        assert (out / "inputs" / role / name).read_bytes() == (tmp_path / name).read_bytes()
    # orbit.csv is an ephemeris CSV (km, km/s) of /orbit that converts again
    flight = read_flight(tmp_path / "flight.mcap")
    rows = (out / "orbit.csv").read_text().splitlines()
    assert rows[0] == "time,x,y,z,vx,vy,vz" and len(rows) == len(flight.orbit) + 1
    km = np.array([[float(x) for x in r.split(",")[1:]] for r in rows[1:]])
    np.testing.assert_array_equal(km[:, :3], flight.orbit.r * 1e-3)


def test_oem_case_with_nanoseconds_and_fixed_decimals(tmp_path):
    inputs(tmp_path, "2007-03-21T12:00:00", 9, lambda x: f"{x:.3f}")
    t = np.datetime64("2007-03-21T11:59:00", "ns") + np.arange(0, 4000, 60).astype("m8[s]")
    phase = np.arange(len(t)) * 60 * 2 * np.pi / 5400
    r = 6.9e3 * np.column_stack([np.cos(phase), np.sin(phase), 0 * phase])
    v = 7.9 * np.column_stack([-np.sin(phase), np.cos(phase), 0 * phase])
    rows = "".join(
        f"{s} {a[0]!r} {a[1]!r} {a[2]!r} {b[0]!r} {b[1]!r} {b[2]!r}\n"
        for s, a, b in zip(np.datetime_as_string(t), r.tolist(), v.tolist(), strict=True)
    )
    oem = (
        "CCSDS_OEM_VERS = 2.0\nCREATION_DATE = 2007-03-22T00:00:00\nORIGINATOR = TEST\n"
        "META_START\nOBJECT_NAME = X\nOBJECT_ID = X\nCENTER_NAME = EARTH\nREF_FRAME = ITRF\n"
        "TIME_SYSTEM = UTC\nSTART_TIME = 2007-03-21T11:59:00\nSTOP_TIME = 2007-03-21T13:05:00\n"
        "META_STOP\n" + rows
    )
    (tmp_path / "orbit.oem").write_text(oem)
    out = convert_and_export(tmp_path, tmp_path / "orbit.oem")
    for name in ("mag.csv", "gyro.csv"):
        assert (out / name).read_bytes() == (tmp_path / name).read_bytes(), name
    assert (out / "inputs" / "orbit" / "orbit.oem").read_text() == oem


@pytest.mark.parametrize("name", sorted(p.name for p in SAMPLES.iterdir() if p.is_dir()))
def test_bundled_samples_round_trip(tmp_path, name):
    src = SAMPLES / name
    for p in src.iterdir():
        (tmp_path / p.name).write_bytes(p.read_bytes())
    orbit = next(tmp_path.glob("orbit.*"))
    gyro = (tmp_path / "gyro.csv").exists()
    out = convert_and_export(tmp_path, orbit, gyro=gyro)
    for f in ["mag.csv"] + (["gyro.csv"] if gyro else []):
        assert (out / f).read_bytes() == (src / f).read_bytes(), f
    assert (out / "inputs" / "orbit" / orbit.name).read_bytes() == (src / orbit.name).read_bytes()


def test_free_form_input_values_exact_and_parquet(tmp_path):
    """Semicolons, UNIX seconds, mixed number formats: the exported values (repr) parse back
    to exactly what the parser read from the original text."""
    lines = ["time;bx;by;bz", "1174478400.5;1e4;-2.50;3", "1174478401.125;0.1;2E-3;-30000.000001"]
    (tmp_path / "mag.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "spacecraft.toml").write_text(TOML)
    (tmp_path / "orbit.tle").write_text(f"{L1}\n{L2}\n")
    run("convert", "--mag", str(tmp_path / "mag.csv"), "--orbit", str(tmp_path / "orbit.tle"),
        "--spacecraft", str(tmp_path / "spacecraft.toml"), "-o", str(tmp_path / "f.mcap"),
        "--time-format", "unix")  # fmt: skip
    run("export", str(tmp_path / "f.mcap"), "-o", str(tmp_path / "csv"))
    run("export", str(tmp_path / "f.mcap"), "-o", str(tmp_path / "pq"), "--format", "parquet")
    exported = (tmp_path / "csv" / "mag.csv").read_text().splitlines()
    assert exported[1:] == [
        "2007-03-21T12:00:00.500Z,10000.0,-2.5,3.0",
        "2007-03-21T12:00:01.125Z,0.1,0.002,-30000.000001",
    ]
    table = pq.read_table(tmp_path / "pq" / "mag.parquet")
    assert table.column("bz").to_pylist() == [3.0, float("-30000.000001")]
    t = table.column("time").cast("int64").to_pylist()
    assert t == [1174478400_500000000, 1174478401_125000000]


def test_estimate_tables(tmp_path):
    t = np.datetime64("2007-03-21T12:00:00", "ns") + np.arange(0, 50, 10).astype("m8[s]")
    n = len(t)
    cols = {c: np.linspace(0, 1, n) + k for k, c in enumerate(
        "qw qx qy qz wx wy wz k1 k2 k3 d1 d2 d3 sig_th1 sig_th2 sig_th3 sig_w1 sig_w2 sig_w3 "
        "sig_k1 sig_k2 sig_k3 sig_d1 sig_d2 sig_d3".split())}  # fmt: skip
    with FlightWriter(tmp_path / "e.mcap") as w:
        w.add_table("/estimate/smoothed", t, cols)
        w.add_table(
            "/estimate/residuals", t, {"r1": cols["qw"] / 3, "r2": cols["qx"], "r3": cols["qy"]}
        )
        w.add_table(
            "/estimate/microaccel/P2", t, {"b1": -cols["k1"], "b2": cols["k2"], "b3": cols["k3"]}
        )
        w.add_table(
            "/estimate/microaccel/P1", t, {"b1": cols["k1"], "b2": cols["k2"], "b3": cols["k3"]}
        )
    run("export", str(tmp_path / "e.mcap"), "-o", str(tmp_path / "out"))
    out = tmp_path / "out"
    head = (out / "attitude.csv").read_text().splitlines()[0].split(",")
    assert head == ["time", "qw", "qx", "qy", "qz", "wx", "wy", "wz"] + [
        f"sig_{a}{i}" for a in ("th", "w") for i in (1, 2, 3)
    ]
    head = (out / "parameters.csv").read_text().splitlines()[0].split(",")
    assert head == ["time", "k1", "k2", "k3", "d1", "d2", "d3"] + [
        f"sig_{a}{i}" for a in ("k", "d") for i in (1, 2, 3)
    ]
    micro = (out / "microaccel.csv").read_text().splitlines()
    assert micro[0] == "time,point,b1,b2,b3" and len(micro) == 2 * n + 1
    assert [r.split(",")[1] for r in micro[1:3]] == ["P2", "P1"]  # by time, then topic order
    assert float(micro[1].split(",")[2]) == -cols["k1"][0]
    res = (out / "residuals.csv").read_text().splitlines()
    assert [float(r.split(",")[1]) for r in res[1:]] == (cols["qw"] / 3).tolist()
    # one file per quantity: the smoothed state is attitude.csv + parameters.csv, the points
    # are in microaccel.csv, the residuals in residuals.csv
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "README.txt",
        "attitude.csv",
        "metadata.json",
        "microaccel.csv",
        "parameters.csv",
        "residuals.csv",
        "units.json",
    ]


def test_units_and_readme_list_every_file_and_column(orbital_estimate, tmp_path):
    """A real estimate: every exported file and column has a unit in units.json, README.txt
    and (Parquet) the field metadata; no topic is exported twice."""
    import json

    import pyarrow.parquet as pq

    _, _, estimate = orbital_estimate
    for fmt in ("csv", "parquet"):
        out = tmp_path / fmt
        run("export", str(estimate), "-o", str(out), "--format", fmt)
        units = json.loads((out / "units.json").read_text())
        readme = (out / "README.txt").read_text()
        data = sorted(p.name for p in out.iterdir() if p.suffix == f".{fmt}")
        assert sorted(units) == data
        assert not [n for n in data if n.startswith("estimate_")]  # the old duplicates
        for name in data:
            if fmt == "csv":
                header = (out / name).read_text().splitlines()[0].split(",")
            else:
                schema = pq.read_schema(out / name)
                header = schema.names
                for f in schema:
                    assert f.metadata[b"unit"].decode() == units[name][f.name], (name, f.name)
            assert list(units[name]) == header, name
            assert all(units[name].values()), (name, units[name])
            assert f"\n{name}: " in readme
            block = readme.split(f"\n{name}: ")[1].split("\n")[1 : 1 + len(header)]
            assert [line.split()[0] for line in block] == header
        assert units["attitude." + fmt]["sig_th1"] == "rad"
        assert units["parameters." + fmt]["k1"] == "s^-2"  # ε of the orbital model (4)
        assert units["microaccel." + fmt]["b1"] == "m/s^2"


def test_refuses_existing_files_and_recovers_truncated(tmp_path):
    t = np.datetime64("2007-03-21T12:00:00", "ns") + np.arange(200_000).astype("m8[s]")
    with FlightWriter(tmp_path / "f.mcap") as w:
        w.add_vectors("/mag", t, np.ones((len(t), 3)))
    run("export", str(tmp_path / "f.mcap"), "-o", str(tmp_path / "out"))
    result = runner.invoke(app, ["export", str(tmp_path / "f.mcap"), "-o", str(tmp_path / "out")])
    assert result.exit_code == 2 and "exists" in result.output and "--force" in result.output
    data = (tmp_path / "f.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    result = runner.invoke(app, ["export", str(tmp_path / "cut.mcap"), "-o", str(tmp_path / "c")])
    assert result.exit_code == 2 and "cut.mcap" in result.output and "--recover" in result.output
    result = runner.invoke(
        app, ["export", str(tmp_path / "cut.mcap"), "-o", str(tmp_path / "c"), "--recover"]
    )
    assert result.exit_code == 0 and "recovered" in result.output
    rows = (tmp_path / "c" / "mag.csv").read_text().splitlines()[1:]
    assert 0 < len(rows) < len(t)
    assert rows[-1].startswith(str(t[len(rows) - 1].astype("M8[s]")))
