"""The gridding's work unit: evaluate cells, decide the leaves, halve the rest (a pure function).

`cells_unit(context, unit)` is what an executor (`certify.executor`) maps: a top-level function
of picklable inputs that touches no state of the caller, so it may run in another process.
`GridContext` holds what every unit shares: the condition (`certify.gridding.conditions`), the
outside test (`certify.gridding.outside`) and the box's geometry; conditions and tests are
plain tensors and numbers, so they pickle with every bit (our own objects sent to processes we
started, never a file). A `CellUnit` is up to `batch_cells`-sized batches of cells `(c, h)
(N, 6)` in `xi` with their places `first, first + 1, ...` in the refinement's order; the random
probe of a cell is `counter_uniforms(seed, place)` (`certify.gridding.probes`), so it is the
same whoever evaluates the cell. The caller records each batch's `BatchOutcome` in its tally.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from certify.gridding.box import XI_WEIGHTS
from certify.gridding.outside import OutsideTest
from certify.gridding.probes import counter_uniforms
from certify.gridding.result import CellStatus

__all__ = ["BatchOutcome", "CellUnit", "GridContext", "cells_unit", "evaluate_batch"]

_DT = torch.float64


@dataclass(frozen=True)
class GridContext:
    """What every unit of a run shares: `cond` (a `Condition`), `outside` (or None), and the
    box's `active (6,) bool` coordinates and full half-widths `h_full (6,)`."""

    cond: Any
    outside: OutsideTest | None
    active: Tensor
    h_full: Tensor

    def extent(self, h: Tensor) -> Tensor:
        """Half-widths `(N, 6)` of what cells `h` stand for: the box's full one where inactive."""
        return torch.where(self.active, h, self.h_full.expand_as(h))


@dataclass(frozen=True)
class CellUnit:
    """Cells `c, h (N, 6)` at places `first .. first + N - 1` of the refinement's order, each
    with `known_out (N,) bool` (proved free of domain states already), evaluated
    `batch_cells` at a time with the probes of `seed`."""

    seed: int
    first: int
    c: Tensor
    h: Tensor
    known_out: Tensor
    batch_cells: int


@dataclass(frozen=True)
class BatchOutcome:
    """One evaluated batch: its leaves `(c, h, status, value, bound)` (`h` as refined, status
    a float `CellStatus`), its counterexample points and values, the cells to refine further
    `(c, h, out)` (in the batch's order; `out`: proved free of domain states), and the statistics
    (finite bounds, bound / ||h||_w, counts, largest certified upper bound and centre value;
    -inf where none)."""

    leaves: tuple[Tensor, Tensor, Tensor, Tensor, Tensor]
    cex: tuple[Tensor, Tensor]
    refine: tuple[Tensor, Tensor, Tensor]
    bounds: Tensor
    lips: Tensor
    won: int
    evaluated: int
    outside_violated: int
    max_upper: float
    max_value: float


def evaluate_batch(ctx: GridContext, c: Tensor, h: Tensor, known_out: Tensor,
                   uniforms: Tensor) -> BatchOutcome:
    """Evaluate the cells `c, h (N, 6)` with probe uniforms `(N, 6)` in [0, 1).

    A violation (at the centre, or else at the cell's random probe) makes a counterexample
    leaf, except where `ctx.outside` proves it irrelevant: in a cell free of domain states the
    cell is an `OUTSIDE_DOMAIN` leaf; at a point free of them in another cell the cell is split
    further. Both are counted in `outside_violated`, neither is a counterexample. `outside` is
    asked about every cell that does not certify and is not `known_out` already."""
    cond, outside = ctx.cond, ctx.outside
    value, err, bound, won, mats = cond.evaluate(c, h)
    ok = value + bound < cond.limits()[0]
    bad = cond.violated(c, value, err, mats)
    rest = ~ok & ~bad
    point, point_value = c.clone(), value.clone()  # the violating point of each cell
    point[rest] = c[rest] + h[rest] * (2.0 * uniforms[rest] - 1.0)
    p_value, p_err, p_mats = cond.values(point[rest])
    point_value[rest] = p_value
    hit = bad.clone()
    hit[rest] = cond.violated(point[rest], p_value, p_err, p_mats)
    out, irrelevant = known_out.clone(), torch.zeros_like(ok)
    if outside is not None:
        ask = ~ok & ~known_out
        if bool(ask.any()):
            out[ask] = outside(c[ask], ctx.extent(h[ask]))
        ask = hit & ~out
        if bool(ask.any()):
            irrelevant[ask] = outside(point[ask], ctx.extent(torch.zeros_like(h[ask])))
    weights = torch.tensor(XI_WEIGHTS, dtype=_DT)
    cex = hit & ~out & ~irrelevant
    split = ~ok & ~cex & ~(hit & out) & ((h * weights).amax(dim=1) > 0)
    status = torch.full_like(value, float(CellStatus.UNCERTIFIED))
    status[ok] = float(CellStatus.CERTIFIED)
    status[cex] = float(CellStatus.COUNTEREXAMPLE)
    status[~ok & ~cex & out] = float(CellStatus.OUTSIDE_DOMAIN)
    keep, finite = ~split, torch.isfinite(bound)
    rho = torch.linalg.vector_norm(h * weights, dim=1)
    seen = torch.isfinite(value)
    return BatchOutcome(
        leaves=(c[keep], h[keep], status[keep], value[keep], bound[keep]),
        cex=(point[cex], point_value[cex]), refine=(c[split], h[split], out[split]),
        bounds=bound[finite], lips=(bound / rho)[finite & (rho > 0)], won=int(won.sum()),
        evaluated=len(c),
        outside_violated=int((hit & (out | irrelevant)).sum()),
        max_upper=float((value + bound)[ok].max()) if bool(ok.any()) else -math.inf,
        max_value=float(value[seen].max()) if bool(seen.any()) else -math.inf)


def cells_unit(ctx: GridContext, unit: CellUnit) -> list[BatchOutcome]:
    """The outcomes of the unit's batches, in order; each cell's probe from its place."""
    out = []
    with torch.no_grad():
        for start in range(0, len(unit.c), unit.batch_cells):
            sl = slice(start, start + unit.batch_cells)
            places = torch.arange(unit.first + start, unit.first + start + len(unit.c[sl]))
            uniforms = counter_uniforms(unit.seed, places, unit.c.shape[1])
            out.append(evaluate_batch(ctx, unit.c[sl], unit.h[sl], unit.known_out[sl], uniforms))
    return out
