"""Planar quadrotor (PVTOL) on R^4 x SO(2) x R as a `ControlAffineSystem` (registered "pvtol").

State `x = [p_x, p_z, v_x, v_z, vec(R) (4, row-major), phi_dot] (B, 9)`: position `p` in the
inertial frame, velocity `v` in the body frame, attitude `R = exp(phi)` (body to inertial, so2
convention) and rate `phi_dot`; input `u = (u1, u2)` the two rotor thrusts in N; disturbance
`w` a scalar horizontal inertial acceleration in m/s^2. With `omega = phi_dot`:
`pdot = R v`, `vdot = -hat(omega) v - g R^T e_z + (u1 + u2)/m e_z + w R^T e_x`,
`Rdot = R hat(omega)`, `omegadot = arm (u1 - u2) / J`. In the chart `R = exp(phi)` these are the
published peer's equations (its `f`, `B`, `Bw` with the state ordered `(p, phi, v, phi_dot)`).

Embedding: R is stored by its 4 entries, row-major, as the quadrotor stores `vec(R)` and as the
geodesic solver's manifold description expects an SO(2) factor; the manifold is cut out by
`h = (R00 - R11, R01 + R10, R00^2 + R10^2 - 1)` (codimension 3, which also excludes the
reflections, so `h = 0` is exactly SO(2)). The tangent basis is `S = diag(I4, vec(R hat 1), 1)`
`(9, 6)`, unscaled, so the intrinsic coordinates are `(dp, dv, dphi, dphi_dot)`: the peer's
chart coordinates reordered. A metric `W` and a gain in intrinsic coordinates therefore map to
the peer's by a permutation only (no `sqrt(2)` as for the quadrotor's "unit" basis); the price
is `S^T S = diag(1, 1, 1, 1, 2, 1)`, so `P_S = S diag(1, 1, 1, 1, 1/2, 1)`. Every field is a
polynomial in `x`, defined off the manifold too, and tangent to it.
`B = S E`, `B_w = S E_w` with `E` constant and `E_w = [0, 0, R00, R01, 0, 0]`. The output is
`z = (p, v, phi, phi_dot)` (`output = "state"`, the peer's `C = I6`: `C S = I6`) or `z = p`
(`output = "position"`, the peer's refinement output `C_ref = [I2 0]`), with `D = 0`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import torch
from torch import Tensor

from rccm_verify.lie import so2
from rccm_verify.systems.hooks import Benchmark
from rccm_verify.systems.manifold import EuclideanFactor, GroupFactor, Manifold
from rccm_verify.systems.base import ControlAffineSystem, SystemParamsError, register_system

__all__ = ["POS", "VEL", "ROT", "RATE", "OUTPUTS", "PVTOLParams", "PVTOL", "state_from",
           "split_state"]

POS = slice(0, 2)
VEL = slice(2, 4)
ROT = slice(4, 8)
RATE = slice(8, 9)
OUTPUTS = ("state", "position")


def _positive(field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SystemParamsError(f"PVTOLParams.{field} must be a number, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise SystemParamsError(f"PVTOLParams.{field} must be finite and > 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class PVTOLParams:
    """Mass in kg, inertia in kg m^2, gravity in m/s^2, rotor arm in m (the peer's values) and
    the output (`"state"` or `"position"`). Validated: `SystemParamsError` naming the field."""

    mass: float = 0.486
    inertia: float = 0.00383
    gravity: float = 9.81
    arm: float = 0.25
    output: str = "state"

    def __post_init__(self) -> None:
        for name in ("mass", "inertia", "gravity", "arm"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        if self.output not in OUTPUTS:
            raise SystemParamsError(f"PVTOLParams.output must be one of {OUTPUTS}, "
                                    f"got {self.output!r}")


def state_from(p: Tensor, v: Tensor, R: Tensor, rate: Tensor) -> Tensor:
    """`p, v (*B, 2)`, `R (*B, 2, 2)`, `rate (*B,)` -> `x (*B, 9)`."""
    return torch.cat((p, v, R.flatten(-2), rate.unsqueeze(-1)), -1)


def split_state(x: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """`x (*B, 9)` -> `(p (*B, 2), v (*B, 2), R (*B, 2, 2), rate (*B,))`."""
    return x[..., POS], x[..., VEL], x[..., ROT].unflatten(-1, (2, 2)), x[..., 8]


class PVTOL(ControlAffineSystem):
    """The planar quadrotor; `n = 9, q = 6, m = 2, p = 1`, `l = 6` ("state") or 2 ("position"),
    constraint `h` with 3 entries."""

    name = "pvtol"
    n, q, m, p = 9, 6, 2, 1
    equilibrium_description = "hover at phi = 0 with zero error, u* = (m g/2, m g/2) and w = 0"

    def __init__(self, params: PVTOLParams | None = None) -> None:
        self.params = params if params is not None else PVTOLParams()
        self.l = 6 if self.params.output == "state" else 2  # noqa: E741

    def __repr__(self) -> str:
        return f"PVTOL({self.params!r})"

    # -- dynamics ------------------------------------------------------------------------
    def f(self, x: Tensor) -> Tensor:
        """`[R v; omega v_z - g R10, -omega v_x - g R11; vec(R hat omega); 0]` `(B, 9)`."""
        _, v, R, w = split_state(x)
        g = self.params.gravity
        pdot = (R @ v.unsqueeze(-1)).squeeze(-1)
        vdot = torch.stack((w * v[..., 1] - g * R[..., 1, 0], -w * v[..., 0] - g * R[..., 1, 1]), -1)
        Rdot = R @ so2.hat(w)
        return torch.cat((pdot, vdot, Rdot.flatten(-2), torch.zeros_like(w).unsqueeze(-1)), -1)

    def B(self, x: Tensor) -> Tensor:
        """Constant `(B, 9, 2)`: `1/m` in the `v_z` row, `+-arm/J` in the rate row."""
        return self._inputs(x, 9)

    def B_w(self, x: Tensor) -> Tensor:
        """`[0, 0, R00, R01, 0, 0, 0, 0, 0]^T` `(B, 9, 1)`: `w R^T e_x` in the velocity rows."""
        R = split_state(x)[2]
        col = torch.nn.functional.pad(R[..., 0, :], (2, 5))
        return col.unsqueeze(-1)

    # -- output --------------------------------------------------------------------------
    @property
    def output_description(self) -> str:
        """What the performance output `z` (the gain's output) is, with units."""
        if self.params.output == "position":
            return "z = p: position (p_x, p_z) in m"
        return ("z = (p, v, phi, phi_dot): position in m, body velocity in m/s, attitude in rad, "
                "rate in rad/s")

    def g(self, x: Tensor, u: Tensor) -> Tensor:
        """`(p, v, log R, phi_dot) (B, 6)` or `p (B, 2)`."""
        p, v, R, w = split_state(x)
        if self.l == 2:
            return p
        return torch.cat((p, v, so2.log(R).unsqueeze(-1), w.unsqueeze(-1)), -1)

    def C(self, x: Tensor, u: Tensor) -> Tensor:
        """`dg/dx (B, l, 9)`; the angle row is `d atan2(R10 - R01, R00 + R11)/d vec(R)`."""
        eye = torch.eye(9, dtype=x.dtype, device=x.device).expand(x.shape[:-1] + (9, 9))
        if self.l == 2:
            return eye[..., :2, :]
        R = x[..., ROT]
        a = R[..., 2] - R[..., 1]
        b = R[..., 0] + R[..., 3]
        r2 = (a * a + b * b).unsqueeze(-1)
        da = x.new_tensor((0.0, -1.0, 1.0, 0.0))
        db = x.new_tensor((1.0, 0.0, 0.0, 1.0))
        row = (b.unsqueeze(-1) * da - a.unsqueeze(-1) * db) / r2
        row = torch.nn.functional.pad(row, (4, 1)).unsqueeze(-2)
        return torch.cat((eye[..., :4, :], row, eye[..., 8:, :]), -2)

    def D(self, x: Tensor, u: Tensor) -> Tensor:
        """Zero `(B, l, 2)`."""
        return x.new_zeros(x.shape[:-1] + (self.l, 2))

    # -- tangent structure ---------------------------------------------------------------
    def S(self, x: Tensor) -> Tensor:
        """`diag(I4, vec(R hat 1), 1)` `(B, 9, 6)`; `vec(R hat 1) = (R01, -R00, R11, -R10)`."""
        R = split_state(x)[2]
        rot = (R @ so2.hat(torch.ones_like(x[..., 0]))).flatten(-2)  # (B, 4)
        eye = torch.eye(6, dtype=x.dtype, device=x.device).expand(x.shape[:-1] + (6, 6))
        mid = torch.nn.functional.pad(rot.unsqueeze(-1), (4, 1))  # column 4 (the angle)
        return torch.cat((eye[..., :4, :], mid, eye[..., 5:, :]), -2)

    def P_S(self, x: Tensor) -> Tensor:
        """`S (S^T S)^-1 = S diag(1, 1, 1, 1, 1/2, 1)` `(B, 9, 6)` (`|vec(R hat 1)|^2 = 2`)."""
        scale = x.new_tensor((1.0, 1.0, 1.0, 1.0, 0.5, 1.0))
        return self.S(x) * scale

    def E(self, x: Tensor) -> Tensor:
        """Constant `(B, 6, 2)`: row `v_z` = `(1/m, 1/m)`, row rate = `(arm/J, -arm/J)`."""
        return self._inputs(x, 6)

    def _inputs(self, x: Tensor, rows: int) -> Tensor:
        """`(B, rows, 2)` zero but for `(1/m, 1/m)` in row 3 (v_z), `(arm/J, -arm/J)` in the
        last row (the rate): `E` (6 rows) and `B` (9 rows)."""
        m, k = 1.0 / self.params.mass, self.params.arm / self.params.inertia
        out = [[0.0, 0.0]] * rows
        out[3], out[rows - 1] = [m, m], [k, -k]
        return x.new_tensor(out).expand(x.shape[:-1] + (rows, 2))

    def E_w(self, x: Tensor) -> Tensor:
        """`[0, 0, R00, R01, 0, 0]^T` `(B, 6, 1)`."""
        R = split_state(x)[2]
        return torch.nn.functional.pad(R[..., 0, :], (2, 2)).unsqueeze(-1)

    def E_perp(self, x: Tensor) -> Tensor:
        """`[e_px, e_pz, e_vx, e_phi]` `(B, 6, 4)`: orthonormal, `E_perp^T E = 0` (the peer's
        `Bbot = [I4; 0]` in its ordering)."""
        eye = torch.eye(6, dtype=x.dtype, device=x.device)[:, [0, 1, 2, 4]]
        return eye.expand(x.shape[:-1] + (6, 4))

    def h(self, x: Tensor) -> Tensor:
        """`(R00 - R11, R01 + R10, R00^2 + R10^2 - 1)` `(B, 3)`."""
        r = x[..., ROT]
        return torch.stack((r[..., 0] - r[..., 3], r[..., 1] + r[..., 2],
                            r[..., 0] ** 2 + r[..., 2] ** 2 - 1.0), -1)

    def eps(self, x: Tensor, x_star: Tensor) -> Tensor:
        """`[p - p*, v - v*, log(R*^T R), phi_dot - phi_dot*]` `(B, 6)` (the angle error in
        `(-pi, pi]`; the peer's `x - x_ref` in its chart while `|phi - phi*| < pi`)."""
        p, v, R, w = split_state(x)
        p_s, v_s, R_s, w_s = split_state(x_star)
        angle = so2.log(R_s.transpose(-1, -2) @ R)
        return torch.cat((p - p_s, v - v_s, angle.unsqueeze(-1), (w - w_s).unsqueeze(-1)), -1)

    def project(self, x: Tensor) -> Tensor:
        """Replace `R` by its nearest rotation; the rest unchanged. `(B, 9)`."""
        p, v, R, w = split_state(x)
        return state_from(p, v, so2.project_to_rotation(R), w)

    def equilibrium(self, domain: Any = None) -> tuple[Tensor, Tensor] | None:
        """Hover `x* = (p*, 0, I, 0) (9,)`, `u* = (m g/2, m g/2) (2,)` with zero error and
        `w = 0`, `p*` the centre of the domain's reference position box (0 without a domain);
        None if `domain` does not hold it or is not a pvtol domain (`rccm_verify.systems.hooks`)."""
        f64 = torch.float64
        p = torch.zeros(2, dtype=f64)
        if domain is not None:
            if not hasattr(domain, "ref"):
                return None
            lo, hi = domain.ref.tensors(f64)
            p = 0.5 * (lo[:2] + hi[:2])
        x = state_from(p, torch.zeros(2, dtype=f64), torch.eye(2, dtype=f64),
                       torch.zeros((), dtype=f64))
        hover = 0.5 * self.params.mass * self.params.gravity
        u = torch.tensor([hover, hover], dtype=f64)
        if domain is not None:
            row = x.reshape(1, -1)
            inside = domain.contains(row, row, u.reshape(1, -1),
                                     torch.zeros(1, self.p, dtype=f64), tol=0.0)
            if not bool(inside[0]):
                return None
        return x, u

    def manifold(self) -> Manifold:
        """R^4 x SO(2) x R: `(p, v)` and the rate Euclidean, `R` an SO(2) factor whose tangent
        row is `dphi` (the basis is unscaled; `rccm_verify.systems.hooks`)."""
        return Manifold(9, 6, (EuclideanFactor((0, 1, 2, 3, 8), (0, 1, 2, 3, 5)),
                               GroupFactor("SO2", (4, 5, 6, 7), (4,), 1.0)))

    def benchmark(self, domain: Any = None) -> Benchmark | None:
        """The reference at the centre of the domain's reference box, the start at that
        reference plus the upper corner of its error box (chart coordinates); None without a
        pvtol domain (`rccm_verify.systems.hooks`)."""
        if not (hasattr(domain, "ref") and hasattr(domain, "err")):
            return None
        lo, hi = domain.ref.tensors(torch.float64)
        ref = 0.5 * (lo + hi)
        theta = torch.stack([ref + domain.err.tensors(torch.float64)[1], ref])  # (p, v, phi, rate)
        x = state_from(theta[:, 0:2], theta[:, 2:4], so2.exp(theta[:, 4]), theta[:, 5])
        return Benchmark("reference box centre, error at its upper corner",
                         x[0].numpy(), x[1].numpy())

    # -- the published chart (`rccm_verify.systems.hooks`) --------------------------------
    chart_names = ("p_x", "p_z", "phi", "v_x", "v_z", "phi_dot")  # the peer's state order

    def chart_to_state(self, values: Tensor) -> Tensor:
        """States `x (B, 9)` at the peer's coordinates `(p_x, p_z, phi, v_x, v_z, phi_dot)
        (B, 6)`, `R = so2.exp(phi)`."""
        return state_from(values[..., 0:2], values[..., 3:5], so2.exp(values[..., 2]),
                          values[..., 5])

    def state_to_chart(self, x: Tensor) -> Tensor:
        """The peer's coordinates `(p_x, p_z, phi, v_x, v_z, phi_dot) (B, 6)` of `x (B, 9)`,
        `phi = atan2(R10, R00)` (smooth wherever `(R00, R10) != 0`, in particular near SO(2);
        on it `d phi` along the basis column `vec(R hat 1)` is 1)."""
        phi = torch.atan2(x[..., 6], x[..., 4]).unsqueeze(-1)
        return torch.cat((x[..., POS], phi, x[..., VEL], x[..., RATE]), -1)

    def params_dict(self) -> dict[str, Any]:
        """`{"mass", "inertia", "gravity", "arm", "output"}`."""
        return {fl.name: getattr(self.params, fl.name) for fl in fields(self.params)}


def _from_params(params: Mapping[str, Any]) -> PVTOL:
    known = {fl.name for fl in fields(PVTOLParams)}
    unknown = sorted(set(params) - known)
    if unknown:
        raise SystemParamsError(
            f"unknown pvtol parameter {unknown[0]!r} (known: {', '.join(sorted(known))})")
    return PVTOL(PVTOLParams(**params))


register_system("pvtol", _from_params)
