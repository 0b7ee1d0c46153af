"""The harmonic columns of the series (6) by the angle-addition recurrence
(``pseudo._harmonics``) against numpy's cos and sin of each k·2πτ, at the largest harmonic
counts an estimate uses."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.estimation.pseudo import _harmonics


@pytest.mark.parametrize(("first", "last"), [(1, 1), (1, 300), (33, 64), (7, 6)])
def test_harmonics_against_numpy_cos_sin(first, last):
    tau = np.sort(np.random.default_rng(5).uniform(0.0, 1.0, 4001))
    got = _harmonics(tau, first, last)
    k = np.arange(first, last + 1)
    assert got.shape == (tau.size, 2 * k.size)
    phase = np.outer(tau, 2 * np.pi * k)
    np.testing.assert_allclose(got[:, ::2], np.cos(phase), rtol=0, atol=5e-13)
    np.testing.assert_allclose(got[:, 1::2], np.sin(phase), rtol=0, atol=5e-13)
