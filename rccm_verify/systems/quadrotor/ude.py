"""Uncertainty and disturbance estimator (UDE) of the disturbance force, in integral form.

The estimator `f_hat' = -lambda_d (f_hat - (m v' - m g_I - R e3 f_t))` would need `v'`; it is
realised without differentiating `v` by the internal state `xi (B, 3)`:
`f_hat = lambda_d (m v - xi)`, `xi' = m g_I + R e3 f_t + f_hat`, with `f_t = m u[:, 0]` the thrust.
Substituting gives back the filter above, so for a constant disturbance force `f_d` the error
obeys `f_hat - f_d = (f_hat(0) - f_d) exp(-lambda_d t)` exactly in continuous time.
`xi` is integrated by the simulator together with the state. Shapes: `x (B, 15)`, `u (B, 4)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from rccm_verify.errors import InputError

__all__ = ["UDE"]


@dataclass(frozen=True)
class UDE:
    """Estimator of the disturbance force `f_d (B, 3)` (newtons) with bandwidth `lambda_d`."""

    lambda_d: float = 0.5
    mass: float = 1.0
    gravity: float = 9.81

    def __post_init__(self) -> None:
        for name in ("lambda_d", "mass", "gravity"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"UDE {name} must be a positive finite number, got {value!r}")

    @property
    def dim(self) -> int:
        """Size of the internal state `xi`."""
        return 3

    def initial_state(self, x: Tensor, f_hat0: Tensor | None = None) -> Tensor:
        """`xi (B, 3)` such that the estimate at `x` equals `f_hat0` (default zero)."""
        xi = self.mass * x[:, 3:6]
        return xi if f_hat0 is None else xi - f_hat0 / self.lambda_d

    def estimate(self, x: Tensor, xi: Tensor) -> Tensor:
        """Force estimate `f_hat (B, 3) = lambda_d (m v - xi)`."""
        return self.lambda_d * (self.mass * x[:, 3:6] - xi)

    def state_derivative(self, x: Tensor, u: Tensor, xi: Tensor) -> Tensor:
        """`xi' (B, 3) = m g_I + R e3 m u_0 + f_hat`."""
        thrust_axis = x[:, 6:15].reshape(-1, 3, 3)[:, :, 2]
        gravity = torch.zeros_like(thrust_axis)
        gravity[:, 2] = -self.mass * self.gravity
        return gravity + thrust_axis * (self.mass * u[:, 0:1]) + self.estimate(x, xi)
