"""The simulator's magnetic momentum unloading (``Wheels.unloading_s``) against the
cross-product law worked by hand, and a flight's wheel momentum with and without it."""

import dataclasses

import numpy as np

from replay.commands.simulate import orbit_file
from simulator import scenarios
from simulator.simulate import _unloading, run

AXES = np.eye(3)
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def test_unloading_torque_is_the_part_of_the_wanted_torque_normal_to_the_field():
    # body = TEME = Greenwich (q = 1, θ = 0); b along z: T_m = τ* − (τ*·ẑ) ẑ, τ* = −k h
    k, b = 1e-3, np.array([0.0, 0.0, 3e-5])
    torque = _unloading(IDENTITY, np.array([1.0, 2.0, 3.0]), AXES, 0.0, b, k, 1e6)
    np.testing.assert_allclose(torque, [-1e-3, -2e-3, 0.0], rtol=1e-12, atol=1e-18)
    # field in the x–y plane, 45°: the part of τ* = −k (1, 0, 0) normal to b is −k/2 (1, −1, 0)
    b = np.array([2e-5, 2e-5, 0.0])
    torque = _unloading(IDENTITY, np.array([1.0, 0.0, 0.0]), AXES, 0.0, b, k, 1e6)
    np.testing.assert_allclose(torque, [-5e-4, 5e-4, 0.0], rtol=1e-12, atol=1e-18)
    # the dipole |m| = |b × τ*| / |b|² = 1e-3 / 3e-5 ≈ 33 A·m² capped at 10: torque × 0.3
    b = np.array([0.0, 0.0, 3e-5])
    capped = _unloading(IDENTITY, np.array([1.0, 0.0, 0.0]), AXES, 0.0, b, k, 10.0)
    np.testing.assert_allclose(capped, [-10 * 3e-5, 0.0, 0.0], rtol=1e-12)
    assert not np.any(_unloading(IDENTITY, np.ones(3), AXES, 0.0, b, 0.0, 10.0))  # k = 0: off


def test_unloading_keeps_the_wheel_momentum_bounded():
    """foton-orbital for 6 h: without unloading the wheels take up the secular aerodynamic
    torque (measured 5.2 N·m·s on wheel 3); with a 5,400 s time constant ≈ 1.3 N·m·s."""
    base = scenarios.get("foton-orbital")
    _, _, orbit = orbit_file(base, 21600.0)
    unloaded = dataclasses.replace(base.wheels, unloading_s=5400.0)
    peak = {}
    for name, scenario in (("off", base), ("on", dataclasses.replace(base, wheels=unloaded))):
        h = run(scenario, orbit, 21600.0, 3).history.wheel_momentum
        peak[name] = np.abs(h[-3600:]).max()
    assert peak["off"] > 4.0  # N·m·s
    assert peak["on"] < 0.4 * peak["off"]
