"""replay.formats parsers against small hand-written files: every value and error checked by hand.

References: the time stamps and nanoseconds are worked out by hand (or by astropy for GPS
time), floats are compared with Python's own ``float`` of the same text, rotation matrices
with scipy's Rotation, and every error message must name the file, line and field.
"""

from pathlib import Path

import numpy as np
import pytest
from astropy.time import Time
from astropy.utils import iers
from scipy.spatial.transform import Rotation

from replay.formats import orbitfiles, spacecraft_toml, times, timeseries
from replay.formats.errors import RawLogError

iers.conf.auto_download = False

TLE = (
    "ISS (ZARYA)\n"
    "1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927\n"
    "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537\n"
)
TOML = """# a comment
[spacecraft]
name = "sat"
lambda = 0.16
mu = -0.45
ballistic_coefficient = 0.004

[mode]
type = "solar"
xi = 0.01

[atmosphere]
f107 = 120.0
f107a = 130.0
ap = 7.0

[[points]]
name = "P1"
d = [-0.06, 0.0, -0.29]

[[points]]
name = "P2"
d = [0.1, 0.2, 0.3]

[magnetometer]
sensor_to_body = [0.9238795325112867, 0.0, 0.0, 0.3826834323650898]
units = "uT"
"""


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def ns(iso: str) -> int:
    return int(np.datetime64(iso, "ns").astype("int64"))


def error(fn, *args, **kwargs) -> RawLogError:
    with pytest.raises(RawLogError) as info:
        fn(*args, **kwargs)
    return info.value


# --- CSV time series -------------------------------------------------------------------


def test_iso_with_offsets_comments_and_exact_floats(tmp_path):
    p = write(
        tmp_path,
        "mag.csv",
        "# sensor A\n"
        "time,bx,by,bz\n"
        "2007-03-21T12:00:02.500Z,0.1,2.5e4,-3\n"
        "\n"
        "# gap\n"
        "2007-03-21T15:00:07.123456789+03:00,1e-300,-0.0,12345.678901234567\n",
    )
    ts = timeseries.read_timeseries(p, "mag")
    assert ts.t.view("int64").tolist() == [
        ns("2007-03-21T12:00:02.5"),
        ns("2007-03-21T12:00:07.123456789"),
    ]
    expected = [[0.1, 2.5e4, -3.0], [1e-300, -0.0, float("12345.678901234567")]]
    assert ts.values.tobytes() == np.array(expected).tobytes()  # bit for bit (−0.0 too)
    assert ts.lines.tolist() == [3, 6]
    assert ts.time_digits == 9


@pytest.mark.parametrize("delim", [",", ";", "\t"])
def test_delimiters_and_column_mapping(tmp_path, delim):
    rows = [
        "t{0}Bx{0}By{0}Bz{0}extra",
        "1174478400.25{0}1{0}2{0}3{0}x",
        "1174478401{0}4{0}5{0}6{0}y",
    ]
    p = write(tmp_path, "mag.csv", "\n".join(r.format(delim) for r in rows) + "\n")
    ts = timeseries.read_timeseries(
        p, "mag", time_format="unix", columns={"time": "t", "bx": "Bx", "by": "By", "bz": "Bz"}
    )
    # 1174478400 s = 13593 days (1970-01-01 → 2007-03-21) × 86400 s + 12 h
    assert 13593 * 86400 + 43200 == 1174478400
    assert (
        ts.t.tolist()
        == np.array(
            ["2007-03-21T12:00:00.25", "2007-03-21T12:00:01"], dtype="datetime64[ns]"
        ).tolist()
    )
    assert ts.values.tolist() == [[1, 2, 3], [4, 5, 6]]


def test_unix_seconds_are_exact_to_the_nanosecond(tmp_path):
    # float64 cannot hold 1174478400.123456789 (spacing 2.4e-7 s); the parser must not round
    p = write(tmp_path, "mag.csv", "time,bx,by,bz\n1174478400.123456789,1,2,3\n1.2e3,1,1,1\n")
    ts = timeseries.read_timeseries(p, "mag", time_format="unix", sort=True)
    assert ts.t.view("int64").tolist() == [1_200_000_000_000, 1174478400_123456789]


def test_epoch_seconds(tmp_path):
    p = write(tmp_path, "mag.csv", "time,bx,by,bz\n0,1,2,3\n2.5,1,2,3\n-1,1,2,3\n")
    ts = timeseries.read_timeseries(
        p, "mag", time_format="epoch", time_epoch="2007-03-21T12:00:00Z", sort=True
    )
    base = ns("2007-03-21T12:00:00")
    assert ts.t.view("int64").tolist() == [base - 10**9, base, base + 2_500_000_000]
    e = error(timeseries.read_timeseries, p, "mag", time_format="epoch")
    assert "--time-epoch" in str(e)


@pytest.mark.parametrize(
    "utc",
    ["2007-03-21T12:00:00", "2016-12-31T23:59:59", "2017-01-01T00:00:00", "1999-06-01T00:00:00"],
)
def test_gps_seconds_against_astropy(tmp_path, utc):
    gps = float(Time(utc, scale="utc").gps)  # seconds since 1980-01-06 on the GPS scale
    p = write(tmp_path, "mag.csv", f"time,bx,by,bz\n{gps!r},1,2,3\n")
    ts = timeseries.read_timeseries(p, "mag", time_format="gps")
    assert ts.t[0] == np.datetime64(utc, "ns")
    assert times.utc_to_gps(ts.t)[0] == round(gps * 1e9)


def test_leap_second_table():
    # GPS − UTC = 13 s in 1999, 14 s in 2007, 17 s in 2016 and 18 s since 2017-01-01
    t = np.array(["1999-06-01", "2007-03-21", "2016-12-31T23:59:59", "2017-01-01"], "M8[ns]")
    assert times.gps_minus_utc(t).tolist() == [13, 14, 17, 18]


@pytest.mark.parametrize(("unit", "factor"), [("nT", 1.0), ("uT", 1e3), ("G", 1e5), ("T", 1e9)])
def test_units(tmp_path, unit, factor):
    p = write(tmp_path, "mag.csv", "time,bx,by,bz\n2007-03-21T12:00:00Z,2e-5,0.03,-0.5\n")
    values = [2e-5, 0.03, -0.5]
    if unit in ("nT", "uT"):
        values = [v * 1e5 for v in values]  # keep |B| plausible: 2 nT .. 50 000 nT
        p.write_text("time,bx,by,bz\n2007-03-21T12:00:00Z," + ",".join(map(repr, values)) + "\n")
    if unit == "T":
        values = [2e-9, 3e-5, -5e-9]
        p.write_text("time,bx,by,bz\n2007-03-21T12:00:00Z," + ",".join(map(repr, values)) + "\n")
    ts = timeseries.read_timeseries(p, "mag", units=unit, max_field_nt=1e12)
    assert ts.values[0].tolist() == [v * factor for v in values]


def test_errors_name_file_line_and_field(tmp_path):
    head = "time,bx,by,bz\n"
    ok = "2007-03-21T12:00:00Z,1,2,3\n"
    cases = {
        "non-numeric": (head + ok + "2007-03-21T12:00:05Z,1,abc,3\n", 3, "by", "'abc'"),
        "nan": (head + ok + "2007-03-21T12:00:05Z,1,2,nan\n", 3, "bz", "finite"),
        "inf": (head + ok + "2007-03-21T12:00:05Z,-inf,2,3\n", 3, "bx", "finite"),
        "bad time": (head + ok + "2007-03-21X12:00:05,1,2,3\n", 3, "time", "ISO-8601"),
        "short row": (head + ok + "2007-03-21T12:00:05Z,1,2\n", 3, None, "expected 4 fields"),
        "empty cell": (head + ok + "2007-03-21T12:00:05Z,1,,3\n", 3, "by", "''"),
        "backwards": (
            head + "# c\n" + "2007-03-21T12:00:05Z,1,2,3\n" + ok,
            4,
            "time",
            "time goes backwards",
        ),
        "duplicate": (head + ok + ok, 3, "time", "duplicated time"),
        "huge": (head + ok + "2007-03-21T12:00:05Z,100000,2000,3\n", 3, "|B|", "100000 nT"),
    }
    for name, (text, line, field, words) in cases.items():
        p = write(tmp_path, f"{name.replace(' ', '_')}.csv", text)
        e = error(timeseries.read_timeseries, p, "mag")
        assert (e.file, e.line, e.field) == (str(p), line, field), (name, str(e))
        assert str(p) in str(e) and f"line {line}" in str(e) and words in str(e), (name, str(e))


def test_missing_column_empty_file_and_no_rows(tmp_path):
    p = write(tmp_path, "mag.csv", "time,bx,B_y,bz\n2007-03-21T12:00:00Z,1,2,3\n")
    e = error(timeseries.read_timeseries, p, "mag")
    assert (e.line, e.field) == (1, "by")
    assert "missing column 'by'" in str(e) and "--columns by=NAME" in str(e)
    assert "did you mean 'B_y'" in str(e)
    p = write(tmp_path, "empty.csv", "")
    assert "empty file" in str(error(timeseries.read_timeseries, p, "mag"))
    p = write(tmp_path, "comments.csv", "# only\n# comments\n")
    assert "empty file" in str(error(timeseries.read_timeseries, p, "mag"))
    p = write(tmp_path, "header.csv", "time,bx,by,bz\n")
    e = error(timeseries.read_timeseries, p, "mag")
    assert "no data rows" in str(e) and e.line == 1


def test_sort_and_dedupe_counts(tmp_path):
    p = write(
        tmp_path,
        "mag.csv",
        "time,bx,by,bz\n"
        "2007-03-21T12:00:10Z,3,3,3\n"
        "2007-03-21T12:00:00Z,1,1,1\n"
        "2007-03-21T12:00:05Z,2,2,2\n"
        "2007-03-21T12:00:05Z,9,9,9\n",
    )
    e = error(timeseries.read_timeseries, p, "mag", sort=True)
    assert "duplicated time 2007-03-21T12:00:05Z" in str(e) and "--dedupe" in str(e)
    ts = timeseries.read_timeseries(p, "mag", sort=True, dedupe=True)
    assert ts.values[:, 0].tolist() == [1, 2, 3]
    assert ts.sorted_count == 4 and ts.duplicates_removed == 1
    assert ts.lines.tolist() == [3, 4, 2]
    assert any("1 duplicated time stamps removed" in n for n in ts.notes)


def test_ephemeris_csv_optional_velocity(tmp_path):
    rows = "".join(
        f"2007-03-21T12:00:{s:02d}Z,{7000 + s},0,{s * 7.5},0.0,7.5,0.1\n" for s in range(0, 60, 10)
    )
    p = write(tmp_path, "orbit.csv", "time,x,y,z,vx,vy,vz\n" + rows)
    orbit = orbitfiles.read_orbit(p)
    r, v = orbit.orbit.state(np.datetime64("2007-03-21T12:00:20", "ns"))
    assert np.allclose(r, [7020e3, 0, 150e3]) and np.allclose(v, [0, 7500, 100])
    p = write(tmp_path, "partial.csv", "time,x,y,z,vx\n2007-03-21T12:00:00Z,1,2,3,4\n")
    e = error(orbitfiles.read_orbit, p)
    assert "vy, vz missing" in str(e) and e.line == 1


# --- TLE -------------------------------------------------------------------------------


def test_tle_checksum_error_names_the_line(tmp_path):
    bad = TLE.replace("0  2927", "0  2928")
    e = error(orbitfiles.read_orbit, write(tmp_path, "orbit.tle", bad))
    assert e.line == 2 and "checksum" in str(e) and "orbit.tle, line 2" in str(e)


def test_tle_without_its_second_line_is_read_as_a_tle(tmp_path):
    line1 = TLE.splitlines()[1]
    assert line1.startswith("1 ")
    e = error(orbitfiles.read_orbit, write(tmp_path, "orbit.tle", line1 + "\n"))
    assert "orbit.tle, line 1" in str(e) and "line 2" in str(e) and "column" not in str(e)


def test_tle_epoch_and_seven_day_warning(tmp_path):
    orbit = orbitfiles.read_orbit(write(tmp_path, "orbit.tle", TLE))
    # epoch 08264.51782528: day 264 of 2008 (a leap year) is September 20
    day = 0.51782528 * 86400
    expected = np.datetime64("2008-09-20", "ns") + np.timedelta64(round(day * 1e9), "ns")
    assert abs(int((orbit.epochs[0] - expected).astype("int64"))) < 1000
    near = np.datetime64("2008-09-25T00:00:00", "ns")
    assert orbitfiles.tle_epoch_warnings(orbit, near, near) == []
    far = np.datetime64("2008-10-01T00:00:00", "ns")
    warnings = orbitfiles.tle_epoch_warnings(orbit, near, far)
    assert len(warnings) == 1 and "10.5 days from the data end" in warnings[0]


# --- spacecraft.toml -------------------------------------------------------------------


def test_spacecraft_toml_parsed():
    cfg = spacecraft_toml.parse_spacecraft_toml(TOML)
    sc = cfg.spacecraft
    assert (sc.name, sc.lam, sc.mu, sc.ballistic_coefficient) == ("sat", 0.16, -0.45, 0.004)
    assert (sc.mode.type, sc.mode.xi) == ("solar", 0.01)
    assert (sc.atmosphere.f107, sc.atmosphere.f107a, sc.atmosphere.ap) == (120.0, 130.0, 7.0)
    assert [p.name for p in sc.points] == ["P1", "P2"] and sc.points[1].d.tolist() == [
        0.1,
        0.2,
        0.3,
    ]
    # 45° about z, scalar first; scipy takes scalar last
    q = [0.9238795325112867, 0.0, 0.0, 0.3826834323650898]
    ref = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
    np.testing.assert_allclose(sc.sensor_to_body, ref, atol=1e-15)
    assert sc.mag_units == "uT"
    assert cfg.raw["points"][0]["d"] == [-0.06, 0.0, -0.29]
    meta = cfg.metadata()
    assert meta["toml"] == TOML and meta["lambda"] == "0.16" and meta["mode.type"] == "solar"


def test_inertia_and_matrix_forms():
    text = TOML.replace("lambda = 0.16\nmu = -0.45", "inertia = [60.0, 80.0, 100.0]")
    text = text.replace(
        "sensor_to_body = [0.9238795325112867, 0.0, 0.0, 0.3826834323650898]",
        "sensor_to_body = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]",
    )
    sc = spacecraft_toml.parse_spacecraft_toml(text).spacecraft
    assert sc.lam == 60 / 100 and sc.mu == (80 - 100) / 60
    assert sc.sensor_to_body.tolist() == [[0, -1, 0], [1, 0, 0], [0, 0, 1]]


@pytest.mark.parametrize(
    ("old", "new", "line", "field", "words"),
    [
        ("lambda = 0.16", "lamda = 0.16", 4, "spacecraft.lamda", "did you mean 'lambda'?"),
        ("f107a = 130.0", "f107b = 130.0", 14, "atmosphere.f107b", "did you mean 'f107'?"),
        ("[atmosphere]", "[atmosphre]", 12, "atmosphre", "did you mean [atmosphere]?"),
        ("xi = 0.01", "xi = 0.01\nap = 3", 11, "mode.ap", "'ap' belongs in [atmosphere]"),
        ('type = "solar"', 'type = "solr"', 9, "mode.type", "did you mean 'solar'?"),
        ("xi = 0.01", "", 8, "mode", "missing required key 'xi'"),
        ("ballistic_coefficient = 0.004", "", 2, "spacecraft", "'ballistic_coefficient'"),
        ("mu = -0.45", "", 2, "spacecraft", "missing required key 'mu'"),
        ("mu = -0.45", 'mu = "x"', 5, "spacecraft.mu", "expected a number"),
        ("d = [0.1, 0.2, 0.3]", "d = [0.1, 0.2]", 23, "points.d", "array of 3 numbers"),
        ('units = "uT"', 'units = "mT"', 27, "magnetometer.units", "nT, uT, G, T"),
        (
            "0.3826834323650898]",
            "0.5]",
            26,
            "magnetometer.sensor_to_body",
            "quaternion norm",
        ),
    ],
)
def test_spacecraft_toml_errors(old, new, line, field, words):
    assert old in TOML
    e = error(spacecraft_toml.parse_spacecraft_toml, TOML.replace(old, new), "sc.toml")
    assert (e.line, e.field) == (line, field), str(e)
    assert words in str(e) and str(e).startswith(f"sc.toml, line {line}: ")


def test_naive_and_mixed_iso_times_are_utc(tmp_path):
    naive = "time,bx,by,bz\n2007-03-21T12:00:02.5,1,2,3\n2007-03-21 12:00:03,1,2,3\n"
    mixed = "time,bx,by,bz\n2007-03-21T12:00:02.5,1,2,3\n2007-03-21T14:00:03+02:00,1,2,3\n"
    expected = [ns("2007-03-21T12:00:02.5"), ns("2007-03-21T12:00:03")]
    for name, text in (("naive.csv", naive), ("mixed.csv", mixed)):
        ts = timeseries.read_timeseries(write(tmp_path, name, text), "mag")
        assert ts.t.view("int64").tolist() == expected, name
        assert ts.time_digits == 1 and ts.lines.tolist() == [2, 3]
