"""Geometric tracking controller for the rate-controlled quadrotor (Lee, Leok and McClamroch 2010,
in the simplified form used by the case study), batched torch.

With `e_p = p - p*`, `e_v = v - v*` and the reference thrust axis `z_B* = R* e3`:
`a_des = -Kp e_p - Kv e_v + (f_t*/m) z_B*`, thrust `T/m = a_des . z_B*`, `z_B,des = a_des/|a_des|`,
`y_B,des = z_B,des x x_C / |.|`, `x_B,des = y_B,des x z_B,des` (the planner's construction),
`e_R = 0.5 vee(R_des^T R - R^T R_des)`, `omega = R^T R* omega* - K_R e_R`.
The heading `x_C = (cos psi*, sin psi*, 0)` is read off the reference attitude: the planner makes
`y_B*` orthogonal to `x_C`, so `x_C = (y_B* x e3)/|y_B* x e3|` (and `x_B* . x_C > 0`).
Shapes: `x, x_star (B, 15)` as in docs/design.md, `u_star, u (B, 4) = [thrust/m, omega_B]`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from rccm_verify.errors import InputError
from rccm_verify.lie.so3 import attitude_error

__all__ = ["GeometricGains", "heading_from_attitude", "geometric_control", "GeometricController"]

_TINY = 1e-12


@dataclass(frozen=True)
class GeometricGains:
    """Diagonal gains `Kp = kp I`, `Kv = kv I`, `K_R = kr I` (the case study's values)."""

    kp: float = 0.5
    kv: float = 1.0
    kr: float = 2.4


def heading_from_attitude(R_star: Tensor) -> Tensor:
    """Heading `x_C (B, 3)` (horizontal unit vector) of a planner attitude `R_star (B, 3, 3)`."""
    y_b = R_star[..., :, 1]
    e3 = torch.zeros_like(y_b)
    e3[..., 2] = 1.0
    x_c = torch.linalg.cross(y_b, e3)
    norm = torch.linalg.vector_norm(x_c, dim=-1, keepdim=True)
    if bool((norm < _TINY).any()):
        raise InputError("reference attitude has a vertical y_B axis: heading undefined")
    x_c = x_c / norm
    sign = torch.sign((x_c * R_star[..., :, 0]).sum(-1, keepdim=True))
    return x_c * torch.where(sign == 0, torch.ones_like(sign), sign)


def geometric_control(
    x: Tensor, x_star: Tensor, u_star: Tensor, gains: GeometricGains = GeometricGains()
) -> Tensor:
    """`u (B, 4)` of the geometric controller (formulas in the module docstring)."""
    R = x[:, 6:15].reshape(-1, 3, 3)
    R_star = x_star[:, 6:15].reshape(-1, 3, 3)
    z_star = R_star[:, :, 2]
    a_des = (
        -gains.kp * (x[:, 0:3] - x_star[:, 0:3])
        - gains.kv * (x[:, 3:6] - x_star[:, 3:6])
        + u_star[:, 0:1] * z_star
    )
    thrust = (a_des * z_star).sum(-1, keepdim=True)
    a_norm = torch.linalg.vector_norm(a_des, dim=-1, keepdim=True)
    if bool((a_norm < _TINY).any()):
        raise InputError("geometric controller: desired acceleration is zero (free fall)")
    z_des = a_des / a_norm
    y_raw = torch.linalg.cross(z_des, heading_from_attitude(R_star))
    y_norm = torch.linalg.vector_norm(y_raw, dim=-1, keepdim=True)
    if bool((y_norm < _TINY).any()):
        raise InputError("geometric controller: desired thrust axis parallel to the heading")
    y_des = y_raw / y_norm
    x_des = torch.linalg.cross(y_des, z_des)
    R_des = torch.stack((x_des, y_des, z_des), -1)
    e_R = attitude_error(R, R_des)
    feedforward = (R.transpose(-1, -2) @ R_star @ u_star[:, 1:4, None]).squeeze(-1)
    omega = feedforward - gains.kr * e_R
    return torch.cat((thrust, omega), -1)


@dataclass(frozen=True)
class GeometricController:
    """`u = controller(t, x, x_star, u_star)` (the simulator's interface) of `geometric_control`."""

    gains: GeometricGains = GeometricGains()

    def __call__(self, t: float, x: Tensor, x_star: Tensor, u_star: Tensor) -> Tensor:
        return geometric_control(x, x_star, u_star, self.gains)
