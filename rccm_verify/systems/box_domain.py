"""`BoxDomain`: the sampling domain of Euclidean systems (registered for "linear", kind "box").

Boxes of the reference state `x*`, the tracking error `x - x*`, the reference input `u*` and
the disturbance `w`, all in R^d; sampling is uniform in the boxes, `x = x* + err`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import partial
from typing import Any, ClassVar, Mapping

import torch
from torch import Tensor

from rccm_verify.systems.chart import DomainChart
from rccm_verify.systems.chart_structure import ChartStructure, EuclideanPart
from rccm_verify.systems.quadrotor.domain import Box
from rccm_verify.systems.domain import Samples, register_domain, strip_kind
from rccm_verify.errors import ConfigError, InputError

__all__ = ["BoxDomain"]


@dataclass(frozen=True)
class BoxDomain:
    """Boxes `x_star (n,)`, `err (n,)` of `x - x*`, `u_star (m,)`, `w (p,)`; implements
    `Domain` (kind "box") with samples `x, x_star (B, n)`, `u_star (B, m)`, `w (B, p)`."""

    kind: ClassVar[str] = "box"
    x_star: Box
    err: Box
    u_star: Box
    w: Box

    def __post_init__(self) -> None:
        for f in fields(self):
            if not isinstance(getattr(self, f.name), Box):
                raise ConfigError(f"{f.name}: expected a Box, got {type(getattr(self, f.name))}")
        if self.x_star.dim != self.err.dim:
            raise ConfigError(f"err: expected {self.x_star.dim} entries (as x_star), "
                              f"got {self.err.dim}")

    def boxes(self) -> dict[str, Box]:
        """The boxes by field name, in sampling order."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def sample(self, n: int, generator: torch.Generator, dtype: torch.dtype = torch.float64,
               device: torch.device | str | None = None) -> Samples:
        """`n` i.i.d. uniform samples from one float64 `(n, 2 n_x + m + p)` draw (field order)."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise InputError(f"number of samples must be a positive integer, got {n!r}")
        dims = [b.dim for b in self.boxes().values()]
        unit = torch.rand(n, sum(dims), generator=generator, dtype=torch.float64,
                          device=generator.device)
        parts = [b.scale(u) for b, u in zip(self.boxes().values(), unit.split(dims, dim=1))]
        x_star, err, u_star, w = parts
        return Samples(*(t.to(dtype=dtype, device=device) for t in (x_star + err, x_star,
                                                                     u_star, w)))

    def contains(self, x: Tensor, x_star: Tensor, u_star: Tensor, w: Tensor,
                 tol: float = 1e-9) -> Tensor:
        """`(B,) bool`: every box holds its part of the row, widened by `tol`."""
        batch = x.shape[0] if x.ndim == 2 else -1
        n, m, p = self.x_star.dim, self.u_star.dim, self.w.dim
        for name, t, d in (("x", x, n), ("x_star", x_star, n), ("u_star", u_star, m), ("w", w, p)):
            if t.ndim != 2 or t.shape != (batch, d):
                raise InputError(f"{name} must have shape ({batch}, {d}), got {tuple(t.shape)}")
        return (self.x_star.contains(x_star, tol) & self.err.contains(x - x_star, tol)
                & self.u_star.contains(u_star, tol) & self.w.contains(w, tol))

    def input_boxes(self) -> tuple[Box, Box]:
        """`(u_star (m,), w (p,))`: the boxes of the vertex-exact check."""
        return self.u_star, self.w

    def chart(self) -> DomainChart:
        """The state part as a chart: `theta = [x_star, err] (B, 2 n)` in their boxes, mapped to
        `(x* + err, x*)` as `sample` maps its uniforms (bit for bit)."""
        n = self.x_star.dim
        names = tuple(f"{name}[{i}]" for name in ("x_star", "err") for i in range(n))
        lower = torch.tensor(self.x_star.low + self.err.low, dtype=torch.float64)
        upper = torch.tensor(self.x_star.high + self.err.high, dtype=torch.float64)
        structure = ChartStructure(n, (EuclideanPart(tuple(range(n)), tuple(range(n)),
                                                     tuple(range(n, 2 * n))),))
        return DomainChart(names, lower, upper, partial(_chart_states, n), _chart_coords,
                           structure)

    def units(self) -> dict[str, str]:
        """`{field: unit}`: those of the system's state, input and disturbance."""
        return {"x_star": "units of x", "err": "units of x", "u_star": "units of u",
                "w": "units of w"}

    def to_dict(self) -> dict[str, dict[str, list[float]]]:
        """`{field: {"low": [...], "high": [...]}}`, the form `from_dict` reads."""
        return {name: box.to_dict() for name, box in self.boxes().items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "") -> BoxDomain:
        """From the `to_dict` form, optionally with `kind = "box"`; `ConfigError` naming the key."""
        from rccm_verify.config import dataclass_from_dict

        return dataclass_from_dict(cls, strip_kind(data, cls.kind, where), where=where)


def _chart_states(n: int, theta: Tensor) -> tuple[Tensor, Tensor]:
    """`(x* + err, x*) (B, n)` at chart coordinates `theta = [x*, err] (B, 2 n)`."""
    x_star, err = theta[:, :n], theta[:, n:]
    return x_star + err, x_star


def _chart_coords(x: Tensor, x_star: Tensor) -> Tensor:
    """Chart coordinates `[x*, x - x*] (B, 2 n)` of states `x, x_star (B, n)`."""
    return torch.cat([x_star, x - x_star], dim=1)


register_domain("linear", BoxDomain)
