"""The stored aerodynamic momentum S (``models.stored_aero``) is made once per environment and
nominal attitude, and never reused across environments: two environments that differ only in
the air density (S ∝ ρ) get their own S, and a collected environment leaves no entry behind."""

import gc

import numpy as np

from estimator.astro.frames import nominal_matrix, rotvec_to_matrix
from estimator.dynamics import models
from estimator.dynamics.models import ModelKind, MotionModel, angular_acceleration, stored_aero
from simulator.analytic import circular_environment

T0 = "2020-01-01T00:00:00"


def _model(nominal: np.ndarray | None = None) -> MotionModel:
    a = nominal_matrix() if nominal is None else nominal
    return MotionModel(ModelKind.ORBITAL, 0.16, -0.45, 0.01, nominal=a, wheels=True, aero=True)


def test_each_environment_and_nominal_gets_its_own_stored_momentum() -> None:
    thin = circular_environment(T0, 1200.0, 10.0, rho=2e-12)
    dense = circular_environment(T0, 1200.0, 10.0, rho=6e-12)
    model = _model()
    s_thin = stored_aero(model, thin)
    assert stored_aero(model, thin) is s_thin  # made once: not recomputed per flow call
    s_dense = stored_aero(model, dense)  # same nominal attitude, another environment
    assert np.abs(s_thin[-1]).max() > 0
    np.testing.assert_allclose(s_dense, 3.0 * s_thin, rtol=1e-12)
    turned = _model(nominal_matrix() @ rotvec_to_matrix(np.array([0.0, 0.0, 0.5])))
    assert not np.allclose(stored_aero(turned, thin), s_thin)
    assert "_stored_aero" not in vars(thin)  # no hidden state on the shared environment
    # and the kernels see it: the moment's stored momentum turns ω̇ with ρ
    g, w = np.eye(3), np.array([1e-3, -2e-3, 5e-4])
    prm = np.r_[np.zeros(6), 3e-4, -2e-4, 1e-4]
    j = thin.n_nodes - 1
    wheeled = MotionModel(ModelKind.ORBITAL, 0.16, -0.45, 0.01, wheels=True)
    extra = [
        angular_acceleration(model, env, [j], g, w, prm)
        - angular_acceleration(wheeled, env, [j], g, w, prm[:6])
        for env in (thin, dense)
    ]
    np.testing.assert_allclose(extra[1], 3.0 * extra[0], rtol=1e-9)


def test_a_collected_environment_leaves_no_entry() -> None:
    env = circular_environment(T0, 600.0, 10.0)
    stored_aero(_model(), env)
    before = len(models._STORED_AERO)
    del env
    gc.collect()
    assert len(models._STORED_AERO) == before - 1
