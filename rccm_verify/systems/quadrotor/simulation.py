"""Closed-loop simulation of the quadrotor on R^6 x SO(3) with digital control.

Integrator: a Lie-group RK4 of Munthe-Kaas type. Over one step from `(e0, R0)` the rotation is
written `R = R0 exp(Theta)`; since `R' = R hat(omega)` (body rate), `Theta' = Jr(Theta)^-1 omega`,
an ODE in R^3. Classical RK4 on `(e, Theta)` is therefore fourth order, and `R0 exp(Theta)` is a
rotation to rounding, so R stays on SO(3) (drift ~1e-15 per step, reported). `e` is the Euclidean
part `[p, v]` plus the state of a continuous-time estimator (`UDE`, integrated with the plant).
A `SampledEstimator` is instead updated once per sample, after the control is computed.

Digital control (`hold=True`, the default): the estimate, the reference, the controller and the
disturbance are sampled once per step `dt` at `t_k = k dt` and held over the step (zero-order
hold); the step may be integrated in `substeps` RK4 substeps. `hold=False` evaluates them at every
RK stage instead (continuous-time control), for studying the effect of sampling.

Interfaces: `controller(t, x (B,15), x_star (B,15), u_star (B,4)) -> u (B,4)`;
`disturbance(t (T,)) -> w (T, 6) = [f_d/m, omega_d]`; `reference(t (B,), f_hat (B,3) | None)
-> planner.Reference`. Records are batch first, `(B, T, .)` at the sample times `t_k`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol

import torch
from torch import Tensor

from rccm_verify.errors import InputError
from rccm_verify.systems.quadrotor.planner import FlatTrajectory, Reference, plan
from rccm_verify.lie.so3 import (
    exp,
    from_euler,
    is_rotation,
    project_to_rotation,
    rotation_defect,
    right_jacobian_inv,
    vee,
)
from rccm_verify.systems.quadrotor.ude import UDE

__all__ = [
    "ControllerFn",
    "SampledEstimator",
    "Disturbance",
    "case_study_disturbance",
    "ConstantDisturbance",
    "PlannedReference",
    "NeuralController",
    "perturb",
    "lie_rk4_step",
    "SimulationResult",
    "simulate",
]

ControllerFn = Callable[[float, Tensor, Tensor, Tensor], Tensor]
Disturbance = Callable[[Tensor], Tensor]
# field(t, e (B, k), R (B, 3, 3)) -> (e' (B, k), body rate (B, 3))
Field = Callable[[float, Tensor, Tensor], "tuple[Tensor, Tensor]"]


class SampledEstimator(Protocol):
    """A discrete-time force estimator: `state (B, s)`, `estimate(state) -> f_hat (B, 3)` used
    at sample k, then `update(k, dt, x (B,15), u (B,4), state) -> state` for sample k + 1."""

    mass: float

    def initial_state(self, x: Tensor) -> Tensor:
        """Estimator state `(B, s)` for the initial states `x (B, 15)`."""

    def estimate(self, state: Tensor) -> Tensor:
        """Force estimate `f_hat (B, 3)` of `state (B, s)`, used at the current sample."""

    def update(self, k: int, dt: float, x: Tensor, u: Tensor, state: Tensor) -> Tensor:
        """State `(B, s)` of sample k + 1 from sample k's `x (B, 15)`, `u (B, 4)`, step `dt`."""


class _System(Protocol):
    def xdot(self, x: Tensor, u: Tensor, w: Tensor) -> Tensor: ...

    def g(self, x: Tensor, u: Tensor) -> Tensor: ...


def case_study_disturbance(t: Tensor) -> Tensor:
    """`w (T, 6)`: `f_d/m = (0.8 + 0.2 sin(0.2 pi t)) (0.6, 0.7, 0.3)`,
    `omega_d = (0.5 + 0.5 sin(2 pi t)) (0.1, 0.1, 0.2)`."""
    force_dir = torch.tensor((0.6, 0.7, 0.3), dtype=t.dtype, device=t.device)
    rate_dir = torch.tensor((0.1, 0.1, 0.2), dtype=t.dtype, device=t.device)
    force = (0.8 + 0.2 * torch.sin(0.2 * math.pi * t))[:, None] * force_dir
    rate = (0.5 + 0.5 * torch.sin(2.0 * math.pi * t))[:, None] * rate_dir
    return torch.cat((force, rate), -1)


@dataclass(frozen=True)
class ConstantDisturbance:
    """A constant `w = [f_d/m, omega_d]` (6 numbers)."""

    w: tuple[float, ...] = (0.0,) * 6

    def __call__(self, t: Tensor) -> Tensor:
        value = torch.tensor(self.w, dtype=t.dtype, device=t.device)
        return value.expand(t.shape[0], 6)


@dataclass(frozen=True)
class PlannedReference:
    """Reference from a flat trajectory, re-planned with the force estimate when one is given
    (its rate is taken as zero: the estimate is held between samples)."""

    trajectory: FlatTrajectory
    mass: float = 1.0
    gravity: float = 9.81

    def __call__(self, t: Tensor, f_hat: Tensor | None = None) -> Reference:
        return plan(self.trajectory(t), f_hat, mass=self.mass, gravity=self.gravity)


@dataclass(frozen=True)
class NeuralController:
    """Wraps a network `module(x, x_star, u_star) -> u` (e.g. a checkpoint's controller)."""

    module: Callable[[Tensor, Tensor, Tensor], Tensor]

    def __call__(self, t: float, x: Tensor, x_star: Tensor, u_star: Tensor) -> Tensor:
        with torch.no_grad():
            return self.module(x, x_star, u_star)


def perturb(x_star: Tensor, d_pos: Tensor, d_vel: Tensor, d_rpy: Tensor) -> Tensor:
    """`x (B, 15)` = `x_star` shifted by `d_pos, d_vel (B, 3)`, `R = R* from_euler(d_rpy)`."""
    R = x_star[:, 6:15].reshape(-1, 3, 3) @ from_euler(d_rpy)
    return torch.cat((x_star[:, 0:3] + d_pos, x_star[:, 3:6] + d_vel, R.reshape(-1, 9)), -1)


def lie_rk4_step(field: Field, t: float, e: Tensor, R: Tensor, h: float) -> tuple[Tensor, Tensor]:
    """One RK4 step of `e' = F_e, R' = R hat(F_omega)` on `R^k x SO(3)`; see the module docstring.

    `e (B, k)`, `R (B, 3, 3)`; returns `(e_next, R_next)`.
    """
    e_dot, omega = field(t, e, R)
    k_e, k_th = [e_dot], [omega]  # Jr^-1(0) = I at the first stage
    for c in (0.5, 0.5, 1.0):
        theta = c * h * k_th[-1]
        e_dot, omega = field(t + c * h, e + c * h * k_e[-1], R @ exp(theta))
        k_e.append(e_dot)
        k_th.append((right_jacobian_inv(theta) @ omega[..., None])[..., 0])
    weights = (1.0, 2.0, 2.0, 1.0)
    e_next = e + (h / 6.0) * sum(w * k for w, k in zip(weights, k_e))
    theta = (h / 6.0) * sum(w * k for w, k in zip(weights, k_th))
    return e_next, R @ exp(theta)


@dataclass(frozen=True)
class SimulationResult:
    """Records at `t (T,)`: `x, x_star (B,T,15)`, `u, u_star (B,T,4)`, `w, w_star (B,T,6)`,
    `z_err = g(x,u) - g(x*,u*) (B,T,l)`; with an estimator `f_hat` and `f_err = f_hat - m w_f`
    `(B,T,3)`; with a domain `in_domain (B,T)` for `(x, x*, u*, w - w*)`. `x_final (B,15)` is the
    state at `T dt`; `rotation_drift` the largest `|R^T R - I|` met."""

    t: Tensor
    x: Tensor
    x_star: Tensor
    u: Tensor
    u_star: Tensor
    w: Tensor
    w_star: Tensor
    z_err: Tensor
    f_hat: Tensor | None
    f_err: Tensor | None
    in_domain: Tensor | None
    x_final: Tensor
    rotation_drift: float

    @property
    def z_err_norm(self) -> Tensor:
        """`||z - z*|| (B, T)`."""
        return torch.linalg.vector_norm(self.z_err, dim=-1)


def _check_x0(x0: Tensor) -> Tensor:
    if x0.ndim == 1:
        x0 = x0[None]
    if x0.ndim != 2 or x0.shape[1] != 15 or not bool(torch.isfinite(x0).all()):
        raise InputError(f"initial state must be finite with shape (B, 15), got {tuple(x0.shape)}")
    R = x0[:, 6:15].reshape(-1, 3, 3)
    ok = is_rotation(R, tol=1e-6)
    if not bool(ok.all()):
        row = int(torch.nonzero(~ok)[0])
        raise InputError(f"initial state: x0[{row}, 6:15] is not a rotation matrix (row-major): "
                         f"{rotation_defect(R[row], 1e-6)}")
    return torch.cat((x0[:, :6], project_to_rotation(R).reshape(-1, 9)), -1)


def _step_count(t_final: float, dt: float, substeps: int) -> int:
    if not (dt > 0 and math.isfinite(dt) and t_final > 0 and math.isfinite(t_final)):
        raise InputError(f"need positive finite t_final and dt, got {t_final!r}, {dt!r}")
    if not (isinstance(substeps, int) and substeps >= 1):
        raise InputError(f"substeps must be a positive integer, got {substeps!r}")
    steps = round(t_final / dt)
    if abs(steps * dt - t_final) > 1e-9 * max(1.0, t_final):
        raise InputError(f"t_final = {t_final} is not a whole number of steps dt = {dt}")
    return steps


class _Domain(Protocol):
    def contains(self, x: Tensor, x_star: Tensor, u_star: Tensor, w: Tensor) -> Tensor: ...


def _body_rate_field(system: _System, estimator: UDE | None):
    """`dynamics(x, xi, u, w) -> (e', omega)`: the system's vector field split into the
    Euclidean rates (plus the estimator's) and the body rate `vee(R^T R')`."""

    def dynamics(x: Tensor, xi: Tensor, u: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
        xd = system.xdot(x, u, w)
        R = x[:, 6:15].reshape(-1, 3, 3)
        A = R.transpose(-1, -2) @ xd[:, 6:15].reshape(-1, 3, 3)
        omega = 0.5 * vee(A - A.transpose(-1, -2))
        e_dot = xd[:, 0:6]
        if estimator is not None:
            e_dot = torch.cat((e_dot, estimator.state_derivative(x, u, xi)), -1)
        return e_dot, omega

    return dynamics


def simulate(
    system: _System,
    controller: ControllerFn,
    reference: Callable[[Tensor, Tensor | None], Reference],
    x0: Tensor,
    *,
    t_final: float = 15.0,
    dt: float = 0.01,
    substeps: int = 1,
    disturbance: Disturbance | None = None,
    estimator: UDE | SampledEstimator | None = None,
    domain: _Domain | None = None,
    hold: bool = True,
) -> SimulationResult:
    """Simulate `round(t_final/dt)` control steps from `x0 (B, 15)` (or `(15,)`); see the module
    docstring for the sampling and integration scheme. The rotation block of `x0` must be a
    rotation to 1e-6 and is then projected onto SO(3). With an `estimator` its force estimate is
    passed to `reference` at every sample (re-planning); a `UDE` is integrated with the plant, any
    other estimator is a `SampledEstimator`. Bad input raises `InputError`."""
    x0 = _check_x0(x0)
    steps = _step_count(t_final, dt, substeps)
    batch, dtype, device = x0.shape[0], x0.dtype, x0.device
    disturbance = disturbance if disturbance is not None else ConstantDisturbance()
    times = torch.arange(steps, dtype=dtype, device=device) * dt
    # Without an estimator the held reference and disturbance do not depend on the state.
    pre_ref = reference(times, None) if (hold and estimator is None) else None
    pre_w = disturbance(times) if hold else None
    continuous = isinstance(estimator, UDE)
    sampled = estimator is not None and not continuous
    dynamics = _body_rate_field(system, estimator if continuous else None)

    def sample(t: float, x: Tensor, f_hat: Tensor | None, k: int | None):
        tt = torch.full((batch,), t, dtype=dtype, device=device)
        if k is not None and pre_ref is not None:
            held = (pre_ref.x_star, pre_ref.u_star, pre_ref.w_star)
            ref = tuple(r[k].expand(batch, -1) for r in held)
        else:
            r = reference(tt, f_hat)
            ref = (r.x_star, r.u_star, r.w_star)
        u = controller(t, x, ref[0], ref[1])
        w = pre_w[k].expand(batch, -1) if (k is not None and pre_w is not None) else disturbance(tt)
        return ref, u, w

    def split(e: Tensor, R: Tensor) -> tuple[Tensor, Tensor]:
        return torch.cat((e[:, 0:6], R.reshape(-1, 9)), -1), e[:, 6:]

    def continuous_field(s: float, e: Tensor, R: Tensor, f_held: Tensor | None):
        x, xi = split(e, R)
        _, u, w = sample(s, x, estimator.estimate(x, xi) if continuous else f_held, None)
        return dynamics(x, xi, u, w)

    xi0 = estimator.initial_state(x0) if continuous else x0[:, :0]
    est = estimator.initial_state(x0) if sampled else None
    e, R = torch.cat((x0[:, 0:6], xi0), -1), x0[:, 6:15].reshape(-1, 3, 3)
    h = dt / substeps
    rec: dict[str, list[Tensor]] = {k: [] for k in ("x", "xs", "us", "ws", "u", "w", "fh")}
    with torch.inference_mode():  # no autograd bookkeeping: ~30% less overhead per tiny op
        for k in range(steps):
            t = k * dt
            x, xi = split(e, R)
            f_hat = (estimator.estimate(x, xi) if continuous
                     else estimator.estimate(est) if sampled else None)
            (xs, us, ws), u, w = sample(t, x, f_hat, k)
            for key, val in zip(rec, (x, xs, us, ws, u, w, f_hat)):
                if val is not None:
                    rec[key].append(val)
            if hold:
                field = lambda s, e_, R_, u=u, w=w: dynamics(*split(e_, R_), u, w)  # noqa: E731
            else:
                field = lambda s, e_, R_, f=f_hat: continuous_field(s, e_, R_, f)  # noqa: E731
            if sampled:
                est = estimator.update(k, dt, x, u, est)
            for j in range(substeps):
                e, R = lie_rk4_step(field, t + j * h, e, R, h)
        x_final, _ = split(e, R)
    return _collect(system, rec, times, x_final, estimator, domain)


def _collect(system, rec, times, x_final, estimator, domain) -> SimulationResult:
    """Stack the records `(B, T, .)` and evaluate outputs, drift and domain flags in one batch.
    Runs outside inference mode, so the returned tensors are ordinary (editable) tensors."""
    s = {k: torch.stack(v, 1) for k, v in rec.items() if v}
    x_final = x_final.clone()
    batch, steps = s["x"].shape[:2]
    flat = lambda a: a.reshape(batch * steps, -1)  # noqa: E731
    with torch.no_grad():
        z_err = system.g(flat(s["x"]), flat(s["u"])) - system.g(flat(s["xs"]), flat(s["us"]))
        rots = torch.cat((flat(s["x"])[:, 6:15], x_final[:, 6:15])).reshape(-1, 3, 3)
        eye = torch.eye(3, dtype=rots.dtype, device=rots.device)
        drift = float((rots.transpose(-1, -2) @ rots - eye).abs().max())
        in_domain = None
        if domain is not None:
            in_domain = domain.contains(
                flat(s["x"]), flat(s["xs"]), flat(s["us"]), flat(s["w"] - s["ws"])
            ).reshape(batch, steps)
    f_hat = s.get("fh")
    f_err = None if f_hat is None else f_hat - estimator.mass * s["w"][..., 0:3]
    return SimulationResult(
        t=times, x=s["x"], x_star=s["xs"], u=s["u"], u_star=s["us"], w=s["w"], w_star=s["ws"],
        z_err=z_err.reshape(batch, steps, -1), f_hat=f_hat, f_err=f_err, in_domain=in_domain,
        x_final=x_final, rotation_drift=drift,
    )
