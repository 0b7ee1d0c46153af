"""Log a :class:`replay.viz.scene.ReplayScene` to a Rerun recording, column by column.

Every time-varying quantity goes through ``send_columns`` on the ``timestamp`` timeline
(UTC, ``datetime64[ns]``); only the fixed geometry and the series styles are logged once as
static data. The 3D scene is in the inertial frame of date (Greenwich turned back by GMST:
``r_I = R_z(−GMST) r_G``), in km. Entity tree: docs/viewer.md.
"""

from __future__ import annotations

import hashlib
import uuid
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import rerun as rr

from estimator.astro.constants import R_EARTH
from estimator.astro.frames import (
    inertial_velocity,
    matrix_to_quat,
    quat_to_matrix,
    rotation_z,
)
from estimator.astro.timescale import gmst, seconds_since
from replay.atomic import atomic_file
from replay.viz.blueprint import default_blueprint
from replay.viz.scene import (
    GAP_FACTOR,
    ReplayScene,
    gap_breaks,
    plot_angles,
    runs,
    truth_on_grid,
)

if TYPE_CHECKING:
    import pyarrow as pa

TIMELINE = "timestamp"
APPLICATION_ID = "flight-replay"
KM = 1e-3
BOX_HALF_SIZE_KM = 150.0
AXIS_LENGTH_KM = 450.0
FIELD_KM_PER_NT = 0.02
SUN_LENGTH_KM = 1500.0
VELOCITY_LENGTH_KM = 1000.0

RGB = np.array([[230, 60, 60], [60, 180, 75], [70, 110, 230]], dtype=np.uint8)
LIGHT = np.array([[245, 170, 170], [160, 220, 170], [170, 190, 245]], dtype=np.uint8)
DARK = np.array([[140, 20, 20], [20, 100, 40], [20, 40, 140]], dtype=np.uint8)
AXES = ("1", "2", "3")
#: colours of the magnetorquer coils of ``plots/torquer``, in the order of ``/torquer``'s
#: columns (repeated beyond six coils)
COIL_COLORS = np.array(
    [[230, 60, 60], [60, 180, 75], [70, 110, 230], [240, 150, 40], [150, 60, 200], [40, 190, 190]],
    dtype=np.uint8,
)
#: a coil's current is held between its samples, taken at the magnetometer's irregular times
#: (1–12 s apart in the simulated flights): its line breaks only at a real telemetry gap
TORQUER_GAP_FACTOR = 10.0
#: the entities of the angle plots under ``plots/angles``
ANGLE_PLOTS = {"gamma_detrended": "gamma", "delta": "delta", "beta": "beta"}


def _time(t: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(TIMELINE, timestamp=np.asarray(t, dtype="datetime64[ns]"))]


def _to_inertial(gmst: np.ndarray, x_G: np.ndarray) -> np.ndarray:
    """Greenwich components → inertial-of-date components: R_z(−GMST) x."""
    return np.einsum("nij,nj->ni", rotation_z(-gmst), x_G)


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.roll(q_wxyz, -1, axis=-1))


def _scalars(
    rec: rr.RecordingStream,
    path: str,
    t: np.ndarray,
    values: np.ndarray,
    names: list[str],
    colors: np.ndarray,
    *,
    points: bool = False,
    width: float = 1.5,
    step: bool = False,
    gap_factor: float = GAP_FACTOR,
) -> None:
    """One entity = one group of series sharing a time axis (static style, columnar data).
    Lines are broken at the data gaps of ``t`` (:func:`replay.viz.scene.gap_breaks`, steps
    over ``gap_factor`` × the median): a ``Clear`` there, which Rerun's plots draw as a break,
    not a line across the gap."""
    values = np.asarray(values, dtype=float)
    if values.ndim == 1:
        values = values[:, None]
    style: rr.SeriesPoints | rr.SeriesLines
    if points:
        style = rr.SeriesPoints(names=names, colors=colors, markers="circle", marker_sizes=1.5)
    else:
        style = rr.SeriesLines(
            names=names,
            colors=colors,
            widths=width,
            interpolation_mode="StepAfter" if step else None,
        )
    rec.log(path, style, static=True)
    rec.send_columns(path, indexes=_time(t), columns=rr.Scalars.columns(scalars=values))
    breaks = gap_breaks(t, gap_factor)
    if not points and breaks.size:
        clears = rr.Clear.columns(is_recursive=[False] * breaks.size)
        rec.send_columns(path, indexes=_time(breaks), columns=clears)


def _band(
    rec: rr.RecordingStream,
    path: str,
    t: np.ndarray,
    x: np.ndarray,
    sigma: np.ndarray,
    label: str,
    *,
    step: bool = False,
) -> None:
    """x ± 1σ as thin light lines next to the estimate at ``path`` (both named ``label_i ±1σ``)."""
    for sign, suffix in ((1.0, "plus_sigma"), (-1.0, "minus_sigma")):
        names = [f"{label}{i} ±1σ" for i in AXES]
        _scalars(rec, f"{path}/{suffix}", t, x + sign * sigma, names, LIGHT, width=0.8, step=step)


def _log_world(rec: rr.RecordingStream, scene: ReplayScene) -> None:
    t = scene.t
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # The Earth: sphere, equator and prime meridian in Greenwich axes, turned by GMST.
    radius = R_EARTH * KM
    rec.log(
        "world/earth/globe",
        rr.Ellipsoids3D(half_sizes=[radius] * 3, colors=[40, 90, 160], fill_mode="Solid"),
        static=True,
    )
    a = np.linspace(0.0, 2 * np.pi, 181)
    lift = 1.002 * radius
    equator = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=-1) * lift
    meridian_angle = np.linspace(-np.pi / 2, np.pi / 2, 91)
    meridian = (
        np.stack(
            [np.cos(meridian_angle), np.zeros_like(meridian_angle), np.sin(meridian_angle)], -1
        )
        * lift
    )
    rec.log("world/earth/equator", rr.LineStrips3D([equator], colors=[250, 220, 80]), static=True)
    rec.log(
        "world/earth/prime_meridian",
        rr.LineStrips3D([meridian], colors=[250, 120, 40]),
        static=True,
    )
    earth_q = _xyzw(matrix_to_quat(rotation_z(-scene.gmst)))
    rec.send_columns(
        "world/earth", indexes=_time(t), columns=rr.Transform3D.columns(quaternion=earth_q)
    )

    # The segment's orbit and the spacecraft posed by the inertial attitude R_z(−GMST)·g.
    r_I = _to_inertial(scene.gmst, scene.r) * KM
    strips = [r_I[run] for run in runs(t)]  # one strip per stretch between data gaps
    rec.log("world/orbit", rr.LineStrips3D(strips, colors=[200, 200, 200], radii=8.0), static=True)
    g_I = rotation_z(-scene.gmst) @ quat_to_matrix(scene.q)
    rec.send_columns(
        "world/spacecraft",
        indexes=_time(t),
        columns=rr.Transform3D.columns(translation=r_I, quaternion=_xyzw(matrix_to_quat(g_I))),
    )
    rec.log(
        "world/spacecraft/box",
        rr.Boxes3D(half_sizes=[BOX_HALF_SIZE_KM] * 3, colors=[220, 220, 220], fill_mode="Solid"),
        static=True,
    )
    rec.log(
        "world/spacecraft/axes",
        rr.Arrows3D(vectors=np.eye(3) * AXIS_LENGTH_KM, colors=RGB),  # unlabelled: red, green, blue
        static=True,
    )
    # Field vectors in body axes, attached to the spacecraft.
    measured = (scene.pseudo - scene.bias) * FIELD_KM_PER_NT
    for path, vectors, color in (
        ("world/spacecraft/field/measured", measured, [255, 0, 255]),
        ("world/spacecraft/field/model", scene.model_field * FIELD_KM_PER_NT, [0, 220, 220]),
    ):
        rec.log(path, rr.Arrows3D.from_fields(colors=[color], radii=6.0), static=True)
        rec.send_columns(path, indexes=_time(t), columns=rr.Arrows3D.columns(vectors=vectors))

    # Sun and velocity directions from the spacecraft, inertial axes.
    sun = _to_inertial(scene.gmst, scene.sun_g) * SUN_LENGTH_KM
    v_I = _to_inertial(scene.gmst, inertial_velocity(scene.r, scene.v))
    v_I = v_I / np.linalg.norm(v_I, axis=1, keepdims=True) * VELOCITY_LENGTH_KM
    for path, vectors, color in (
        ("world/sun", sun, [255, 200, 0]),
        ("world/velocity", v_I, [255, 255, 255]),
    ):
        rec.log(path, rr.Arrows3D.from_fields(colors=[color]), static=True)
        rec.send_columns(
            path, indexes=_time(t), columns=rr.Arrows3D.columns(vectors=vectors, origins=r_I)
        )

    if scene.truth is not None:
        truth = scene.truth
        g_truth = quat_to_matrix(truth.q)
        r_truth = interpolate_grid(scene, truth.t)
        q_truth_I = matrix_to_quat(rotation_z(-gmst(truth.t)) @ g_truth)
        rec.send_columns(
            "world/truth",
            indexes=_time(truth.t),
            columns=rr.Transform3D.columns(translation=r_truth * KM, quaternion=_xyzw(q_truth_I)),
        )
        rec.log(
            "world/truth/axes",
            rr.Arrows3D(vectors=np.eye(3) * AXIS_LENGTH_KM * 1.2, colors=LIGHT, radii=3.0),
            static=True,
        )


#: body-centred view: entity → (colour, label or None, length in units of the body axes (1)).
#: The lengths differ so that labels at the tips stay apart when two directions meet; h − Δ
#: lies on ĥ (a good fit), so only ĥ is labelled.
BODY_ARROWS: dict[str, tuple[list[int], str | None, float]] = {
    "field/measured": ([255, 0, 255], None, 0.85),
    "field/model": ([0, 220, 220], "ĥ", 0.85),
    "sun": ([255, 200, 0], "Sun", 0.6),
    "velocity": ([255, 255, 255], "v", 0.4),
}


def body_vectors(scene: ReplayScene) -> dict[str, np.ndarray]:
    """The arrows of the body-centred view, body axes, in units of the body axes' length
    (:data:`BODY_ARROWS`): the field (h − Δ and ĥ) divided by the segment's largest |ĥ|, the
    unit Sun direction and the unit inertial velocity direction, each times its length."""
    scale = float(np.max(np.linalg.norm(scene.model_field, axis=1))) or 1.0
    g = quat_to_matrix(scene.q)
    v = np.einsum("nji,nj->ni", g, inertial_velocity(scene.r, scene.v))  # gᵀ v: body axes
    unit = {
        "field/measured": (scene.pseudo - scene.bias) / scale,
        "field/model": scene.model_field / scale,
        "sun": scene.sun_body / np.linalg.norm(scene.sun_body, axis=1, keepdims=True),
        "velocity": v / np.linalg.norm(v, axis=1, keepdims=True),
    }
    return {name: x * BODY_ARROWS[name][2] for name, x in unit.items()}


BODY_BOX_HALF_SIZE = 0.1  # small: the short Sun and v arrows and their labels stay in sight


def _log_body(rec: rr.RecordingStream, scene: ReplayScene) -> None:
    """The body-centred 3D view (``body``): the spacecraft at rest in its own axes, with the
    measured and model field, the Sun and the velocity directions turning around it."""
    rec.log("body", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(
        "body/spacecraft",
        rr.Boxes3D(half_sizes=[BODY_BOX_HALF_SIZE] * 3, colors=[200, 200, 200], fill_mode="Solid"),
        static=True,
    )
    rec.log("body/axes", rr.Arrows3D(vectors=np.eye(3), colors=RGB, radii=0.012), static=True)
    vectors = body_vectors(scene)
    for name, x in vectors.items():
        path = f"body/{name}"
        rec.log(
            path, rr.Arrows3D.from_fields(colors=[BODY_ARROWS[name][0]], radii=0.02), static=True
        )
        rec.send_columns(path, indexes=_time(scene.t), columns=rr.Arrows3D.columns(vectors=x))
    # Labels just beyond the tips (an arrow's own label sits at its middle, on the others)
    names, colors, tips = body_labels(vectors)
    rec.log(
        "body/labels",
        rr.Points3D.from_fields(labels=names, colors=colors, radii=0.005, show_labels=True),
        static=True,
    )
    columns = rr.Points3D.columns(positions=tips.reshape(-1, 3)).partition([len(names)] * len(tips))
    rec.send_columns("body/labels", indexes=_time(scene.t), columns=columns)


#: how far beyond an arrow's tip its label sits, in units of the arrow's length
LABEL_BEYOND_TIP = 0.12
#: share of its arrow's colour in a label's text colour (the rest white)
LABEL_TINT = 0.35


def body_labels(vectors: dict[str, np.ndarray]) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The labels of the body-centred view: names, colours (k, 3) and positions (N, k, 3) just
    beyond the tips of the body axes x1 x2 x3 and of the labelled arrows of
    :data:`BODY_ARROWS`."""
    n = len(next(iter(vectors.values())))
    names, colors = ["x1", "x2", "x3"], [*RGB]
    tips = [np.broadcast_to(axis, (n, 3)) for axis in np.eye(3)]
    for name, x in vectors.items():
        color, label, _ = BODY_ARROWS[name]
        if label is not None:
            names.append(label)
            colors.append(np.array(color, dtype=np.uint8))
            tips.append(x)
    positions = np.stack(tips, axis=1) * (1.0 + LABEL_BEYOND_TIP)
    # the text takes the colour: lightened towards white, legible on the label's grey box
    light = 255 - LABEL_TINT * (255 - np.array(colors, dtype=float))
    return names, light.astype(np.uint8), positions


def interpolate_grid(scene: ReplayScene, t: np.ndarray) -> np.ndarray:
    """Inertial position (m) at times t, linear in the inertial frame between grid points."""
    s, s_grid = seconds_since(t, scene.t[0]), seconds_since(scene.t, scene.t[0])
    r_I = _to_inertial(scene.gmst, scene.r)
    return np.stack([np.interp(s, s_grid, r_I[:, j]) for j in range(3)], axis=-1)


def _log_plots(rec: rr.RecordingStream, scene: ReplayScene) -> None:
    t = scene.t
    deg = np.degrees
    # the paper's figure, one plot per angle (their ranges differ by tens of degrees):
    # γ without its linear trend, δ′ (δ for the orbital orientation), β; unwrapped per stretch
    angles = plot_angles(scene)
    for key, name, color in (
        ("gamma_detrended", "γ − trend", RGB[0]),
        ("delta", "δ" if scene.orbital else "δ′", RGB[1]),
        ("beta", "β", RGB[2]),
    ):
        _scalars(rec, f"plots/angles/{ANGLE_PLOTS[key]}", t, angles[key], [name], color[None])
    _scalars(
        rec,
        "plots/angles_unwrapped/estimate",
        t,
        np.stack([angles["gamma"], angles["delta_raw"], angles["delta_prime"]], axis=-1),
        ["γ", "δ", "δ′"],
        np.array([[230, 60, 60], [60, 180, 75], [150, 60, 200]], np.uint8),
    )

    # Attitude uncertainty (body-frame rotation vector, deg) and the error against the truth.
    sig = deg(scene.sig_theta)
    _band(rec, "plots/attitude_error", t, np.zeros_like(sig), sig, "δθ")

    # ω one plot per component (a spin about one axis would flatten the other two)
    for j, i in enumerate(AXES):
        path, w, sig_w = f"plots/omega/{i}", scene.omega[:, j], scene.sig_omega[:, j]
        _scalars(rec, f"{path}/estimate", t, w, [f"ω{i}"], RGB[j : j + 1])
        for sign, suffix in ((1.0, "plus_sigma"), (-1.0, "minus_sigma")):
            _scalars(rec, f"{path}/{suffix}", t, w + sign * sig_w, [f"ω{i} ±1σ"], LIGHT[j : j + 1],
                     width=0.8)  # fmt: skip
        if scene.gyro is not None and scene.gyro_t is not None:
            _scalars(rec, f"{path}/gyro", scene.gyro_t, scene.gyro[:, j], [f"gyro ω{i}"],
                     DARK[j : j + 1], points=True)  # fmt: skip

    measured = scene.pseudo - scene.bias
    _scalars(
        rec, "plots/field/measured", t, measured, [f"h{i} − Δ{i}" for i in AXES], RGB, points=True
    )
    _scalars(rec, "plots/field/model", t, scene.model_field, [f"ĥ{i}" for i in AXES], DARK)
    if scene.mag_body is not None and scene.mag_t is not None:
        s, s_mag = seconds_since(t, t[0]), seconds_since(scene.mag_t, t[0])
        bias = np.stack([np.interp(s_mag, s, scene.bias[:, j]) for j in range(3)], -1)
        _scalars(
            rec,
            "plots/field/samples",
            scene.mag_t,
            scene.mag_body - bias,
            [f"sample{i} − Δ{i}" for i in AXES],
            LIGHT,
            points=True,
        )
    _scalars(
        rec,
        "plots/residuals",
        t,
        scene.residuals,
        [f"h{i} − ĥ{i} − Δ{i}" for i in AXES],
        RGB,
        points=True,
    )

    if scene.torquer is not None and scene.torquer_t is not None and len(scene.torquer_t):
        colors = COIL_COLORS[np.arange(len(scene.coils)) % len(COIL_COLORS)]
        _scalars(rec, "plots/torquer", scene.torquer_t, scene.torquer, list(scene.coils), colors,
                 step=True, gap_factor=TORQUER_GAP_FACTOR)  # fmt: skip

    k = scene.k_name
    _scalars(
        rec, "plots/parameters/estimate", t, scene.k, [f"{k}{i}" for i in AXES], RGB, step=True
    )
    _band(rec, "plots/parameters", t, scene.k, scene.sig_k, k, step=True)
    if scene.gyrostat_q is not None and scene.sig_gyrostat_q is not None:
        q = scene.gyrostat_q
        _scalars(rec, "plots/gyrostat_q/estimate", t, q, [f"q{i}" for i in AXES], RGB, step=True)
        _band(rec, "plots/gyrostat_q", t, q, scene.sig_gyrostat_q, "q", step=True)
    ends = t[[0, -1]]
    if scene.k_lsq is not None:
        _scalars(
            rec,
            "plots/parameters/lsq",
            ends,
            np.tile(scene.k_lsq, (2, 1)),
            [f"{k}{i} (7)" for i in AXES],
            DARK,
            width=1.0,
        )
    if scene.bias_lsq is not None:
        _scalars(
            rec,
            "plots/bias/lsq",
            ends,
            np.tile(scene.bias_lsq, (2, 1)),
            [f"Δ{i} (7)" for i in AXES],
            DARK,
            width=1.0,
        )
    _scalars(rec, "plots/bias/estimate", t, scene.bias, [f"Δ{i}" for i in AXES], RGB, step=True)
    _band(rec, "plots/bias", t, scene.bias, scene.sig_bias, "Δ", step=True)

    _scalars(rec, "plots/omega_dot/estimate", t, scene.omega_dot, [f"ω̇{i}" for i in AXES], RGB)
    _scalars(rec, "plots/environment/e", t, scene.e, [f"e{i}" for i in AXES], RGB)
    _scalars(rec, "plots/environment/ba", t, scene.ba, [f"b_a{i}" for i in AXES], RGB)
    _scalars(rec, "plots/environment/sun", t, scene.sun_body, [f"s{i}" for i in AXES], RGB)
    for point, b in scene.microaccel.items():
        _scalars(rec, f"plots/microaccel/{point}/estimate", t, b, [f"b{i}" for i in AXES], RGB)
        if point in scene.sig_microaccel:
            _band(rec, f"plots/microaccel/{point}", t, b, scene.sig_microaccel[point], "b")

    if scene.truth is not None:
        _log_truth(rec, scene)


def _log_truth(rec: rr.RecordingStream, scene: ReplayScene) -> None:
    truth = scene.truth
    assert truth is not None
    t = scene.t
    # a truth file without these columns overlays what it has
    if truth.omega is not None:
        for j, i in enumerate(AXES):
            _scalars(rec, f"plots/omega/{i}/truth", truth.t, truth.omega[:, j], [f"true ω{i}"],
                     DARK[j : j + 1], width=1.0)  # fmt: skip
    if truth.omega_dot is not None:
        names = [f"true ω̇{i}" for i in AXES]
        _scalars(rec, "plots/omega_dot/truth", truth.t, truth.omega_dot, names, DARK, width=1.0)
    on_grid = truth_on_grid(scene)
    _scalars(
        rec,
        "plots/attitude_error/truth",
        t[on_grid.inside],
        np.degrees(on_grid.attitude_error),
        [f"δθ{i}" for i in AXES],
        RGB,
    )
    for point, b in truth.microaccel.items():
        _scalars(
            rec,
            f"plots/microaccel/{point}/truth",
            truth.t,
            b,
            [f"true b{i}" for i in AXES],
            LIGHT,
            width=0.8,
        )
    for point, b in truth.microaccel_mean.items():
        _scalars(
            rec,
            f"plots/microaccel/{point}/truth_mean",
            truth.t,
            b,
            [f"true b{i} (200 s mean)" for i in AXES],
            DARK,
        )


def clip_to_grid(scene: ReplayScene) -> ReplayScene:
    """The scene with its overlays (truth, gyro, magnetometer and torquer samples) cut to the
    estimate grid's span, so that the timeline starts at the first grid point: the spacecraft
    and its vectors are there at the first frame."""
    lo, hi = scene.t[0], scene.t[-1]

    def inside(t: np.ndarray) -> np.ndarray:
        return (t >= lo) & (t <= hi)

    changes: dict[str, Any] = {}
    for t_name, x_name in (("gyro_t", "gyro"), ("mag_t", "mag_body"), ("torquer_t", "torquer")):
        t = getattr(scene, t_name)
        if t is not None:
            k = inside(t)
            changes |= {t_name: t[k], x_name: getattr(scene, x_name)[k]}
    truth = scene.truth
    if truth is not None:
        k = inside(truth.t)
        changes["truth"] = replace(
            truth,
            t=truth.t[k],
            q=truth.q[k],
            omega=None if truth.omega is None else truth.omega[k],
            omega_dot=None if truth.omega_dot is None else truth.omega_dot[k],
            microaccel={p: b[k] for p, b in truth.microaccel.items()},
            microaccel_mean={p: b[k] for p, b in truth.microaccel_mean.items()},
        )
    return replace(scene, **changes)


def log_scene(rec: rr.RecordingStream, scene: ReplayScene) -> None:
    """Log the whole scene (3D world and plots) to ``rec``, on the estimate grid's span."""
    scene.check()
    scene = clip_to_grid(scene)
    _log_world(rec, scene)
    _log_body(rec, scene)
    _log_plots(rec, scene)


def recording_id(scene: ReplayScene) -> str:
    """A recording id fixed by the content (same flight → same id, so files compare equal)."""
    digest = hashlib.sha256()
    for arr in (scene.t.view("int64"), scene.q, scene.r):
        digest.update(np.ascontiguousarray(arr).tobytes())
    return str(uuid.UUID(bytes=digest.digest()[:16]))


def new_recording(scene: ReplayScene) -> rr.RecordingStream:
    """A recording with a content-derived id and no ``log_time`` timeline (deterministic)."""
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id(scene))
    rr.set_log_time_enabled(False, recording=rec)
    return rec


def check_rrd(path: Path) -> None:
    """Read the .rrd back with Rerun's own reader to its end (a check for
    :func:`replay.atomic.atomic_file`); ``ValueError`` if it is cut or empty."""
    from rerun.chunk import RrdReader

    try:
        chunks = sum(1 for _ in RrdReader(path).stream())
    except Exception as exc:  # Rerun's decoder errors on a damaged file vary
        raise ValueError(f"{path}: cannot be read back ({exc})") from exc
    if chunks == 0:
        raise ValueError(f"{path}: no data was written")


def write_rrd(scene: ReplayScene, path: str | Path, force: bool = False) -> Path:
    """Write the scene and its default blueprint to ``path`` atomically
    (:func:`replay.atomic.atomic_file`, read back before it is published)."""
    path = Path(path)
    rec = new_recording(scene)
    stream = rec.binary_stream()  # type: ignore[misc]  # Rerun's own file sink hangs when a write fails (disk full)
    # active: a viewer opening the file (or the --web server streaming it) shows this layout,
    # not its own heuristic one
    rec.send_blueprint(default_blueprint(scene), make_active=True, make_default=True)
    rec.flush()  # the blueprint before the data: the same bytes order on every run
    log_scene(rec, scene)
    data = stream.read(flush=True) or b""
    rec.disconnect()
    with atomic_file(path, force=force, verify=check_rrd) as out:
        out.file.write(data)
    return path


def write_series_rrd(table: pa.Table, path: str | Path, title: str, force: bool = False) -> Path:
    """Write the difference series of ``replay score``/``replay compare`` (a ``pyarrow.Table``
    with a ``time`` column, units in the field metadata) to an .rrd under the entity ``title``,
    one plot per quantity: columns ``name1..3`` share a plot, any other column has its own.
    Atomic and no-clobber unless ``force`` (:func:`replay.atomic.atomic_file`)."""
    import rerun.blueprint as rrb

    path = Path(path)
    t = table.column("time").to_numpy().astype("datetime64[ns]")
    names = table.column_names[1:]
    groups: dict[str, list[str]] = {}
    for name in names:
        stem = name[:-1] if name[-1:] in AXES and f"{name[:-1]}1" in names else name
        groups.setdefault(stem, []).append(name)
    digest = hashlib.sha256(np.ascontiguousarray(t.view("int64")).tobytes())
    digest.update(title.encode())
    rec = rr.RecordingStream(
        APPLICATION_ID, recording_id=str(uuid.UUID(bytes=digest.digest()[:16]))
    )
    rr.set_log_time_enabled(False, recording=rec)
    views = []
    for stem, members in groups.items():
        unit = (table.schema.field(members[0]).metadata or {}).get(b"unit", b"").decode()
        views.append(
            rrb.TimeSeriesView(
                origin=f"{title}/{stem}",
                name=f"{stem} ({unit})" if unit and unit != "1" else stem,
                plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=len(members) > 1),
            )
        )
    stream = rec.binary_stream()  # type: ignore[misc]  # (Rerun's stub types it as static)
    blueprint = rrb.Blueprint(rrb.Vertical(*views), collapse_panels=True)
    rec.send_blueprint(blueprint, make_active=True, make_default=True)
    rec.flush()
    for (stem, members), colors in zip(groups.items(), _palette(groups), strict=True):
        values = np.column_stack([table.column(n).to_numpy() for n in members])
        _scalars(rec, f"{title}/{stem}", t, values, members, colors)
    data = stream.read(flush=True) or b""
    rec.disconnect()
    with atomic_file(path, force=force, verify=check_rrd) as out:
        out.file.write(data)
    return path


def _palette(groups: dict[str, list[str]]) -> list[np.ndarray]:
    """Red, green, blue for the three components of a group; a single series in grey."""
    single = np.array([[200, 200, 200]], dtype=np.uint8)
    return [RGB[: len(m)] if len(m) > 1 else single for m in groups.values()]
