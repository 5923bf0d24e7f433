"""C1 and the metric upper bound over a whole state box, by rigorous cell bounds and refinement.

The box is in `xi = (v, roll, pitch, yaw)` (`certify.gridding.box`, also from a
`QuadrotorDomain`), the conditions and their rigorous bound over one cell are in
`certify.gridding.conditions`, the result types in `certify.gridding.result`, the queues and
tally of cells in `certify.gridding.cells`, and the evaluation of cells, a pure work unit, in
`certify.gridding.units`; this module runs the refinement and keeps the queues, the tally and
the budget. Cells whose bound does not certify them and that hold no provable counterexample at
the centre get one random probe and are halved along their longest side in the `w`-norm.

Order. Cells are processed breadth first in rounds (a round: the cells one queue holds when it
starts; the two halves of a cell next to each other) and each round is cut into batches of
`batch_cells`, until every cell is decided or the cell budget `max_cells` runs out. The probe of
the cell at place `k` of that order is `counter_uniforms(seed, k)` (`certify.gridding.probes`),
not a stream's next numbers. So the cells, batches and numbers depend on the settings alone,
never on the clock or on who evaluates them: without an executor each wave is one batch in this
process; with one (`certify.executor`) a wave is the next `wave_units` units of whole batches
(at least 1000 cells each) of the current round, never more cells than the budget has left,
mapped and recorded in unit order, with the same bits on every backend. (The order and the
probes do not depend on `batch_cells` either, but the eigensolver's last bits do, through a
matrix's place in its batch, so `batch_cells` is one of the settings.) A wall-time cap
(`time_budget_s`) or Ctrl-C only stops a run early, between waves (`GridResult.stopped_by`
says "time" or "interrupted"); with a frontier file (`certify.gridding.frontier`) such a run
resumes where it stopped, and ends with the result of the same run never stopped.

Outside cells. When the box is a domain's cover, `certify.gridding.outside` asks of each cell
that does not certify whether it is free of the domain's states, where the conditions are not
needed: such cells are refined only after every other cell is decided, a violation found in one
is counted (`outside_violated`) but is no counterexample, and one left undecided is
`OUTSIDE_DOMAIN`, not `UNCERTIFIED`. Everything runs in float64 under `no_grad`.

The public names of the gridding modules are re-exported here (`from certify.gridding.run import
grid_c1, StateBox, ...`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from tqdm.auto import tqdm

from certify.gridding import interval as iv
from certify.gridding.box import (
    XI_NAMES,
    StateBox,
    box_from_domain,
    domain_witness,
    error_angle_bound,
    finite_number,
)
from certify.gridding.conditions import C1Condition, Condition, MetricCondition
from certify.executor.base import Executor
from certify.executor.serial import SerialExecutor
from certify.gridding.cells import _leave_pending, _Queues, _sigint_flag, _split, _Tally
from certify.gridding.frontier import Saver, run_settings
from certify.gridding.outside import OutsideTest
from certify.gridding.result import CellStatus, GridResult, StopReason
from certify.gridding.units import BatchOutcome, CellUnit, GridContext, cells_unit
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
MIN_UNIT_CELLS = 1000  # smallest work unit handed to an executor (cells)


def _check_settings(time_budget_s: float, **counts: tuple[int, int]) -> float:
    """`time_budget_s` as a positive float; each `name=(value, least)` an integer >= least."""
    time_budget_s = finite_number(time_budget_s, "time_budget_s")
    for name, (value, least) in counts.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise InputError(f"{name} must be an integer >= {least}, got {value!r}")
    if time_budget_s <= 0:
        raise InputError(f"time_budget_s must be positive, got {time_budget_s}")
    return time_budget_s


def _wave(ctx: GridContext, units: list[CellUnit], executor: Executor | None,
          bar: Any) -> list[BatchOutcome]:
    """The outcomes of every batch of `units`, in order: in this process without an executor
    (no copies), else mapped by it (the context travels to its workers). The bar advances by
    whole units, in the order they finish (sizes in unit order: exact at the wave's end)."""
    runner = SerialExecutor() if executor is None else executor
    sizes = iter([len(u.c) for u in units])
    mapped = runner.map(cells_unit, units, shared=ctx, on_done=lambda: bar.update(next(sizes)))
    return [batch for outcomes in mapped for batch in outcomes]


def _refine(cond: Condition, box: StateBox, time_budget_s: float, max_cells: int, seed: int,
            batch_cells: int, progress: bool, domain: Any = None,
            outside_test: bool = True, desc: str | None = None, *,
            executor: Executor | None = None, wave_units: int = 8,
            frontier: str | Path | None = None, resume: bool = False,
            save_every_s: float = 60.0, params: dict[str, float] | None = None) -> GridResult:
    """Breadth-first adaptive refinement of the box within the budget (see module docstring):
    one batch at a time without `executor`, else `wave_units` units per wave. With `frontier`
    the state is kept there (`certify.gridding.frontier`), `resume` goes on from it; `params`
    (the condition's parameters, e.g. `{"lam": ...}`) join the settings it must match."""
    time_budget_s = _check_settings(time_budget_s, max_cells=(max_cells, 1), seed=(seed, 0),
                                    batch_cells=(batch_cells, 1), wave_units=(wave_units, 1))
    if seed >= 2**64:
        raise InputError(f"seed must be below 2^64, got {seed}")
    lo, hi = box.tensors()
    active = torch.tensor(cond.active, dtype=torch.bool)
    h0 = (hi - lo) / 2
    outside = OutsideTest.from_domain(domain) if domain is not None and outside_test else None
    settings = {} if frontier is None else run_settings(
        cond, box, outside, params=params or {}, seed=seed, max_cells=max_cells,
        batch_cells=batch_cells)
    saver = Saver(frontier, settings, save_every_s)
    if resume:
        queues, tally = saver.load(h0, active)
    else:  # cells that may hold domain states first; cells proved free of them after those
        queues = _Queues(((lo + hi) / 2)[None], torch.where(active, h0, 0.0)[None])
        tally = _Tally(h0, active)
    ctx = GridContext(cond, outside, active, h0)
    per_unit = batch_cells * -(-MIN_UNIT_CELLS // batch_cells)  # whole batches, >= 1000 cells
    wave = batch_cells if executor is None else per_unit * wave_units
    start, stopped = time.perf_counter(), StopReason.COMPLETE
    with _sigint_flag() as interrupted, tqdm(unit="cell", desc=desc or f"grid: {cond.name}",
                                             initial=tally.evaluated, disable=not progress,
                                             leave=False) as bar:
        while queues:
            # The cell budget defines the run; the wall-time cap and Ctrl-C only stop it early.
            if tally.evaluated >= max_cells:
                stopped = StopReason.MAX_CELLS
            elif interrupted():
                stopped = StopReason.INTERRUPTED
            elif time.perf_counter() - start >= time_budget_s:
                stopped = StopReason.TIME_BUDGET
            if stopped is not StopReason.COMPLETE:
                break
            c, h, known = queues.take(min(wave, max_cells - tally.evaluated))
            units = [CellUnit(seed, tally.evaluated + s, c[s:s + per_unit].clone(),
                              h[s:s + per_unit].clone(), known[s:s + per_unit].clone(),
                              batch_cells) for s in range(0, len(c), per_unit)]
            try:
                outcomes = _wave(ctx, units, executor, bar)
            except KeyboardInterrupt:  # no handler (not the main thread): keep the wave pending
                queues.put_back(c, h)
                stopped = StopReason.INTERRUPTED
                break
            except BaseException:  # a lost worker: keep every finished wave to resume from
                queues.put_back(c, h)
                saver.save(queues, tally, force=True)
                raise
            for batch in outcomes:
                tally.record(batch)
                queues.add(*_split(*batch.refine))
            bar.set_postfix(certified=f"{tally.certified_volume:.4f}")
            saver.save(queues, tally)
    saver.finish(stopped, queues, tally)
    _leave_pending(tally, queues, outside)
    result = _result(cond, box, tally, time.perf_counter() - start, stopped,
                     None if outside is None else outside.slack, max_cells)
    if domain is None:
        return result
    witness_gen = torch.Generator().manual_seed(seed)
    inside = domain_witness(domain, result.counterexample_states, witness_gen)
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
        certified_volume_fraction=share(CellStatus.CERTIFIED),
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
            progress: bool = True, outside_test: bool = True, desc: str = "grid: C1",
            executor: Executor | None = None, wave_units: int = 8,
            frontier: str | Path | None = None, resume: bool = False,
            save_every_s: float = 60.0) -> GridResult:
    """Certify `C1 < 0` on the whole `box` (`StateBox` or `QuadrotorDomain`) for the quadrotor.

    `metric`: a `DualMetric` of v and R; `lam`: contraction rate. Stops when every cell is
    decided or after `max_cells` cell evaluations (the budget that defines the run, exact), or
    early at the wall-time cap `time_budget_s` or at Ctrl-C, both read between waves (partial
    result; `stopped` says which). `seed` drives the random probes of failing cells (and the
    domain-membership witnesses of counterexamples when `box` is a domain). When `box` is a
    domain and `outside_test`, cells proved free of its states (`certify.gridding.outside`)
    come last, and a violation in one or its being undecided makes it an `OUTSIDE_DOMAIN`
    leaf. `desc` labels the progress bar. Cells are evaluated `batch_cells` at a time; with an
    `executor` (`certify.executor`) each wave maps `wave_units` units of whole batches (at
    least 1000 cells each), without one a wave is one batch in this process. The result is the
    same, bit for bit, for every executor and `wave_units` (module docstring). With a
    `frontier` path the run's state is written there (`certify.gridding.frontier`) at least
    every `save_every_s` seconds between waves and when the time cap, Ctrl-C or a lost worker
    (an exception from the executor) stops it; a run that completes or spends its budget
    removes it. `resume=True` goes on from it (refused, one line, unless it was written by a
    run of the same settings), with the result of the same run never stopped.
    """
    if not has_gridding_chart(system):
        raise InputError(f"C1 gridding is not applicable to system "
                         f"{getattr(system, 'name', type(system).__name__)!r}: {NO_CHART_REASON}")
    with torch.no_grad():
        state_box, domain = _as_box(box)
        cond = C1Condition(metric, system, lam, state_box)
        return _refine(cond, state_box, time_budget_s, max_cells, seed, batch_cells, progress,
                       domain, outside_test, desc, executor=executor, wave_units=wave_units,
                       frontier=frontier, resume=resume, save_every_s=save_every_s,
                       params={"lam": lam})


def grid_metric_upper(metric: Any, m_low: float, box: Any, *, time_budget_s: float = 600.0,
                      max_cells: int = 2_000_000, seed: int = 0, batch_cells: int = 4096,
                      progress: bool = True, outside_test: bool = True,
                      desc: str = "grid: metric bound", executor: Executor | None = None,
                      wave_units: int = 8, frontier: str | Path | None = None,
                      resume: bool = False, save_every_s: float = 60.0) -> GridResult:
    """Certify `lambda_max(W) <= 1/m_low` on the whole `box` (the lower bound `W >= I/m_up`
    holds by construction). Options as in `grid_c1`."""
    with torch.no_grad():
        state_box, domain = _as_box(box)
        cond = MetricCondition(metric, m_low, state_box)
        return _refine(cond, state_box, time_budget_s, max_cells, seed, batch_cells, progress,
                       domain, outside_test, desc, executor=executor, wave_units=wave_units,
                       frontier=frontier, resume=resume, save_every_s=save_every_s,
                       params={"m_low": m_low})
