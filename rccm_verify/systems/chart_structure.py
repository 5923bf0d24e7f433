"""The declarative structure of a domain chart: which coordinates give which state entries, and how.

A `ChartStructure(n, parts)` says how the chart map `theta (B, d) -> (x, x_star) (B, n)` of a
`rccm_verify.systems.chart.DomainChart` is built, part by part, so that a certifier can enclose
the states of a whole box of coordinates without knowing the plant:
- `EuclideanPart(state, ref, err, clip)`: `x*[state] = theta[ref]` and
  `x[state] = clip(theta[ref] + theta[err], low, high)` (no clipping when `clip` is None;
  `x = x*` on these entries when `err` is None).
- `RotationPart("SO3", state (9), ref (3), err (3))`: `R* = from_euler(theta[ref])` (roll,
  pitch, yaw with `R = Rz Ry Rx`, `rccm_verify.lie.so3.from_euler`) and
  `R = R* from_euler(theta[err])`, each stored row-major at `x[state]`, `x*[state]`.
- `RotationPart("SO2", state (4), ref (1), err (1), clip)`: `R* = exp(theta[ref])` and
  `R = exp(clip(theta[ref] + theta[err]))` (`rccm_verify.lie.so2.exp`); without clipping this
  is `R* exp(theta[err])`, SO(2) being abelian, but the sum is what the map computes.
The state indices of the parts partition `range(n)`. `structured_state_map` is the generic
torch map of a structure (differentiable); a plant's own chart map should agree with it bit
for bit. Nothing here knows a plant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Union

import torch
from torch import Tensor

from rccm_verify.errors import ConfigError
from rccm_verify.lie import so2
from rccm_verify.lie.so3 import from_euler
from rccm_verify.systems.manifold import GROUP_SIZES

__all__ = ["EuclideanPart", "RotationPart", "ChartPart", "ChartStructure",
           "structured_state_map", "GROUP_ANGLES"]

GROUP_ANGLES = {"SO3": 3, "SO2": 1}  # group -> number of chart angles of one rotation
Clip = tuple[tuple[float, ...], tuple[float, ...]]


def _indices(name: str, values: tuple[int, ...], size: int | None = None) -> tuple[int, ...]:
    out = tuple(int(i) for i in values)
    if not out or any(i < 0 for i in out) or len(set(out)) != len(out):
        raise ConfigError(f"{name}: expected distinct non-negative indices, got {values!r}")
    if size is not None and len(out) != size:
        raise ConfigError(f"{name}: expected {size} indices, got {len(out)}")
    return out


def _clip(clip: Clip | None, size: int, err: tuple[int, ...] | None) -> Clip | None:
    """Validated `(low, high)` of `size` floats each, `low <= high`; only with an error part."""
    if clip is None:
        return None
    if err is None:
        raise ConfigError("clip needs an err part (x = x* is never clipped)")
    low, high = (tuple(float(v) for v in side) for side in clip)
    if len(low) != size or len(high) != size:
        raise ConfigError(f"clip: expected {size} lower and upper bounds, got "
                          f"{len(low)} and {len(high)}")
    if any(not lo <= hi for lo, hi in zip(low, high)):
        raise ConfigError(f"clip: empty interval in {low} .. {high}")
    return low, high


@dataclass(frozen=True)
class EuclideanPart:
    """`x*[state] = theta[ref]`, `x[state] = clip(theta[ref] + theta[err])` (k entries each)."""

    state: tuple[int, ...]
    ref: tuple[int, ...]
    err: tuple[int, ...] | None = None
    clip: Clip | None = None

    def __post_init__(self) -> None:
        state = _indices("state", self.state)
        object.__setattr__(self, "state", state)
        object.__setattr__(self, "ref", _indices("ref", self.ref, len(state)))
        if self.err is not None:
            object.__setattr__(self, "err", _indices("err", self.err, len(state)))
        object.__setattr__(self, "clip", _clip(self.clip, len(state), self.err))

    def coordinates(self) -> tuple[int, ...]:
        """The chart coordinates the part reads (`ref`, then `err`)."""
        return self.ref + (self.err or ())


@dataclass(frozen=True)
class RotationPart:
    """`R* = rot(theta[ref])`, `R = R* rot(theta[err])` stored row-major at `state` (see the
    module docstring; `clip` of the summed angle for SO(2) only)."""

    group: str
    state: tuple[int, ...]
    ref: tuple[int, ...]
    err: tuple[int, ...] | None = None
    clip: Clip | None = None

    def __post_init__(self) -> None:
        if self.group not in GROUP_ANGLES:
            raise ConfigError(f"rotation group must be one of {sorted(GROUP_ANGLES)}, "
                              f"got {self.group!r}")
        angles = GROUP_ANGLES[self.group]
        object.__setattr__(self, "state", _indices("state", self.state, GROUP_SIZES[self.group][0]))
        object.__setattr__(self, "ref", _indices("ref", self.ref, angles))
        if self.err is not None:
            object.__setattr__(self, "err", _indices("err", self.err, angles))
        if self.clip is not None and self.group != "SO2":
            raise ConfigError("clip is defined for SO2 angles only")
        object.__setattr__(self, "clip", _clip(self.clip, angles, self.err))

    def coordinates(self) -> tuple[int, ...]:
        """The chart coordinates the part reads (`ref`, then `err`)."""
        return self.ref + (self.err or ())


ChartPart = Union[EuclideanPart, RotationPart]


@dataclass(frozen=True)
class ChartStructure:
    """`n` state entries built by `parts`, whose state indices partition `range(n)`."""

    n: int
    parts: tuple[ChartPart, ...]

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ConfigError(f"chart structure: n must be a positive integer, got {self.n!r}")
        parts = tuple(self.parts)
        if not parts or not all(isinstance(p, (EuclideanPart, RotationPart)) for p in parts):
            raise ConfigError("chart structure: parts must be EuclideanPart or RotationPart")
        covered = sorted(i for p in parts for i in p.state)
        if covered != list(range(self.n)):
            raise ConfigError(f"chart structure: the parts' state indices {covered} do not "
                              f"partition range({self.n})")
        object.__setattr__(self, "parts", parts)

    @property
    def min_dim(self) -> int:
        """Smallest chart dimension `d` the parts can read (largest coordinate index + 1)."""
        return 1 + max(i for p in self.parts for i in p.coordinates())


def _tracked(part: ChartPart, theta: Tensor) -> Tensor:
    """`theta[ref] + theta[err]`, clipped when the part says so (`(B, k)`)."""
    out = theta[:, list(part.ref)] + theta[:, list(part.err)]
    if part.clip is not None:
        low, high = (torch.tensor(side, dtype=theta.dtype, device=theta.device)
                     for side in part.clip)
        out = torch.minimum(torch.maximum(out, low), high)
    return out


def _part_states(part: ChartPart, theta: Tensor) -> tuple[Tensor, Tensor]:
    """`(x[state], x*[state]) (B, k)` of one part."""
    ref = theta[:, list(part.ref)]
    if isinstance(part, EuclideanPart):
        return (ref if part.err is None else _tracked(part, theta)), ref
    b = theta.shape[0]
    if part.group == "SO3":
        r_star = from_euler(ref)
        rot = r_star if part.err is None else r_star @ from_euler(theta[:, list(part.err)])
        return rot.reshape(b, 9), r_star.reshape(b, 9)
    r_star = so2.exp(ref[:, 0])
    rot = r_star if part.err is None else so2.exp(_tracked(part, theta)[:, 0])
    return rot.reshape(b, 4), r_star.reshape(b, 4)


def _structured_states(structure: ChartStructure, theta: Tensor) -> tuple[Tensor, Tensor]:
    """`(x, x_star) (B, n)` at chart coordinates `theta (B, d)`."""
    pairs = [_part_states(p, theta) for p in structure.parts]
    order = [i for p in structure.parts for i in p.state]
    inverse = torch.empty(structure.n, dtype=torch.long)
    inverse[torch.tensor(order)] = torch.arange(structure.n)
    inverse = inverse.to(theta.device)
    x = torch.cat([p[0] for p in pairs], dim=1)[:, inverse]
    x_star = torch.cat([p[1] for p in pairs], dim=1)[:, inverse]
    return x, x_star


def structured_state_map(structure: ChartStructure) -> Callable[[Tensor], tuple[Tensor, Tensor]]:
    """The torch map `theta (B, d) -> (x, x_star) (B, n)` the structure describes."""
    if not isinstance(structure, ChartStructure):
        raise ConfigError(f"expected a ChartStructure, got {type(structure).__name__}")
    return partial(_structured_states, structure)
