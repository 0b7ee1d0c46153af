"""The default Rerun layout, grouped like the paper's figures (docs/method.md §9).

Left: the Earth view (inertial frame, km; the camera looks at the spacecraft at the first grid
point from outside the orbit, close enough for the box to be seen) beside the body-centred view
(the spacecraft in its own axes with the measured and model field, the Sun and the velocity
directions, arrows of about the axes' length), over one plot each for γ − trend, δ′ (or δ) and
β. Right: tabs of time-series plots — attitude (ω with gyro and truth, attitude error and
±1σ), the magnetometer fit (h − Δ as points, ĥ as lines, residuals, and the magnetorquer
currents when the flight has them), the parameters p/ε and
the biases Δ, the microacceleration (ω̇ and b at each point) and the environment (e, b_a, Sun).

Every plot with more than one series shows its legend (colours: component 1 red, 2 green,
3 blue; ±1σ light, truth and gyro dark; docs/viewer.md). The y-range of a plot is a robust
range of its data (:func:`y_range`: isolated spikes left out), for the filter's state after the
first :data:`STARTUP_S` seconds, so the start-up transient does not squash the rest
(double-click a plot to see everything).
"""

from __future__ import annotations

import numpy as np
import rerun.blueprint as rrb

from estimator.astro.frames import rotation_z
from estimator.astro.timescale import seconds_since, unix_ns
from replay.viz.scene import STARTUP_S, ReplayScene, plot_angles, robust_range, truth_on_grid

#: height of the Earth view's camera above the spacecraft at the first grid point, km
CAMERA_HEIGHT_KM = 2500.0


def _whole_segment(scene: ReplayScene) -> rrb.TimeAxis:
    """Open every plot on the whole segment (a viewer otherwise opens a timestamp plot on about
    a minute around the time cursor)."""
    start, end = (int(x) for x in unix_ns(scene.t[[0, -1]]))
    return rrb.TimeAxis(
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(nanos=start),
            end=rrb.TimeRangeBoundary.absolute(nanos=end),
        ),
    )


Series = list[tuple[np.ndarray, np.ndarray]]
"""(times, values (N,) or (N, k)) of every series a plot shows."""


def y_range(scene: ReplayScene, series: Series, startup: bool = True) -> tuple[float, float] | None:
    """A robust y-range of the plot's data, with 5 % margins; None when there is none.

    With ``startup`` the data of the filter's start-up (``STARTUP_S`` or a tenth of the
    segment, whichever is shorter) are left out; of the rest, the range of
    :func:`replay.viz.scene.robust_range` (smooth data whole, isolated spikes cut)."""
    span = seconds_since(scene.t[-1], scene.t[0])
    skip = min(STARTUP_S, 0.1 * float(span)) if startup else -np.inf
    kept = []
    for t, values in series:
        v = np.asarray(values, float).reshape(len(t), -1)
        kept.append(v[seconds_since(t, scene.t[0]) >= skip].ravel())
    limits = robust_range(np.concatenate(kept) if kept else np.empty(0))
    if limits is None:
        return None
    lo, hi = limits
    pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1e-30) * 0.05
    return two_ticks(lo - pad, hi + pad)


def two_ticks(lo: float, hi: float) -> tuple[float, float]:
    """``lo..hi`` widened, where needed, to hold two multiples of the decade 10^⌊log₁₀(hi − lo)⌋
    (Rerun labels a plot's y-axis at such multiples only: a range of ±0.06 would show one
    label, "0"; widened to ±0.1 it shows three), with 2 % margins then."""
    step = 10.0 ** np.floor(np.log10(hi - lo))
    if np.floor(hi / step) - np.ceil(lo / step) >= 1:
        return lo, hi
    lo, hi = min(lo, np.floor(lo / step) * step), max(hi, np.ceil(hi / step) * step)
    pad = 0.02 * (hi - lo)
    return float(lo - pad), float(hi + pad)


def _plot(
    scene: ReplayScene,
    axis_x: rrb.TimeAxis,
    origin: str,
    name: str,
    series: Series,
    startup: bool = True,
) -> rrb.TimeSeriesView:
    """A plot of the entities under ``origin``: its legend when it has more than one series,
    the robust y-range of ``series`` (:func:`y_range`; ``startup``: without the start-up)."""
    entries = sum(1 if np.ndim(v) == 1 else np.shape(v)[1] for _, v in series)
    limits = y_range(scene, series, startup)
    return rrb.TimeSeriesView(
        origin=origin,
        name=name,
        plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=entries > 1),
        axis_x=axis_x,
        axis_y=None if limits is None else rrb.ScalarAxis(range=limits, zoom_lock=False),
    )


def _band(t: np.ndarray, x: np.ndarray, sigma: np.ndarray) -> Series:
    return [(t, x), (t, x + sigma), (t, x - sigma)]


def earth_camera(scene: ReplayScene) -> rrb.EyeControls3D:
    """The Earth view's camera at the first grid point: ``CAMERA_HEIGHT_KM`` above the
    spacecraft and a little behind it along the track, looking at it (the Earth behind)."""
    r_I = (rotation_z(-scene.gmst[0]) @ scene.r[0]) * 1e-3
    up = r_I / np.linalg.norm(r_I)
    track = rotation_z(-scene.gmst[0]) @ scene.v[0]
    track = track - (track @ up) * up
    track = track / (np.linalg.norm(track) or 1.0)
    position = r_I + CAMERA_HEIGHT_KM * up - 0.5 * CAMERA_HEIGHT_KM * track
    return rrb.EyeControls3D(
        kind=rrb.Eye3DKind.Orbital,
        position=position.tolist(),
        look_target=r_I.tolist(),
        eye_up=[0.0, 0.0, 1.0],
    )


def default_blueprint(scene: ReplayScene) -> rrb.Blueprint:
    """The layout for ``scene`` (one microacceleration plot per configured point)."""
    k = scene.k_name
    delta = "δ" if scene.orbital else "δ′"
    k_title = "p (m/kg)" if k == "p" else "ε (s⁻²)"
    axis_x = _whole_segment(scene)
    t, truth = scene.t, scene.truth
    deg = np.degrees

    omega: list[Series] = []
    for j in range(3):
        component = _band(t, scene.omega[:, j], scene.sig_omega[:, j])
        if scene.gyro is not None and scene.gyro_t is not None:
            component.append((scene.gyro_t, scene.gyro[:, j]))
        if truth is not None and truth.omega is not None:
            component.append((truth.t, truth.omega[:, j]))
        omega.append(component)
    error: Series = _band(t, np.zeros_like(scene.sig_theta), deg(scene.sig_theta))[1:]
    if truth is not None:
        on_grid = truth_on_grid(scene)
        error.append((t[on_grid.inside], deg(on_grid.attitude_error)))
    params: Series = _band(t, scene.k, scene.sig_k)
    bias: Series = _band(t, scene.bias, scene.sig_bias)
    ends = t[[0, -1]]
    if scene.k_lsq is not None:
        params.append((ends, np.tile(scene.k_lsq, (2, 1))))
    if scene.bias_lsq is not None:
        bias.append((ends, np.tile(scene.bias_lsq, (2, 1))))
    omega_dot: Series = [(t, scene.omega_dot)]
    if truth is not None and truth.omega_dot is not None:
        omega_dot.append((truth.t, truth.omega_dot))
    field: Series = [(t, scene.pseudo - scene.bias), (t, scene.model_field)]
    if scene.mag_body is not None and scene.mag_t is not None:
        field.append((scene.mag_t, scene.mag_body))
    torquer = []
    if scene.torquer is not None and scene.torquer_t is not None and len(scene.torquer_t):
        currents: Series = [(scene.torquer_t, scene.torquer)]
        title = "Magnetorquer currents (A)"
        torquer = [_plot(scene, axis_x, "plots/torquer", title, currents, startup=False)]
    angles = plot_angles(scene)
    unwrapped = np.stack([angles["gamma"], angles["delta_raw"], angles["delta_prime"]], -1)

    gyrostat = []
    if scene.gyrostat_q is not None and scene.sig_gyrostat_q is not None:
        q_band = _band(t, scene.gyrostat_q, scene.sig_gyrostat_q)
        gyrostat = [_plot(scene, axis_x, "plots/gyrostat_q", "q of model (2) (s⁻¹) ±1σ", q_band)]
    micro = []
    for point, b in scene.microaccel.items():
        sig = scene.sig_microaccel.get(point)
        b_series: Series = _band(t, b, sig) if sig is not None else [(t, b)]
        if truth is not None and point in truth.microaccel_mean:
            b_series.append((truth.t, truth.microaccel_mean[point]))
            b_series.append((truth.t, truth.microaccel[point]))
        title = f"Microacceleration b at {point} (m/s²)"
        micro.append(_plot(scene, axis_x, f"plots/microaccel/{point}", title, b_series))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial3DView(
                        origin="world",
                        name="Orbit, km: axes RGB, Sun yellow, v white",
                        background=[8, 10, 24],
                        line_grid=False,  # a ground grid means nothing around the Earth
                        eye_controls=earth_camera(scene),
                    ),
                    rrb.Spatial3DView(
                        origin="body",
                        name="Body axes: field h − Δ, ĥ, Sun, velocity",
                        background=[8, 10, 24],
                        line_grid=False,
                        eye_controls=rrb.EyeControls3D(
                            kind=rrb.Eye3DKind.Orbital,
                            position=[1.7, -2.1, 1.3],
                            look_target=[0.0, 0.0, 0.0],
                            eye_up=[0.0, 0.0, 1.0],
                        ),
                    ),
                    column_shares=[1, 1],
                ),
                rrb.Horizontal(  # side by side: tall enough for labelled unit ticks
                    *(
                        _plot(
                            scene,
                            axis_x,
                            f"plots/angles/{entity}",
                            title,
                            [(t, angles[key])],
                        )
                        for key, entity, title in (
                            ("gamma_detrended", "gamma", "γ − linear trend (deg)"),
                            ("delta", "delta", f"{delta} (deg)"),
                            ("beta", "beta", "β (deg)"),
                        )
                    ),
                ),
                row_shares=[3, 2],
            ),
            rrb.Tabs(
                rrb.Vertical(
                    *(
                        _plot(scene, axis_x, f"plots/omega/{j + 1}", title, omega[j])
                        for j, title in enumerate(
                            f"ω{j} (rad/s): estimate ±1σ, gyro, truth" for j in (1, 2, 3)
                        )
                    ),
                    _plot(
                        scene, axis_x, "plots/attitude_error", "Attitude error δθ (deg), ±1σ", error
                    ),
                    name="Attitude",
                ),
                rrb.Vertical(
                    _plot(
                        scene,
                        axis_x,
                        "plots/angles_unwrapped",
                        "γ, δ, δ′ unwrapped (deg)",
                        [(t, unwrapped)],
                        startup=False,
                    ),
                    name="Angles unwrapped",
                ),
                rrb.Vertical(
                    _plot(
                        scene,
                        axis_x,
                        "plots/field",
                        "Field: h − Δ (points), ĥ (lines), nT",
                        field,
                        startup=False,
                    ),
                    _plot(
                        scene,
                        axis_x,
                        "plots/residuals",
                        "Residuals h − ĥ − Δ (nT)",
                        [(t, scene.residuals)],
                        startup=False,
                    ),
                    *torquer,
                    name="Magnetometer fit",
                ),
                rrb.Vertical(
                    _plot(scene, axis_x, "plots/parameters", f"{k_title} ±1σ", params),
                    *gyrostat,
                    _plot(scene, axis_x, "plots/bias", "Δ (nT) ±1σ", bias),
                    name="Parameters",
                ),
                rrb.Vertical(
                    _plot(scene, axis_x, "plots/omega_dot", "ω̇ (s⁻²)", omega_dot),
                    *micro,
                    name="Microacceleration",
                ),
                rrb.Vertical(
                    _plot(
                        scene,
                        axis_x,
                        "plots/environment/e",
                        "e = r/|r| (body)",
                        [(t, scene.e)],
                        startup=False,
                    ),
                    _plot(
                        scene,
                        axis_x,
                        "plots/environment/ba",
                        "b_a = cρ|v|v (m/s², body)",
                        [(t, scene.ba)],
                        startup=False,
                    ),
                    _plot(
                        scene,
                        axis_x,
                        "plots/environment/sun",
                        "Sun direction s (body)",
                        [(t, scene.sun_body)],
                        startup=False,
                    ),
                    name="Environment",
                ),
                active_tab=0,
            ),
            column_shares=[1, 1],
        ),
        rrb.TimePanel(timeline="timestamp", expanded=True, play_state="paused"),
        rrb.SelectionPanel(expanded=False),
        collapse_panels=False,
    )
