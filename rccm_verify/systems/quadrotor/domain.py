"""Compact sampling domain of the quadrotor RCCM: boxes of reference states, tracking errors,
reference inputs and disturbances.

A reference state is `x* = [p*, v*, vec(R*)]` with `R* = from_euler(rpy*)` (so3 convention
`R = Rz(yaw) Ry(pitch) Rx(roll)`, vec row-major); the tracked state is `x = x* + (dp, dv)` in
position and velocity and `R = R* R_e`, `R_e = from_euler(err_rpy)`. Sampling is uniform in the
box coordinates. Membership inverts the map: `rpy* = to_euler(R*)`, `err_rpy = to_euler(R*^T R)`,
and an Euler box accepts a rotation if ANY Euler triple of it lies in the box: the triples of a
rotation are `(r, p, y)` and `(r + pi, pi - p, y + pi)`, each entry modulo 2 pi. So a yaw box
covering `[-pi, pi]` accepts every yaw. (At gimbal lock, `|pitch| = pi/2`, only these two of the
continuum of triples are tried.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import partial
from typing import Any, ClassVar, Mapping

import torch
from torch import Tensor

from rccm_verify.systems.chart import DomainChart
from rccm_verify.systems.chart_structure import ChartStructure, EuclideanPart, RotationPart
from rccm_verify.systems.domain import Samples, register_domain, strip_kind
from rccm_verify.errors import ConfigError, InputError
from rccm_verify.lie.so3 import from_euler, is_rotation, to_euler

__all__ = ["Box", "QuadrotorDomain", "Samples", "default_domain"]

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Box:
    """Axis-aligned box `[low, high]` in R^d (tuples of floats, `low <= high`, finite).

    `low == high` is allowed (a fixed value, e.g. zero disturbance).
    """

    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        for name in ("low", "high"):
            value = getattr(self, name)
            if not isinstance(value, (tuple, list)) or not value:
                raise ConfigError(f"{name}: expected a non-empty list of numbers, got {value!r}")
            if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
                raise ConfigError(f"{name}: expected numbers, got {list(value)!r}")
            if not all(math.isfinite(v) for v in value):
                raise ConfigError(f"{name}: entries must be finite, got {list(value)!r}")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        if len(self.low) != len(self.high):
            raise ConfigError(f"low has {len(self.low)} entries but high has {len(self.high)}")
        bad = [i for i, (lo, hi) in enumerate(zip(self.low, self.high)) if lo > hi]
        if bad:
            i = bad[0]
            raise ConfigError(f"empty box: low[{i}] = {self.low[i]} > high[{i}] = {self.high[i]}")

    @property
    def dim(self) -> int:
        """Dimension d of the box."""
        return len(self.low)

    def tensors(self, dtype: torch.dtype, device: torch.device | str | None = None) -> tuple[Tensor, Tensor]:
        """`(low (d,), high (d,))` as tensors."""
        return (torch.tensor(self.low, dtype=dtype, device=device),
                torch.tensor(self.high, dtype=dtype, device=device))

    def scale(self, unit: Tensor) -> Tensor:
        """Map `unit (B, d)` in `[0, 1]^d` affinely onto the box."""
        low, high = self.tensors(unit.dtype, unit.device)
        return low + (high - low) * unit

    def contains(self, values: Tensor, tol: float = 1e-9) -> Tensor:
        """`(B,) bool`: every entry of `values (B, d)` within `[low - tol, high + tol]`."""
        low, high = self.tensors(values.dtype, values.device)
        return ((values >= low - tol) & (values <= high + tol)).all(dim=-1)

    def contains_angles(self, angles: Tensor, tol: float = 1e-9) -> Tensor:
        """`(B, d) bool`: each angle, shifted by some multiple of 2 pi, within `[low-tol, high+tol]`."""
        low, high = self.tensors(angles.dtype, angles.device)
        shift = torch.ceil((low - tol - angles) / _TWO_PI)
        return angles + _TWO_PI * shift <= high + tol

    def to_dict(self) -> dict[str, list[float]]:
        """`{"low": [...], "high": [...]}` (the TOML/JSON form)."""
        return {"low": list(self.low), "high": list(self.high)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "") -> Box:
        """From `{"low": [...], "high": [...]}`; `ConfigError` naming the key (`where`)."""
        from rccm_verify.config import dataclass_from_dict

        return dataclass_from_dict(cls, data, where=where)


_DIMS = {"ref_pos": 3, "ref_vel": 3, "ref_rpy": 3, "err_pos": 3, "err_vel": 3, "err_rpy": 3,
         "u_star": 4, "w": 6}


@dataclass(frozen=True)
class QuadrotorDomain:
    """Boxes of reference position/velocity/Euler angles, tracking errors (position, velocity,
    Euler error of `R_e = R*^T R`), reference input `u* = [thrust/m, omega (3)]` and disturbance
    `w = [f_d/m (3), omega_d (3)]`. Angles in radians. Implements `Domain` (kind "quadrotor");
    samples are `x, x_star (B, 15)`, `u_star (B, 4)`, `w (B, 6)`."""

    kind: ClassVar[str] = "quadrotor"
    ref_pos: Box
    ref_vel: Box
    ref_rpy: Box
    err_pos: Box
    err_vel: Box
    err_rpy: Box
    u_star: Box
    w: Box

    def __post_init__(self) -> None:
        for name, dim in _DIMS.items():
            box = getattr(self, name)
            if not isinstance(box, Box):
                raise ConfigError(f"{name}: expected a Box, got {type(box).__name__}")
            if box.dim != dim:
                raise ConfigError(f"{name}: expected {dim} entries, got {box.dim}")

    @classmethod
    def default(cls) -> QuadrotorDomain:
        """The default domain (`default_domain()`): a config without [domain] table gets it."""
        return default_domain()

    def boxes(self) -> dict[str, Box]:
        """The boxes by field name, in sampling order."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def sample(
        self,
        n: int,
        generator: torch.Generator,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> Samples:
        """`n` i.i.d. uniform samples. The uniforms are drawn in float64 on the generator's device
        (one `(n, 28)` draw, columns in field order), so a seed gives the same points in every dtype
        up to rounding."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise InputError(f"number of samples must be a positive integer, got {n!r}")
        unit = torch.rand(n, sum(_DIMS.values()), generator=generator, dtype=torch.float64,
                          device=generator.device)
        parts, start = {}, 0
        for name, box in self.boxes().items():
            parts[name] = box.scale(unit[:, start : start + box.dim])
            start += box.dim
        r_star = from_euler(parts["ref_rpy"])
        rot = r_star @ from_euler(parts["err_rpy"])
        x_star = torch.cat([parts["ref_pos"], parts["ref_vel"], r_star.reshape(n, 9)], dim=1)
        x = torch.cat([parts["ref_pos"] + parts["err_pos"], parts["ref_vel"] + parts["err_vel"],
                       rot.reshape(n, 9)], dim=1)
        out = (x, x_star, parts["u_star"], parts["w"])
        return Samples(*(t.to(dtype=dtype, device=device) for t in out))

    def contains(
        self,
        x: Tensor,
        x_star: Tensor,
        u_star: Tensor,
        w: Tensor,
        tol: float = 1e-9,
        rot_tol: float = 1e-6,
    ) -> Tensor:
        """`(B,) bool`: the point lies in the domain, boxes widened by `tol`.

        `x, x_star (B, 15)`, `u_star (B, 4)`, `w (B, 6)`. Rows whose rotation blocks are not
        rotations (within `rot_tol`, see `so3.is_rotation`) are outside.
        """
        if x.ndim != 2:
            raise InputError(f"x must have shape (B, 15), got {tuple(x.shape)}")
        batch = x.shape[0]
        for name, t, d in (("x", x, 15), ("x_star", x_star, 15), ("u_star", u_star, 4), ("w", w, 6)):
            if t.ndim != 2 or t.shape != (batch, d):
                raise InputError(f"{name} must have shape ({batch}, {d}), got {tuple(t.shape)}")
        rot = x[:, 6:15].reshape(batch, 3, 3)
        rot_star = x_star[:, 6:15].reshape(batch, 3, 3)
        inside = is_rotation(rot, rot_tol) & is_rotation(rot_star, rot_tol)
        inside &= self.ref_pos.contains(x_star[:, 0:3], tol)
        inside &= self.ref_vel.contains(x_star[:, 3:6], tol)
        inside &= _euler_in_box(to_euler(rot_star), self.ref_rpy, tol)
        inside &= self.err_pos.contains(x[:, 0:3] - x_star[:, 0:3], tol)
        inside &= self.err_vel.contains(x[:, 3:6] - x_star[:, 3:6], tol)
        inside &= _euler_in_box(to_euler(rot_star.transpose(-1, -2) @ rot), self.err_rpy, tol)
        inside &= self.u_star.contains(u_star, tol)
        inside &= self.w.contains(w, tol)
        return inside

    UNITS = {"ref_pos": "m", "ref_vel": "m/s", "ref_rpy": "rad (roll, pitch, yaw)",
             "err_pos": "m", "err_vel": "m/s", "err_rpy": "rad (Euler angles of R*^T R)",
             "u_star": "thrust/m in m/s^2, body rates in rad/s",
             "w": "f_d/m in m/s^2 (3), omega_d in rad/s (3)"}

    def units(self) -> dict[str, str]:
        """`{field: unit}` of each box, for reports."""
        return dict(self.UNITS)

    def input_boxes(self) -> tuple[Box, Box]:
        """`(u_star (4,), w (6,))`: the boxes of the vertex-exact check."""
        return self.u_star, self.w

    def chart(self) -> DomainChart:
        """The state part as a chart: `theta = [ref_pos, ref_vel, ref_rpy, err_pos, err_vel,
        err_rpy] (B, 18)` in their boxes, mapped as `sample` maps its uniforms (bit for bit)."""
        names = tuple(f"{name}[{i}]" for name in _STATE_FIELDS for i in range(3))
        boxes = [getattr(self, name) for name in _STATE_FIELDS]
        lower = torch.tensor([v for b in boxes for v in b.low], dtype=torch.float64)
        upper = torch.tensor([v for b in boxes for v in b.high], dtype=torch.float64)
        boxes_rpy = (self.ref_rpy, self.err_rpy)
        return DomainChart(names, lower, upper, _chart_states, partial(_chart_coords, boxes_rpy),
                           _CHART_STRUCTURE)

    def to_dict(self) -> dict[str, dict[str, list[float]]]:
        """`{field: {"low": [...], "high": [...]}}`, the form `from_dict` reads."""
        return {name: box.to_dict() for name, box in self.boxes().items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "") -> QuadrotorDomain:
        """From `{field: {"low": [...], "high": [...]}}`, optionally with `kind = "quadrotor"`;
        `ConfigError` naming the key."""
        from rccm_verify.config import dataclass_from_dict

        return dataclass_from_dict(cls, strip_kind(data, cls.kind, where), where=where)



_STATE_FIELDS = ("ref_pos", "ref_vel", "ref_rpy", "err_pos", "err_vel", "err_rpy")
# `_chart_states` declared: p, v Euclidean (ref + err), R = from_euler(ref_rpy) from_euler(err_rpy)
_CHART_STRUCTURE = ChartStructure(15, (
    EuclideanPart(state=(0, 1, 2), ref=(0, 1, 2), err=(9, 10, 11)),
    EuclideanPart(state=(3, 4, 5), ref=(3, 4, 5), err=(12, 13, 14)),
    RotationPart("SO3", state=tuple(range(6, 15)), ref=(6, 7, 8), err=(15, 16, 17)),
))


def _chart_states(theta: Tensor) -> tuple[Tensor, Tensor]:
    """`(x, x_star) (B, 15)` at chart coordinates `theta (B, 18)`: the operations of `sample`."""
    n = theta.shape[0]
    ref_pos, ref_vel, ref_rpy, err_pos, err_vel, err_rpy = theta.split(3, dim=1)
    r_star = from_euler(ref_rpy)
    rot = r_star @ from_euler(err_rpy)
    x_star = torch.cat([ref_pos, ref_vel, r_star.reshape(n, 9)], dim=1)
    x = torch.cat([ref_pos + err_pos, ref_vel + err_vel, rot.reshape(n, 9)], dim=1)
    return x, x_star


def _chart_coords(rpy_boxes: tuple[Box, Box], x: Tensor, x_star: Tensor) -> Tensor:
    """Chart coordinates `(B, 18)` of states `x, x_star (B, 15)`: positions and velocities read
    off, Euler angles of `R*` and `R*^T R` as the triple (of the two, each shifted by 2 pi) that
    `rpy_boxes` hold, else the primary one."""
    n = x.shape[0]
    r_star, rot = x_star[:, 6:15].reshape(n, 3, 3), x[:, 6:15].reshape(n, 3, 3)
    angles = [_euler_into_box(to_euler(r), box)
              for r, box in zip((r_star, r_star.transpose(-1, -2) @ rot), rpy_boxes)]
    return torch.cat([x_star[:, 0:3], x_star[:, 3:6], angles[0], x[:, 0:3] - x_star[:, 0:3],
                      x[:, 3:6] - x_star[:, 3:6], angles[1]], dim=1)


def _euler_into_box(rpy: Tensor, box: Box, tol: float = 1e-9) -> Tensor:
    """The Euler triple of `rpy (B, 3)`'s rotation, shifted by multiples of 2 pi, in `box` where
    one of the two triples fits (see `_euler_in_box`); the primary triple elsewhere."""
    low, _ = box.tensors(rpy.dtype, rpy.device)
    roll, pitch, yaw = rpy.unbind(-1)
    alt = torch.stack([roll + math.pi, math.pi - pitch, yaw + math.pi], dim=-1)
    shifted = [t + _TWO_PI * torch.ceil((low - tol - t) / _TWO_PI) for t in (rpy, alt)]
    fits = [box.contains_angles(t, tol).all(-1, keepdim=True) for t in (rpy, alt)]
    return torch.where(fits[0], shifted[0], torch.where(fits[1], shifted[1], rpy))


def _euler_in_box(rpy: Tensor, box: Box, tol: float) -> Tensor:
    """`(B,) bool`: one of the two Euler triples of `rpy (B, 3)` lies in `box` (mod 2 pi)."""
    roll, pitch, yaw = rpy.unbind(-1)
    alt = torch.stack([roll + math.pi, math.pi - pitch, yaw + math.pi], dim=-1)
    return box.contains_angles(rpy, tol).all(-1) | box.contains_angles(alt, tol).all(-1)


def default_domain() -> QuadrotorDomain:
    """The public reference implementation's domain (thrust/m = 9.81 +- 3)."""
    pi, g = math.pi, 9.81
    sym = lambda *r: Box(tuple(-v for v in r), tuple(r))  # noqa: E731 - symmetric box
    return QuadrotorDomain(
        ref_pos=sym(5.0, 5.0, 5.0),
        ref_vel=sym(2.0, 2.0, 2.0),
        ref_rpy=sym(1.0, 1.0, pi),
        err_pos=sym(1.0, 1.0, 1.0),
        err_vel=sym(0.5, 0.5, 0.5),
        err_rpy=sym(0.3, 0.3, 0.3),
        u_star=Box((g - 3.0, -0.3, -0.3, -0.3), (g + 3.0, 0.3, 0.3, 0.3)),
        w=sym(0.5, 0.5, 0.5, 0.1, 0.1, 0.1),
    )


register_domain("quadrotor", QuadrotorDomain)
