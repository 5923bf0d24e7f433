"""One work unit of the branch and bound: the statuses and bounds of a batch of new cells.

`evaluate_unit(context, unit)` is a pure top-level function, so an executor
(`certify.executor`) may run it in another process: `context` (`UnitContext`) holds what every
unit shares (the checkpoint or its plain payload, the domain, the plant data, the gain, the
conditions judged, the probes' seed), `unit` (`CellUnit`) the cells. Each new cell gets, per
condition, the sound bound of `certify.worst_case.bounds.cell_bounds` (negative certifies the
condition on the cell); a condition left undecided is checked by the plain evaluator at the
cell's centre and at one seeded probe point (both at every `(u*, w)` vertex), and a violation
there, in the domain, makes it a counterexample for that condition. The probes come from a
counter-based hash of the seed and the cell's creation index, so a unit's result depends on its
cells alone, not on which process ran it or what ran before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from certify.executor.payload import CheckpointPayload
from certify.worst_case.bounds import CONDITIONS, Gain, cell_bounds, plain_values
from certify.worst_case.model import CellModel
from certify.worst_case.result import CounterexamplePoint

__all__ = ["CellUnit", "FoundPoint", "UnitContext", "UnitResult", "evaluate_unit",
           "probe_uniforms", "UNDECIDED", "CERTIFIED", "COUNTEREXAMPLE"]

UNDECIDED, CERTIFIED, COUNTEREXAMPLE = 0, 1, 2
FoundPoint = tuple[int, int, CounterexamplePoint]  # (cell creation index, condition, point)


def probe_uniforms(seed: int, ids: Tensor, d: int) -> Tensor:
    """`(B, d)` uniforms in [0, 1) from splitmix64 of `(seed, cell id, coordinate)`."""
    with np.errstate(over="ignore"):
        key = (np.uint64(seed) << np.uint64(40)) + ids.numpy().astype(np.uint64)[:, None] \
            * np.uint64(d) + np.arange(d, dtype=np.uint64)[None, :]
        z = key + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return torch.from_numpy((z >> np.uint64(11)).astype(np.float64) * 2.0**-53)


@dataclass(frozen=True)
class UnitContext:
    """What every unit of one search shares: `source` (the checkpoint, or its payload in other
    processes), `domain`, `model`, `gain`, `active (3,) bool` (the conditions judged; a plain
    CCM judges Ccm alone) and the probes' `seed`."""

    source: Any
    domain: Any
    model: CellModel
    gain: Gain
    active: Tensor
    seed: int

    def checkpoint(self) -> Any:
        """The checkpoint (rebuilt from its payload in a worker process)."""
        src = self.source
        return src.rebuild() if isinstance(src, CheckpointPayload) else src


@dataclass(frozen=True)
class CellUnit:
    """New cells `[lo, hi] (B, d)`, the statuses they inherit `(B, 3) int8` and their creation
    indices `ids (B,) int64`."""

    lo: Tensor
    hi: Tensor
    inherited: Tensor
    ids: Tensor


@dataclass(frozen=True)
class UnitResult:
    """`status (B, 3) int8`, `bound (B, 3)` and the counterexample points found, each with its
    cell's creation index and condition index, in (condition, cell) order."""

    status: Tensor
    bound: Tensor
    points: tuple[FoundPoint, ...]


def evaluate_unit(context: UnitContext, unit: CellUnit) -> UnitResult:
    """Statuses, bounds and counterexamples of the cells of `unit` (module docstring)."""
    with torch.no_grad():
        bound = cell_bounds(context.model, unit.lo, unit.hi, context.gain)
        status = unit.inherited.clone()
        active = context.active
        fresh = (unit.inherited == UNDECIDED) & active
        status[fresh & (bound < 0.0)] = CERTIFIED
        status[:, ~active] = CERTIFIED  # conditions of no claim (a plain CCM's R1, R2)
        rows = (status == UNDECIDED).any(dim=1).nonzero().flatten()
        points: tuple[FoundPoint, ...] = ()
        if rows.numel() > 0:
            points = _probe(context, unit, rows, status)
    return UnitResult(status, bound, points)


def _probe(context: UnitContext, unit: CellUnit, rows: Tensor,
           status: Tensor) -> tuple[FoundPoint, ...]:
    """The plain evaluator at the centres and seeded probes of cells `rows`: a violation in the
    domain makes the condition a counterexample there (`status` updated in place)."""
    lo, hi, ids = unit.lo[rows], unit.hi[rows], unit.ids[rows]
    k = rows.numel()
    pts = torch.cat([0.5 * (lo + hi),
                     lo + (hi - lo) * probe_uniforms(context.seed, ids, lo.shape[1])])
    pv = plain_values(context.checkpoint(), context.domain, context.model, pts, context.gain)
    both = lambda t: torch.cat([t[:k], t[k:]], dim=1)  # noqa: E731  (k, 2V, ...)
    value, tol, inside = both(pv.value), both(pv.tol), both(pv.inside)
    score = torch.where((value > tol) & inside[..., None], value,
                        torch.full_like(value, -math.inf))
    best = score.argmax(dim=1)  # (k, 3)
    found: list[FoundPoint] = []
    for j in range(3):
        hit = torch.isfinite(score[:, :, j]).any(dim=1) & (status[rows, j] == UNDECIDED)
        for r in hit.nonzero().flatten().tolist():
            v = int(best[r, j])
            status[rows[r], j] = COUNTEREXAMPLE
            pick = lambda t: tuple(both(t)[r, v].tolist())  # noqa: E731
            found.append((int(ids[r]), j, CounterexamplePoint(
                CONDITIONS[j], float(value[r, v, j]), float(tol[r, v, j]), pick(pv.x),
                pick(pv.x_star), pick(pv.u_star), pick(pv.w))))
    return tuple(found)
