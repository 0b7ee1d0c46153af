"""replay.viz.spline.cubic_spline against scipy.interpolate.CubicSpline (not-a-knot, its default):
the same spline, to rounding, on uniform and uneven knots, few and many, inside and beyond."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from replay.viz.spline import cubic_spline


@pytest.mark.parametrize("n", [2, 3, 4, 5, 9, 200, 9000])
def test_cubic_spline_against_scipy_on_uneven_knots(n: int) -> None:
    rng = np.random.default_rng(n)
    x = np.cumsum(rng.uniform(0.05, 3.0, n))
    y = rng.normal(0.0, 7e6, (n, 6))
    x_new = np.sort(rng.uniform(x[0] - 1.0, x[-1] + 1.0, 3 * n))  # a little beyond each end
    got = cubic_spline(x, y, x_new)
    want = CubicSpline(x, y, axis=0)(x_new)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-11 * np.max(np.abs(want)))


def test_cubic_spline_against_scipy_on_an_orbit() -> None:
    """A day of a circular orbit at 10 s, read between the knots (the use of ``replay rrd``)."""
    t = np.arange(8641) * 10.0
    r = 7e6 * np.column_stack([np.cos(1.1e-3 * t), np.sin(1.1e-3 * t), 0.1 * np.cos(2e-3 * t)])
    t_new = t[:-1] + 3.7
    got = cubic_spline(t, r, t_new)
    np.testing.assert_allclose(got, CubicSpline(t, r, axis=0)(t_new), rtol=0, atol=1e-6)  # m
    assert cubic_spline(t, r[:, 0], t_new).shape == (len(t_new),)


def test_cubic_spline_refuses_knots_out_of_order() -> None:
    with pytest.raises(ValueError, match="strictly increasing"):
        cubic_spline([0.0, 2.0, 1.0, 3.0], np.zeros(4), [0.5])
    with pytest.raises(ValueError, match="need ≥ 2"):
        cubic_spline([0.0], np.zeros(1), [0.5])
