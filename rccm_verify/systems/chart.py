"""Domain charts: a box of real coordinates that maps onto exactly the state part of a domain.

A chart of a domain is a box `[lower, upper] (d,)` of named coordinates `theta` and a map
`to_states(theta (B, d)) -> (x (B, n), x_star (B, n))` whose image over the box is the set of
states `(x, x*)` the domain holds (the `(u*, w)` part stays in `domain.input_boxes()`). The map
is built from torch operations only, so it is differentiable by autograd: a falsifier can run
projected gradient ascent in the box (projection = clamping) and stay inside the domain.
A chart may also carry its `structure` (`rccm_verify.systems.chart_structure`): the declarative
form of its map, from which a certifier encloses the states of a whole box of coordinates.

The coordinates are the ones the domain samples uniformly (`domain.sample` scales one uniform
draw onto its boxes in field order), so `to_states(from_unit(u))` reproduces the sample drawn
from the same uniforms `u` bit for bit. Coordinates are float64.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from rccm_verify.errors import InputError
from rccm_verify.systems.chart_structure import ChartStructure

__all__ = ["DomainChart"]

StateMap = Callable[[Tensor], tuple[Tensor, Tensor]]
InverseMap = Callable[[Tensor, Tensor], Tensor]


@dataclass(frozen=True)
class DomainChart:
    """Named coordinates `names (d,)` with the box `lower, upper (d,)` (float64, `lower <=
    upper`) and the differentiable map `state_map(theta (B, d)) -> (x, x_star) (B, n)` onto the
    domain's states; call it through `to_states`, which checks shapes. `inverse_map(x, x_star)
    -> theta (B, d)`, when given, returns coordinates of states of the domain (a right inverse
    on the image; `from_states` clamps them into the box). `structure`, when given, describes
    `state_map` part by part (`structured_state_map(structure)` computes the same map)."""

    names: tuple[str, ...]
    lower: Tensor
    upper: Tensor
    state_map: StateMap
    inverse_map: InverseMap | None = None
    structure: ChartStructure | None = None

    def __post_init__(self) -> None:
        d = len(self.names)
        for name in ("lower", "upper"):
            t = getattr(self, name)
            if not isinstance(t, Tensor) or t.dtype != torch.float64 or t.shape != (d,):
                got = (tuple(t.shape), t.dtype) if isinstance(t, Tensor) else type(t).__name__
                raise InputError(f"chart {name} must be a float64 tensor of shape ({d},), got {got}")
        if not bool((self.lower <= self.upper).all()):
            i = int(torch.nonzero(self.lower > self.upper)[0])
            raise InputError(f"chart box is empty at {self.names[i]}: "
                             f"{float(self.lower[i])} > {float(self.upper[i])}")
        if self.structure is not None:
            if not isinstance(self.structure, ChartStructure):
                raise InputError(f"chart structure must be a ChartStructure, "
                                 f"got {type(self.structure).__name__}")
            if self.structure.min_dim > d:
                raise InputError(f"chart structure reads coordinate {self.structure.min_dim - 1}"
                                 f" but the chart has {d} coordinates")

    @property
    def dim(self) -> int:
        """Number of coordinates d."""
        return len(self.names)

    def from_unit(self, unit: Tensor) -> Tensor:
        """Map `unit (B, d)` in `[0, 1]^d` affinely onto the box (as `Box.scale` does)."""
        lower, upper = self.lower.to(unit), self.upper.to(unit)
        return lower + (upper - lower) * unit

    def clamp(self, theta: Tensor) -> Tensor:
        """Projection of `theta (B, d)` onto the box."""
        return torch.minimum(torch.maximum(theta, self.lower.to(theta)), self.upper.to(theta))

    def to_states(self, theta: Tensor) -> tuple[Tensor, Tensor]:
        """`(x, x_star) (B, n)` at the coordinates `theta (B, d)` (differentiable)."""
        if not isinstance(theta, Tensor) or theta.ndim != 2 or theta.shape[1] != self.dim:
            got = tuple(theta.shape) if isinstance(theta, Tensor) else type(theta).__name__
            raise InputError(f"chart coordinates must have shape (B, {self.dim}), got {got}")
        return self.state_map(theta)

    def from_states(self, x: Tensor, x_star: Tensor) -> Tensor:
        """Coordinates `theta (B, d)` in the box of states `x, x_star (B, n)` of the domain
        (`to_states(theta)` gives them back up to rounding); `InputError` without an inverse."""
        if self.inverse_map is None:
            raise InputError("this chart has no inverse map")
        return self.clamp(self.inverse_map(x, x_star).to(torch.float64))
