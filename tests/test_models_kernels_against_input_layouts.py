"""The compiled kernels against the layouts their inputs come in: one compiled specialization
per entry point whatever the caller passes (read-only, broadcast, strided, integer arrays;
each further one would be compiled on a cold cache and loaded on a warm one), the same
numbers from every layout, and the shortcuts of the estimate path against the long way:
``propagate(jacobian=False)`` against ``jacobian=True``, ``Environment.index`` against
``Environment.nodes``.
"""

import numpy as np
import pytest

from estimator.astro.frames import rotvec_to_matrix
from estimator.dynamics import models
from simulator.analytic import circular_environment

ENV = circular_environment("2020-01-01T00:00:00", 3600.0, 10.0)
G0 = rotvec_to_matrix([0.3, -1.1, 0.4])
W0 = np.array([1e-3, -2e-3, 5e-4])


def _layouts(x: np.ndarray) -> list[np.ndarray]:
    """``x`` as a caller may hand it over: plain, read-only, Fortran-ordered, strided."""
    ro = x.copy()
    ro.setflags(write=False)
    strided = np.repeat(x[..., None], 2, axis=-1)[..., 0]
    return [x, ro, np.asfortranarray(x), strided]


@pytest.mark.parametrize("kind", list(models.ModelKind))
def test_one_specialization_and_the_same_numbers_from_every_layout(kind):
    model = models.MotionModel(kind, 0.16, -0.45, 0.01)
    prm = np.full(model.n_params, 1e-6)
    ref = models.flow(model, ENV, 0.0, 120.0, G0, W0, prm)
    nodes = np.arange(0, 30, 3)
    acc_ref = models.angular_acceleration(model, ENV, nodes, G0, W0, prm)
    integrate = set(models._integrate.signatures)
    accelerations = set(models._accelerations.signatures)
    for g, w, p in zip(_layouts(G0), _layouts(W0), _layouts(prm), strict=True):
        out = models.flow(model, ENV, 0.0, 120.0, g, w, p)
        assert all(np.array_equal(a, b) for a, b in zip(out, ref, strict=True))
        for j in (nodes, nodes.astype(np.int32), list(nodes), nodes[::-1][::-1]):
            many = np.broadcast_to(p, (len(nodes), model.n_params))  # read-only, stride 0
            acc = models.angular_acceleration(
                model, ENV, j, np.broadcast_to(g, (10, 3, 3)), w, many
            )
            assert np.array_equal(acc, acc_ref)
    assert set(models._integrate.signatures) == integrate
    assert set(models._accelerations.signatures) == accelerations


@pytest.mark.parametrize("kind", ["gyrostat", "solar", "orbital-pd"])
def test_propagate_without_jacobians_against_with(kind):
    model = models.MotionModel(kind, 0.16, -0.45, 0.01)
    prm = np.full(model.n_params, 1e-6)
    grid = np.arange(0.0, 1800.0, 60.0)
    g, w, phis = models.propagate(model, ENV, grid, G0, W0, prm)
    g2, w2, none = models.propagate(model, ENV, grid, G0, W0, prm, jacobian=False)
    assert np.array_equal(g, g2) and np.array_equal(w, w2)
    assert phis.shape == (len(grid) - 1, 6 + model.n_params, 6 + model.n_params)
    assert none.shape == (0, 6 + model.n_params, 6 + model.n_params)


def test_index_against_nodes():
    rng = np.random.default_rng(7)
    dt = ENV.dt
    times = np.r_[rng.integers(0, ENV.n_nodes, 50) * dt, 0.0, ENV.duration, 3 * dt + 1e-9]
    for t in [*times, np.float64(30.0), np.array(40.0)]:
        assert ENV.index(t) == int(ENV.nodes(np.atleast_1d(t))[0])
    for bad in (0.5 * dt, -dt, ENV.duration + dt, np.nan, np.inf):
        with pytest.raises(ValueError) as fast, np.errstate(invalid="ignore"):
            ENV.index(bad, "t_from")
        with pytest.raises(ValueError) as slow, np.errstate(invalid="ignore"):
            ENV.nodes(np.array([bad]), "t_from")
        assert str(fast.value) == str(slow.value)
