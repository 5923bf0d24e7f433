"""Rate-controlled quadrotor on R^6 x SO(3) as a `ControlAffineSystem` (registered "quadrotor").

State `x = [p (3), v (3), vec(R) (9, row-major)] (B, 15)`, `R` body to inertial, thrust along
`R e3`; input `u = [thrust/m, omega_B (3)]`; disturbance `w = [f_d/m (3), omega_d (3)]`;
gravity `g_I = (0, 0, -gravity)`. Dynamics `pdot = v`, `vdot = g_I + (u_0) R e3 + f_d/m`,
`Rdot = R hat(omega_B + omega_d)`.
Tangent basis `S = diag(I6, c S_r)`, `S_r = [vec(R hat e1), vec(R hat e2), vec(R hat e3)]`, with
`c = 1/sqrt(2)` ("unit", `S^T S = I`) or `c = 1` ("paper", `S_r^T S_r = 2 I`); `E`, `E_w` carry
`s_rot = 1/c` in their rotation rows so that `B = S E`, `B_w = S E_w`.
Every field is affine in `(v, R)`, so `field_terms` gives their Jacobians and `S_v` in closed
form (`S_f`: I3 in the (p, v) block; `S_b0`: `-c R hat(e3)` in the (v, omega) block; the
rotation fields `vec(R hat e_k)`: `-hat(e_k)` in the (omega, omega) block).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import torch
from torch import Tensor

from rccm_verify.systems.hooks import Benchmark
from rccm_verify.systems.quadrotor.field_terms import quadrotor_field_terms
from rccm_verify.systems.manifold import Manifold
from rccm_verify.lie.so3 import attitude_error, from_euler, hat, is_rotation, project_to_rotation
from rccm_verify.systems.base import (
    ControlAffineSystem,
    FieldTerms,
    StateError,
    SystemParamsError,
    _row_list,
    register_system,
)

__all__ = ["POS", "VEL", "ROT", "QuadrotorParams", "Quadrotor", "state_from", "split_state"]

POS = slice(0, 3)
VEL = slice(3, 6)
ROT = slice(6, 15)
TANGENT_SCALES = ("unit", "paper")


def _positive(field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SystemParamsError(f"QuadrotorParams.{field} must be a number, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise SystemParamsError(f"QuadrotorParams.{field} must be finite and > 0, got {value!r}")
    return float(value)


def _weights(field: str, value: Any, size: int) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != size:
        raise SystemParamsError(f"QuadrotorParams.{field} must be {size} numbers, got {value!r}")
    return tuple(_positive(f"{field}[{i}]", v) for i, v in enumerate(value))


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters, output weights `z = [diag(Q) p; diag(Rw) u]` and tangent convention.

    Validated at construction: `SystemParamsError` (a `ValueError`) naming the field.
    """

    mass: float = 1.0
    gravity: float = 9.81
    Q: tuple[float, float, float] = (1.0, 1.0, 1.0)
    Rw: tuple[float, float, float, float] = (0.1, 0.5, 0.5, 0.5)
    tangent_scale: str = "unit"

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass", _positive("mass", self.mass))
        object.__setattr__(self, "gravity", _positive("gravity", self.gravity))
        object.__setattr__(self, "Q", _weights("Q", self.Q, 3))
        object.__setattr__(self, "Rw", _weights("Rw", self.Rw, 4))
        if self.tangent_scale not in TANGENT_SCALES:
            raise SystemParamsError(
                f"QuadrotorParams.tangent_scale must be one of {TANGENT_SCALES}, "
                f"got {self.tangent_scale!r}"
            )


def state_from(p: Tensor, v: Tensor, R: Tensor) -> Tensor:
    """`p (*B, 3), v (*B, 3), R (*B, 3, 3)` -> `x (*B, 15)` (R stored row-major)."""
    return torch.cat((p, v, R.flatten(-2)), -1)


def split_state(x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """`x (*B, 15)` -> `(p (*B, 3), v (*B, 3), R (*B, 3, 3))`."""
    return x[..., POS], x[..., VEL], x[..., ROT].unflatten(-1, (3, 3))


def _blocks(rows: list[list[Tensor]]) -> Tensor:
    """Assemble a batched block matrix from `(*B, r_i, c_j)` blocks (functional, vmap-safe)."""
    return torch.cat([torch.cat(row, -1) for row in rows], -2)


class Quadrotor(ControlAffineSystem):
    """The quadrotor; `n = 15, q = 9, m = 4, p = 6, l = 7`, constraint `h` with 6 entries."""

    name = "quadrotor"
    n, q, m, p, l = 15, 9, 4, 6, 7  # noqa: E741
    gridding_chart = True  # certify.gridding.box charts its (v, roll, pitch, yaw) box
    equilibrium_description = "hover with zero error, u* = (g, 0, 0, 0) and w = 0"

    def __init__(self, params: QuadrotorParams | None = None) -> None:
        self.params = params if params is not None else QuadrotorParams()
        unit = self.params.tangent_scale == "unit"
        self.s_rot = math.sqrt(2.0) if unit else 1.0  # rotation rows of E, E_w
        self.basis_scale = 1.0 / math.sqrt(2.0) if unit else 1.0  # multiplies S_r in S

    def __repr__(self) -> str:
        return f"Quadrotor({self.params!r})"

    # -- helpers -------------------------------------------------------------------------
    @staticmethod
    def _zeros(x: Tensor, rows: int, cols: int) -> Tensor:
        return x.new_zeros(x.shape[:-1] + (rows, cols))

    @staticmethod
    def _eye(x: Tensor, k: int, scale: float = 1.0) -> Tensor:
        eye = scale * torch.eye(k, dtype=x.dtype, device=x.device)
        return eye.expand(x.shape[:-1] + (k, k))

    @staticmethod
    def S_r(x: Tensor) -> Tensor:
        """Unscaled rotation basis `[vec(R hat e1), vec(R hat e2), vec(R hat e3)]` `(*B, 9, 3)`."""
        R = split_state(x)[2]
        G = hat(torch.eye(3, dtype=x.dtype, device=x.device))  # (3, 3, 3): hat(e_i)
        return (R.unsqueeze(-3) @ G).flatten(-2).transpose(-1, -2)

    # -- dynamics ------------------------------------------------------------------------
    def f(self, x: Tensor) -> Tensor:
        """`[v; g_I; 0]` `(B, 15)`."""
        v = x[..., VEL]
        g_I = x.new_tensor((0.0, 0.0, -self.params.gravity)).expand_as(v)
        return torch.cat((v, g_I, torch.zeros_like(x[..., ROT])), -1)

    def B(self, x: Tensor) -> Tensor:
        """`[[0, 0], [R e3, 0], [0, S_r]]` `(B, 15, 4)`."""
        Re3 = x[..., ROT].unflatten(-1, (3, 3))[..., :, 2:3]
        z = self._zeros
        return _blocks([[z(x, 3, 1), z(x, 3, 3)], [Re3, z(x, 3, 3)], [z(x, 9, 1), self.S_r(x)]])

    def B_w(self, x: Tensor) -> Tensor:
        """`[[0, 0], [I3, 0], [0, S_r]]` `(B, 15, 6)`."""
        z = self._zeros
        return _blocks(
            [[z(x, 3, 3), z(x, 3, 3)], [self._eye(x, 3), z(x, 3, 3)], [z(x, 9, 3), self.S_r(x)]]
        )

    def xdot(self, x: Tensor, u: Tensor, w: Tensor | None = None) -> Tensor:
        """`[v; g_I + u_0 R e3 (+ f_d/m); vec(R hat(omega_B (+ omega_d)))]` `(B, 15)`."""
        v, R = x[..., VEL], x[..., ROT].unflatten(-1, (3, 3))
        acc = u[..., :1] * R[..., :, 2]
        acc = acc + x.new_tensor((0.0, 0.0, -self.params.gravity))
        omega = u[..., 1:]
        if w is not None:
            acc, omega = acc + w[..., :3], omega + w[..., 3:]
        return torch.cat((v, acc, (R @ hat(omega)).flatten(-2)), -1)

    def field_terms(self, x: Tensor, robust: bool = True,
                    full_jacobian: bool = True) -> FieldTerms:
        """Closed-form `FieldTerms` (see `system.FieldTerms`); fields `f, b_0..b_3[, b_w0..b_w5]`.

        `dv/dx` is constant (the fields are affine in `v` and `vec(R)`); on tangent vectors it
        is `dv/dx S`, with `S = diag(I6, c S_r)`.
        """
        return quadrotor_field_terms(self, x, robust, full_jacobian)

    # -- output --------------------------------------------------------------------------
    @property
    def output_description(self) -> str:
        """What the performance output `z` (the gain's output) is, with units."""
        return (f"z = [diag(Q) p; diag(Rw) u] with Q = {list(self.params.Q)}, "
                f"Rw = {list(self.params.Rw)}: position p in m, input u = [thrust/m in m/s^2, "
                f"body rates in rad/s]")

    def g(self, x: Tensor, u: Tensor) -> Tensor:
        """`z = [diag(Q) p; diag(Rw) u]` `(B, 7)`."""
        Q, Rw = x.new_tensor(self.params.Q), u.new_tensor(self.params.Rw)
        return torch.cat((Q * x[..., POS], Rw * u), -1)

    def C(self, x: Tensor, u: Tensor) -> Tensor:
        """`dg/dx = [[diag(Q), 0], [0, 0]]` `(B, 7, 15)`."""
        Q = torch.diag(x.new_tensor(self.params.Q)).expand(x.shape[:-1] + (3, 3))
        return _blocks([[Q, self._zeros(x, 3, 12)], [self._zeros(x, 4, 15)]])

    def D(self, x: Tensor, u: Tensor) -> Tensor:
        """`dg/du = [[0], [diag(Rw)]]` `(B, 7, 4)`."""
        Rw = torch.diag(x.new_tensor(self.params.Rw)).expand(x.shape[:-1] + (4, 4))
        return torch.cat((self._zeros(x, 3, 4), Rw), -2)

    # -- tangent structure ---------------------------------------------------------------
    def S(self, x: Tensor) -> Tensor:
        """`diag(I6, c S_r)` `(B, 15, 9)` with `c = 1/sqrt(2)` (unit) or 1 (paper)."""
        z = self._zeros
        return _blocks(
            [[self._eye(x, 6), z(x, 6, 3)], [z(x, 9, 6), self.basis_scale * self.S_r(x)]]
        )

    def P_S(self, x: Tensor) -> Tensor:
        """`S (S^T S)^-1 = diag(I6, S_r / (2 c))` `(B, 15, 9)` (`S_r^T S_r = 2 I3`); exactly
        `S` for "unit", where `S^T S = I`."""
        if self.params.tangent_scale == "unit":
            return self.S(x)
        z = self._zeros
        return _blocks([[self._eye(x, 6), z(x, 6, 3)], [z(x, 9, 6), 0.5 * self.S_r(x)]])

    def E(self, x: Tensor) -> Tensor:
        """`[[0, 0], [R e3, 0], [0, s_rot I3]]` `(B, 9, 4)`."""
        Re3 = x[..., ROT].unflatten(-1, (3, 3))[..., :, 2:3]
        z = self._zeros
        return _blocks(
            [[z(x, 3, 1), z(x, 3, 3)], [Re3, z(x, 3, 3)], [z(x, 3, 1), self._eye(x, 3, self.s_rot)]]
        )

    def E_w(self, x: Tensor) -> Tensor:
        """`[[0, 0], [I3, 0], [0, s_rot I3]]` `(B, 9, 6)`."""
        z = self._zeros
        return _blocks(
            [[z(x, 3, 6)], [self._eye(x, 3), z(x, 3, 3)], [z(x, 3, 3), self._eye(x, 3, self.s_rot)]]
        )

    def E_perp(self, x: Tensor) -> Tensor:
        """`[[I3, 0], [0, [R e1, R e2]], [0, 0]]` `(B, 9, 5)`; orthonormal, `E_perp^T E = 0`."""
        Re12 = x[..., ROT].unflatten(-1, (3, 3))[..., :, 0:2]
        z = self._zeros
        return _blocks(
            [[self._eye(x, 3), z(x, 3, 2)], [z(x, 3, 3), Re12], [z(x, 3, 3), z(x, 3, 2)]]
        )

    def h(self, x: Tensor) -> Tensor:
        """Upper triangle of `R^T R - I`, entries (00, 01, 02, 11, 12, 22), `(B, 6)`."""
        R = split_state(x)[2]
        M = R.transpose(-1, -2) @ R - self._eye(x, 3)
        i, j = torch.triu_indices(3, 3, device=x.device)
        return M[..., i, j]

    def eps(self, x: Tensor, x_star: Tensor) -> Tensor:
        """`[p - p*, v - v*, 0.5 vee(R*^T R - R^T R*)]` `(B, 9)`."""
        p, v, R = split_state(x)
        p_s, v_s, R_s = split_state(x_star)
        return torch.cat((p - p_s, v - v_s, attitude_error(R, R_s)), -1)

    def project(self, x: Tensor) -> Tensor:
        """Replace `R` by its nearest rotation (SVD); `p`, `v` unchanged. `(B, 15)`."""
        p, v, R = split_state(x)
        return state_from(p, v, project_to_rotation(R))

    def check_state(self, x: Tensor, tol: float = 1e-6) -> None:
        """Raise `StateError` (a `ValueError`) for a bad shape, non-finite or non-rotation rows."""
        self._check_shape(x)
        finite = torch.isfinite(x).all(-1)
        rot = is_rotation(split_state(x)[2], tol) | ~finite
        if bool((~finite | ~rot).any()):
            parts = []
            if bool((~finite).any()):
                parts.append(f"non-finite entries in rows {_row_list(~finite)}")
            if bool((~rot).any()):
                parts.append(f"R not a rotation (tol={tol:g}) in rows {_row_list(~rot)}")
            raise StateError(f"invalid quadrotor state: {'; '.join(parts)}")

    def equilibrium(self, domain: Any = None) -> tuple[Tensor, Tensor] | None:
        """Hover `x* = (p*, 0, Rz(yaw)) (15,)`, `u* = (g, 0, 0, 0) (4,)` with zero error and
        `w = 0`, placed in `domain` (`p*` at the centre of its reference position box, yaw the
        point of its yaw box nearest 0); None if the domain holds no such point or is not a
        quadrotor domain. Without a domain: `p* = 0`, yaw 0 (`rccm_verify.systems.hooks`)."""
        f64 = torch.float64
        if domain is None:
            p, yaw = torch.zeros(3, dtype=f64), 0.0
        elif not (hasattr(domain, "ref_pos") and hasattr(domain, "ref_rpy")):
            return None
        else:
            lo, hi = domain.ref_pos.tensors(f64)
            p = 0.5 * (lo + hi)
            yaw = min(max(0.0, domain.ref_rpy.low[2]), domain.ref_rpy.high[2])
        R = from_euler(torch.tensor([[0.0, 0.0, yaw]], dtype=f64))
        x = state_from(p.reshape(1, 3), torch.zeros(1, 3, dtype=f64), R)[0]
        u = torch.tensor([self.params.gravity, 0.0, 0.0, 0.0], dtype=f64)
        if domain is not None:
            inside = domain.contains(x.reshape(1, -1), x.reshape(1, -1), u.reshape(1, -1),
                                     torch.zeros(1, self.p, dtype=f64), tol=0.0)
            if not bool(inside[0]):
                return None
        return x, u

    def manifold(self) -> Manifold:
        """R^6 x SO(3) with the rotation rows scaled by `s_rot` (`rccm_verify.systems.hooks`)."""
        from rccm_verify.systems.quadrotor.benchmark import quadrotor_manifold

        return quadrotor_manifold(self.s_rot)

    def benchmark(self, domain: Any = None) -> Benchmark:
        """The spiral benchmark start, whatever the domain (the tube stage records whether it
        lies inside; `rccm_verify.systems.quadrotor.benchmark`)."""
        from rccm_verify.systems.quadrotor.benchmark import spiral_benchmark

        return spiral_benchmark()

    chart_names = ("p_x", "p_y", "p_z", "v_x", "v_y", "v_z", "roll", "pitch", "yaw")

    def chart_to_state(self, values: Tensor) -> Tensor:
        """States `x (B, 15)` at `(p, v, roll, pitch, yaw) (B, 9)`, `R = from_euler(rpy)`
        (the published chart; `rccm_verify.systems.hooks`)."""
        rot = from_euler(values[..., 6:9]).flatten(-2)
        return torch.cat((values[..., 0:6], rot), -1)

    def params_dict(self) -> dict[str, Any]:
        """`{"mass", "gravity", "Q", "Rw", "tangent_scale"}` with lists for the weights."""
        out: dict[str, Any] = {}
        for fl in fields(self.params):
            value = getattr(self.params, fl.name)
            out[fl.name] = list(value) if isinstance(value, tuple) else value
        return out


def _from_params(params: Mapping[str, Any]) -> Quadrotor:
    known = {fl.name for fl in fields(QuadrotorParams)}
    unknown = sorted(set(params) - known)
    if unknown:
        raise SystemParamsError(
            f"unknown quadrotor parameter {unknown[0]!r} (known: {', '.join(sorted(known))})"
        )
    return Quadrotor(QuadrotorParams(**params))


register_system("quadrotor", _from_params)
