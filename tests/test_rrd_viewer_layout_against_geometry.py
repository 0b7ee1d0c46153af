"""The default layout of the .rrd (blueprint store, read back with Rerun's RrdReader) against
geometry and the data: the Earth view's camera sees the spacecraft at the first grid point
(the line of sight misses the Earth), a body-centred view with arrows of the body axes' size,
compact legends, y-ranges that leave out the filter's start-up."""

from __future__ import annotations

import numpy as np
import pytest
from rerun.chunk import RrdReader

from estimator.astro.constants import R_EARTH
from estimator.astro.frames import rotation_z
from replay.viz import blueprint
from replay.viz.rerunlog import write_rrd
from replay.viz.scene import example_scene


@pytest.fixture(scope="module")
def layout(tmp_path_factory):
    scene = example_scene(181, 60.0)
    # a start-up transient: σ of δθ and ω 50 times larger over the first 5 minutes
    startup = np.arange(len(scene)) < 5
    scene.sig_theta[startup] *= 50.0
    scene.sig_omega[startup] *= 50.0
    path = write_rrd(scene, tmp_path_factory.mktemp("layout") / "flight.rrd")
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    views: dict[str, dict[str, object]] = {}
    for chunk in reader.stream(store=store):
        parts = str(chunk.entity_path).strip("/").split("/")
        if parts[0] != "view":
            continue
        batch = chunk.to_record_batch()
        view = views.setdefault(parts[1], {})
        for name in batch.schema.names:
            if ":" in name:
                view[name] = batch.column(name).to_pylist()[-1]
    by_origin = {str(v["ViewBlueprint:space_origin"][0]): v for v in views.values()}
    data: dict[str, list] = {}
    for chunk in reader.stream():
        data.setdefault(str(chunk.entity_path), []).append(chunk.to_record_batch())
    return scene, by_origin, data


def test_earth_camera_sees_the_spacecraft_at_the_first_point(layout):
    scene, views, _ = layout
    world = views["world"]
    eye = np.array(world["EyeControls3D:position"], float).ravel()
    target = np.array(world["EyeControls3D:look_target"], float).ravel()
    spacecraft = rotation_z(-scene.gmst[0]) @ scene.r[0] * 1e-3  # inertial, km
    np.testing.assert_allclose(target, spacecraft, rtol=1e-6)
    # the closest approach of the segment eye → spacecraft to the Earth's centre
    d = target - eye
    s = np.clip(-(eye @ d) / (d @ d), 0.0, 1.0)
    assert np.linalg.norm(eye + s * d) > R_EARTH * 1e-3  # the Earth does not hide it
    assert np.linalg.norm(eye) > np.linalg.norm(spacecraft)  # from outside the orbit


def test_body_centred_view_with_arrows_scaled_to_it(layout):
    _, views, data = layout
    body = views["body"]
    assert body["ViewBlueprint:class_identifier"][0] == "3D"
    eye = np.linalg.norm(np.array(body["EyeControls3D:position"], float))
    for name in ("field/measured", "field/model", "sun", "velocity"):
        batches = data[f"/body/{name}"]
        vectors = np.concatenate(
            [np.array(b.column("Arrows3D:vectors").to_pylist(), float).reshape(-1, 3)
             for b in batches if "Arrows3D:vectors" in b.schema.names]
        )  # fmt: skip
        length = np.linalg.norm(vectors, axis=1)
        assert len(length) == 181 and 0.3 < length.max() <= 1.5, name  # ~ the unit body axes
        assert length.max() < eye / 2  # inside the view, not 450 km arrows
    axes = [b for b in data["/body/axes"] if "Arrows3D:vectors" in b.schema.names]
    vectors = np.array(axes[0].column("Arrows3D:vectors").to_pylist()[0], float)
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0)


def test_legends_are_compact(layout):
    _, views, data = layout
    plots = {
        o: v for o, v in views.items() if v["ViewBlueprint:class_identifier"][0] == "TimeSeries"
    }
    assert len(plots) > 10
    for origin, view in plots.items():
        entries = 0
        for entity, batches in data.items():
            if entity.startswith(f"/{origin}/") or entity == f"/{origin}":
                for b in batches:
                    if "SeriesLines:names" in b.schema.names:
                        entries += len(b.column("SeriesLines:names").to_pylist()[0])
                    if "SeriesPoints:names" in b.schema.names:
                        entries += len(b.column("SeriesPoints:names").to_pylist()[0])
        visible = view["PlotLegend:visible"][0]
        assert entries > 0, origin
        assert visible == (entries <= blueprint.LEGEND_MAX), (origin, entries, visible)


def test_y_ranges_leave_out_the_start_up(layout):
    scene, views, _ = layout
    for origin, sig in (("plots/attitude_error", np.degrees(scene.sig_theta)),
                        ("plots/omega", scene.sig_omega)):  # fmt: skip
        (lo, hi) = np.ravel(views[origin]["ScalarAxis:range"])
        later = scene.t >= scene.t[0] + np.timedelta64(int(blueprint.STARTUP_S), "s")
        base = scene.omega if origin == "plots/omega" else np.zeros_like(sig)
        upper = np.max((base + sig)[later])
        lower = np.min((base - sig)[later])
        assert lower > lo and hi > upper  # every later value inside the range
        assert hi - lo < 1.2 * (upper - lower)  # the range is the later data's, with margins
        assert np.max(base + sig) > hi  # the start-up transient is outside it


def test_truth_without_optional_columns_overlays_what_it_has(tmp_path):
    """A truth CSV with only time,qw..qz: the attitude error is plotted, no ω/ω̇ truth."""
    from estimator.astro.timescale import format_iso
    from replay.viz.scene import read_truth

    scene = example_scene(61, 60.0)
    rows = ["time,qw,qx,qy,qz,comment"]
    for t, q in zip(format_iso(scene.t, "ms"), scene.q, strict=True):
        rows.append(",".join([str(t), *(repr(float(x)) for x in q), "other tool"]))
    (tmp_path / "truth.csv").write_text("\n".join(rows) + "\n")
    scene.truth = read_truth(tmp_path / "truth.csv")
    assert scene.truth.omega is None and scene.truth.omega_dot is None
    entities = {
        str(c.entity_path) for c in RrdReader(write_rrd(scene, tmp_path / "x.rrd")).stream()
    }
    assert "/plots/attitude_error/truth" in entities
    assert "/plots/omega/truth" not in entities and "/plots/omega_dot/truth" not in entities


def test_timeline_starts_at_the_first_grid_point(tmp_path):
    """A truth and magnetometer samples that begin before the estimate grid do not start the
    timeline before the spacecraft exists (the first frame shows it)."""
    from estimator.astro.timescale import add_seconds
    from replay.viz.scene import Truth

    scene = example_scene(61, 60.0, n_mag=100)
    t = add_seconds(scene.t[0], np.arange(-300.0, 3900.0, 30.0))
    q = np.tile(scene.q[0], (len(t), 1))
    scene.truth = Truth(t=t, q=q, omega=np.zeros((len(t), 3)), omega_dot=np.zeros((len(t), 3)))
    scene.mag_t = np.concatenate([scene.t[:1] - np.timedelta64(90, "s"), scene.mag_t])
    scene.mag_body = np.vstack([scene.mag_body[:1], scene.mag_body])
    first = {}
    for chunk in RrdReader(write_rrd(scene, tmp_path / "x.rrd")).stream():
        if not chunk.is_static:
            times = chunk.to_record_batch().column("timestamp").to_numpy()
            first[str(chunk.entity_path)] = min(
                first.get(str(chunk.entity_path), times[0]), times.min()
            )
    start = min(first.values())
    assert start == scene.t[0]
    assert first["/world/spacecraft"] == start and first["/body/sun"] == start
    assert "/plots/omega/truth" in first and "/plots/field/samples" in first


def test_layout_is_the_active_blueprint(tmp_path):
    """Rerun's own `rerun rrd print`: the blueprint is made active (a viewer opening the file,
    or `rerun --serve-web` streaming it, otherwise shows its heuristic grid instead)."""
    import subprocess
    import sys
    from pathlib import Path

    path = write_rrd(example_scene(31, 60.0), tmp_path / "x.rrd")
    rerun = Path(sys.executable).with_name("rerun")
    printed = subprocess.run(
        [str(rerun), "rrd", "print", str(path)], capture_output=True, text=True, check=True
    ).stdout
    commands = [ln for ln in printed.splitlines() if "BlueprintActivationCommand" in ln]
    assert len(commands) == 1 and "make_active: true" in commands[0], commands
