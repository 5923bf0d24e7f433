"""Closed-loop simulation of the planar quadrotor on R^4 x SO(2) x R with digital control.

The plant's state is split as `e = (p_x, p_z, v_x, v_z, phi_dot) (B, 5)` and the attitude
`rot = (cos phi, sin phi) (B, 2)`, the first column of `R`. Integrator: RK4 on the group (the
Munthe-Kaas form, whose right Jacobian is 1 on the abelian SO(2)): over a step from
`(e0, R0)`, `R = R0 exp(theta)` with `theta' = phi_dot`, and classical RK4 on `(e, theta)`;
the step ends at `R0 exp(theta_h)`, then `rot` is divided by its norm, so R is a rotation to
rounding at every step (`rotation_drift` reports the largest `|R^T R - I|` met).

Fields (the equations of `rccm_verify.systems.pvtol.dynamics` written out, `R01 = -sin`,
`R11 = cos`): `p' = R v`, `v_x' = phi_dot v_z - g sin + w cos`,
`v_z' = -phi_dot v_x - g cos + (u1 + u2)/m - w sin`, `phi_dot' = arm (u1 - u2) / J`.
Plain numpy: a step costs microseconds, where the batched torch field costs ~100 us per call.

Digital control: the controller is sampled at `t_k = k dt` and its output held over the step
(zero-order hold); the disturbance, a known signal, is evaluated at every RK stage. Records
are batch first, `(B, T, .)` at the sample times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor

from rccm_verify.errors import InputError
from rccm_verify.systems.pvtol.dynamics import PVTOLParams

__all__ = ["PlanarField", "SinusoidalDisturbance", "PlanarRun", "rk4_step", "to_state",
           "from_state", "simulate"]

# inputs(t) -> (u (B, 2), w (B,)) at a stage time t
Inputs = Callable[[float], "tuple[np.ndarray, np.ndarray]"]
Controller = Callable[[Tensor, Tensor, Tensor], Tensor]


@dataclass(frozen=True)
class PlanarField:
    """The PVTOL's vector field on `(e, rot)` (module docstring); SI units."""

    mass: float
    inertia: float
    gravity: float
    arm: float

    @classmethod
    def of(cls, params: PVTOLParams) -> PlanarField:
        """The field of the plant `params`."""
        return cls(params.mass, params.inertia, params.gravity, params.arm)

    def __call__(self, e: np.ndarray, rot: np.ndarray, u: np.ndarray, w: np.ndarray
                 ) -> np.ndarray:
        """`e' (B, 5)` at `e (B, 5)`, `rot (B, 2)`, `u (B, 2)`, `w (B,)`; `theta' = e[:, 4]`."""
        c, s = rot[:, 0], rot[:, 1]
        vx, vz, om = e[:, 2], e[:, 3], e[:, 4]
        g = self.gravity
        return np.stack((c * vx - s * vz, s * vx + c * vz,
                         om * vz - g * s + w * c,
                         -om * vx - g * c + (u[:, 0] + u[:, 1]) / self.mass - w * s,
                         self.arm * (u[:, 0] - u[:, 1]) / self.inertia), -1)


def _turn(rot: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """`rot (B, 2)` (first column of R) of `R exp(angle)`, `angle (B,)`."""
    ca, sa = np.cos(angle), np.sin(angle)
    return np.stack((rot[:, 0] * ca - rot[:, 1] * sa, rot[:, 1] * ca + rot[:, 0] * sa), -1)


def rk4_step(field: PlanarField, e: np.ndarray, rot: np.ndarray, t: float, h: float,
             inputs: Inputs) -> tuple[np.ndarray, np.ndarray]:
    """One group RK4 step of length `h` from `(e (B, 5), rot (B, 2))` at time `t`."""
    u, w = inputs(t)
    k_e = [field(e, rot, u, w)]
    k_th = [e[:, 4]]
    for c in (0.5, 0.5, 1.0):
        e_c = e + c * h * k_e[-1]
        u, w = inputs(t + c * h)
        k_e.append(field(e_c, _turn(rot, c * h * k_th[-1]), u, w))
        k_th.append(e_c[:, 4])
    e_next = e + (h / 6.0) * (k_e[0] + 2.0 * k_e[1] + 2.0 * k_e[2] + k_e[3])
    theta = (h / 6.0) * (k_th[0] + 2.0 * k_th[1] + 2.0 * k_th[2] + k_th[3])
    rot_next = _turn(rot, theta)
    return e_next, rot_next / np.linalg.norm(rot_next, axis=-1, keepdims=True)


def to_state(e: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """`x (B, 9) = [p, v, vec(R) row-major, phi_dot]` of `e (B, 5)`, `rot (B, 2)`."""
    c, s = rot[:, 0:1], rot[:, 1:2]
    return np.concatenate((e[:, 0:4], c, -s, s, c, e[:, 4:5]), -1)


def from_state(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(e (B, 5), rot (B, 2))` of `x (B, 9)`, R replaced by its nearest rotation (the angle
    `atan2(R10 - R01, R00 + R11)`, as `rccm_verify.lie.so2.log` reads it)."""
    angle = np.arctan2(x[:, 6] - x[:, 5], x[:, 4] + x[:, 7])
    return x[:, [0, 1, 2, 3, 8]].copy(), np.stack((np.cos(angle), np.sin(angle)), -1)


@dataclass(frozen=True)
class SinusoidalDisturbance:
    """`w(t) = mid + half sin(2 pi frequency t)` in m/s^2: sweeps the box `[low, high]` from
    its centre, reaching both ends."""

    low: float
    high: float
    frequency_hz: float = 0.5

    @classmethod
    def of_box(cls, box: Any, frequency_hz: float = 0.5) -> SinusoidalDisturbance:
        """The sinusoid over a 1-entry `Box` (the domain's `w`)."""
        if len(box.low) != 1:
            raise InputError(f"the w box must have 1 entry, got {len(box.low)}")
        return cls(float(box.low[0]), float(box.high[0]), frequency_hz)

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        mid, half = 0.5 * (self.low + self.high), 0.5 * (self.high - self.low)
        return mid + half * np.sin(2.0 * math.pi * self.frequency_hz * np.asarray(t, float))


@dataclass(frozen=True)
class PlanarRun:
    """Records at `t (T,)`: `x (B, T, 9)`, `u (B, T, 2)`, `w (B, T)`; the reference
    `x_star (T, 9)`, `u_star (T, 2)`; `x_final (B, 9)` at `T dt`; `rotation_drift`."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    w: np.ndarray
    x_star: np.ndarray
    u_star: np.ndarray
    x_final: np.ndarray
    rotation_drift: float


def _check(x0: np.ndarray, x_star: np.ndarray, u_star: np.ndarray, dt: float) -> np.ndarray:
    x0 = np.asarray(x0, dtype=np.float64)
    x0 = x0[None] if x0.ndim == 1 else x0
    if x0.ndim != 2 or x0.shape[1] != 9 or not np.isfinite(x0).all():
        raise InputError(f"initial state must be finite with shape (B, 9), got {x0.shape}")
    if x_star.ndim != 2 or x_star.shape[1] != 9 or u_star.shape != (x_star.shape[0], 2):
        raise InputError(f"reference must be (T, 9) and (T, 2), got {x_star.shape}, "
                         f"{u_star.shape}")
    if not (math.isfinite(dt) and dt > 0):
        raise InputError(f"dt must be a positive number, got {dt!r}")
    return x0


def simulate(field: PlanarField, controller: Controller, x_star: Tensor, u_star: Tensor,
             x0: Any, dt: float, disturbance: Callable[[float], Any]) -> PlanarRun:
    """`T = len(x_star)` control steps of `dt` from `x0 (B, 9)` (or `(9,)`) tracking the
    reference sampled at `t_k = k dt` (`x_star (T, 9)`, `u_star (T, 2)`), with
    `u_k = controller(x_k, x*_k, u*_k)` held over each step and `w = disturbance(t)`, one
    value for all rows (`disturbance` takes a time or an array of times, as
    `SinusoidalDisturbance`). Bad input raises `InputError`."""
    xs_np = x_star.detach().cpu().double().numpy()
    us_np = u_star.detach().cpu().double().numpy()
    x0 = _check(x0, xs_np, us_np, dt)
    batch, steps = x0.shape[0], xs_np.shape[0]
    e, rot = from_state(x0)
    xs_t, us_t = x_star.double(), u_star.double()
    rec_x, rec_u = np.empty((batch, steps, 9)), np.empty((batch, steps, 2))
    rows = np.ones(batch)
    drift = 0.0
    with torch.inference_mode():
        for k in range(steps):
            x = to_state(e, rot)
            u = controller(torch.from_numpy(x), xs_t[k].expand(batch, 9),
                           us_t[k].expand(batch, 2)).double().numpy()
            rec_x[:, k], rec_u[:, k] = x, u
            e, rot = rk4_step(field, e, rot, k * dt, dt,
                              lambda s, u=u: (u, rows * disturbance(s)))
            drift = max(drift, float(np.abs(np.sum(rot * rot, -1) - 1.0).max()))
    t = np.arange(steps) * dt
    w = np.broadcast_to(np.asarray(disturbance(t), float), (batch, steps)).copy()
    return PlanarRun(t=t, x=rec_x, u=rec_u, w=w, x_star=xs_np, u_star=us_np,
                     x_final=to_state(e, rot), rotation_drift=drift)
