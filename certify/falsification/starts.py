"""Starting points of the falsifier's ascent, in chart coordinates `theta (S, d)`.

Four kinds, in this order: the caller's worst samples (mapped by `chart.from_states`), the
`2 d` face centres of the chart box (one coordinate at a bound, the others at the centre),
`n_corners` random corners (each coordinate at a bound with probability 1/2) and `n_random`
uniform points. Violations of the shipped conditions sit at or near corners (the blocks grow
with the errors and speeds, which are box coordinates), so corners are cheap, strong starts.
Everything random comes from one `torch.Generator` seeded with `seed`: the starts are a
function of the seed and the sizes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from rccm_verify.errors import InputError
from rccm_verify.systems.chart import DomainChart

__all__ = ["Starts", "start_points"]


@dataclass(frozen=True)
class Starts:
    """`theta (S, d)` float64 starting points and `kind (S,)` labels ("worst", "face",
    "corner", "random")."""

    theta: Tensor
    kind: tuple[str, ...]

    @property
    def n(self) -> int:
        """Number of starts S."""
        return int(self.theta.shape[0])


def _face_centres(chart: DomainChart) -> Tensor:
    d = chart.dim
    unit = torch.full((2 * d, d), 0.5, dtype=torch.float64)
    idx = torch.arange(d)
    unit[2 * idx, idx] = 0.0
    unit[2 * idx + 1, idx] = 1.0
    return chart.from_unit(unit)


def start_points(chart: DomainChart, *, n_random: int, n_corners: int, seed: int,
                 worst_states: tuple[Tensor, Tensor] | None = None,
                 faces: bool = True) -> Starts:
    """The starts for `chart`: `worst_states = (x, x_star) (K, n)` (states of the domain, e.g.
    the worst samples), the face centres (`faces`), `n_corners` corners, `n_random` points."""
    if min(n_random, n_corners) < 0:
        raise InputError(f"need n_random, n_corners >= 0; got {n_random}, {n_corners}")
    gen = torch.Generator().manual_seed(int(seed))
    parts: list[Tensor] = []
    kinds: list[str] = []

    def add(theta: Tensor, kind: str) -> None:
        parts.append(theta)
        kinds.extend([kind] * theta.shape[0])

    if worst_states is not None and worst_states[0].shape[0] > 0:
        add(chart.from_states(*(t.to(torch.float64) for t in worst_states)), "worst")
    if faces:
        add(_face_centres(chart), "face")
    corners = torch.rand(n_corners, chart.dim, generator=gen, dtype=torch.float64) < 0.5
    add(chart.from_unit(corners.to(torch.float64)), "corner")
    add(chart.from_unit(torch.rand(n_random, chart.dim, generator=gen, dtype=torch.float64)),
        "random")
    theta = torch.cat(parts)
    if theta.shape[0] == 0:
        raise InputError("no starting points (no worst states, faces, corners or random points)")
    return Starts(theta, tuple(kinds))
