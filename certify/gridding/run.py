"""C1 and the metric upper bound over a whole state box, by rigorous cell bounds and refinement.

The box is in `xi = (v, roll, pitch, yaw)` (`certify.gridding.box`, also from a `QuadrotorDomain`),
the conditions and their rigorous bound over one cell are in `certify.gridding.conditions`, and the
result types in `certify.gridding.result`, the queues and tally of cells in `certify.gridding.cells`;
this module runs the refinement. Cells whose bound does not certify them and that hold no
provable counterexample at the centre get one random probe (seeded) and are halved along their
longest side in the `w`-norm; cells are processed breadth first in vectorized batches until
every cell is decided or the cell budget `max_cells` runs out. The run is defined by the cells:
the queue order, the batches and the probes' random stream depend on the settings alone, never
on the clock, so the same settings give the same cells and numbers on any machine. A wall-time
cap (`time_budget_s`) or Ctrl-C only stops a run early, between batches (`GridResult.stopped_by`
says "time" or "interrupted"). When the box is a domain's cover, `certify.gridding.outside`
asks of each cell that does not certify whether it is free of the domain's states, where the
conditions are not needed: such cells are refined only after every other cell is decided, a
violation found in one is counted (`outside_violated`) but is no counterexample, and one left
undecided is `OUTSIDE_DOMAIN`, not `UNCERTIFIED`. Everything runs in float64 under `no_grad`.

The public names of the gridding modules are re-exported here (`from certify.gridding.run import
grid_c1, StateBox, ...`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from typing import Any

import torch
from torch import Tensor
from tqdm.auto import tqdm

from certify.gridding import interval as iv
from certify.gridding.box import (
    XI_NAMES,
    XI_WEIGHTS,
    StateBox,
    box_from_domain,
    domain_witness,
    error_angle_bound,
    finite_number,
)
from certify.gridding.conditions import C1Condition, Condition, MetricCondition
from certify.gridding.cells import _leave_pending, _sigint_flag, _split, _take, _Tally
from certify.gridding.outside import OutsideTest
from certify.gridding.result import CellStatus, GridResult, StopReason
from rccm_verify.errors import InputError
from rccm_verify.systems.hooks import NO_CHART_REASON, has_gridding_chart

__all__ = [
    "StateBox",
    "box_from_domain",
    "error_angle_bound",
    "CellStatus",
    "StopReason",
    "GridResult",
    "C1Condition",
    "MetricCondition",
    "grid_c1",
    "grid_metric_upper",
]

_DT = torch.float64


def _batch(cond: Condition, c: Tensor, h: Tensor, known_out: Tensor, tally: _Tally,
           gen: torch.Generator, outside: OutsideTest | None) -> tuple[Tensor, Tensor, Tensor]:
    """Evaluate one batch, record its leaves; return the cells to split further and whether
    each is proved free of domain states (`known_out (N,)`: proved for the parent already,
    else `outside` is asked about every cell that does not certify).

    A violation (at the centre, or else at one random probe) makes a counterexample leaf,
    except where `outside` proves it irrelevant: in a cell free of domain states the cell is an
    `OUTSIDE_DOMAIN` leaf; at a point free of them in another cell the cell is split further.
    Both are counted in `tally.outside_violated`, neither is a counterexample."""
    value, err, bound, won, mats = cond.evaluate(c, h)
    ok = value + bound < cond.limits()[0]
    bad = cond.violated(c, value, err, mats)
    rest = ~ok & ~bad
    point, point_value = c.clone(), value.clone()  # the violating point of each cell
    point[rest] = c[rest] + h[rest] * (
        2.0 * torch.rand(h[rest].shape, generator=gen, dtype=_DT) - 1.0)
    p_value, p_err, p_mats = cond.values(point[rest])
    point_value[rest] = p_value
    hit = bad.clone()
    hit[rest] = cond.violated(point[rest], p_value, p_err, p_mats)
    out, irrelevant = known_out.clone(), torch.zeros_like(ok)
    if outside is not None:
        ask = ~ok & ~known_out
        if bool(ask.any()):
            out[ask] = outside(c[ask], tally.extent(h[ask]))
        ask = hit & ~out
        if bool(ask.any()):
            irrelevant[ask] = outside(point[ask], tally.extent(torch.zeros_like(h[ask])))
    cex = hit & ~out & ~irrelevant
    split = ~ok & ~cex & ~(hit & out) & ((h * torch.tensor(XI_WEIGHTS, dtype=_DT)).amax(dim=1) > 0)
    status = torch.full_like(value, float(CellStatus.UNCERTIFIED))
    status[ok] = float(CellStatus.CERTIFIED)
    status[cex] = float(CellStatus.COUNTEREXAMPLE)
    status[~ok & ~cex & out] = float(CellStatus.OUTSIDE_DOMAIN)
    keep = ~split
    tally.leaf(c[keep], h[keep], status[keep], value[keep], bound[keep])
    tally.outside_violated += int((hit & (out | irrelevant)).sum())
    tally.cex.append((point[cex], point_value[cex]))
    finite = torch.isfinite(bound)
    rho = torch.linalg.vector_norm(h * torch.tensor(XI_WEIGHTS, dtype=_DT), dim=1)
    tally.bounds.append(bound[finite])
    tally.lips.append((bound / rho)[finite & (rho > 0)])
    tally.won += int(won.sum())
    tally.evaluated += len(c)
    if bool(ok.any()):
        tally.max_upper = max(tally.max_upper, float((value + bound)[ok].max()))
    if bool(torch.isfinite(value).any()):
        tally.max_value = max(tally.max_value, float(value[torch.isfinite(value)].max()))
    return c[split], h[split], out[split]


def _refine(cond: Condition, box: StateBox, time_budget_s: float, max_cells: int, seed: int,
            batch_cells: int, progress: bool, domain: Any = None,
            outside_test: bool = True, desc: str | None = None) -> GridResult:
    """Breadth-first adaptive refinement of the box within the budget (see module docstring)."""
    time_budget_s = finite_number(time_budget_s, "time_budget_s")
    for name, value, least in (("max_cells", max_cells, 1), ("batch_cells", batch_cells, 1),
                               ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise InputError(f"{name} must be an integer >= {least}, got {value!r}")
    if time_budget_s <= 0:
        raise InputError(f"time_budget_s must be positive, got {time_budget_s}")
    lo, hi = box.tensors()
    active = torch.tensor(cond.active, dtype=torch.bool)
    h0 = (hi - lo) / 2
    # Cells that may hold domain states first; cells proved free of them only after those.
    pending: deque = deque([(((lo + hi) / 2)[None], torch.where(active, h0, 0.0)[None])])
    pending_out: deque = deque()
    tally, gen = _Tally(h0, active), torch.Generator().manual_seed(seed)
    outside = OutsideTest.from_domain(domain) if domain is not None and outside_test else None
    start, stopped = time.perf_counter(), StopReason.COMPLETE
    with _sigint_flag() as interrupted, tqdm(unit="cell", desc=desc or f"grid: {cond.name}",
                                             disable=not progress, leave=False) as bar:
        while pending or pending_out:
            # The cell budget defines the run; the wall-time cap and Ctrl-C only stop it early.
            if tally.evaluated >= max_cells:
                stopped = StopReason.MAX_CELLS
            elif interrupted():
                stopped = StopReason.INTERRUPTED
            elif time.perf_counter() - start >= time_budget_s:
                stopped = StopReason.TIME_BUDGET
            if stopped is not StopReason.COMPLETE:
                break
            queue = pending if pending else pending_out
            c, h = _take(queue, min(batch_cells, max_cells - tally.evaluated))
            known = torch.full((len(c),), queue is pending_out, dtype=torch.bool)
            try:
                c2, h2, out2 = _split(*_batch(cond, c, h, known, tally, gen, outside))
            except KeyboardInterrupt:  # no handler (not the main thread): keep the batch pending
                queue.appendleft((c, h))
                stopped = StopReason.INTERRUPTED
                break
            for target, rows in ((pending, ~out2), (pending_out, out2)):
                if bool(rows.any()):
                    target.append((c2[rows], h2[rows]))
            bar.update(len(c))
            bar.set_postfix(certified=f"{tally.certified_volume:.4f}")
    _leave_pending(tally, pending, pending_out, outside)
    result = _result(cond, box, tally, time.perf_counter() - start, stopped,
                     None if outside is None else outside.slack, max_cells)
    if domain is None:
        return result
    inside = domain_witness(domain, result.counterexample_states, gen)
    return dataclasses.replace(result, counterexample_in_domain=inside)


def _result(cond: Condition, box: StateBox, tally: _Tally, elapsed: float,
            stopped: StopReason, outside_slack: float | None, max_cells: int) -> GridResult:
    c, h, status, value, bound = (torch.cat(parts) for parts in zip(*tally.leaves))
    cex_xi = torch.cat([p for p, _ in tally.cex]) if tally.cex else torch.zeros(0, 6, dtype=_DT)
    cex_val = torch.cat([v for _, v in tally.cex]) if tally.cex else torch.zeros(0, dtype=_DT)
    R = iv.rotation_from_euler(cex_xi[:, 3:6]).reshape(-1, 9)
    states = torch.cat([torch.zeros_like(cex_xi[:, :3]), cex_xi[:, :3], R], dim=1)
    empty = torch.zeros(0, dtype=_DT)  # a run stopped before its first batch has none
    bounds, lips = (torch.cat(parts) if parts else empty for parts in (tally.bounds, tally.lips))
    stat = lambda t, f: float(f(t)) if t.numel() else math.nan  # noqa: E731
    count = lambda s: int((status == s).sum())  # noqa: E731
    share = lambda s: float(tally.volume(h[status == s]).sum())  # noqa: E731
    return GridResult(
        condition=cond.name, threshold=cond.threshold, box=box,
        certified_volume_fraction=tally.certified_volume,
        counterexample_volume_fraction=share(CellStatus.COUNTEREXAMPLE),
        n_certified=count(CellStatus.CERTIFIED), n_uncertified=count(CellStatus.UNCERTIFIED),
        n_counterexample=count(CellStatus.COUNTEREXAMPLE), n_evaluated=tally.evaluated,
        bound_min=stat(bounds, torch.min), bound_max=stat(bounds, torch.max),
        lipschitz_min=stat(lips, torch.min), lipschitz_max=stat(lips, torch.max),
        lipschitz_global=cond.lipschitz,
        interval_tighter_fraction=tally.won / max(tally.evaluated, 1),
        max_centre_value=tally.max_value, max_certified_upper=tally.max_upper,
        centres=c, half_widths=h, status=status, centre_values=value, bounds=bound,
        counterexample_xi=cex_xi, counterexample_states=states, counterexample_values=cex_val,
        counterexample_in_domain=None, elapsed_s=elapsed,
        cells_per_second=tally.evaluated / max(elapsed, 1e-9), stopped=stopped,
        unread=tuple(n for n, a in zip(XI_NAMES, cond.active) if not a),
        n_outside=count(CellStatus.OUTSIDE_DOMAIN),
        outside_volume_fraction=share(CellStatus.OUTSIDE_DOMAIN),
        outside_violated=tally.outside_violated, outside_slack=outside_slack,
        max_cells=max_cells, undecided_volume_fraction=share(CellStatus.UNCERTIFIED),
    )


def _as_box(box: Any) -> tuple[StateBox, Any]:
    """`(StateBox, domain or None)` from a `StateBox` or a `QuadrotorDomain`."""
    return (box, None) if isinstance(box, StateBox) else (box_from_domain(box), box)


def grid_c1(metric: Any, system: Any, lam: float, box: Any, *, time_budget_s: float = 600.0,
            max_cells: int = 2_000_000, seed: int = 0, batch_cells: int = 4096,
            progress: bool = True, outside_test: bool = True,
            desc: str = "grid: C1") -> GridResult:
    """Certify `C1 < 0` on the whole `box` (`StateBox` or `QuadrotorDomain`) for the quadrotor.

    `metric`: a `DualMetric` of v and R; `lam`: contraction rate. Stops when every cell is
    decided or after `max_cells` cell evaluations (the budget that defines the run), or early
    at the wall-time cap `time_budget_s` or at Ctrl-C (partial result; `stopped` says which).
    `seed` drives the random probes of failing cells (and the domain-membership witnesses of
    counterexamples when `box` is a domain). When `box` is a domain and `outside_test`, cells
    proved free of its states (`certify.gridding.outside`) come last, and a violation in one or
    its being undecided makes it an `OUTSIDE_DOMAIN` leaf. `desc` labels the progress bar.
    """
    if not has_gridding_chart(system):
        raise InputError(f"C1 gridding is not applicable to system "
                         f"{getattr(system, 'name', type(system).__name__)!r}: {NO_CHART_REASON}")
    with torch.no_grad():
        state_box, domain = _as_box(box)
        cond = C1Condition(metric, system, lam, state_box)
        return _refine(cond, state_box, time_budget_s, max_cells, seed, batch_cells, progress,
                       domain, outside_test, desc)


def grid_metric_upper(metric: Any, m_low: float, box: Any, *, time_budget_s: float = 600.0,
                      max_cells: int = 2_000_000, seed: int = 0, batch_cells: int = 4096,
                      progress: bool = True, outside_test: bool = True,
                      desc: str = "grid: metric bound") -> GridResult:
    """Certify `lambda_max(W) <= 1/m_low` on the whole `box` (the lower bound `W >= I/m_up`
    holds by construction). Options as in `grid_c1`."""
    with torch.no_grad():
        state_box, domain = _as_box(box)
        cond = MetricCondition(metric, m_low, state_box)
        return _refine(cond, state_box, time_budget_s, max_cells, seed, batch_cells, progress,
                       domain, outside_test, desc)
