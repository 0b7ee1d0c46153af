"""The default Rerun layout, grouped like the paper's figures (method.md §8).

Left: the 3D view (inertial frame, km) over the angles γ, δ, δ′, β. Right: tabs of time-series
plots — attitude (ω with gyro and truth, attitude error and ±1σ), the magnetometer fit
(h − Δ as points, ĥ as lines, residuals), the parameters p/ε and the biases Δ, the
microacceleration (ω̇ and b at each point) and the environment (e, b_a, Sun).
"""

from __future__ import annotations

import rerun.blueprint as rrb

from .scene import ReplayScene


def _plot(origin: str, name: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=rrb.Corner2D.LeftTop)


def default_blueprint(scene: ReplayScene) -> rrb.Blueprint:
    """The layout for ``scene`` (one microacceleration plot per configured point)."""
    k = scene.k_name
    delta = "δ" if scene.model == "orbital" else "δ′"
    k_title = "p (m/kg)" if k == "p" else "ε (s⁻²)"
    micro = [
        _plot(f"plots/microaccel/{point}", f"Microacceleration b at {point} (m/s²)")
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
                _plot("plots/angles", f"Angles γ − trend, {delta}, β (deg)"),
                row_shares=[3, 2],
            ),
            rrb.Tabs(
                rrb.Vertical(
                    _plot("plots/omega", "ω (rad/s): estimate ±1σ, gyro, truth"),
                    _plot("plots/attitude_error", "Attitude error δθ (deg), ±1σ"),
                    _plot("plots/angles_unwrapped", "γ, δ, δ′ unwrapped (deg)"),
                    name="Attitude",
                ),
                rrb.Vertical(
                    _plot("plots/field", "Field: h − Δ (points), ĥ (lines), nT"),
                    _plot("plots/residuals", "Residuals h − ĥ − Δ (nT)"),
                    name="Magnetometer fit",
                ),
                rrb.Vertical(
                    _plot("plots/parameters", f"{k_title} ±1σ"),
                    _plot("plots/bias", "Δ (nT) ±1σ"),
                    name="Parameters",
                ),
                rrb.Vertical(
                    _plot("plots/omega_dot", "ω̇ (s⁻²)"),
                    *micro,
                    name="Microacceleration",
                ),
                rrb.Vertical(
                    _plot("plots/environment/e", "e = r/|r| (body)"),
                    _plot("plots/environment/ba", "b_a = cρ|v|v (m/s², body)"),
                    _plot("plots/environment/sun", "Sun direction s (body)"),
                    name="Environment",
                ),
                active_tab=0,
            ),
            column_shares=[1, 1],
        ),
        rrb.TimePanel(timeline="timestamp", expanded=True),
        rrb.SelectionPanel(expanded=False),
        collapse_panels=False,
    )
