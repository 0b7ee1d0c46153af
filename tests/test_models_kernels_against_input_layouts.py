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


def _signatures() -> tuple[set[object], set[object]]:
    """numba's specializations of the two entry points so far (just in time only)."""
    integrate, accelerations = models.ENTRY_KERNELS
    return set(integrate.signatures), set(accelerations.signatures)


@pytest.mark.parametrize("kind", list(models.ModelKind))
def test_one_specialization_and_the_same_numbers_from_every_layout(kind):
    """The numbers: whichever way the kernels run; the specializations: numba's (the
    ahead-of-time build has exactly one signature each, those the just-in-time run of
    test_one_specialization_just_in_time compiles)."""
    model = models.MotionModel(kind, 0.16, -0.45, 0.01)
    prm = np.full(model.n_params, 1e-6)
    ref = models.flow(model, ENV, 0.0, 120.0, G0, W0, prm)
    nodes = np.arange(0, 30, 3)
    acc_ref = models.angular_acceleration(model, ENV, nodes, G0, W0, prm)
    before = None if models.AHEAD_OF_TIME else _signatures()
    for g, w, p in zip(_layouts(G0), _layouts(W0), _layouts(prm), strict=True):
        out = models.flow(model, ENV, 0.0, 120.0, g, w, p)
        assert all(np.array_equal(a, b) for a, b in zip(out, ref, strict=True))
        for j in (nodes, nodes.astype(np.int32), list(nodes), nodes[::-1][::-1]):
            many = np.broadcast_to(p, (len(nodes), model.n_params))  # read-only, stride 0
            acc = models.angular_acceleration(
                model, ENV, j, np.broadcast_to(g, (10, 3, 3)), w, many
            )
            assert np.array_equal(acc, acc_ref)
    if before is not None:
        assert _signatures() == before


JIT_LAYOUTS = """
import sys
sys.argv = ["x"]
from estimator.dynamics import models
import tests.test_models_kernels_against_input_layouts as t
assert not models.AHEAD_OF_TIME
for kind in models.ModelKind:
    t.test_one_specialization_and_the_same_numbers_from_every_layout(kind)
print(*(len(s) for s in t._signatures()))
"""


def test_one_specialization_just_in_time():
    """Where the ahead-of-time build runs the kernels in this process, numba's: one
    specialization each over every model and every layout (a fresh process, just in time)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    if not models.AHEAD_OF_TIME:
        pytest.skip("this process runs the kernels just in time: the test above counts them")
    root = Path(__file__).resolve().parent.parent
    run = subprocess.run(
        [sys.executable, "-c", JIT_LAYOUTS],
        capture_output=True,
        text=True,
        cwd=root,
        env={**os.environ, models.JIT_ENV: "1", "PYTHONPATH": str(root)},
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split() == ["1", "1"]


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
