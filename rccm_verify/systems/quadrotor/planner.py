"""Quadrotor reference trajectories by differential flatness (batched torch, float64).

A flat output is the position `p*(t)` with derivatives up to jerk and the yaw `psi*(t)` with its
rate. With an optional disturbance-force estimate `f_hat` (mass m, `g_I = (0, 0, -g)`):
`a = p*'' - g_I - f_hat/m` (the specific thrust `f*/m`), `c = |a| = f_t*/m`, `z_B = a/c`,
`x_C = (cos psi, sin psi, 0)`, `y_B = z_B x x_C / |z_B x x_C|`, `x_B = y_B x z_B`,
`R* = [x_B, y_B, z_B]` (columns, body to inertial). The body rates follow from `R' = R hat(omega)`:
with `j = a' = p*''' - f_hat'/m`,
`omega_x = -y_B . j / c`, `omega_y = x_B . j / c` (from `z_B' = omega_y x_B - omega_x y_B`), and
`omega_z = (omega_x z_B . x_C + psi' y_B . y_C) / (x_B . x_C)` with `y_C = (-sin psi, cos psi, 0)`
(from `d/dt (y_B . x_C) = 0`, the constraint this construction of `y_B` imposes). This is the
yaw-rate formula of Faessler, Franchi and Scaramuzza (2017) rewritten for the `y_B _|_ x_C`
construction used here, so that `x*, u*` satisfy the dynamics exactly.

Outputs follow docs/design.md: `x* = [p*, v*, vec(R*)] (T, 15)` (row-major), `u* = [c, omega]
(T, 4)`, `w* = [f_hat/m, 0] (T, 6)`. Times `t` have shape `(T,)`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch
from torch import Tensor

from rccm_verify.errors import InputError

__all__ = [
    "FlatOutput",
    "FlatTrajectory",
    "Spiral",
    "Hover",
    "Circle",
    "PRESETS",
    "make_trajectory",
    "Reference",
    "plan",
]

# A reference whose specific thrust or heading construction is this close to singular cannot be
# flown by a rate-controlled quadrotor (free fall, or thrust axis parallel to the heading x_C).
_SINGULAR = 1e-9


@dataclass(frozen=True)
class FlatOutput:
    """Flat output and derivatives at `T` times: `p, v, a, j (T, 3)`, `psi, psi_dot (T,)`."""

    p: Tensor
    v: Tensor
    a: Tensor
    j: Tensor
    psi: Tensor
    psi_dot: Tensor


class FlatTrajectory(Protocol):
    """Anything that maps times `t (T,)` to a `FlatOutput`."""

    def __call__(self, t: Tensor) -> FlatOutput: ...


def _as_times(t: Tensor | float) -> Tensor:
    """Times as a 1-D tensor (`float` -> float64 `(1,)`)."""
    if not torch.is_tensor(t):
        t = torch.as_tensor(t, dtype=torch.float64)
    if t.ndim > 1:
        raise InputError(f"times must have shape (T,), got {tuple(t.shape)}")
    return t.reshape(-1)


@dataclass(frozen=True)
class Spiral:
    """`p*(t) = (speed t, radius cos(rate t), radius sin(rate t))`, `psi* = 0`.

    Defaults (1 rad/s, 3 m, 0.5 m/s) are the benchmark spiral of the case study.
    """

    rate: float = 1.0
    radius: float = 3.0
    speed: float = 0.5

    def __call__(self, t: Tensor) -> FlatOutput:
        t = _as_times(t)
        w, r = self.rate, self.radius
        c, s = torch.cos(w * t), torch.sin(w * t)
        one, zero = torch.ones_like(t), torch.zeros_like(t)
        p = torch.stack((self.speed * t, r * c, r * s), -1)
        v = torch.stack((self.speed * one, -r * w * s, r * w * c), -1)
        a = torch.stack((zero, -r * w**2 * c, -r * w**2 * s), -1)
        j = torch.stack((zero, r * w**3 * s, -r * w**3 * c), -1)
        return FlatOutput(p, v, a, j, zero, zero)


@dataclass(frozen=True)
class Hover:
    """Constant position and yaw."""

    position: tuple[float, float, float] = (0.0, 0.0, 1.0)
    yaw: float = 0.0

    def __call__(self, t: Tensor) -> FlatOutput:
        t = _as_times(t)
        zero3 = torch.zeros(t.shape + (3,), dtype=t.dtype, device=t.device)
        p = zero3 + torch.tensor(self.position, dtype=t.dtype, device=t.device)
        zero = torch.zeros_like(t)
        return FlatOutput(p, zero3, zero3, zero3, zero + self.yaw, zero)


@dataclass(frozen=True)
class Circle:
    """Horizontal circle `p*(t) = (radius cos(rate t), radius sin(rate t), height)` with a
    constant yaw rate `psi*(t) = yaw_rate t`."""

    radius: float = 1.5
    rate: float = 0.2
    height: float = 1.0
    yaw_rate: float = 0.0

    def __call__(self, t: Tensor) -> FlatOutput:
        t = _as_times(t)
        w, r = self.rate, self.radius
        c, s = torch.cos(w * t), torch.sin(w * t)
        zero = torch.zeros_like(t)
        p = torch.stack((r * c, r * s, zero + self.height), -1)
        v = torch.stack((-r * w * s, r * w * c, zero), -1)
        a = torch.stack((-r * w**2 * c, -r * w**2 * s, zero), -1)
        j = torch.stack((r * w**3 * s, -r * w**3 * c, zero), -1)
        return FlatOutput(p, v, a, j, self.yaw_rate * t, zero + self.yaw_rate)


PRESETS: dict[str, type] = {"spiral": Spiral, "hover": Hover, "circle": Circle}


def make_trajectory(name: str, **params: float) -> FlatTrajectory:
    """A preset by name (`spiral`, `hover`, `circle`); `InputError` for unknown names/params."""
    if name not in PRESETS:
        raise InputError(f"unknown trajectory {name!r} (presets: {', '.join(PRESETS)})")
    try:
        return PRESETS[name](**params)
    except TypeError as exc:
        raise InputError(f"trajectory {name!r}: {exc}") from None


@dataclass(frozen=True)
class Reference:
    """Planned reference at `T` times: `x_star (T, 15)`, `u_star (T, 4)`, `w_star (T, 6)`."""

    x_star: Tensor
    u_star: Tensor
    w_star: Tensor


def _per_time(value: Tensor | None, like: Tensor, name: str) -> Tensor:
    """`None` -> zeros; `(3,)` -> broadcast; `(T, 3)` kept. Same dtype as `like (T, 3)`."""
    if value is None:
        return torch.zeros_like(like)
    value = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if value.shape not in ((3,), like.shape):
        raise InputError(
            f"{name} must have shape (3,) or {tuple(like.shape)}, got {tuple(value.shape)}"
        )
    return value.expand_as(like)


def _singular_check(values: Tensor, what: str) -> None:
    bad = ~(values > _SINGULAR)
    if bool(bad.any()):
        k = int(torch.nonzero(bad)[0, 0])
        raise InputError(f"reference is singular ({what}) at time index {k}")


def plan(
    flat: FlatOutput,
    f_hat: Tensor | None = None,
    f_hat_dot: Tensor | None = None,
    *,
    mass: float = 1.0,
    gravity: float = 9.81,
) -> Reference:
    """Reference state and input from a flat output (formulas in the module docstring).

    `f_hat`, `f_hat_dot`: disturbance-force estimate and its rate, `(3,)` or `(T, 3)`, default 0.
    Raises `InputError` where the specific thrust vanishes or `z_B` is parallel to `x_C`.
    """
    f_hat = _per_time(f_hat, flat.a, "f_hat")
    f_hat_dot = _per_time(f_hat_dot, flat.a, "f_hat_dot")
    g_I = torch.tensor((0.0, 0.0, -gravity), dtype=flat.a.dtype, device=flat.a.device)
    acc = flat.a - g_I - f_hat / mass
    thrust = torch.linalg.vector_norm(acc, dim=-1)
    _singular_check(thrust, "zero thrust")
    z_b = acc / thrust[:, None]
    cos_psi, sin_psi = torch.cos(flat.psi), torch.sin(flat.psi)
    zero = torch.zeros_like(cos_psi)
    x_c = torch.stack((cos_psi, sin_psi, zero), -1)
    y_c = torch.stack((-sin_psi, cos_psi, zero), -1)
    y_raw = torch.linalg.cross(z_b, x_c)
    y_norm = torch.linalg.vector_norm(y_raw, dim=-1)
    _singular_check(y_norm, "thrust axis parallel to the heading")
    y_b = y_raw / y_norm[:, None]
    x_b = torch.linalg.cross(y_b, z_b)
    rot = torch.stack((x_b, y_b, z_b), -1)  # columns x_B, y_B, z_B

    jerk = flat.j - f_hat_dot / mass
    dot = lambda u, w: (u * w).sum(-1)  # noqa: E731
    omega_x = -dot(y_b, jerk) / thrust
    omega_y = dot(x_b, jerk) / thrust
    omega_z = (omega_x * dot(z_b, x_c) + flat.psi_dot * dot(y_b, y_c)) / dot(x_b, x_c)

    x_star = torch.cat((flat.p, flat.v, rot.reshape(-1, 9)), -1)
    u_star = torch.stack((thrust, omega_x, omega_y, omega_z), -1)
    w_star = torch.cat((f_hat / mass, torch.zeros_like(f_hat)), -1)
    return Reference(x_star, u_star, w_star)
