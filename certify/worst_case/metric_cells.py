"""Branch and bound of the metric's upper bound over the chart box: `metric_worst_case(...)`.

The claim is `lambda_max(W(x)) <= 1/m_low` at every state of the domain (the upper half of a
certificate's `metric_bounds`; `W >= I/m_up` holds by construction). `W` reads a chart point
only through a few state coordinates `t` (`certify.worst_case.metric_space`: each the clipped
sum of two chart coordinates), whose range over the chart box is exactly a box `T`; the cells
are boxes of `T`, so the chart coordinates `W` does not read (`plants.metric_reads`) are never
split, and the pairs that form one `t_k` are split as one. Each new cell gets the float
`bound >= lambda_max(W)` over all of it: `certify.gridding.conditions.lambda_max_upper` of the
outward-rounded enclosure `plants.enclose_metric` over the cell's chart cell (vertex form over
the cell's symbols when `W` reads at most `VERTEX_MAX` chart coordinates, else Weyl at the
midpoint; both include the eigensolver's error and the rounding). The cell is certified when
`bound <= 1/m_low` (the float below `fl(1/m_low)`, which is below the exact `1/m_low`). The
plain float64 evaluator (`ckpt.metric` at the states `model.to_states(theta)`) runs at each
new cell's centre and at one seeded probe point (`units.probe_uniforms` of the seed and the
cell's creation index), each mapped to a chart point of the chart box with that `t`;
`lambda_max(W) > 1/m_low` there, at a point the domain holds, makes an undecided cell a
counterexample cell. Volumes are fractions of the chart box (`MetricSpace.volume`).

Refinement runs in rounds as in `certify.worst_case.search`: the undecided leaves, worst bound
first (NaN first, then creation order), the first `round_parents` of them (fewer when the
budget is short) halved along their widest coordinate (relative to `T`); the round's
children are cut into equal units of at least `batch` cells that `executor` maps with the pure
`metric_unit`. The result depends on the settings alone (never on the backend, nor on time
unless `time_cap_s` stopped the run), bit for bit.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor
from tqdm.auto import tqdm

from certify.executor.base import Executor
from certify.executor.payload import CheckpointPayload, checkpoint_payload
from certify.executor.serial import SerialExecutor
from certify.gridding.conditions import lambda_max_upper
from certify.worst_case.metric_result import MetricCounterexample, MetricWorstCase
from certify.worst_case.metric_space import MetricSpace
from certify.worst_case.model import CellModel
from certify.worst_case.plants import enclose_metric, metric_reads, model_for
from certify.worst_case.rounds import check_search_settings, equal_cuts, halve_widest
from certify.worst_case.units import probe_uniforms
from rccm_verify.errors import InputError

__all__ = ["metric_worst_case", "metric_unit", "plain_lambda_max", "MetricContext",
           "MetricUnit", "MetricUnitResult", "ROUND_PARENTS", "VERTEX_MAX"]

ROUND_PARENTS = 2048  # undecided leaves halved per round (worst first)
VERTEX_MAX = 6  # the vertex form (2^k eigensolves per cell) up to k read coordinates
UNDECIDED, CERTIFIED, COUNTEREXAMPLE = 0, 1, 2
_DT = torch.float64


@dataclass(frozen=True)
class MetricContext:
    """What every unit shares: `source` (the checkpoint, or its payload in other processes),
    `domain`, `model`, its metric's `space`, `m_low`, the probes' `seed` and the vertex form's
    `vertex_symbols`."""

    source: Any
    domain: Any
    model: CellModel
    space: MetricSpace
    m_low: float
    seed: int
    vertex_symbols: int

    def checkpoint(self) -> Any:
        """The checkpoint (rebuilt from its payload in a worker process)."""
        src = self.source
        return src.rebuild() if isinstance(src, CheckpointPayload) else src


@dataclass(frozen=True)
class MetricUnit:
    """New cells `[lo, hi] (B, r)` of `T` and their creation indices `ids (B,) int64`."""

    lo: Tensor
    hi: Tensor
    ids: Tensor


@dataclass(frozen=True)
class MetricUnitResult:
    """`status (B,) int8`, `bound (B,)` (of `lambda_max(W)`), the largest plain `lambda_max`
    at the unit's probe points and the counterexamples `(cell id, point)` in cell order."""

    status: Tensor
    bound: Tensor
    probed_max: float
    points: tuple[tuple[int, MetricCounterexample], ...]


def plain_lambda_max(ckpt: Any, domain: Any, model: CellModel,
                     theta: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The plain evaluator at chart points `theta (N, d)`: `lambda_max(W(x)) (N,)`, the states
    `x (N, n)` and `inside (N,) bool` (the domain holds the point, `(u*, w)` at the first
    vertex of their box: `W` reads neither)."""
    x, x_star = model.to_states(theta.to(_DT))
    dtype = next(ckpt.metric.parameters()).dtype
    W = ckpt.metric(x.to(dtype)).to(_DT)
    vertex = model.input_vertices()[0].expand(x.shape[0], -1)
    u_star, w = vertex[:, :model.m].contiguous(), vertex[:, model.m:].contiguous()
    return torch.linalg.eigvalsh(W)[:, -1], x, domain.contains(x, x_star, u_star, w)


def metric_unit(context: MetricContext, unit: MetricUnit) -> MetricUnitResult:
    """Statuses, bounds and counterexamples of the cells of `unit` (module docstring)."""
    with torch.no_grad():
        limit = 1.0 / context.m_low
        below = math.nextafter(limit, 0.0)  # <= the exact 1/m_low
        space, lo, hi, k = context.space, unit.lo, unit.hi, unit.lo.shape[0]
        bound = lambda_max_upper(enclose_metric(context.model, *space.chart_cells(lo, hi)),
                                 context.vertex_symbols)
        status = torch.where(bound <= below, CERTIFIED, UNDECIDED).to(torch.int8)
        pts = space.chart_points(torch.cat([
            0.5 * (lo + hi), lo + (hi - lo) * probe_uniforms(context.seed, unit.ids, lo.shape[1])]))
        lam, x, inside = plain_lambda_max(context.checkpoint(), context.domain, context.model,
                                          pts)
        score = torch.where(inside & (lam > limit), lam, torch.full_like(lam, -math.inf))
        score = torch.stack([score[:k], score[k:]], dim=1)  # (k, 2): centre, probe
        best = score.argmax(dim=1)
        points = []
        for r in (torch.isfinite(score).any(dim=1) & (status == UNDECIDED)).nonzero().flatten():
            r = int(r)
            i = r + k * int(best[r])
            status[r] = COUNTEREXAMPLE
            points.append((int(unit.ids[r]), MetricCounterexample(
                tuple(pts[i].tolist()), tuple(x[i].tolist()), float(lam[i]),
                float(lam[i]) - limit)))
        probed = lam[inside & torch.isfinite(lam)]
        top = float(probed.max()) if probed.numel() else -math.inf
    return MetricUnitResult(status, bound, top, tuple(points))


def _check(m_low: Any, max_cells: Any, seed: Any, batch: Any, round_parents: Any,
           time_cap_s: Any) -> float:
    """`m_low` as a float; `InputError` with one line for any bad setting."""
    if isinstance(m_low, bool) or not isinstance(m_low, (int, float)) \
            or not math.isfinite(m_low) or m_low <= 0:
        raise InputError(f"m_low must be a positive finite number, got {m_low!r}")
    check_search_settings(max_cells, time_cap_s, seed, batch, round_parents)
    return float(m_low)


@dataclass
class _Tree:
    """Every cell so far (creation order): `lo, hi (N, r)`, `status (N,) int8`, `bound (N,)`,
    `leaf (N,) bool`; the counterexamples found and the largest probed value."""

    lo: Tensor
    hi: Tensor
    status: Tensor
    bound: Tensor
    leaf: Tensor
    points: list[tuple[int, MetricCounterexample]]
    probed_max: float = -math.inf

    def add(self, lo: Tensor, hi: Tensor, results: list[MetricUnitResult]) -> None:
        """Append the evaluated cells `[lo, hi] (B, r)` (new leaves)."""
        self.lo, self.hi = torch.cat([self.lo, lo]), torch.cat([self.hi, hi])
        self.status = torch.cat([self.status] + [r.status for r in results])
        self.bound = torch.cat([self.bound] + [r.bound for r in results])
        self.leaf = torch.cat([self.leaf, torch.ones(lo.shape[0], dtype=torch.bool)])
        for r in results:
            self.points.extend(r.points)
            self.probed_max = max(self.probed_max, r.probed_max)

    def worst_pending(self) -> Tensor:
        """The undecided leaves, largest bound first (NaN first), then creation order."""
        pending = (self.leaf & (self.status == UNDECIDED)).nonzero().flatten()
        prio = torch.nan_to_num(self.bound[pending], nan=math.inf)
        return pending[torch.sort(-prio, stable=True).indices]


def _evaluate(runner: Any, context: MetricContext, tree: _Tree, lo: Tensor, hi: Tensor,
              batch: int, bar: Any) -> None:
    """Evaluate new cells in `max(1, B // batch)` equal units and add them to `tree`."""
    first, cuts = tree.lo.shape[0], equal_cuts(lo.shape[0], batch)
    units = [MetricUnit(lo[a:b].clone(), hi[a:b].clone(), torch.arange(first + a, first + b))
             for a, b in cuts]
    sizes = iter([b - a for a, b in cuts])
    results = runner.map(metric_unit, units, shared=context,
                         on_done=lambda: bar.update(next(sizes)))
    tree.add(lo, hi, results)


def metric_worst_case(ckpt: Any, domain: Any, m_low: float, *, max_cells: int = 20_000,
                      seed: int = 0, batch: int = 1000, round_parents: int = ROUND_PARENTS,
                      executor: Executor | None = None, time_cap_s: float | None = None,
                      progress: bool = False,
                      desc: str = "metric bound: cells") -> MetricWorstCase:
    """Branch and bound of `lambda_max(W) <= 1/m_low` over the chart box of `domain` (module
    docstring); `InputError` (one line) for bad settings or a plant without a `CellModel`."""
    m_low = _check(m_low, max_cells, seed, batch, round_parents, time_cap_s)
    start = time.monotonic()
    model = model_for(ckpt, domain)
    reads = torch.tensor(metric_reads(model))
    space = MetricSpace.of(model)
    runner = executor if executor is not None else SerialExecutor()
    source = ckpt if isinstance(runner, SerialExecutor) else checkpoint_payload(ckpt)
    vertex = len(model.names) if int(reads.sum()) <= VERTEX_MAX else 0
    context = MetricContext(source, domain, model, space, m_low, seed, vertex)
    width = space.upper - space.lower
    splittable = width > 0
    rel = torch.where(width > 0, 1.0 / width.clamp_min(1e-300), torch.zeros_like(width))
    r = len(space.names)
    tree = _Tree(torch.empty(0, r, dtype=_DT), torch.empty(0, r, dtype=_DT),
                 torch.empty(0, dtype=torch.int8), torch.empty(0, dtype=_DT),
                 torch.empty(0, dtype=torch.bool), [])
    with torch.no_grad(), tqdm(total=max_cells, unit="cell", desc=desc, disable=not progress,
                               leave=False) as bar:
        _evaluate(runner, context, tree, space.lower[None].clone(), space.upper[None].clone(),
                  batch, bar)
        evaluated, rounds, stopped = 1, 0, None
        while stopped is None:
            pending = tree.worst_pending()
            room = min(round_parents, (max_cells - evaluated) // 2)
            if pending.numel() == 0:
                stopped = "complete"
            elif room < 1 or not bool(splittable.any()):
                stopped = "cells"
            elif time_cap_s is not None and time.monotonic() - start > time_cap_s:
                stopped = "time"
            else:
                parents = pending[:room]
                c_lo, c_hi = halve_widest(tree.lo[parents], tree.hi[parents], rel, splittable)
                tree.leaf[parents] = False
                _evaluate(runner, context, tree, c_lo, c_hi, batch, bar)
                evaluated, rounds = evaluated + c_lo.shape[0], rounds + 1
    return _result(model, space, reads, tree, m_low, stopped, evaluated, rounds, max_cells,
                   seed, time.monotonic() - start, getattr(runner, "name", "serial"))


def _largest(values: Tensor) -> float | None:
    return float(torch.nan_to_num(values, nan=math.inf).max()) if values.numel() else None


def _result(model: CellModel, space: MetricSpace, reads: Tensor, tree: _Tree, m_low: float,
            stopped: str, evaluated: int, rounds: int, max_cells: int, seed: int,
            seconds: float, backend: str) -> MetricWorstCase:
    leaf = tree.leaf
    vol, st, bd = space.volume(tree.lo[leaf], tree.hi[leaf]), tree.status[leaf], tree.bound[leaf]
    cert, cex = st == CERTIFIED, st == COUNTEREXAMPLE
    und = ~cert & ~cex
    # The largest value first, then the cell's creation index: no backend order.
    worst = min(tree.points, key=lambda p: (-p[1].value, p[0]), default=None)
    cells = {"evaluated": evaluated, "leaves": int(leaf.sum()), "certified": int(cert.sum()),
             "counterexample": int(cex.sum()), "undecided": int(und.sum()),
             "budget": max_cells, "rounds": rounds}
    return MetricWorstCase(
        m_low=m_low, volume_certified=float(vol[cert].sum()),
        volume_counterexample=float(vol[cex].sum()), undecided_volume=float(vol[und].sum()),
        counterexamples=len(tree.points),
        worst_counterexample=None if worst is None else worst[1],
        certified_bound=_largest(bd[cert]), undecided_bound=_largest(bd[und]),
        probed_max=tree.probed_max if math.isfinite(tree.probed_max) else None,
        certified_everywhere=bool(cert.all()), stopped_by=stopped, cells=cells,
        names=space.names,
        unread=tuple(nm for nm, r in zip(model.names, reads.tolist()) if not r),
        seed=seed, seconds=seconds, backend=backend)
