"""The default Rerun layout, grouped like the paper's figures (method.md §8).

Left: the 3D view (inertial frame, km) over the angles γ, δ, δ′, β. Right: tabs of time-series
plots — attitude (ω with gyro and truth, attitude error and ±1σ), the magnetometer fit
(h − Δ as points, ĥ as lines, residuals), the parameters p/ε and the biases Δ, the
microacceleration (ω̇ and b at each point) and the environment (e, b_a, Sun).
"""

from __future__ import annotations

import rerun.blueprint as rrb

from estimator.astro.timescale import unix_ns
from replay.viz.scene import ReplayScene


def _plot(origin: str, name: str, axis_x: rrb.TimeAxis) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(
        origin=origin, name=name, plot_legend=rrb.Corner2D.LeftTop, axis_x=axis_x
    )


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


def default_blueprint(scene: ReplayScene) -> rrb.Blueprint:
    """The layout for ``scene`` (one microacceleration plot per configured point)."""
    k = scene.k_name
    delta = "δ" if scene.model == "orbital" else "δ′"
    k_title = "p (m/kg)" if k == "p" else "ε (s⁻²)"
    axis_x = _whole_segment(scene)
    gyrostat = (
        [_plot("plots/gyrostat_q", "q of model (2) (s⁻¹) ±1σ", axis_x)]
        if scene.gyrostat_q is not None
        else []
    )
    micro = [
        _plot(f"plots/microaccel/{point}", f"Microacceleration b at {point} (m/s²)", axis_x)
        for point in scene.microaccel
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(
                    origin="world",
                    name="Orbit and attitude (inertial, km)",
                    background=[8, 10, 24],
                    line_grid=False,  # a ground grid means nothing around the Earth
                ),
                _plot("plots/angles", f"Angles γ − trend, {delta}, β (deg)", axis_x),
                row_shares=[3, 2],
            ),
            rrb.Tabs(
                rrb.Vertical(
                    _plot("plots/omega", "ω (rad/s): estimate ±1σ, gyro, truth", axis_x),
                    _plot("plots/attitude_error", "Attitude error δθ (deg), ±1σ", axis_x),
                    _plot("plots/angles_unwrapped", "γ, δ, δ′ unwrapped (deg)", axis_x),
                    name="Attitude",
                ),
                rrb.Vertical(
                    _plot("plots/field", "Field: h − Δ (points), ĥ (lines), nT", axis_x),
                    _plot("plots/residuals", "Residuals h − ĥ − Δ (nT)", axis_x),
                    name="Magnetometer fit",
                ),
                rrb.Vertical(
                    _plot("plots/parameters", f"{k_title} ±1σ", axis_x),
                    *gyrostat,
                    _plot("plots/bias", "Δ (nT) ±1σ", axis_x),
                    name="Parameters",
                ),
                rrb.Vertical(
                    _plot("plots/omega_dot", "ω̇ (s⁻²)", axis_x),
                    *micro,
                    name="Microacceleration",
                ),
                rrb.Vertical(
                    _plot("plots/environment/e", "e = r/|r| (body)", axis_x),
                    _plot("plots/environment/ba", "b_a = cρ|v|v (m/s², body)", axis_x),
                    _plot("plots/environment/sun", "Sun direction s (body)", axis_x),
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
