"""Emulation of the public reference implementation's RCCM + UDE run, for the cross-check on
the spiral benchmark only (the case study's default: the principled `rccm_verify.systems.quadrotor.ude.UDE` + `plan`).

Read off the reference's simulation loop and its closed-form spiral planner, three differences
reproduce its published maxima of `||z - z*||` (0.9788 / 0.3342 / 0.1380 over all t / t >= 3 s /
t >= 7 s); with the plant ignoring omega_d (`rate_disturbance=False`) on the published checkpoint:

| estimator \\ re-planned rates | ours (`plan`)          | reference (`ReferenceSpiral`) |
|------------------------------|------------------------|-------------------------------|
| ours (`UDE`, RK4 with plant) | 0.8852 / 0.3873 / 0.0601 | 0.8852 / 0.3781 / 0.1380    |
| reference (`ReferenceUDE`)   | 0.9788 / 0.3285 / 0.0692 | 0.9788 / 0.3344 / 0.1374    |

1. Estimator start (`ReferenceUDE`): its integral starts at zero and skips the first sample, so
   `f_hat` jumps to `lambda m v(0)` at the second sample instead of starting at 0; this alone
   sets the maximum over all t (the transient).
2. Estimator discretisation (`ReferenceUDE`): forward Euler once per sample that pairs the velocity
   at `t_k` with the integral up to `t_{k+1}` and applies the result at `t_{k+1}`.
3. Re-planned body rates (`ReferenceSpiral`): its planner's pitch rate is `-x_B* . j`, not
   `x_B* . j / (f_t*/m)` (sign flipped and not divided by the specific thrust, ~9.8), and its yaw
   rate is 0 although the `y_B* _|_ x_C` construction needs `omega_x (z_B* . x_C) / (x_B* . x_C)`.
   Both vanish without an estimate (so the other cases agree), but with the estimate's x component
   the reference `(x*, u*)` violate `R*' = R* hat(omega*)`; the wrong `u*` is what the controller
   tracks and what `z*` contains, which sets the maximum after 7 s (0.069 -> 0.138).
Times and shapes as in `rccm_verify.systems.quadrotor.simulation`: `x (B, 15)`, `u (B, 4)`, forces in newtons.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from rccm_verify.errors import InputError
from rccm_verify.systems.quadrotor.planner import Reference, Spiral, plan
from rccm_verify.systems.quadrotor.ude import UDE

__all__ = ["ReferenceUDE", "ReferenceSpiral"]


@dataclass(frozen=True)
class ReferenceUDE:
    """The reference implementation's sampled UDE (a `SampledEstimator`), state `[xi, f_hat]
    (B, 6)`, both zero at sample 0. After the control `u_k` of sample k (k >= 1):
    `xi <- xi + dt (f_hat_k + m g_I + R_k e3 m u_k0)`; for every k:
    `f_hat_{k+1} = lambda_d (m v_k - xi)`. For a plant with constant acceleration this is the
    forward-Euler filter `f_hat_{k+1} - f_d = (1 - lambda_d dt) (f_hat_k - f_d)` from
    `f_hat_1 = lambda_d m v_0`."""

    lambda_d: float = 0.5
    mass: float = 1.0
    gravity: float = 9.81

    def __post_init__(self) -> None:
        UDE(self.lambda_d, self.mass, self.gravity)  # same parameter checks (InputError)

    def initial_state(self, x: Tensor) -> Tensor:
        """Zeros `(B, 6)`: integral and estimate."""
        return x.new_zeros(x.shape[0], 6)

    def estimate(self, state: Tensor) -> Tensor:
        """The held estimate `f_hat (B, 3)`."""
        return state[:, 3:6]

    def update(self, k: int, dt: float, x: Tensor, u: Tensor, state: Tensor) -> Tensor:
        """State for sample k + 1 from `x, u` at sample k."""
        xi, f_hat = state[:, 0:3], state[:, 3:6]
        if k > 0:
            thrust_axis = x[:, 6:15].reshape(-1, 3, 3)[:, :, 2]
            force = thrust_axis * (self.mass * u[:, 0:1]) + f_hat
            force[:, 2] -= self.mass * self.gravity
            xi = xi + dt * force
        return torch.cat((xi, self.lambda_d * (self.mass * x[:, 3:6] - xi)), -1)


@dataclass(frozen=True)
class ReferenceSpiral:
    """`PlannedReference` on a `Spiral` with the reference planner's re-planned body rates:
    `plan` for `x*`, thrust and roll rate, then `omega_y* = -x_B* . j` and `omega_z* = 0`
    (`j` the flat jerk; the estimate's rate is not used, as in `PlannedReference`)."""

    trajectory: Spiral = Spiral()
    mass: float = 1.0
    gravity: float = 9.81

    def __post_init__(self) -> None:
        if not isinstance(self.trajectory, Spiral):
            raise InputError("the reference implementation's planner emulation needs a Spiral")

    def __call__(self, t: Tensor, f_hat: Tensor | None = None) -> Reference:
        flat = self.trajectory(t)
        ref = plan(flat, f_hat, mass=self.mass, gravity=self.gravity)
        x_b = ref.x_star[:, 6:15].reshape(-1, 3, 3)[:, :, 0]
        u_star = ref.u_star.clone()
        u_star[:, 2] = -(x_b * flat.j).sum(-1)
        u_star[:, 3] = 0.0
        return Reference(ref.x_star, u_star, ref.w_star)
