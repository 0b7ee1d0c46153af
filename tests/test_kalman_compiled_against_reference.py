"""The compiled steps of the filter (12) and the smoother (13) against the Python loop they
replace (``reference=True``, docs/kalman.md, *Compiled steps*): every array of both results
within 1e-10 of its own scale (the largest |value| of that quantity), the gating decisions and
the smoother's stop identical, on synthetic flights (magnetometer only, a gyrostat, a gyro,
the mounting in the state, outliers and a run of them, missing rows, a hand-off to the Python
loop mid-way) and on the filter runs of the bundled samples' estimates. Where a run is
sensitive to rounding (a tuning candidate whose filter rejects half its measurements: the
reference itself moves by 6.5e-9 when P0 changes by one ulp) the bound is ten times the
reference's own change under one-ulp changes of P0 and ω0."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from synthetic_kalman import NOISE, synthetic_case

from estimator.dynamics.models import MotionModel
from estimator.estimation import kalman, kalman_kernels
from estimator.estimation.gyro import GyroMeasurements
from estimator.estimation.kalman import KalmanResult, Prior, ekf, smooth

RTOL = 1e-10
FIELDS = (
    "g", "omega", "params", "bias", "cov", "nis", "innovations", "logdet_s", "residuals",
    "cov_pred", "mounting", "gyro_bias", "gyro_nis",
)  # fmt: skip
SAMPLES = Path(__file__).resolve().parent.parent / "samples"


def assert_same(
    got: KalmanResult, ref: KalmanResult, spread: tuple[KalmanResult, ...] = ()
) -> None:
    """Both results agree: each array within RTOL × its scale (or 10 × its largest change
    between ``ref`` and the runs ``spread``), NaN where the other has NaN."""
    assert got.smoother_stopped_at == ref.smoother_stopped_at
    np.testing.assert_array_equal(got.rejected, ref.rejected)
    if ref.gyro_rejected is not None:
        np.testing.assert_array_equal(got.gyro_rejected, ref.gyro_rejected)
    for name in FIELDS:
        a, b = getattr(got, name), getattr(ref, name)
        if b is None:
            assert a is None, name
            continue
        ok = np.isfinite(b)
        atol = RTOL * np.max(np.abs(b[ok]), initial=0.0)
        for other in spread:
            atol = max(atol, 10 * np.max(np.abs(getattr(other, name) - b)[ok], initial=0.0))
        np.testing.assert_allclose(a, b, rtol=0, atol=atol, err_msg=name)


def both(model, env, t, h, prior, noise, literal=False, gyro=None, **blocks) -> None:
    """Filter and smoother on both paths; the smoothers both from the reference filter
    (``blocks``: the prior's mounting and gyro-bias blocks)."""
    prior = Prior(*prior, **blocks)
    ref = ekf(model, env, t, h, prior, noise, gyro, reference=True)
    assert_same(ekf(model, env, t, h, prior, noise, gyro), ref)
    assert_same(
        smooth(model, env, ref, noise, literal),
        smooth(model, env, ref, noise, literal, reference=True),
    )


@pytest.fixture(scope="module")
def case():
    return synthetic_case(21, hours=1.0)


@pytest.mark.parametrize("literal", [False, True])
def test_magnetometer_only(case, literal):
    both(case.model, case.env, case.t, case.h, case.prior, NOISE, literal)


def test_gyrostat_with_missing_rows(case):
    """The 15-state gyrostat (2); rows of h missing (NaN) are skipped alike."""
    model = MotionModel("gyrostat", lam=0.8, mu=-0.3)
    g0, w0, p0, d0, cov = case.prior
    cov15 = np.diag(np.concatenate([np.diag(cov)[:9], [1e-10] * 3, np.diag(cov)[9:]]))
    prior = (g0, w0, np.concatenate([p0, [1e-5, 0.0, -1e-5]]), d0, cov15)
    h = case.h.copy()
    h[[5, 40, 41, 90]] = np.nan
    both(model, case.env, case.t, h, prior, NOISE)


def test_outliers_and_a_run_of_them_are_gated_alike(case):
    """Isolated outliers are rejected, the third of a run of large innovations is taken."""
    h = case.h.copy()
    h[[10, 30, 31]] += 5e4
    h[60:65] += 8e4
    ref = ekf(case.model, case.env, case.t, h, Prior(*case.prior), NOISE, reference=True)
    assert ref.n_rejected >= 5 and not ref.rejected[62]  # the gate and its release both ran
    both(case.model, case.env, case.t, h, case.prior, NOISE)


def test_gyro_with_outliers_and_gaps(case):
    rng = np.random.default_rng(3)
    k = len(case.t)
    sigma = 2e-6
    omega = case.omega + rng.normal(0.0, sigma, (k, 3)) + 3e-6
    omega[[7, 8, 50]] = np.nan
    omega[[20, 70]] += 1e-3  # outliers
    gyro = GyroMeasurements(omega, np.full((k, 3), sigma**2), np.full(3, sigma), k)
    ref = ekf(
        case.model, case.env, case.t, case.h, Prior(*case.prior), NOISE, reference=True, gyro=gyro
    )
    assert ref.gyro_rejected is not None and ref.gyro_rejected[20] and ref.gyro_rejected[70]
    both(case.model, case.env, case.t, case.h, case.prior, NOISE, gyro=gyro)


def test_mounting_in_the_state_with_a_gyro(case):
    k = len(case.t)
    gyro = GyroMeasurements(case.omega.copy(), np.full((k, 3), 1e-12), np.full(3, 1e-6), k)
    cross = np.zeros((12, 3))
    cross[0:3] = 1e-6 * np.eye(3)
    kw = {"mounting_cov": 0.02**2 * np.eye(3), "mounting_cross": cross, "gyro": gyro}
    both(case.model, case.env, case.t, case.h, case.prior, NOISE, **kw)


def test_a_hand_off_to_the_python_loop_mid_way(case, monkeypatch):
    """Where a kernel leaves a step to the Python loop (here: after half the steps), the loop
    resumes from the kernel's state and the result is the reference's."""
    half = len(case.t) // 2
    forward, backward = kalman_kernels.ekf_steps, kalman_kernels.smooth_steps

    def ekf_half(ctl, envs, nodes, *args):
        return forward(ctl, envs, nodes[:half], *args)

    def smooth_half(ctl, envs, nodes, h2, f_g, f_x, f_p, f_pp, lq, x_at, omega_at, params_at,
                    npar, lit, mc, mr, n_from, out_g, out_x, out_q, stopped):  # fmt: skip
        m = half  # the kernel does the nodes n_from .. half, the Python loop half − 1 .. 0
        s = slice(m, None)
        backward(
            ctl, envs, nodes[s], h2, f_g[s], f_x[s], f_p[s], f_pp[s], lq, x_at, omega_at,
            params_at, npar, lit, mc, mr, n_from - m, out_g[s], out_x[s], out_q[s], stopped,
        )  # fmt: skip
        return m - 1 if stopped[0] < 0 else -1

    monkeypatch.setattr(kalman_kernels, "ekf_steps", ekf_half)
    monkeypatch.setattr(kalman_kernels, "smooth_steps", smooth_half)
    both(case.model, case.env, case.t, case.h, case.prior, NOISE)


def test_a_prior_that_is_not_finite_goes_to_the_python_loop(case):
    """S_0 with a NaN determinant: the kernel hands step 0 over; both results are the same."""
    g0, w0, p0, d0, cov = case.prior
    cov = cov.copy()
    cov[0, 0] = np.nan
    prior = Prior(g0, w0, p0, d0, cov)
    ref = ekf(case.model, case.env, case.t, case.h, prior, NOISE, reference=True)
    got = ekf(case.model, case.env, case.t, case.h, prior, NOISE)
    np.testing.assert_array_equal(np.isnan(got.cov), np.isnan(ref.cov))
    np.testing.assert_array_equal(np.isnan(got.g), np.isnan(ref.g))


@pytest.mark.slow
@pytest.mark.parametrize("sample", ["foton-orbital", "foton-uncontrolled"])
def test_the_samples_filter_runs(sample, tmp_path, monkeypatch):
    """Every filter and smoother run of the samples' estimates (the orbital one with its gyro),
    repeated on the Python loop."""
    from estimator.estimation.pipeline import Options
    from replay.commands.convert import run_convert
    from replay.commands.estimate import run_estimate

    calls: list[tuple[str, tuple, dict, KalmanResult]] = []
    for name in ("ekf", "smooth"):
        compiled = getattr(kalman, name)

        def record(*args, _name=name, _compiled=compiled, **kw):
            out = _compiled(*args, **kw)
            calls.append((_name, args, kw, out))
            return out

        monkeypatch.setattr(kalman, name, record)
    d = SAMPLES / sample
    gyro = {"gyro": d / "gyro.csv"} if (d / "gyro.csv").exists() else {}
    flight = tmp_path / "flight.mcap"
    run_convert(d / "mag.csv", d / "orbit.tle", d / "spacecraft.toml", flight, **gyro)
    run_estimate(flight, tmp_path / "estimate.mcap", Options())
    assert {c[0] for c in calls} == {"ekf", "smooth"}
    sensitive = 0
    for name, args, kw, out in calls:
        ref = {"ekf": ekf, "smooth": smooth}[name](*args, **kw, reference=True)
        try:
            assert_same(out, ref)
        except AssertionError:
            if name != "ekf":
                raise
            sensitive += 1
            spread = []
            prior = args[4]
            for field in ("omega0", "p0"):  # ω0, P0 one ulp larger
                moved = list(args)
                moved[4] = replace(
                    prior, **{field: np.asarray(getattr(prior, field)) * (1 + 2**-52)}
                )
                spread.append(ekf(*moved, **kw, reference=True))
            assert_same(out, ref, tuple(spread))
    assert sensitive <= 3, sensitive  # the strict bound holds for all runs but a few


def test_one_compiled_specialization_whatever_the_input_layout(case):
    """Read-only, strided and integer inputs reach the kernels as the one signature the
    ahead-of-time build exports (a second specialization would be a TypeError there)."""
    h = np.asfortranarray(case.h)
    h.flags.writeable = False
    g0, w0, p0, d0, cov = case.prior
    t = case.t.astype(int)  # whole seconds as integers
    out = ekf(case.model, case.env, t, h, Prior(g0.T.copy().T, w0, p0, d0, cov), NOISE)
    smooth(case.model, case.env, out, NOISE)
    if not kalman_kernels.AHEAD_OF_TIME:
        for kernel in kalman_kernels.ENTRY_KERNELS:
            assert len(kernel.signatures) == 1, kernel.signatures
