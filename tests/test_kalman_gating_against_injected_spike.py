"""NIS gating: a 5,000 nT spike in one pseudo-measurement is rejected, counted, and harmless."""

import dataclasses

import numpy as np
from synthetic_kalman import run

from estimator.astro.frames import rotation_angle_between


def test_spike_is_rejected_and_counted(uncontrolled_runs):
    case, (_, clean) = uncontrolled_runs[0]
    n_spike = 100
    spiked = dataclasses.replace(case, h=case.h.copy())
    spiked.h[n_spike, 1] += 5000.0
    filtered, smoothed = run(spiked)
    assert filtered.n_rejected == 1 and filtered.rejected[n_spike]
    assert smoothed.n_rejected == 1
    assert filtered.nis[n_spike] > 100 * case.noise.nis_gate / 21.1
    # a rejected measurement is exactly a missing one
    dropped = dataclasses.replace(case, h=case.h.copy())
    dropped.h[n_spike] = np.nan
    _, smoothed_dropped = run(dropped)
    np.testing.assert_allclose(smoothed.g, smoothed_dropped.g, rtol=0, atol=1e-12)
    np.testing.assert_allclose(smoothed.cov, smoothed_dropped.cov, rtol=1e-9, atol=0)
    # and losing it moves the solution well inside the error bars
    diff = rotation_angle_between(smoothed.g, clean.g)
    assert diff.max() < 0.5 * smoothed.sigma[:, 0:3].min()

    # without the gate the same spike pulls the solution much further
    ungated = dataclasses.replace(spiked, noise=dataclasses.replace(case.noise, nis_gate=np.inf))
    _, smoothed_ungated = run(ungated)
    assert rotation_angle_between(smoothed_ungated.g, clean.g).max() > 3 * diff.max()


def test_missing_measurements_are_skipped_not_rejected(uncontrolled_runs):
    case = uncontrolled_runs[1][0]
    gappy = dataclasses.replace(case, h=case.h.copy())
    gappy.h[40:60] = np.nan
    filtered, smoothed = run(gappy)
    assert filtered.n_rejected == 0 and np.all(np.isnan(filtered.nis[40:60]))
    # the covariance grows through the gap and the smoother bridges it
    assert filtered.sigma[59, 0:3].sum() > filtered.sigma[39, 0:3].sum()
    assert np.all(smoothed.sigma[40:60, 0:3] < filtered.sigma[40:60, 0:3])
