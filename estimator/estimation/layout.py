"""Where each block of the estimator's state vector sits (docs/kalman.md, *The state*).

The tangent state of the filter (12), the smoother (13) and the least squares (7) is

    δx = (δθ, ω, params, Δ[, b_g][, μ])

δθ the attitude error (rad, body axes, the right perturbation of g), ω (rad/s), the model's
parameters (``n_params``: p (m/kg) or ε (s⁻²); then q (s⁻¹) of the gyrostat (2) or the wheel
momentum q0 (s⁻¹); then the aerodynamic p (m/kg)), the magnetometer bias Δ (nT), the gyro bias
b_g (rad/s) when a gyro is processed and the magnetometer mounting μ (rad, body axes) when it is
estimated. The multiplicative filter keeps the attitude as the matrix g and the rest as the
vector x = δx less δθ: :attr:`StateLayout.point` is the layout of x. One :class:`StateLayout`
is made where the state is set up and passed whole; every consumer takes its slices from it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

#: Size of each three-vector block.
_B3 = 3


@dataclass(frozen=True)
class StateLayout:
    """The slices of the blocks of δx = (δθ, ω, params, Δ[, b_g][, μ]) (module docstring).

    ``n_params``: 3, 6 or 9 parameters; ``has_gyro_bias``/``has_mounting``: whether b_g / μ
    are in the state; ``with_attitude``: False for x (the state less δθ, every block 3 earlier).
    """

    n_params: int
    has_gyro_bias: bool = False
    has_mounting: bool = False
    with_attitude: bool = True

    def __post_init__(self) -> None:
        if self.n_params not in (3, 6, 9):
            raise ValueError(f"n_params must be 3, 6 or 9, got {self.n_params}")

    def _at(self, first: int, size: int = _B3) -> slice:
        start = first - (0 if self.with_attitude else _B3)
        return slice(start, start + size)

    @property
    def point(self) -> StateLayout:
        """The layout of x, the state less δθ (the filter's point beside the matrix g)."""
        return replace(self, with_attitude=False)

    @property
    def attitude(self) -> slice:
        """δθ (rad): first in the tangent state."""
        if not self.with_attitude:
            raise ValueError("x (the state less δθ) has no attitude block")
        return self._at(0)

    @property
    def omega(self) -> slice:
        """ω (rad/s)."""
        return self._at(3)

    @property
    def dynamics(self) -> slice:
        """(δθ, ω, params): the block the step map's Jacobian Φ covers (δθ left out in x)."""
        return (
            self._at(0, 6 + self.n_params) if self.with_attitude else self._at(3, 3 + self.n_params)
        )

    @property
    def constants(self) -> slice:
        """(params, Δ[, b_g][, μ]): the blocks the step map F_n carries unchanged."""
        return slice(self.params.start, self.size)

    @property
    def base(self) -> slice:
        """(δθ, ω, params, Δ): the paper's state, before b_g and μ (δθ left out in x)."""
        return slice(0, self.bias.stop)

    @property
    def beyond_attitude(self) -> slice:
        """Where x (the state less δθ) sits in the tangent state: after δθ."""
        return slice(self.attitude.stop, self.size)

    @property
    def params(self) -> slice:
        """The model's parameters, all ``n_params``."""
        return self._at(6, self.n_params)

    @property
    def k(self) -> slice:
        """The first three parameters: p (m/kg) of (2), (3) or ε (s⁻²) of (4), (5)."""
        return self._at(6)

    @property
    def momentum(self) -> slice:
        """q (s⁻¹) of the gyrostat (2) or the wheel momentum q0 (s⁻¹): parameters 4–6."""
        if self.n_params < 6:
            raise ValueError(f"{self.n_params} parameters: no momentum block")
        return self._at(9)

    @property
    def aero(self) -> slice:
        """The aerodynamic p (m/kg): parameters 7–9."""
        if self.n_params < 9:
            raise ValueError(f"{self.n_params} parameters: no aerodynamic block")
        return self._at(12)

    @property
    def bias(self) -> slice:
        """Δ (nT), the magnetometer bias: after the parameters."""
        return self._at(6 + self.n_params)

    @property
    def gyro_bias(self) -> slice | None:
        """b_g (rad/s) after Δ, or None without a gyro."""
        return self._at(9 + self.n_params) if self.has_gyro_bias else None

    @property
    def mounting(self) -> slice | None:
        """μ (rad, body axes), last, or None when not estimated."""
        if not self.has_mounting:
            return None
        return self._at(9 + self.n_params + (_B3 if self.has_gyro_bias else 0))

    @property
    def size(self) -> int:
        """Dimension of the vector (the tangent state's, or x's without δθ)."""
        n = 9 + self.n_params + _B3 * (self.has_gyro_bias + self.has_mounting)
        return n if self.with_attitude else n - _B3

    def in_params(self, block: slice) -> slice:
        """``block`` (one of :attr:`k`, :attr:`momentum`, :attr:`aero`) within the parameter
        vector alone."""
        first = self.params.start
        return slice(block.start - first, block.stop - first)

    def with_blocks(self, gyro_bias: bool, mounting: bool) -> StateLayout:
        """The same parameters with b_g and μ in the state or not."""
        return replace(self, has_gyro_bias=gyro_bias, has_mounting=mounting)
