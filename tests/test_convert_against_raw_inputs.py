"""``replay convert`` against its raw inputs: the MCAP holds exactly what the files say (parsed
here independently, line by line with Python's ``float``), the orbit agrees with sgp4 +
astropy's TEME → ITRS, and every bad input fails with a message naming file, line and field,
leaving no output file behind."""

import hashlib
from pathlib import Path

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import ITRS, TEME, CartesianDifferential, CartesianRepresentation
from astropy.time import Time
from astropy.utils import iers
from sgp4.api import Satrec
from typer.testing import CliRunner

from replay.cli import app
from replay.formats.spacecraft_toml import spacecraft_from_toml
from replay.mcapfile.reader import read_flight

iers.conf.auto_download = False
runner = CliRunner()

L1 = "1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927"
L2 = "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537"
TLE = f"ISS (ZARYA)\n{L1}\n{L2}\n"
TOML = """[spacecraft]
name = "iss-like"
inertia = [60.0, 80.0, 100.0]
ballistic_coefficient = 0.01

[mode]
type = "orbital"
xi = 0.02
nominal = ["+X1", "-X2", "-X3"]

[[points]]
name = "P1"
d = [0.5, 0.0, 0.0]
"""


def make_inputs(d: Path, n: int = 300, start: str = "2008-09-20T12:00:00") -> dict[str, Path]:
    rng = np.random.default_rng(5)
    t = np.datetime64(start, "ms") + np.cumsum(rng.integers(1000, 12000, n)).astype("m8[ms]")
    b = rng.uniform(-30000, 30000, (n, 3))
    w = rng.normal(0, 1e-3, (n, 3))
    iso = np.datetime_as_string(t, unit="ms")
    (d / "mag.csv").write_text(
        "time,bx,by,bz\n"
        + "".join(f"{s}Z,{x!r},{y!r},{z!r}\n" for s, (x, y, z) in zip(iso, b.tolist(), strict=True))
    )
    (d / "gyro.csv").write_text(
        "time,wx,wy,wz\n"
        + "".join(f"{s}Z,{x!r},{y!r},{z!r}\n" for s, (x, y, z) in zip(iso, w.tolist(), strict=True))
    )
    (d / "orbit.tle").write_text(TLE)
    (d / "spacecraft.toml").write_text(TOML)
    return {
        k: d / f
        for k, f in [
            ("mag", "mag.csv"),
            ("gyro", "gyro.csv"),
            ("orbit", "orbit.tle"),
            ("spacecraft", "spacecraft.toml"),
        ]
    }


def convert(files: dict[str, Path], out: Path, *extra: str):
    args = ["convert", "--mag", str(files["mag"]), "--orbit", str(files["orbit"])]
    args += ["--spacecraft", str(files["spacecraft"]), "-o", str(out)]
    if "gyro" in files:
        args += ["--gyro", str(files["gyro"])]
    return runner.invoke(app, args + list(extra))


def parse_by_hand(path: Path) -> tuple[np.ndarray, np.ndarray]:
    lines = path.read_text().splitlines()[1:]
    t = np.array([np.datetime64(s.split(",")[0].rstrip("Z"), "ns") for s in lines])
    return t, np.array([[float(x) for x in s.split(",")[1:]] for s in lines])


def test_convert_holds_the_inputs(tmp_path):
    files = make_inputs(tmp_path)
    out = tmp_path / "flight.mcap"
    result = convert(files, out)
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and "300 magnetometer samples" in result.output
    flight = read_flight(out, parse_spacecraft=spacecraft_from_toml)
    t, b = parse_by_hand(files["mag"])
    assert np.array_equal(flight.mag.t, t) and flight.mag.xyz.tobytes() == b.tobytes()
    tg, w = parse_by_hand(files["gyro"])
    assert np.array_equal(flight.gyro.t, tg) and np.array_equal(flight.gyro.xyz, w)
    # metadata: the TOML text, parsed fields, provenance with sha256 of each input
    assert flight.spacecraft_toml == TOML
    assert flight.spacecraft.lam == 0.6 and flight.spacecraft.mode.nominal == ("+X1", "-X2", "-X3")
    prov = flight.metadata["provenance"]
    for role, p in files.items():
        assert prov[f"{role}.file"] == p.name
        assert prov[f"{role}.sha256"] == hashlib.sha256(p.read_bytes()).hexdigest()
    assert flight.metadata["spacecraft"]["inertia"] == "60.0,80.0,100.0"
    # the original files as attachments, byte for byte
    assert {a.name: a.data for a in flight.attachments} == {
        f"{role}/{p.name}": p.read_bytes() for role, p in files.items()
    }
    assert list(tmp_path.glob(".*")) == []  # no temporary file left


def test_orbit_against_sgp4_and_astropy(tmp_path):
    files = make_inputs(tmp_path)
    out = tmp_path / "flight.mcap"
    assert convert(files, out).exit_code == 0
    orbit = read_flight(out).orbit
    t = orbit.t
    steps = np.diff(t).astype("m8[ms]").astype(int)
    assert np.all(steps[:-1] == 10_000) and 0 < steps[-1] <= 10_000  # every 10 s plus the end
    assert t[0] == read_flight(out).mag.t[0] and t[-1] == read_flight(out).mag.t[-1]
    sat = Satrec.twoline2rv(L1, L2)
    time = Time(t, scale="utc")
    err, r, v = sat.sgp4_array(time.jd1, time.jd2)
    assert not err.any()
    time.delta_ut1_utc = 0.0
    teme = TEME(
        CartesianRepresentation(r.T * u.km).with_differentials(
            CartesianDifferential(v.T * u.km / u.s)
        ),
        obstime=time,
    )
    itrs = teme.transform_to(ITRS(obstime=time))
    r_ref = itrs.cartesian.xyz.to_value(u.m).T
    v_ref = itrs.velocity.d_xyz.to_value(u.m / u.s).T
    # Greenwich = TEME rotated by GMST, polar motion neglected (astropy applies it, ~0.2″)
    assert np.linalg.norm(orbit.r - r_ref, axis=1).max() < 30
    assert np.linalg.norm(orbit.v - v_ref, axis=1).max() < 0.05


def bad_case(tmp_path: Path, name: str, edit) -> tuple:
    d = tmp_path / name.replace(" ", "_")
    d.mkdir()
    files = make_inputs(d, n=20)
    files.pop("gyro").unlink()
    target = edit(files)
    out = d / "flight.mcap"
    return files, target, out, convert(files, out)


def _replace_line(path: Path, k: int, text: str) -> None:
    lines = path.read_text().splitlines(keepends=True)
    lines[k - 1] = text
    path.write_text("".join(lines))


def _field(path: Path, k: int, col: int, value: str) -> None:
    cells = path.read_text().splitlines()[k - 1].split(",")
    cells[col] = value
    _replace_line(path, k, ",".join(cells) + "\n")


CASES = {
    "non-numeric": (lambda f: _field(f["mag"], 5, 2, "12a"), "mag", 5, "field 'by'", "'12a'"),
    "nan": (lambda f: _field(f["mag"], 6, 1, "NaN"), "mag", 6, "field 'bx'", "finite"),
    "inf": (lambda f: _field(f["mag"], 7, 3, "inf"), "mag", 7, "field 'bz'", "finite"),
    "missing column": (
        lambda f: _replace_line(f["mag"], 1, "time,bx,by,b_z\n"),
        "mag",
        1,
        "field 'bz'",
        "missing column 'bz'",
    ),
    "empty file": (lambda f: f["mag"].write_text(""), "mag", None, "", "empty file"),
    "backwards": (
        lambda f: _field(f["mag"], 9, 0, "2008-09-20T11:00:00.000Z"),
        "mag",
        9,
        "field 'time'",
        "time goes backwards",
    ),
    "duplicate": (
        lambda f: _field(f["mag"], 9, 0, f["mag"].read_text().splitlines()[7].split(",")[0]),
        "mag",
        9,
        "field 'time'",
        "duplicated time",
    ),
    "absurd magnitude": (
        lambda f: _field(f["mag"], 4, 1, "2.5e5"),
        "mag",
        4,
        "field '|B|'",
        "100000 nT",
    ),
    "tle checksum": (
        lambda f: f["orbit"].write_text(TLE.replace("15.72125391563537", "15.72125391563538")),
        "orbit",
        3,
        "",
        "checksum",
    ),
    "unknown toml key": (
        lambda f: f["spacecraft"].write_text(
            TOML.replace("ballistic_coefficient", "balistic_coefficient")
        ),
        "spacecraft",
        4,
        "field 'spacecraft.balistic_coefficient'",
        "did you mean 'ballistic_coefficient'?",
    ),
    "missing toml key": (
        lambda f: f["spacecraft"].write_text(TOML.replace('name = "iss-like"\n', "")),
        "spacecraft",
        1,
        "field 'spacecraft'",
        "missing required key 'name'",
    ),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_names_file_line_and_field(tmp_path, name):
    edit, role, line, field, words = CASES[name]
    files, _, out, result = bad_case(tmp_path, name, edit)
    assert result.exit_code == 2, result.output
    message = result.output
    where = str(files[role]) + (f", line {line}" if line else "")
    assert where in message and field in message and words in message, message
    assert not out.exists()
    assert sorted(p.name for p in out.parent.iterdir()) == sorted(p.name for p in files.values())


def test_existing_output_refused_unless_force(tmp_path):
    files = make_inputs(tmp_path, n=20)
    out = tmp_path / "flight.mcap"
    out.write_bytes(b"precious")
    result = convert(files, out)
    assert result.exit_code == 2 and f"{out} exists" in result.output and "--force" in result.output
    assert out.read_bytes() == b"precious"
    assert convert(files, out, "--force").exit_code == 0
    assert len(read_flight(out).mag) == 20


@pytest.mark.parametrize(
    ("option", "value"), [("--orbit-step", "0"), ("--orbit-step", "inf"), ("--max-field", "-5")]
)
def test_bad_numeric_option_is_named(tmp_path, option, value):
    files = make_inputs(tmp_path, n=20)
    out = tmp_path / "flight.mcap"
    result = convert(files, out, option, value)
    assert result.exit_code == 2 and option in result.output, result.output
    assert not out.exists()


def test_sort_and_dedupe_print_counts(tmp_path):
    files = make_inputs(tmp_path, n=20)
    lines = files["mag"].read_text().splitlines(keepends=True)
    lines[3], lines[4] = lines[4], lines[3]  # one swap: two samples out of place
    lines.insert(8, lines[8])  # one duplicate
    files["mag"].write_text("".join(lines))
    out = tmp_path / "flight.mcap"
    assert convert(files, out).exit_code == 2
    result = convert(files, out, "--sort", "--dedupe")
    assert result.exit_code == 0, result.output
    assert "sorted by time, 2 samples moved" in result.output
    assert "1 duplicated time stamps removed" in result.output
    t = read_flight(out).mag.t
    assert len(t) == 20 and np.all(np.diff(t) > np.timedelta64(0))


def test_old_tle_warns(tmp_path):
    files = make_inputs(tmp_path, n=20, start="2008-09-30T12:00:00")
    result = convert(files, tmp_path / "flight.mcap")
    assert result.exit_code == 0
    assert "warning:" in result.output and "days from the data start" in result.output
    assert str(files["orbit"]) in result.output


def test_other_time_formats_columns_and_units(tmp_path):
    files = make_inputs(tmp_path, n=20)
    t, b = parse_by_hand(files["mag"])
    unix = t.astype("datetime64[ms]").astype(np.int64)
    # GPS seconds (GPS − UTC = 14 s in 2008), semicolons, other names, µT
    gps = (unix - np.datetime64("1980-01-06", "ms").astype(np.int64)) / 1000 + 14
    text = "T;Bx;By;Bz\n" + "".join(
        f"{g:.3f};{x / 1000!r};{y / 1000!r};{z / 1000!r}\n"
        for g, (x, y, z) in zip(gps, b.tolist(), strict=True)
    )
    files["mag"].write_text(text)
    del files["gyro"]
    out = tmp_path / "flight.mcap"
    result = convert(
        files, out, "--time-format", "gps", "--columns", "time=T,bx=Bx,by=By,bz=Bz", "--units", "uT"
    )
    assert result.exit_code == 0, result.output
    flight = read_flight(out, parse_spacecraft=spacecraft_from_toml)
    assert np.array_equal(flight.mag.t, t)
    np.testing.assert_allclose(flight.mag.xyz, b, rtol=1e-15)


def test_ephemeris_not_covering_the_data(tmp_path):
    files = make_inputs(tmp_path, n=20)
    rows = "".join(f"2008-09-20T12:00:{s:02d}.000Z,7000,{s},0\n" for s in range(0, 60, 10))
    (tmp_path / "orbit.csv").write_text("time,x,y,z\n" + rows)
    files["orbit"] = tmp_path / "orbit.csv"
    result = convert(files, tmp_path / "flight.mcap")
    assert result.exit_code == 2
    assert str(files["orbit"]) in result.output and "outside the table span" in result.output
