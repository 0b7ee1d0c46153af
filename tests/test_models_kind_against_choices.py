"""ModelKind (estimator.dynamics.models) is the one definition of the model names: the CLI's
lightweight list (estimator.estimation.choices, importable without numba) must equal it."""

from estimator.dynamics.models import ModelKind, MotionModel
from estimator.estimation.choices import MODELS


def test_choices_list_the_model_kinds():
    assert MODELS[0] == "auto"
    assert sorted(MODELS[1:]) == sorted(k.value for k in ModelKind)


def test_kind_from_string_and_unknown_name():
    model = MotionModel("orbital-pd", lam=0.8, mu=-0.3, xi=(0.01, 0.01, 0.0025))
    assert model.kind is ModelKind.ORBITAL_PD and model.kind == "orbital-pd"
    assert list(model.gains) == [0.01, 0.01, 0.0025]
    try:
        MotionModel("orbital3", lam=0.8, mu=-0.3, xi=0.01)
    except ValueError as exc:
        assert "orbital-pd" in str(exc)
    else:
        raise AssertionError("an unknown model name must be refused")


def test_kernel_codes_are_the_named_constants():
    """Each kind dispatches to its own terms in the kernels: one distinct named code per kind."""
    from estimator.dynamics import models

    named = {
        ModelKind.GYROSTAT: models.MODEL_GYROSTAT,
        ModelKind.UNCONTROLLED: models.MODEL_UNCONTROLLED,
        ModelKind.ORBITAL: models.MODEL_ORBITAL,
        ModelKind.SOLAR: models.MODEL_SOLAR,
        ModelKind.GENERIC: models.MODEL_GENERIC,
        ModelKind.ORBITAL_PD: models.MODEL_ORBITAL_PD,
    }
    assert {kind: kind.code for kind in ModelKind} == named
    assert len(set(named.values())) == len(ModelKind)
