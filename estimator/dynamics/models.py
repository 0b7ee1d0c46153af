"""Rotational-motion models (2), (3), (4), (5) and the general ε model, with their step maps.

Right-hand sides (docs/method.md §4), all in body axes, SI units at the API; in the compiled
kernels each term below is one helper that :func:`_rhs` sums (docs/models.md, *Equations and
units*):

* Euler part, common to every model (x = gᵀ r, ν = 3μe/|r|⁵, ``gg_factor`` in the code)::

      ω̇1 = μ(ω2ω3 − ν x2x3),  ω̇2 = (1−λ)/(1+λμ)(ω1ω3 − ν x1x3),
      ω̇3 = −(1 − λ + λμ)(ω1ω2 − ν x1x2)

* ``gyrostat`` (2): + (k1, λ k2/(1+λμ), λ k3), k = κ (v × p) + q × ω, κ = ρ|v|;
  ``uncontrolled`` (3): the same with q = 0. In SI, p is in m/kg (the paper's unit
  "cm/kg" with E = 10¹⁰ and v in km/s is exactly 0.01 m/kg: p_SI = 0.01 p_paper),
  q in s⁻¹ (paper: 10⁻³ s⁻¹).
* ``orbital`` (4), generalized to a nominal orientation with body components u of +OX2:
  −2ξ(ω − ω0 u) + ξ² (u × a2) + ε, a2 = gᵀ X2 (row 2 of a = O g). For the Foton nominal
  u = (0, 0, −1) this is exactly (4).
* ``solar`` (5): −2ξω + ξ² (e2 × s) + ε, s = gᵀ (unit Earth→Sun).
* ``generic``: + ε (ε in s⁻²; paper: 10⁻⁶ s⁻²).
* ``orbital-pd`` (docs/method.md §10.7, beyond the paper): the three-axis PD law
  −ξ_i² δθ_i − 2ξ_i(ω_i − (gᵀΩ)_i) + ε_i, δθ = log(a_nomᵀ a) the rotation vector from the
  nominal attitude to g (body frame), Ω = r × v_inertial / |r|² the orbital frame's angular
  velocity: (4) with stiffness on the axis (4) leaves free too. Solar (5) already damps the
  rotation about s; with no target angle about s its three-axis form is (5).
* ``wheels`` (controlled models and generic, beyond the paper): the uncompensated wheel
  momentum, fixed in inertial space, as three more parameters q0 = h/I1 (inertial axes that are
  Greenwich at env.t0) after ε: + (q_b × ω)_i (1, λ/(1+λμ), λ)_i, q_b = gᵀ Rz(ωe τ) q0
  (docs/models.md, *Wheel momentum*); with a ``wheel_rate`` ṙ (the momentum the wheels store,
  docs/estimate.md) q0 + τ ṙ in place of q0.
* ``aero`` (with ``wheels``, beyond the paper): the aerodynamic moment of (2), (3) in the
  controlled models and generic too, p (m/kg) after q0: + κ (v × p)_i (1, λ/(1+λμ), λ)_i;
  the orbital models also carry the momentum the wheels take up from it, q0 + S(τ) p in
  place of q0 (:func:`stored_aero`).

ξ may differ per body axis (``MotionModel.gains``, ``[mode] xi = [ξ1, ξ2, ξ3]``): each
component i of the control terms of (4), (5) and ``orbital-pd`` uses ξ_i; equal gains give
the paper's (4), (5).

Poisson's equation in the Greenwich frame: ġ = g [ω]× − [ωe e3]× g (the paper's equations for
the first two rows; the third row follows). It is integrated exactly for the Earth rotation,
g(t) = Rz(t) G(t), and for G by Runge–Kutta–Munthe-Kaas: on each step G = G_n exp([φ]×) with
φ̇ = Jr(φ)⁻¹ ω (exact dexp⁻¹), classical RK4 on (φ, ω) with step h = 2·dt reading the
Environment at nodes j, j ± 1 (half step), j ± 2. g stays orthonormal to rounding error.

Jacobians: ``Phi = ∂(δθ1, ω1, params)/∂(δθ0, ω0, params)`` with δθ the body-frame right
perturbation g = ĝ exp([δθ]×); it is the exact derivative of the discrete step map
(forward-mode differentiation of the RK stages), so it agrees with finite differences of
:func:`flow` to rounding error. Backward flow (F⁻¹ of (13)) uses h = −2·dt.
"""

from __future__ import annotations

import itertools
import weakref
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import numpy.typing as npt

from estimator.astro import frames
from estimator.astro.constants import MU_EARTH, OMEGA_EARTH
from estimator.dynamics import kernel_build
from estimator.environment.grid import Environment

if TYPE_CHECKING:
    from estimator.spacecraft import Spacecraft


#: Model codes of the compiled kernels (:attr:`ModelKind.code`), one per :class:`ModelKind`.
MODEL_GYROSTAT, MODEL_UNCONTROLLED, MODEL_ORBITAL, MODEL_SOLAR, MODEL_GENERIC, MODEL_ORBITAL_PD = (
    range(6)
)


class ModelKind(StrEnum):
    """The rotational models (docs/method.md §4, §10.7): the one definition of their names.

    A member compares equal to its string value (``--model`` of ``replay estimate``).
    """

    GYROSTAT = "gyrostat"
    UNCONTROLLED = "uncontrolled"
    ORBITAL = "orbital"
    SOLAR = "solar"
    GENERIC = "generic"
    ORBITAL_PD = "orbital-pd"

    @property
    def code(self) -> int:
        """Integer code used by the compiled kernels (``MODEL_GYROSTAT`` ...)."""
        return _MODEL_CODES[self]

    @property
    def controlled(self) -> bool:
        """True for the models with control terms and ε in the state: (4), (5), orbital-pd."""
        return self in (ModelKind.ORBITAL, ModelKind.SOLAR, ModelKind.ORBITAL_PD)

    @property
    def orbital(self) -> bool:
        """True for the orbital-orientation models (4) and orbital-pd."""
        return self in (ModelKind.ORBITAL, ModelKind.ORBITAL_PD)


_MODEL_CODES = {
    ModelKind.GYROSTAT: MODEL_GYROSTAT,
    ModelKind.UNCONTROLLED: MODEL_UNCONTROLLED,
    ModelKind.ORBITAL: MODEL_ORBITAL,
    ModelKind.SOLAR: MODEL_SOLAR,
    ModelKind.GENERIC: MODEL_GENERIC,
    ModelKind.ORBITAL_PD: MODEL_ORBITAL_PD,
}


@dataclass(frozen=True, eq=False)
class MotionModel:
    """One of the rotational models: λ = I1/I3, μ = (I2 − I3)/I1, ξ (s⁻¹) for the controlled ones.

    ``xi`` is one gain or three, one per body axis (``gains``). ``nominal`` is the body →
    orbital matrix a of the nominal orientation (:func:`estimator.astro.frames.nominal_matrix`,
    default the Foton nominal), used by (4) and orbital-pd. ``wheels``: the controlled models
    and generic carry the wheel momentum q0 (s⁻¹, inertial) after ε (``n_params`` 6);
    ``wheel_rate`` (s⁻², the same axes): its known growth ṙ, q0 + τ ṙ at τ s after env.t0.
    ``aero`` (with ``wheels``): the aerodynamic moment κ (v_b × p) of (2), (3) too, p (m/kg)
    after q0 (``n_params`` 9).
    """

    kind: ModelKind
    lam: float
    mu: float
    xi: float | tuple[float, float, float] = 0.0
    nominal: np.ndarray = field(default_factory=frames.nominal_matrix)
    wheels: bool = False
    wheel_rate: tuple[float, float, float] = (0.0, 0.0, 0.0)
    aero: bool = False
    #: the model's constants as the kernels take them (:func:`_control_args`), made once
    _kernel: tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] = (
        field(init=False, repr=False)
    )

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "kind", ModelKind(self.kind))
        except ValueError:
            choices = [kind.value for kind in ModelKind]
            raise ValueError(
                f"MotionModel.kind = {self.kind!r}: expected one of {choices}"
            ) from None
        if not (self.lam > 0 and np.isfinite(self.mu) and 1 + self.lam * self.mu > 0):
            raise ValueError(
                f"MotionModel: λ = {self.lam!r}, μ = {self.mu!r} are not inertia ratios "
                "(need λ > 0 and I2/I3 = 1 + λμ > 0)"
            )
        xi = np.atleast_1d(np.asarray(self.xi, dtype=float))
        if xi.shape not in ((1,), (3,)) or not np.all(np.isfinite(xi)) or np.any(xi < 0):
            raise ValueError(f"MotionModel.xi = {self.xi!r}: expected ξ ≥ 0 s⁻¹, one or three")
        if self.kind.controlled and not np.max(xi) > 0:
            raise ValueError(f"MotionModel.xi = {self.xi!r}: the {self.kind} model needs ξ > 0 s⁻¹")
        if xi.shape == (3,):
            object.__setattr__(self, "xi", tuple(float(x) for x in xi))
        else:
            object.__setattr__(self, "xi", float(xi[0]))
        if self.wheels and self.kind in (ModelKind.GYROSTAT, ModelKind.UNCONTROLLED):
            raise ValueError(f"MotionModel.wheels: the {self.kind} model has no wheel momentum")
        if self.aero and not self.wheels:
            raise ValueError("MotionModel.aero: needs wheels=True (p follows ε and q0)")
        a_nom = np.asarray(self.nominal, dtype=float)
        if a_nom.shape != (3, 3) or not np.allclose(a_nom @ a_nom.T, np.eye(3), atol=1e-12):
            raise ValueError("MotionModel.nominal: expected a 3x3 rotation matrix (body → orbital)")
        object.__setattr__(self, "nominal", a_nom)
        wheel_rate = np.asarray(self.wheel_rate, dtype=float)
        if wheel_rate.shape != (3,) or not np.all(np.isfinite(wheel_rate)):
            raise ValueError(f"MotionModel.wheel_rate = {self.wheel_rate!r}: expected 3 finite s⁻²")
        if np.any(wheel_rate) and not self.wheels:
            raise ValueError("MotionModel.wheel_rate: needs wheels=True")
        object.__setattr__(
            self, "wheel_rate", (float(wheel_rate[0]), float(wheel_rate[1]), float(wheel_rate[2]))
        )
        lam, mu = float(self.lam), float(self.mu)
        kernel = (
            self.kind.code,
            # the Euler coefficients of (2)–(5) and the weights I1/I_i of a torque/I1
            np.array([mu, (1.0 - lam) / (1.0 + lam * mu), -(1.0 - lam + lam * mu)]),
            np.array([1.0, lam / (1.0 + lam * mu), lam]),
            np.ascontiguousarray(self.gains),
            np.ascontiguousarray(a_nom[1]),
            np.ascontiguousarray(a_nom.T),
            np.ascontiguousarray(wheel_rate),
        )
        object.__setattr__(self, "_kernel", kernel)

    @property
    def gains(self) -> np.ndarray:
        """ξ per body axis (3,), s⁻¹."""
        return np.broadcast_to(np.asarray(self.xi, dtype=float), (3,)).copy()

    @property
    def n_params(self) -> int:
        """6 for the gyrostat (p then q) and with ``wheels`` (ε then q0), 9 with ``aero`` too
        (ε, q0, p), 3 otherwise (p for uncontrolled, ε for the others)."""
        if self.aero:
            return 9
        return 6 if self.kind == ModelKind.GYROSTAT or self.wheels else 3

    @property
    def code(self) -> int:
        """Integer code of ``kind`` used by the compiled kernels."""
        return self.kind.code


def model_for(spacecraft: Spacecraft, kind: ModelKind | str | None = None) -> MotionModel:
    """The model of ``spacecraft`` (kind None → ``spacecraft.mode.type``); ξ from ``[mode] xi``
    (one value or one per axis)."""
    kind = ModelKind(spacecraft.mode.type if kind is None else kind)
    xi = spacecraft.mode.xi
    if kind.controlled and xi is None:
        raise ValueError(f"spacecraft {spacecraft.name!r}: mode {kind!r} needs mode.xi (s⁻¹)")
    gain: float | tuple[float, float, float]
    if xi is None:
        gain = 0.0
    elif np.ndim(xi) == 0:  # one gain (a 0-d array too)
        gain = float(cast("float", xi))
    else:  # one per body axis
        gain = cast("tuple[float, float, float]", tuple(cast("Iterable[float]", xi)))
    return MotionModel(
        kind=kind,
        lam=float(spacecraft.lam),
        mu=float(spacecraft.mu),
        xi=gain,
        nominal=frames.nominal_matrix(spacecraft.mode.nominal),
    )


# ---------------------------------------------------------------------------------------------
# Compiled kernels
# ---------------------------------------------------------------------------------------------
#
# The kernels write into work arrays allocated once per call of :func:`_integrate`: a step is
# a few microseconds and allocates nothing. They keep the GIL: filter runs on two threads were
# slower, each return from a kernel waiting for the GIL the other thread's Python held. Only
# the two entry points (:func:`_integrate`, :func:`_accelerations`) are called from Python (and
# loaded from the cache by a warm run); the helpers they call are compiled into them, without
# the Python and C wrappers a callable function gets (code that would only lengthen a cold
# start).

#
# Two ways to run them (docs/ARCHITECTURE.md, *Compiled kernels*): ahead of time, a CPython
# extension that ``replay.aot`` builds from this module, imported without numba (numba's
# import and first dispatch cost ~0.5 s of every run) by :mod:`kernel_build`; or just in time,
# numba at run time with its on-disk cache, where no build of this source is on the import
# path (no C compiler, an edited module) or ``JIT_ENV`` is set.

#: Environment variable that forces the just-in-time kernels (:mod:`kernel_build`).
JIT_ENV = kernel_build.JIT_ENV

_AOT = kernel_build.load()
#: Whether the kernels run from the ahead-of-time build (else numba compiles them).
AHEAD_OF_TIME = _AOT is not None

#: A kernel decorator (numba's, or the identity): the kernels stay untyped, as numba's are.
Decorator = Callable[[Callable[..., Any]], Any]
if _AOT is None:
    from numba import njit

    #: The decorator of the helpers (numba's options the type stubs do not list).
    _helper: Decorator = njit(cache=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)  # type: ignore[call-overload]
    #: The decorator of the entry points.
    _entry: Decorator = njit(cache=True)
else:

    def _helper(func: Callable[..., Any]) -> Any:
        """Python source only: the ahead-of-time build holds the compiled kernels."""
        return func

    _entry = _helper


@_helper
def _cross(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a × b (out aliases neither)."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@_helper
def _skew(a: np.ndarray, out: np.ndarray) -> None:
    """out = [a]×."""
    out[0, 0] = 0.0
    out[0, 1] = -a[2]
    out[0, 2] = a[1]
    out[1, 0] = a[2]
    out[1, 1] = 0.0
    out[1, 2] = -a[0]
    out[2, 0] = -a[1]
    out[2, 1] = a[0]
    out[2, 2] = 0.0


@_helper
def _zero(out: np.ndarray) -> None:
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = 0.0


@_helper
def _eye(out: np.ndarray) -> None:
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = 1.0 if i == j else 0.0


@_helper
def _copy(src: np.ndarray, dst: np.ndarray) -> None:
    """dst = src for 2-d arrays (a loop: an array assignment compiles its error messages)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


@_helper
def _mm(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a b (out aliases neither)."""
    n_rows, n_inner = a.shape
    n_cols = b.shape[1]
    _zero(out)
    for i in range(n_rows):
        for l in range(n_inner):
            a_il = a[i, l]
            if a_il != 0.0:
                for j in range(n_cols):
                    out[i, j] += a_il * b[l, j]


@_helper
def _mm3(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a b for 3x3 matrices (out aliases neither), each sum in the order of :func:`_mm`."""
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@_helper
def _tv(a: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = aᵀ x for a 3x3 matrix."""
    for i in range(3):
        out[i] = a[0, i] * x[0] + a[1, i] * x[1] + a[2, i] * x[2]


@_helper
def _rz(tau: float, out: np.ndarray) -> None:
    """out = Rz(ωe τ), the Earth rotation over τ seconds (inertial axes that are Greenwich at
    the start → Greenwich)."""
    cos_t, sin_t = np.cos(OMEGA_EARTH * tau), np.sin(OMEGA_EARTH * tau)
    _zero(out)
    out[0, 0] = cos_t
    out[0, 1] = sin_t
    out[1, 0] = -sin_t
    out[1, 1] = cos_t
    out[2, 2] = 1.0


@_helper
def _so3(
    phi: np.ndarray, rot: np.ndarray, jr: np.ndarray, phi_x: np.ndarray, phi_x2: np.ndarray
) -> tuple[float, float]:
    """rot = exp([φ]×), jr = Jr(φ), phi_x = [φ]×, phi_x2 = [φ]×²; returns the coefficient
    c(s) and dc/ds (s = |φ|²) of Jr⁻¹ = I + [φ]×/2 + c [φ]×²."""
    s = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    if s < 0.01:
        sin_c = 1.0 - s / 6.0 * (1.0 - s / 20.0 * (1.0 - s / 42.0 * (1.0 - s / 72.0)))
        cos_c = 0.5 * (1.0 - s / 12.0 * (1.0 - s / 30.0 * (1.0 - s / 56.0 * (1.0 - s / 90.0))))
        jr_c = (1.0 - s / 20.0 * (1.0 - s / 42.0 * (1.0 - s / 72.0 * (1.0 - s / 110.0)))) / 6.0
    else:
        th = np.sqrt(s)
        sn, cs = np.sin(th), np.cos(th)
        sin_c = sn / th
        cos_c = (1.0 - cs) / s
        jr_c = (th - sn) / (s * th)
    if s < 0.25:
        c5 = 1382.0 / 2615348736000.0
        c = 1.0 / 12.0 + s * (
            1.0 / 720.0
            + s * (1.0 / 30240.0 + s * (1.0 / 1209600.0 + s * (1.0 / 47900160.0 + s * c5)))
        )
        dc = 1.0 / 720.0 + s * (
            2.0 / 30240.0 + s * (3.0 / 1209600.0 + s * (4.0 / 47900160.0 + s * 5.0 * c5))
        )
    else:
        th = np.sqrt(s)
        half = 0.5 * th
        cot = np.cos(half) / np.sin(half)
        csc2 = 1.0 / np.sin(half) ** 2
        c = 1.0 / s - cot / (2.0 * th)
        dc = (-2.0 / (s * th) + (th * csc2 + 2.0 * cot) / (4.0 * s)) / (2.0 * th)
    _skew(phi, phi_x)
    _mm3(phi_x, phi_x, phi_x2)
    for i in range(3):
        for j in range(3):
            e = 1.0 if i == j else 0.0
            rot[i, j] = e + sin_c * phi_x[i, j] + cos_c * phi_x2[i, j]
            jr[i, j] = e - cos_c * phi_x[i, j] + jr_c * phi_x2[i, j]
    return c, dc


@_helper
def _log(rot: np.ndarray, out: np.ndarray) -> None:
    """out = the rotation vector of a rotation matrix (angle < π)."""
    v0 = 0.5 * (rot[2, 1] - rot[1, 2])
    v1 = 0.5 * (rot[0, 2] - rot[2, 0])
    v2 = 0.5 * (rot[1, 0] - rot[0, 1])
    sin_angle = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    if sin_angle < 1e-300:
        out[0] = out[1] = out[2] = 0.0
        return
    cos_angle = 0.5 * (rot[0, 0] + rot[1, 1] + rot[2, 2] - 1.0)
    fac = np.arctan2(sin_angle, cos_angle) / sin_angle
    out[0] = fac * v0
    out[1] = fac * v1
    out[2] = fac * v2


@_helper
def _orbital_frame_rate(
    r_G: np.ndarray, v_G: np.ndarray, v_I_G: np.ndarray, Omega_G: np.ndarray
) -> None:
    """Omega_G = Ω = r × v_inertial / |r|² (Greenwich components, rad/s): the angular velocity
    of the orbital frame OX1X2X3 (v_G Earth-relative; ``v_I_G`` receives the inertial velocity
    v_G + ωe e3 × r_G in Greenwich components)."""
    v_I_G[0] = v_G[0] - OMEGA_EARTH * r_G[1]
    v_I_G[1] = v_G[1] + OMEGA_EARTH * r_G[0]
    v_I_G[2] = v_G[2]
    r2 = r_G[0] * r_G[0] + r_G[1] * r_G[1] + r_G[2] * r_G[2]
    _cross(r_G, v_I_G, Omega_G)
    for i in range(3):
        Omega_G[i] /= r2


# The right-hand side ω̇ = Euler part + the model's terms (docs/models.md, *Equations and
# units*): :func:`_rhs` dispatches on the model code to one helper per physical term, each
# adding its share of ω̇ into ``f`` and, if ``jac``, of ∂ω̇/∂ψ (body right perturbation),
# ∂ω̇/∂ω and ∂ω̇/∂params into ``fpsi``, ``fw`` (3, 3) and ``fp`` (3, n_params). Their work is
# two arrays passed whole, ``vec`` (RHS_VECTORS, 3) and ``mat`` (RHS_MATRICES, 3, 3), whose
# rows and slabs are named below: each holds one quantity, written by the term named beside it.

#: Column of p in the parameters of (2), (3); of the gyrostat's q in those of (2).
PARAM_P_UNCONTROLLED, PARAM_Q_GYROSTAT = 0, 3
#: Columns of ε, of the wheel momentum q0 and of p in the parameters of the controlled models
#: and generic (``wheels`` adds q0, ``aero`` p).
PARAM_EPSILON, PARAM_Q0, PARAM_P_AERO = 0, 3, 6
#: n_params of a model with the wheel momentum, and with the aerodynamic moment too.
N_PARAMS_WHEELS, N_PARAMS_AERO = 6, 9

# rows of ``vec``: body position x = gᵀr (gravity gradient); v_b = gᵀv, v_b × p (aerodynamic
# moment); q × ω (gyrostat); q0 + τṙ + S p (inertial), q_b, q_b × ω (wheel momentum);
# a2 = gᵀX2, u × a2 (orbital control); s = gᵀ(Sun) (solar control); δθ, the inertial velocity
# (Greenwich), Ω, gᵀΩ (reference-attitude control)
(
    _R_B, _V_B, _V_X_P, _Q_X_OMEGA, _Q_I, _Q_B, _Q_B_X_OMEGA, _X2_B, _U_X_X2, _SUN_B, _DTHETA,
    _V_I_G, _OMEGA_ORB_G, _OMEGA_ORB_B,
) = range(14)  # fmt: skip
#: Rows of the vector work of :func:`_rhs`.
RHS_VECTORS = _OMEGA_ORB_B + 1
# slabs of ``mat``: ∂(Euler part)/∂x, [x]× (gravity gradient); [p]×, [v_b]×, [p]×[v_b]×
# (aerodynamic moment); [q]×, [ω]× (gyrostat, wheel momentum); Rz(τ), gᵀRz, [q_b]×,
# [ω]×[q_b]×, [ω]× gᵀRz (wheel momentum); [u]×, [a2]×, [u]×[a2]× (orbital control); [s]×
# (solar control); O g, a_nomᵀ O g, exp([δθ]×), Jr(δθ), [δθ]×, [δθ]×², [gᵀΩ]× (reference)
(
    _DEULER_DR, _SKEW_R_B, _SKEW_P, _SKEW_V_B, _SKEW_P_SKEW_V, _SKEW_Q, _SKEW_OMEGA, _RZ_TAU,
    _G_T_RZ, _SKEW_Q_B, _SKEW_OMEGA_SKEW_Q_B, _SKEW_OMEGA_G_T_RZ, _SKEW_U, _SKEW_X2_B,
    _SKEW_U_SKEW_X2, _SKEW_SUN_B, _O_G, _A_ERROR, _EXP_DTHETA, _JR_DTHETA, _SKEW_DTHETA,
    _SKEW_DTHETA2, _SKEW_OMEGA_ORB_B,
) = range(23)  # fmt: skip
#: Slabs of the matrix work of :func:`_rhs`.
RHS_MATRICES = _SKEW_OMEGA_ORB_B + 1


@_helper
def _gravity_euler(
    euler: np.ndarray,
    g: np.ndarray,
    r_G: np.ndarray,
    omega_B: np.ndarray,
    jac: bool,
    f: np.ndarray,
    fpsi: np.ndarray,
    fw: np.ndarray,
    vec: np.ndarray,
    mat: np.ndarray,
) -> None:
    """The Euler part with the gravity-gradient torque, common to (2)–(5) (docs/method.md §4):
    ω̇_i = e_i (ω_j ω_k − ν x_j x_k), (i, j, k) = (1, 2, 3), (2, 1, 3), (3, 1, 2), x = gᵀr,
    ν = 3μe/|r|⁵, e = ``euler`` = (μ, (1−λ)/(1+λμ), −(1 − λ + λμ)). Sets ``f`` and, if
    ``jac``, ``fw`` and ``fpsi`` (∂x/∂ψ = [x]×); the other terms add to them."""
    r_B, deuler_dr, skew_r = vec[_R_B], mat[_DEULER_DR], mat[_SKEW_R_B]
    _tv(g, r_G, r_B)
    r2 = r_G[0] * r_G[0] + r_G[1] * r_G[1] + r_G[2] * r_G[2]
    gg_factor = 3.0 * MU_EARTH / (r2 * r2 * np.sqrt(r2))
    e1, e2, e3 = euler[0], euler[1], euler[2]
    f[0] = e1 * (omega_B[1] * omega_B[2] - gg_factor * r_B[1] * r_B[2])
    f[1] = e2 * (omega_B[0] * omega_B[2] - gg_factor * r_B[0] * r_B[2])
    f[2] = e3 * (omega_B[0] * omega_B[1] - gg_factor * r_B[0] * r_B[1])
    if jac:
        fw[0, 1] = e1 * omega_B[2]
        fw[0, 2] = e1 * omega_B[1]
        fw[1, 0] = e2 * omega_B[2]
        fw[1, 2] = e2 * omega_B[0]
        fw[2, 0] = e3 * omega_B[1]
        fw[2, 1] = e3 * omega_B[0]
        _zero(deuler_dr)
        deuler_dr[0, 1] = -gg_factor * e1 * r_B[2]
        deuler_dr[0, 2] = -gg_factor * e1 * r_B[1]
        deuler_dr[1, 0] = -gg_factor * e2 * r_B[2]
        deuler_dr[1, 2] = -gg_factor * e2 * r_B[0]
        deuler_dr[2, 0] = -gg_factor * e3 * r_B[1]
        deuler_dr[2, 1] = -gg_factor * e3 * r_B[0]
        _skew(r_B, skew_r)
        _mm3(deuler_dr, skew_r, fpsi)


@_helper
def _aero_moment(
    weights: np.ndarray,
    g: np.ndarray,
    v_G: np.ndarray,
    rho: float,
    prm: np.ndarray,
    col: int,
    jac: bool,
    f: np.ndarray,
    fpsi: np.ndarray,
    fp: np.ndarray,
    vec: np.ndarray,
    mat: np.ndarray,
) -> None:
    """The restoring aerodynamic moment of (2), (3) (docs/method.md §4; docs/models.md, [+ A]):
    + w_i κ (v_b × p)_i, κ = ρ|v|, v_b = gᵀv, p = ``prm[col:col+3]`` (m/kg), w = ``weights`` =
    (1, λ/(1+λμ), λ); ∂/∂ψ = −w κ [p]×[v_b]×, ∂/∂p = w κ [v_b]×."""
    v_B, v_x_p = vec[_V_B], vec[_V_X_P]
    skew_p, skew_v, skew_p_skew_v = mat[_SKEW_P], mat[_SKEW_V_B], mat[_SKEW_P_SKEW_V]
    p = prm[col : col + 3]
    _tv(g, v_G, v_B)
    kappa = rho * np.sqrt(v_G[0] * v_G[0] + v_G[1] * v_G[1] + v_G[2] * v_G[2])
    _cross(v_B, p, v_x_p)
    for i in range(3):
        f[i] += weights[i] * (kappa * v_x_p[i])
    if jac:
        _skew(p, skew_p)
        _skew(v_B, skew_v)
        _mm3(skew_p, skew_v, skew_p_skew_v)
        for i in range(3):
            for j in range(3):
                fpsi[i, j] -= weights[i] * (kappa * skew_p_skew_v[i, j])
                fp[i, col + j] += weights[i] * kappa * skew_v[i, j]


@_helper
def _gyrostat_momentum(
    weights: np.ndarray,
    omega_B: np.ndarray,
    prm: np.ndarray,
    col: int,
    jac: bool,
    f: np.ndarray,
    fw: np.ndarray,
    fp: np.ndarray,
    vec: np.ndarray,
    mat: np.ndarray,
) -> None:
    """The gyrostatic moment of (2) (docs/method.md §4): + w_i (q × ω)_i, q = ``prm[col:col+3]``
    (s⁻¹, body axes), w = ``weights``; ∂/∂ω = w [q]×, ∂/∂q = −w [ω]×."""
    q_x_omega, skew_q, skew_omega = vec[_Q_X_OMEGA], mat[_SKEW_Q], mat[_SKEW_OMEGA]
    q = prm[col : col + 3]
    _cross(q, omega_B, q_x_omega)
    for i in range(3):
        f[i] += weights[i] * q_x_omega[i]
    if jac:
        _skew(q, skew_q)
        _skew(omega_B, skew_omega)
        for i in range(3):
            for j in range(3):
                fw[i, j] += weights[i] * skew_q[i, j]
                fp[i, col + j] -= weights[i] * skew_omega[i, j]


@_helper
def _constant_torque(prm: np.ndarray, col: int, jac: bool, f: np.ndarray, fp: np.ndarray) -> None:
    """The control model's error ε of (4), (5) and generic (docs/method.md §4): + ε,
    ε = ``prm[col:col+3]`` (s⁻²); ∂/∂ε = I."""
    for i in range(3):
        f[i] += prm[col + i]
        if jac:
            fp[i, col + i] = 1.0


@_helper
def _wheel_momentum(
    weights: np.ndarray,
    node: int,
    dt: float,
    g: np.ndarray,
    omega_B: np.ndarray,
    prm: np.ndarray,
    wheel_rate: np.ndarray,
    store: np.ndarray,
    stored: bool,
    jac: bool,
    f: np.ndarray,
    fpsi: np.ndarray,
    fw: np.ndarray,
    fp: np.ndarray,
    vec: np.ndarray,
    mat: np.ndarray,
) -> None:
    """The uncompensated wheel momentum (docs/method.md §10.13; docs/models.md, *Wheel
    momentum*): + w_i (q_b × ω)_i, q_b = gᵀ Rz(ωe τ) q_I, fixed in the inertial frame that is
    Greenwich at env.t0, τ = ``node`` · ``dt`` s after it: q_I = q0 + τ ṙ (+ S p, the stored
    aerodynamic momentum, if ``stored``: S = ``store[node]`` of :func:`stored_aero`), q0 =
    ``prm[PARAM_Q0:+3]`` (s⁻¹), ṙ = ``wheel_rate`` (s⁻²), p = ``prm[PARAM_P_AERO:+3]``;
    ∂/∂ψ = −w [ω]×[q_b]×, ∂/∂ω = w [q_b]×, ∂/∂q0 = −w [ω]× gᵀRz, ∂/∂p = −w [ω]× gᵀRz S."""
    q_I, q_B, q_B_x_omega = vec[_Q_I], vec[_Q_B], vec[_Q_B_X_OMEGA]
    rz, g_t_rz = mat[_RZ_TAU], mat[_G_T_RZ]
    skew_omega, skew_q_B = mat[_SKEW_OMEGA], mat[_SKEW_Q_B]
    skew_omega_skew_q_B, skew_omega_g_t_rz = mat[_SKEW_OMEGA_SKEW_Q_B], mat[_SKEW_OMEGA_G_T_RZ]
    tau = node * dt
    _rz(tau, rz)
    for i in range(3):
        for j in range(3):
            g_t_rz[i, j] = g[0, i] * rz[0, j] + g[1, i] * rz[1, j] + g[2, i] * rz[2, j]
    for j in range(3):
        q_I[j] = prm[PARAM_Q0 + j] + tau * wheel_rate[j]
        if stored:
            for m in range(3):
                q_I[j] += store[node, j, m] * prm[PARAM_P_AERO + m]
    for i in range(3):
        q_B[i] = 0.0
        for j in range(3):
            q_B[i] += g_t_rz[i, j] * q_I[j]
    _cross(q_B, omega_B, q_B_x_omega)
    for i in range(3):
        f[i] += weights[i] * q_B_x_omega[i]
    if jac:
        _skew(omega_B, skew_omega)
        _skew(q_B, skew_q_B)
        _mm3(skew_omega, skew_q_B, skew_omega_skew_q_B)
        _mm3(skew_omega, g_t_rz, skew_omega_g_t_rz)
        for i in range(3):
            for j in range(3):
                fpsi[i, j] -= weights[i] * skew_omega_skew_q_B[i, j]
                fw[i, j] += weights[i] * skew_q_B[i, j]
                fp[i, PARAM_Q0 + j] = -weights[i] * skew_omega_g_t_rz[i, j]
                if stored:
                    for m in range(3):
                        fp[i, PARAM_P_AERO + m] -= (
                            weights[i] * skew_omega_g_t_rz[i, j] * store[node, j, m]
                        )


@_helper
def _orbital_control(
    gains: np.ndarray,
    omega_orbit: float,
    u_B: np.ndarray,
    g: np.ndarray,
    orbital: np.ndarray,
    omega_B: np.ndarray,
    jac: bool,
    f: np.ndarray,
    fpsi: np.ndarray,
    fw: np.ndarray,
    vec: np.ndarray,
    mat: np.ndarray,
) -> None:
    """The control law of orbital orientation (4), with a general nominal (docs/method.md
    §10.4): + (−2ξ(ω − ω0 u) + ξ² (u × a2))_i, a2 = gᵀX2, u = ``u_B`` the body components of
    +OX2 in the nominal attitude, ξ_i = ``gains``, ω0 = ``omega_orbit``; ∂/∂ψ = ξ² [u]×[a2]×,
    ∂/∂ω = −2ξ."""
    x2_B, u_x_x2 = vec[_X2_B], vec[_U_X_X2]
    skew_u, skew_x2, skew_u_skew_x2 = mat[_SKEW_U], mat[_SKEW_X2_B], mat[_SKEW_U_SKEW_X2]
    _tv(g, orbital[1], x2_B)
    _cross(u_B, x2_B, u_x_x2)
    for i in range(3):
        xi = gains[i]
        f[i] += -2.0 * xi * (omega_B[i] - omega_orbit * u_B[i]) + xi * xi * u_x_x2[i]
    if jac:
        _skew(u_B, skew_u)
        _skew(x2_B, skew_x2)
        _mm3(skew_u, skew_x2, skew_u_skew_x2)
        for i in range(3):
            xi = gains[i]
            fw[i, i] -= 2.0 * xi
            for j in range(3):
                fpsi[i, j] += xi * xi * skew_u_skew_x2[i, j]


@_helper
def _solar_control(
    gains: np.ndarray,
    g: np.ndarray,
    sun_G: np.ndarray,
    omega_B: np.ndarray,
    jac: bool,
    f: np.ndarray,
    fpsi: np.ndarray,
    fw: np.ndarray,
    vec: np.ndarray,
    mat: np.ndarray,
) -> None:
    """The control law of solar orientation (5) (docs/method.md §4): + (ξ1² s3 − 2ξ1ω1,
    −2ξ2ω2, −ξ3² s1 − 2ξ3ω3), s = gᵀ(Sun), ξ_i = ``gains``; ∂s/∂ψ = [s]×, ∂/∂ω = −2ξ."""
    sun_B, skew_sun = vec[_SUN_B], mat[_SKEW_SUN_B]
    _tv(g, sun_G, sun_B)
    f[0] += -2.0 * gains[0] * omega_B[0] + gains[0] * gains[0] * sun_B[2]
    f[1] += -2.0 * gains[1] * omega_B[1]
    f[2] += -2.0 * gains[2] * omega_B[2] - gains[2] * gains[2] * sun_B[0]
    if jac:
        _skew(sun_B, skew_sun)
        for i in range(3):
            fw[i, i] -= 2.0 * gains[i]
        for j in range(3):
            fpsi[0, j] += gains[0] * gains[0] * skew_sun[2, j]
            fpsi[2, j] -= gains[2] * gains[2] * skew_sun[0, j]


@_helper
def _reference_control(
    gains: np.ndarray,
    a_nom_t: np.ndarray,
    g: np.ndarray,
    orbital: np.ndarray,
    r_G: np.ndarray,
    v_G: np.ndarray,
    omega_B: np.ndarray,
    jac: bool,
    f: np.ndarray,
    fpsi: np.ndarray,
    fw: np.ndarray,
    vec: np.ndarray,
    mat: np.ndarray,
) -> None:
    """The three-axis PD law toward the nominal orbital attitude of ``orbital-pd``
    (docs/method.md §10.7, §10.13): + (−ξ² δθ − 2ξ(ω − gᵀΩ))_i, δθ = log(a_nomᵀ O g) the
    rotation vector from the nominal attitude to g (body frame), Ω the orbital frame's
    angular velocity (:func:`_orbital_frame_rate`), ξ_i = ``gains``; ∂δθ/∂ψ = Jr⁻¹(δθ),
    ∂(gᵀΩ)/∂ψ = [gᵀΩ]×, ∂/∂ω = −2ξ."""
    dtheta, v_I_G = vec[_DTHETA], vec[_V_I_G]
    Omega_G, Omega_B = vec[_OMEGA_ORB_G], vec[_OMEGA_ORB_B]
    o_g, a_error = mat[_O_G], mat[_A_ERROR]
    _mm3(orbital, g, o_g)
    _mm3(a_nom_t, o_g, a_error)
    _log(a_error, dtheta)
    _orbital_frame_rate(r_G, v_G, v_I_G, Omega_G)
    _tv(g, Omega_G, Omega_B)
    for i in range(3):
        xi = gains[i]
        f[i] += -xi * xi * dtheta[i] - 2.0 * xi * (omega_B[i] - Omega_B[i])
    if jac:
        dtheta_x, dtheta_x2 = mat[_SKEW_DTHETA], mat[_SKEW_DTHETA2]
        skew_Omega = mat[_SKEW_OMEGA_ORB_B]
        c, _ = _so3(dtheta, mat[_EXP_DTHETA], mat[_JR_DTHETA], dtheta_x, dtheta_x2)
        _skew(Omega_B, skew_Omega)
        for i in range(3):
            xi = gains[i]
            fw[i, i] -= 2.0 * xi
            for j in range(3):
                jr_inv = (1.0 if i == j else 0.0) + 0.5 * dtheta_x[i, j] + c * dtheta_x2[i, j]
                fpsi[i, j] += -xi * xi * jr_inv + 2.0 * xi * skew_Omega[i, j]


@_helper
def _rhs(
    ctl: tuple[Any, ...],
    envs: tuple[np.ndarray, ...],
    node: int,
    g: np.ndarray,
    omega_B: np.ndarray,
    prm: np.ndarray,
    jac: bool,
    f: np.ndarray,
    fpsi: np.ndarray,
    fw: np.ndarray,
    fp: np.ndarray,
    vec: np.ndarray,
    mat: np.ndarray,
) -> None:
    """ω̇ of the model at environment node ``node`` into ``f`` (3,) and, if ``jac``, ∂ω̇/∂ψ
    (body right perturbation), ∂ω̇/∂ω, ∂ω̇/∂params into ``fpsi``, ``fw`` (3, 3), ``fp``
    (3, n_params) (zero otherwise): the sum of the model's terms (docs/models.md, *Equations
    and units*).

    ``ctl`` the model constants of :func:`_control_args`, ``envs`` the environment arrays of
    :func:`_env_arrays`; ``vec`` (RHS_VECTORS, 3), ``mat`` (RHS_MATRICES, 3, 3) work."""
    code, euler, weights, gains, omega_orbit, u_B, a_nom_t, dt, wheel_rate, store = ctl
    r_G, v_G, rho, sun_G, orbital = (
        envs[0][node], envs[1][node], envs[2][node], envs[3][node], envs[4][node],
    )  # fmt: skip
    npar = prm.shape[0]
    _zero(fpsi)
    _zero(fw)
    _zero(fp)
    _gravity_euler(euler, g, r_G, omega_B, jac, f, fpsi, fw, vec, mat)
    if code == MODEL_GYROSTAT or code == MODEL_UNCONTROLLED:
        _aero_moment(weights, g, v_G, rho, prm, PARAM_P_UNCONTROLLED, jac, f, fpsi, fp, vec, mat)
        if code == MODEL_GYROSTAT:
            _gyrostat_momentum(weights, omega_B, prm, PARAM_Q_GYROSTAT, jac, f, fw, fp, vec, mat)
        return
    _constant_torque(prm, PARAM_EPSILON, jac, f, fp)
    if npar >= N_PARAMS_WHEELS:
        stored = npar == N_PARAMS_AERO and store.shape[0] > 1
        _wheel_momentum(
            weights, node, dt, g, omega_B, prm, wheel_rate, store, stored, jac, f, fpsi, fw, fp,
            vec, mat,
        )  # fmt: skip
    if npar == N_PARAMS_AERO:
        _aero_moment(weights, g, v_G, rho, prm, PARAM_P_AERO, jac, f, fpsi, fp, vec, mat)
    if code == MODEL_ORBITAL:
        _orbital_control(gains, omega_orbit, u_B, g, orbital, omega_B, jac, f, fpsi, fw, vec, mat)
    elif code == MODEL_SOLAR:
        _solar_control(gains, g, sun_G, omega_B, jac, f, fpsi, fw, vec, mat)
    elif code == MODEL_ORBITAL_PD:
        _reference_control(
            gains, a_nom_t, g, orbital, r_G, v_G, omega_B, jac, f, fpsi, fw, vec, mat
        )


# Work of :func:`_step`: rows of ``v3`` (STEP_VECTORS, 3): the stage's φ and ω, its ω̇, φ × ω,
# φ × (φ × ω), the step's φ; slabs of ``m33`` (STEP_MATRICES, 3, 3): exp([φ]×), Jr(φ), [φ]×,
# [φ]×², g0 exp([φ]×), the stage's g (Earth rotation applied), ∂ω̇/∂ψ, ∂ω̇/∂ω, ∂(dexp⁻¹ω)/∂φ,
# Jr⁻¹(φ)
_PHI, _OMEGA, _OMEGA_DOT, _PHI_X_OMEGA, _PHI_X_PHI_X_OMEGA, _PHI_STEP = range(6)
#: Rows of the vector work of :func:`_step`.
STEP_VECTORS = _PHI_STEP + 1
_ROT, _JR, _PHI_SKEW, _PHI_SKEW2, _G0_ROT, _G_STAGE, _FPSI, _FW, _DDEXP, _JR_INV = range(10)
#: Slabs of the matrix work of :func:`_step`.
STEP_MATRICES = _JR_INV + 1


@_helper
def _stage_derivatives(
    i: int,
    cih: float,
    n: int,
    rot: np.ndarray,
    jr: np.ndarray,
    ddexp: np.ndarray,
    jinv: np.ndarray,
    fpsi: np.ndarray,
    fw: np.ndarray,
    fp: np.ndarray,
    dkphi: np.ndarray,
    dkw: np.ndarray,
) -> None:
    """The derivatives of RK stage i > 0 with respect to x0 = (δθ0, ω0, params), column by
    column: with ∂φ = ci·h ∂kφ_(i−1), ∂ω = ∂ω0 + ci·h ∂kω_(i−1) and ∂ψ = Jr(φ) ∂φ + exp(φ)ᵀ ∂δθ0
    (the stage's body perturbation), ∂kφ_i = ∂(dexp⁻¹ω)/∂φ ∂φ + Jr⁻¹(φ) ∂ω and ∂kω_i =
    ∂ω̇/∂ψ ∂ψ + ∂ω̇/∂ω ∂ω + ∂ω̇/∂params (``cih`` = ci·h; the stage's matrices as in
    :func:`_step`). Each sum runs in the order of a matrix product."""
    for b in range(n):
        p0 = cih * dkphi[i - 1, 0, b]
        p1 = cih * dkphi[i - 1, 1, b]
        p2 = cih * dkphi[i - 1, 2, b]
        w0 = cih * dkw[i - 1, 0, b]
        w1 = cih * dkw[i - 1, 1, b]
        w2 = cih * dkw[i - 1, 2, b]
        if b == 3:
            w0 += 1.0
        elif b == 4:
            w1 += 1.0
        elif b == 5:
            w2 += 1.0
        s0 = jr[0, 0] * p0 + jr[0, 1] * p1 + jr[0, 2] * p2
        s1 = jr[1, 0] * p0 + jr[1, 1] * p1 + jr[1, 2] * p2
        s2 = jr[2, 0] * p0 + jr[2, 1] * p1 + jr[2, 2] * p2
        if b < 3:
            s0 += rot[b, 0]
            s1 += rot[b, 1]
            s2 += rot[b, 2]
        for a in range(3):
            dkphi[i, a, b] = (ddexp[a, 0] * p0 + ddexp[a, 1] * p1 + ddexp[a, 2] * p2) + (
                jinv[a, 0] * w0 + jinv[a, 1] * w1 + jinv[a, 2] * w2
            )
            dkw_ab = (fpsi[a, 0] * s0 + fpsi[a, 1] * s1 + fpsi[a, 2] * s2) + (
                fw[a, 0] * w0 + fw[a, 1] * w1 + fw[a, 2] * w2
            )
            if b >= 6:
                dkw_ab += fp[a, b - 6]
            dkw[i, a, b] = dkw_ab


@_helper
def _step(
    ctl: tuple[Any, ...],
    envs: tuple[np.ndarray, ...],
    j: int,
    dirn: int,
    h: float,
    g0: np.ndarray,
    w0: np.ndarray,
    prm: np.ndarray,
    jac: bool,
    g1: np.ndarray,
    w1: np.ndarray,
    big_phi: np.ndarray,
    rzs: np.ndarray,
    kv: np.ndarray,
    dk: np.ndarray,
    v3: np.ndarray,
    m33: np.ndarray,
    fp: np.ndarray,
    rhs_vec: np.ndarray,
    rhs_mat: np.ndarray,
) -> None:
    """One RKMK4 step of length h from node j (nodes j, j+dirn, j+2·dirn) into g1, ω1 and
    (if ``jac``) Φ = ``big_phi``.

    ``ctl`` the model constants (:func:`_rhs`), ``envs`` = (r, v, ρ, sun, orbital) arrays;
    ``rzs`` (2, 3, 3) the Earth rotation over h/2 and h; work arrays ``kv`` (2, 4, 3) and
    ``dk`` (2, 4, 3, n) (the stages of φ, ω and of their derivatives), ``v3``
    (STEP_VECTORS, 3), ``m33`` (STEP_MATRICES, 3, 3), ``fp`` (3, n_params), ``rhs_vec``,
    ``rhs_mat`` (:func:`_rhs`).

    Stage 0 starts at φ = 0, where exp([φ]×) = Jr(φ) = Jr⁻¹(φ) = I and dexp⁻¹ω = ω: its
    attitude is g0, and its derivatives are ∂kφ_0 = ∂ω0 and ∂kω_0 = (∂ω̇/∂ψ, ∂ω̇/∂ω,
    ∂ω̇/∂params), the values the general stage gives there."""
    npar = prm.shape[0]
    n = 6 + npar
    kphi, kw, dkphi, dkw = kv[0], kv[1], dk[0], dk[1]
    phi, w, f, pw, ppw, phi1 = (
        v3[_PHI], v3[_OMEGA], v3[_OMEGA_DOT], v3[_PHI_X_OMEGA], v3[_PHI_X_PHI_X_OMEGA],
        v3[_PHI_STEP],
    )  # fmt: skip
    rot, jr, phi_x, phi_x2 = m33[_ROT], m33[_JR], m33[_PHI_SKEW], m33[_PHI_SKEW2]
    g0_rot, g_stage = m33[_G0_ROT], m33[_G_STAGE]
    fpsi, fw, ddexp, jinv = m33[_FPSI], m33[_FW], m33[_DDEXP], m33[_JR_INV]
    _rhs(ctl, envs, j, g0, w0, prm, jac, f, fpsi, fw, fp, rhs_vec, rhs_mat)
    for m in range(3):
        kphi[0, m] = w0[m]
        kw[0, m] = f[m]
    if jac:
        for a in range(3):
            for b in range(n):
                dkphi[0, a, b] = 1.0 if b == 3 + a else 0.0
                if b < 3:
                    dkw[0, a, b] = fpsi[a, b]
                elif b < 6:
                    dkw[0, a, b] = fw[a, b - 3]
                else:
                    dkw[0, a, b] = fp[a, b - 6]
    for i in range(1, 4):
        cih = (0.5 if i < 3 else 1.0) * h
        node = j + dirn if i < 3 else j + 2 * dirn
        for m in range(3):
            phi[m] = cih * kphi[i - 1, m]
            w[m] = w0[m] + cih * kw[i - 1, m]
        c, dc = _so3(phi, rot, jr, phi_x, phi_x2)
        _mm3(g0, rot, g0_rot)
        _mm3(rzs[0] if i < 3 else rzs[1], g0_rot, g_stage)
        _rhs(ctl, envs, node, g_stage, w, prm, jac, f, fpsi, fw, fp, rhs_vec, rhs_mat)
        _cross(phi, w, pw)
        _cross(phi, pw, ppw)
        for m in range(3):
            kphi[i, m] = w[m] + 0.5 * pw[m] + c * ppw[m]
            kw[i, m] = f[m]
        if jac:
            pdw = phi[0] * w[0] + phi[1] * w[1] + phi[2] * w[2]
            _skew(w, ddexp)
            for a in range(3):
                for b in range(3):
                    ddexp[a, b] = -0.5 * ddexp[a, b]
            for a in range(3):
                ddexp[a, a] += c * pdw
                for b in range(3):
                    ddexp[a, b] += c * (phi[a] * w[b] - 2.0 * w[a] * phi[b])
                    ddexp[a, b] += 2.0 * dc * ppw[a] * phi[b]
            for a in range(3):
                for b in range(3):
                    jinv[a, b] = (1.0 if a == b else 0.0) + 0.5 * phi_x[a, b] + c * phi_x2[a, b]
            _stage_derivatives(i, cih, n, rot, jr, ddexp, jinv, fpsi, fw, fp, dkphi, dkw)
    h6 = h / 6.0
    for m in range(3):
        phi1[m] = h6 * (kphi[0, m] + 2.0 * kphi[1, m] + 2.0 * kphi[2, m] + kphi[3, m])
        w1[m] = w0[m] + h6 * (kw[0, m] + 2.0 * kw[1, m] + 2.0 * kw[2, m] + kw[3, m])
    _so3(phi1, rot, jr, phi_x, phi_x2)
    _mm3(g0, rot, g0_rot)
    _mm3(rzs[1], g0_rot, g1)
    if jac:
        # Φ = [[Jr(φ1) ∂φ1 + exp(φ1)ᵀ ∂δθ0], [∂ω1], [∂params = I]], ∂φ1, ∂ω1 the RK4 sums
        for b in range(n):
            d0 = h6 * (
                dkphi[0, 0, b] + 2.0 * dkphi[1, 0, b] + 2.0 * dkphi[2, 0, b] + dkphi[3, 0, b]
            )
            d1 = h6 * (
                dkphi[0, 1, b] + 2.0 * dkphi[1, 1, b] + 2.0 * dkphi[2, 1, b] + dkphi[3, 1, b]
            )
            d2 = h6 * (
                dkphi[0, 2, b] + 2.0 * dkphi[1, 2, b] + 2.0 * dkphi[2, 2, b] + dkphi[3, 2, b]
            )
            for a in range(3):
                top = jr[a, 0] * d0 + jr[a, 1] * d1 + jr[a, 2] * d2
                if b < 3:
                    top += rot[b, a]
                big_phi[a, b] = top
                dw1 = h6 * (dkw[0, a, b] + 2.0 * dkw[1, a, b] + 2.0 * dkw[2, a, b] + dkw[3, a, b])
                if b == 3 + a:
                    dw1 += 1.0
                big_phi[3 + a, b] = dw1
            for a in range(6, n):
                big_phi[a, b] = 1.0 if a == b else 0.0


@_entry
def _integrate(
    ctl: tuple[Any, ...],
    envs: tuple[np.ndarray, ...],
    j0: int,
    dirn: int,
    h: float,
    counts: np.ndarray,
    g0: np.ndarray,
    w0: np.ndarray,
    prm: np.ndarray,
    jac: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps of length h from node j0; records the state after each block of ``counts[block]``
    steps."""
    n_blocks = counts.shape[0]
    n = 6 + prm.shape[0]
    out_g = np.empty((n_blocks + 1, 3, 3))
    out_w = np.empty((n_blocks + 1, 3))
    out_phi = np.empty((n_blocks, n, n)) if jac else np.empty((0, n, n))
    rzs = np.empty((2, 3, 3))
    _rz(0.5 * h, rzs[0])
    _rz(h, rzs[1])
    kv, dk = np.empty((2, 4, 3)), np.empty((2, 4, 3, n))
    v3, m33 = np.empty((STEP_VECTORS, 3)), np.empty((STEP_MATRICES, 3, 3))
    fp = np.empty((3, n - 6))
    rhs_vec, rhs_mat = np.empty((RHS_VECTORS, 3)), np.empty((RHS_MATRICES, 3, 3))
    mats = np.empty((3, n, n))  # Φ of the step, the product so far, the next product
    gs, ws = np.empty((2, 3, 3)), np.empty((2, 3))  # the state before and after a step
    _copy(g0, gs[0])
    _copy(g0, out_g[0])
    for a in range(3):
        ws[0, a] = out_w[0, a] = w0[a]
    j = j0
    cur = 0
    for block in range(n_blocks):
        _eye(mats[1])
        for _ in range(counts[block]):
            _step(
                ctl, envs, j, dirn, h, gs[cur], ws[cur], prm, jac, gs[1 - cur], ws[1 - cur],
                mats[0], rzs, kv, dk, v3, m33, fp, rhs_vec, rhs_mat,
            )  # fmt: skip
            cur = 1 - cur
            if jac:
                _mm(mats[0], mats[1], mats[2])
                _copy(mats[2], mats[1])
            j += 2 * dirn
        _copy(gs[cur], out_g[block + 1])
        for a in range(3):
            out_w[block + 1, a] = ws[cur, a]
        if jac:
            _copy(mats[1], out_phi[block])
    return out_g, out_w, out_phi


@_entry
def _accelerations(
    ctl: tuple[Any, ...],
    envs: tuple[np.ndarray, ...],
    nodes: np.ndarray,
    g: np.ndarray,
    w: np.ndarray,
    prm: np.ndarray,
    jac: bool,
) -> np.ndarray:
    """ω̇ at ``nodes``; ``jac`` is False, passed in so that :func:`_rhs` is the integrator's
    compiled specialization (a constant False would type as a literal and compile another)."""
    out = np.empty((nodes.shape[0], 3))
    npar = prm.shape[1]
    fpsi, fw, fp = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, npar))
    rhs_vec, rhs_mat = np.empty((RHS_VECTORS, 3)), np.empty((RHS_MATRICES, 3, 3))
    for i in range(nodes.shape[0]):
        _rhs(ctl, envs, nodes[i], g[i], w[i], prm[i], jac, out[i], fpsi, fw, fp, rhs_vec, rhs_mat)
    return out


# ---------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------


#: The compiled entry points a run calls (the rest are compiled into them): numba's
#: dispatchers, which a command checks in numba's cache before it announces a compilation, or
#: the ahead-of-time build's functions.
ENTRY_KERNELS: tuple[Any, ...] = (
    (_integrate, _accelerations) if _AOT is None else (_AOT._integrate, _AOT._accelerations)  # type: ignore[attr-defined]
)
_integrate_kernel, _accelerations_kernel = ENTRY_KERNELS


def _params(model: MotionModel, params: npt.ArrayLike) -> np.ndarray:
    prm = np.array(params, dtype=float, order="C")
    if prm.shape != (model.n_params,):
        raise ValueError(
            f"params: shape {prm.shape}, expected ({model.n_params},) for the {model.kind} model"
        )
    return prm


#: The stored aerodynamic momentum S of :func:`stored_aero`, made once per (environment,
#: nominal attitude): the filter calls :func:`flow` once per grid step, and S is a cumulative
#: integral over the whole grid. Keyed on the Environment itself (a frozen dataclass compared
#: by identity), weakly, so an entry lives as long as its environment and a new environment
#: never meets another's entry; inside, keyed on the bytes of the nominal attitude a_nom.
_STORED_AERO: weakref.WeakKeyDictionary[Environment, dict[bytes, np.ndarray]] = (
    weakref.WeakKeyDictionary()
)


def stored_aero(model: MotionModel, env: Environment) -> np.ndarray:
    """S (M, 3, 3) per node: the momentum (/I1, inertial axes as q0) the wheels have taken up
    from the aerodynamic moment by node j is S[j] p (docs/models.md, *Aerodynamic moment*).

    The controller holds the body, so the wheels absorb the external torque: d(h/I1)/dt =
    Rz(ωe τ)ᵀ g κ (v_b × p) = κ Rz(ωe τ)ᵀ [v]× g p, integrated (trapezoid, from env.t0) along
    the nominal attitude g = Oᵀ a_nom of the orbital models. In orbital orientation the
    gyroscopic torque of that momentum cancels the moment's component across the orbit normal
    (the body turns at ω0); without it the filter would count it twice. Zero (1, 3, 3) for the
    other models (solar: the body hardly turns, ω × h ≈ 0; generic: no nominal attitude).

    Made once per environment and nominal attitude (:data:`_STORED_AERO`); the environment's
    arrays are taken as fixed once it is built (it is frozen; its arrays are not written)."""
    if not (model.aero and model.kind.orbital):
        return np.zeros((1, 3, 3))
    per_env = _STORED_AERO.get(env)
    if per_env is None:
        per_env = _STORED_AERO[env] = {}
    key = model.nominal.tobytes()
    store = per_env.get(key)
    if store is None:
        store = per_env[key] = _make_stored_aero(model.nominal, env)
    return store


def _make_stored_aero(a_nom: np.ndarray, env: Environment) -> np.ndarray:
    """S of :func:`stored_aero` along the nominal attitude ``a_nom`` (body → orbital)."""
    tau = np.arange(env.n_nodes) * env.dt
    rz = frames.rotation_z(OMEGA_EARTH * tau)  # as _rz: inertial (Greenwich at t0) → Greenwich
    v = np.asarray(env.v, dtype=float)
    kappa = np.asarray(env.rho, dtype=float) * np.linalg.norm(v, axis=1)
    sv = frames.skew(v)
    g_nom = np.transpose(env.orbital, (0, 2, 1)) @ a_nom
    dstore_dt = kappa[:, None, None] * np.transpose(rz, (0, 2, 1)) @ sv @ g_nom
    out = np.zeros_like(dstore_dt)
    out[1:] = np.cumsum(0.5 * env.dt * (dstore_dt[1:] + dstore_dt[:-1]), axis=0)
    return np.ascontiguousarray(out)


def _control_args(model: MotionModel, env: Environment) -> tuple:
    """The model constants of the kernels (:func:`_rhs`): (code, the Euler coefficients
    (μ, (1−λ)/(1+λμ), −(1 − λ + λμ)), the torque weights (1, λ/(1+λμ), λ), ξ per axis, ω0,
    u = a_nom row 2, a_nomᵀ, the environment's grid step, the wheel rate ṙ, the stored
    aerodynamic momentum :func:`stored_aero`)."""
    code, euler, weights, gains, u_B, a_nom_t, wheel_rate = model._kernel
    store = stored_aero(model, env)
    return (
        code, euler, weights, gains, float(env.omega0), u_B, a_nom_t, float(env.dt), wheel_rate,
        store,
    )  # fmt: skip


def _env_arrays(env: Environment) -> tuple:
    """(r, v, ρ, sun, orbital) of the Environment as contiguous float arrays."""
    return (
        np.ascontiguousarray(env.r, dtype=float),
        np.ascontiguousarray(env.v, dtype=float),
        np.ascontiguousarray(env.rho, dtype=float),
        np.ascontiguousarray(env.sun, dtype=float),
        np.ascontiguousarray(env.orbital, dtype=float),
    )


def _run(
    model: MotionModel,
    env: Environment,
    nodes: list[int],
    g0: npt.ArrayLike,
    omega0: npt.ArrayLike,
    params: npt.ArrayLike,
    jacobian: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    diffs = [b - a for a, b in itertools.pairwise(nodes)]
    if any(d % 2 for d in diffs):
        raise ValueError("time steps must be multiples of 2 * env.dt (one RK4 step)")
    if all(d >= 0 for d in diffs):
        dirn = 1
    elif all(d <= 0 for d in diffs):
        dirn = -1
    else:
        raise ValueError("the time grid must be monotonic (all increasing or all decreasing)")
    g = np.array(g0, dtype=float, order="C")  # writable: one compiled specialization
    w0 = np.array(omega0, dtype=float, order="C")
    if g.shape != (3, 3) or w0.shape != (3,):
        raise ValueError(f"g0 {g.shape}, omega0 {w0.shape}: expected (3, 3) and (3,)")
    counts = np.array([abs(d) // 2 for d in diffs], dtype=np.int64)
    return _integrate_kernel(
        _control_args(model, env),
        _env_arrays(env),
        int(nodes[0]),
        dirn,
        2.0 * env.dt * dirn,
        counts,
        g,
        w0,
        _params(model, params),
        bool(jacobian),
    )


def angular_acceleration(
    model: MotionModel,
    env: Environment,
    j: npt.ArrayLike,
    g: npt.ArrayLike,
    omega: npt.ArrayLike,
    params: npt.ArrayLike,
) -> np.ndarray:
    """ω̇ (s⁻²) of the model's Euler equations at environment nodes ``j`` (N,).

    ``g`` (N,3,3), ``omega`` (N,3) rad/s, ``params`` (n_params,) or (N, n_params) in SI.
    """
    nodes = np.atleast_1d(np.asarray(j, dtype=np.int64))
    n = len(nodes)
    if np.any(nodes < 0) or np.any(nodes >= env.n_nodes):
        raise ValueError(f"node indices must lie in [0, {env.n_nodes - 1}]")
    # writable C-contiguous copies: one compiled specialization (a broadcast or read-only
    # array would be another type to compile and to load)
    g = np.array(np.broadcast_to(g, (n, 3, 3)), dtype=float, order="C")
    w = np.array(np.broadcast_to(omega, (n, 3)), dtype=float, order="C")
    prm = np.asarray(params, dtype=float)
    if prm.shape[-1:] != (model.n_params,):
        raise ValueError(f"params: last dimension must be {model.n_params} ({model.kind})")
    prm = np.array(np.broadcast_to(prm, (n, model.n_params)), order="C")
    nodes = np.array(nodes, order="C")
    return _accelerations_kernel(
        _control_args(model, env), _env_arrays(env), nodes, g, w, prm, False
    )


def flow(
    model: MotionModel,
    env: Environment,
    t_from: float,
    t_to: float,
    g0: npt.ArrayLike,
    omega0: npt.ArrayLike,
    params: npt.ArrayLike,
    jacobian: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Integrate from ``t_from`` to ``t_to`` (s since env.t0; backwards if t_to < t_from).

    Returns (g1, ω1, Φ) with Φ = ∂(δθ1, ω1, params)/∂(δθ0, ω0, params), (6+n_params)², SI,
    δθ the body-frame right perturbation g = ĝ @ rotvec_to_matrix(δθ); Φ is None if not
    ``jacobian``.
    """
    nodes = [env.index(t_from, "t_from"), env.index(t_to, "t_to")]
    out_g, out_w, out_phi = _run(model, env, nodes, g0, omega0, params, jacobian)
    return out_g[1], out_w[1], (out_phi[0] if jacobian else None)


def propagate(
    model: MotionModel,
    env: Environment,
    t_grid: npt.ArrayLike,
    g0: npt.ArrayLike,
    omega0: npt.ArrayLike,
    params: npt.ArrayLike,
    jacobian: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States along ``t_grid`` (s since env.t0, monotonic, steps multiples of 2·dt).

    Returns g (K,3,3), ω (K,3) and Phis (K−1, n, n), Phis[k] the Jacobian of the step
    t_grid[k] → t_grid[k+1] (convention of :func:`flow`); Phis is empty (0, n, n) if not
    ``jacobian`` (g and ω are the same).
    """
    nodes = env.nodes(np.atleast_1d(t_grid), "t_grid").tolist()
    return _run(model, env, nodes, g0, omega0, params, jacobian)


def _angle_basis(gamma: float, delta: float, beta: float) -> np.ndarray:
    """S with δθ = S · d(γ, δ, β): g(γ,δ,β) = R2(δ+π/2) R3(β) R1(γ) (docs/method.md §3)."""
    sg, cg = np.sin(gamma), np.cos(gamma)
    sb, cb = np.sin(beta), np.cos(beta)
    return np.array([[1.0, sb, 0.0], [0.0, cb * cg, sg], [0.0, -cb * sg, cg]])


def phase_size(model: MotionModel) -> int:
    """Length of the phase vector of §7: 12 (15 for the gyrostat)."""
    return 9 + model.n_params


def phase_step(
    model: MotionModel, env: Environment, t_from: float, t_to: float, x: npt.ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """F_n of §7 on x = (γg, δg, βg, ω1..3, p/ε (3) [, q (3)], Δ1..3), SI; returns (x', ∂F/∂x).

    Angles in rad (the output angles are those of
    :func:`estimator.astro.frames.angles_from_matrix`),
    ω rad/s, p m/kg, q s⁻¹, ε s⁻², Δ nT; parameters and Δ are carried unchanged.
    """
    x = np.asarray(x, dtype=float)
    n = phase_size(model)
    if x.shape != (n,):
        raise ValueError(f"phase vector: shape {x.shape}, expected ({n},) for {model.kind}")
    npar = model.n_params
    g0 = frames.matrix_from_angles(x[0], x[1], x[2])
    g1, w1, phi = flow(model, env, t_from, t_to, g0, x[3:6], x[6 : 6 + npar])
    assert phi is not None  # flow's jacobian=True
    ang1 = np.array(frames.angles_from_matrix(g1), dtype=float)
    x1 = x.copy()
    x1[0:3] = ang1
    x1[3:6] = w1
    s0 = _angle_basis(x[0], x[1], x[2])
    s1 = _angle_basis(*ang1)
    m = 6 + npar
    dx1_dx = np.eye(n)
    dx1_dx[:m, :m] = phi
    dx1_dx[0:3, :m] = np.linalg.solve(s1, phi[0:3])
    dx1_dx[:m, 0:3] = dx1_dx[:m, 0:3] @ s0
    return x1, dx1_dx
