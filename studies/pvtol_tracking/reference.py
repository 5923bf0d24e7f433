"""A dynamically feasible reference for the planar quadrotor: hover plus a smooth manoeuvre.

The PVTOL is differentially flat in its position: with `w = 0` its inertial acceleration is
`p'' = -g e_z + (T/m) R e_z`, `T = u1 + u2`, `R e_z = (-sin phi, cos phi)`. So a position path
`p*(t)` with four derivatives fixes the rest in closed form:
`T = m |a|`, `a = p'' + g e_z`, `phi = atan2(-a_x, a_z)`, `phi'` and `phi''` by the quotient
rule (they need `p'''` and `p''''`), `u1 - u2 = J phi'' / arm`, body velocity `v = R^T p'`.
Hence `x*' = f(x*) + B(x*) u*` holds exactly (to rounding), not to an integrator's accuracy.

The path: `p*(t) = p0 + A * sin^4(omega t)` per axis (`A, omega (2,)`), with
`sin^4 th = (3 - 4 cos 2 th + cos 4 th) / 8`. Its first three derivatives vanish at `t = 0`, so
`x*(0)` is the hover at `p0` (`v = 0`, `phi = 0`, `phi' = 0`), the start the plant's benchmark
hook names at the centre of the domain's reference box; the path is periodic with period
`pi / omega` per axis, out to `p0 + A` and back. Angles in rad, SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from rccm_verify.errors import InputError
from rccm_verify.lie import so2
from rccm_verify.systems.pvtol.dynamics import PVTOLParams, state_from

__all__ = ["Manoeuvre", "ReferenceSamples"]


@dataclass(frozen=True)
class ReferenceSamples:
    """`t (T,)`, `x_star (T, 9)`, `u_star (T, 2)` and the chart `(p, v, phi, phi_dot) (T, 6)`."""

    t: Tensor
    x_star: Tensor
    u_star: Tensor
    chart: Tensor


@dataclass(frozen=True)
class Manoeuvre:
    """`p*(t) = start + amplitude * sin^4(omega * t)` per axis `(p_x, p_z)`; in m, rad/s.

    The defaults go 4 m sideways and back in 10 s while rising and sinking 0.5 m twice: inside
    the published peer's reference and input boxes (tests/studies/test_pvtol_tracking.py)."""

    start: tuple[float, float] = (-17.5, 0.0)
    amplitude: tuple[float, float] = (4.0, 0.5)
    omega: tuple[float, float] = (math.pi / 10.0, math.pi / 5.0)

    def __post_init__(self) -> None:
        for name in ("start", "amplitude", "omega"):
            value = getattr(self, name)
            if len(value) != 2 or not all(math.isfinite(float(v)) for v in value):
                raise InputError(f"Manoeuvre.{name} must be two finite numbers, got {value!r}")
        if any(float(w) <= 0 for w in self.omega):
            raise InputError(f"Manoeuvre.omega must be > 0, got {self.omega!r}")

    def position_derivatives(self, t: Tensor) -> Tensor:
        """`(5, T, 2)`: `p*, p*', ..., p*''''` at times `t (T,)` (float64 or t's dtype)."""
        amp = torch.tensor(self.amplitude, dtype=t.dtype, device=t.device)
        om = torch.tensor(self.omega, dtype=t.dtype, device=t.device)
        theta = om * t[:, None]  # (T, 2)
        out = []
        for n in range(5):
            # d^n/dt^n cos(k omega t) = (k omega)^n cos(k omega t + n pi / 2)
            shift = n * math.pi / 2.0
            term = (-4.0 * (2.0 * om) ** n * torch.cos(2.0 * theta + shift)
                    + (4.0 * om) ** n * torch.cos(4.0 * theta + shift)) * amp / 8.0
            out.append(term if n else term + 3.0 * amp / 8.0 + t.new_tensor(self.start))
        return torch.stack(out)

    def __call__(self, t: Tensor, params: PVTOLParams | None = None) -> ReferenceSamples:
        """The reference at times `t (T,)` for the plant `params` (the peer's by default)."""
        prm = params if params is not None else PVTOLParams()
        p, dp, ddp, d3p, d4p = self.position_derivatives(t)
        ax, az = ddp[:, 0], ddp[:, 1] + prm.gravity  # a = p'' + g e_z
        # phi = atan2(y, x), y = -a_x, x = a_z: phi' = (x y' - y x') / D, D = x^2 + y^2
        y, x, dy, dx = -ax, az, -d3p[:, 0], d3p[:, 1]
        ddy, ddx = -d4p[:, 0], d4p[:, 1]
        den = x * x + y * y
        num = x * dy - y * dx
        phi = torch.atan2(y, x)
        dphi = num / den
        ddphi = ((x * ddy - y * ddx) * den - num * 2.0 * (x * dx + y * dy)) / (den * den)
        thrust = prm.mass * torch.sqrt(den)
        diff = prm.inertia * ddphi / prm.arm  # u1 - u2
        u_star = torch.stack((0.5 * (thrust + diff), 0.5 * (thrust - diff)), -1)
        R = so2.exp(phi)
        v = (R.transpose(-1, -2) @ dp.unsqueeze(-1)).squeeze(-1)  # body frame
        x_star = state_from(p, v, R, dphi)
        chart = torch.cat((p, v, phi[:, None], dphi[:, None]), -1)
        return ReferenceSamples(t=t, x_star=x_star, u_star=u_star, chart=chart)
