"""Sampling domain of the planar quadrotor (kind "pvtol", registered for system "pvtol").

Boxes in chart coordinates `(p_x, p_z, v_x, v_z, phi, phi_dot)` (the order of the intrinsic
tangent coordinates of `rccm_verify.systems.pvtol.dynamics`; `R = so2.exp(phi)`): the reference
state `ref`, the tracking error `err` (of `x - x*`, the angle error `log(R*^T R)`), optionally a
`state` box the tracked state must lie in too, the reference input `u_star = (u1, u2)` in N and
the disturbance `w` in m/s^2. Sampling is uniform in `ref` and `err`, then the tracked state is
clipped to the `state` box, as the published peer samples (`x = clip(x_ref + x_e, X)`); so the
peer's domain is `ref = state = X`, `err = [-1, 1]^6` (`default_domain`). Angles in radians;
membership reads an angle modulo 2 pi (`Box.contains_angles`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Mapping

import torch
from torch import Tensor

from rccm_verify.errors import ConfigError, InputError
from rccm_verify.lie import so2
from rccm_verify.systems.chart import DomainChart
from rccm_verify.systems.chart_structure import ChartStructure, EuclideanPart, RotationPart
from rccm_verify.systems.domain import Samples, register_domain, strip_kind
from rccm_verify.systems.pvtol.dynamics import PVTOLParams, split_state, state_from
from rccm_verify.systems.quadrotor.domain import Box

__all__ = ["CHART_NAMES", "PVTOLDomain", "chart_coordinates", "states_from_chart",
           "default_domain"]

CHART_NAMES = ("p_x", "p_z", "v_x", "v_z", "phi", "phi_dot")
ANGLE = 4  # the angle's column in chart coordinates
_DIMS = {"ref": 6, "err": 6, "state": 6, "u_star": 2, "w": 1}
_DRAWN = ("ref", "err", "u_star", "w")  # the boxes one uniform draw is scaled onto, in order


def states_from_chart(theta: Tensor) -> Tensor:
    """States `x (B, 9)` at chart coordinates `theta (B, 6)` (differentiable)."""
    return state_from(theta[:, 0:2], theta[:, 2:4], so2.exp(theta[:, ANGLE]), theta[:, 5])


def chart_coordinates(x: Tensor) -> Tensor:
    """Chart coordinates `(B, 6)` of states `x (B, 9)`, the angle `log R` in `(-pi, pi]`."""
    p, v, R, rate = split_state(x)
    return torch.cat((p, v, so2.log(R).unsqueeze(-1), rate.unsqueeze(-1)), -1)


def _errors(x: Tensor, x_star: Tensor) -> Tensor:
    """Tracking errors `(B, 6)` in chart coordinates, the angle error `log(R*^T R)`."""
    diff = chart_coordinates(x) - chart_coordinates(x_star)
    R, R_star = split_state(x)[2], split_state(x_star)[2]
    angle = so2.log(R_star.transpose(-1, -2) @ R).unsqueeze(-1)
    return torch.cat((diff[:, :ANGLE], angle, diff[:, ANGLE + 1:]), -1)


def _into(angle: Tensor, box: Box) -> Tensor:
    """`angle (B,)` shifted by the multiple of 2 pi that makes it the smallest value
    `>= box.low[ANGLE]` (inside the box's angle interval whenever any representative is)."""
    low = box.low[ANGLE]
    return angle + 2.0 * math.pi * torch.ceil((low - angle) / (2.0 * math.pi))


def _in_box(coords: Tensor, box: Box, tol: float) -> Tensor:
    """`(B,) bool`: `coords (B, 6)` in `box`, the angle column modulo 2 pi."""
    angle = Box((box.low[ANGLE],), (box.high[ANGLE],))
    rest = [i for i in range(6) if i != ANGLE]
    sub = Box(tuple(box.low[i] for i in rest), tuple(box.high[i] for i in rest))
    return angle.contains_angles(coords[:, ANGLE:ANGLE + 1], tol)[:, 0] & sub.contains(
        coords[:, rest], tol)


@dataclass(frozen=True)
class PVTOLDomain:
    """Boxes `ref (6,)`, `err (6,)`, optional `state (6,)` (chart coordinates), `u_star (2,)`,
    `w (1,)`; implements `Domain` (kind "pvtol") with samples `x, x_star (B, 9)`,
    `u_star (B, 2)`, `w (B, 1)`."""

    kind: ClassVar[str] = "pvtol"
    ref: Box
    err: Box
    u_star: Box
    w: Box
    state: Box | None = None

    def __post_init__(self) -> None:
        for name, dim in _DIMS.items():
            box = getattr(self, name)
            if box is None and name == "state":
                continue
            if not isinstance(box, Box):
                raise ConfigError(f"{name}: expected a Box, got {type(box).__name__}")
            if box.dim != dim:
                raise ConfigError(f"{name}: expected {dim} entries, got {box.dim}")

    @classmethod
    def default(cls) -> PVTOLDomain:
        """The published peer's domain (`default_domain`)."""
        return default_domain()

    def boxes(self) -> dict[str, Box]:
        """The boxes by field name (the `state` box only when set)."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if getattr(self, f.name) is not None}

    def chart(self) -> DomainChart:
        """`theta = [ref (6), err (6)] (B, 12)` in the `ref` and `err` boxes, mapped as `sample`
        maps its uniforms (bit for bit): `x* = chart^-1(ref)`, `x = chart^-1(clip(ref + err))`.
        The image is the domain's state set when `ref` lies in the `state` box and `err` holds 0
        (the peer's domain); clipping is differentiable almost everywhere."""
        names = (tuple(f"{c}*" for c in CHART_NAMES) + tuple(f"e_{c}" for c in CHART_NAMES))
        lower = torch.tensor(self.ref.low + self.err.low, dtype=torch.float64)
        upper = torch.tensor(self.ref.high + self.err.high, dtype=torch.float64)
        return DomainChart(names, lower, upper, self._chart_states, self._chart_coords,
                           self._chart_structure())

    def _chart_structure(self) -> ChartStructure:
        """`_chart_states` declared: `x* = (p, v, exp(phi), phi_dot)` of `ref`, `x` of
        `clip(ref + err)` (per coordinate, in the `state` box when set)."""
        def clip(cols: tuple[int, ...]) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
            if self.state is None:
                return None
            return tuple(self.state.low[i] for i in cols), tuple(self.state.high[i] for i in cols)

        return ChartStructure(9, (
            EuclideanPart((0, 1, 2, 3), (0, 1, 2, 3), (6, 7, 8, 9), clip((0, 1, 2, 3))),
            RotationPart("SO2", (4, 5, 6, 7), (ANGLE,), (6 + ANGLE,), clip((ANGLE,))),
            EuclideanPart((8,), (5,), (11,), clip((5,))),
        ))

    def _chart_coords(self, x: Tensor, x_star: Tensor) -> Tensor:
        """`[ref, err] (B, 12)` of states of the domain, each angle the representative in its
        box (`log` gives one in `(-pi, pi]`; a box need not lie there)."""
        ref, err = chart_coordinates(x_star), _errors(x, x_star)
        angles = torch.stack((_into(ref[:, ANGLE], self.ref), _into(err[:, ANGLE], self.err)), 1)
        ref = torch.cat((ref[:, :ANGLE], angles[:, :1], ref[:, ANGLE + 1:]), 1)
        err = torch.cat((err[:, :ANGLE], angles[:, 1:], err[:, ANGLE + 1:]), 1)
        return torch.cat((ref, err), 1)

    def _chart_states(self, theta: Tensor) -> tuple[Tensor, Tensor]:
        ref, err = theta[:, :6], theta[:, 6:12]
        tracked = ref + err
        if self.state is not None:
            low, high = self.state.tensors(theta.dtype, theta.device)
            tracked = torch.minimum(torch.maximum(tracked, low), high)
        return states_from_chart(tracked), states_from_chart(ref)

    def sample(self, n: int, generator: torch.Generator, dtype: torch.dtype = torch.float64,
               device: torch.device | str | None = None) -> Samples:
        """`n` i.i.d. samples from one float64 `(n, 15)` uniform draw on the generator's device
        (columns `ref, err, u_star, w`), the tracked state clipped to the `state` box."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise InputError(f"number of samples must be a positive integer, got {n!r}")
        dims = [_DIMS[k] for k in _DRAWN]
        unit = torch.rand(n, sum(dims), generator=generator, dtype=torch.float64,
                          device=generator.device)
        u_ref, u_err, u_in, u_w = unit.split(dims, dim=1)
        x, x_star = self.chart().to_states(
            torch.cat((self.ref.scale(u_ref), self.err.scale(u_err)), 1))
        out = (x, x_star, self.u_star.scale(u_in), self.w.scale(u_w))
        return Samples(*(t.to(dtype=dtype, device=device) for t in out))

    def contains(self, x: Tensor, x_star: Tensor, u_star: Tensor, w: Tensor,
                 tol: float = 1e-9, rot_tol: float = 1e-6) -> Tensor:
        """`(B,) bool`: rows in the domain, boxes widened by `tol`; rows whose attitude is no
        rotation (within `rot_tol`, `so2.is_rotation`) are outside."""
        batch = x.shape[0] if x.ndim == 2 else -1
        for name, t, d in (("x", x, 9), ("x_star", x_star, 9), ("u_star", u_star, 2), ("w", w, 1)):
            if t.ndim != 2 or t.shape != (batch, d):
                raise InputError(f"{name} must have shape ({batch}, {d}), got {tuple(t.shape)}")
        R, R_star = split_state(x)[2], split_state(x_star)[2]
        inside = so2.is_rotation(R, rot_tol) & so2.is_rotation(R_star, rot_tol)
        coords, ref = chart_coordinates(x), chart_coordinates(x_star)
        err = _errors(x, x_star)
        inside &= _in_box(ref, self.ref, tol) & _in_box(err, self.err, tol)
        if self.state is not None:
            inside &= _in_box(coords, self.state, tol)
        return inside & self.u_star.contains(u_star, tol) & self.w.contains(w, tol)

    UNITS = {"ref": "m, m/s (body frame), rad, rad/s", "err": "m, m/s, rad (log R*^T R), rad/s",
             "state": "m, m/s (body frame), rad, rad/s", "u_star": "rotor thrusts in N",
             "w": "horizontal acceleration in m/s^2"}

    def units(self) -> dict[str, str]:
        """`{field: unit}` of each box (chart order `p_x, p_z, v_x, v_z, phi, phi_dot`)."""
        return {k: v for k, v in self.UNITS.items() if k in self.boxes()}

    def input_boxes(self) -> tuple[Box, Box]:
        """`(u_star (2,), w (1,))`: the boxes of the vertex-exact check."""
        return self.u_star, self.w

    def to_dict(self) -> dict[str, dict[str, list[float]]]:
        """`{field: {"low": [...], "high": [...]}}` (no `state` key when unset)."""
        return {name: box.to_dict() for name, box in self.boxes().items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "") -> PVTOLDomain:
        """From the `to_dict` form, optionally with `kind = "pvtol"`; `ConfigError` naming the key."""
        from rccm_verify.config import dataclass_from_dict

        return dataclass_from_dict(cls, strip_kind(data, cls.kind, where), where=where)


def default_domain(params: PVTOLParams | None = None) -> PVTOLDomain:
    """The published peer's domain: `ref = state = X` with `X = [-35, 0] x [-2, 2]` (p),
    `[-2, 2] x [-1, 1]` (v), `[-pi/3, pi/3]` (phi, phi_dot); `err = [-1, 1]^6`;
    `u* in [m g/2 - 1, m g/2 + 1]^2`; `w in [-1, 1]` (its sigma = 1)."""
    prm = params if params is not None else PVTOLParams()
    third, hover = math.pi / 3.0, 0.5 * prm.mass * prm.gravity
    X = Box((-35.0, -2.0, -2.0, -1.0, -third, -third), (0.0, 2.0, 2.0, 1.0, third, third))
    return PVTOLDomain(ref=X, err=Box((-1.0,) * 6, (1.0,) * 6),
                       u_star=Box((hover - 1.0,) * 2, (hover + 1.0,) * 2),
                       w=Box((-1.0,), (1.0,)), state=X)


register_domain("pvtol", PVTOLDomain)
