"""Branch and bound over the chart box for Ccm, R1 and R2: `worst_case(...) -> WorstCaseResult`.

Cells are boxes of the chart coordinates (`certify.worst_case.model.CellModel`; for the linear
plant `(x_star, err)`). Each new
cell is decided per condition by `certify.worst_case.units.evaluate_unit` (a sound bound, then
the plain evaluator at its centre and one seeded probe). Refinement runs in rounds: the leaves
with an undecided condition are ordered worst first (their largest undecided bound, then
creation order), the first `round_parents` (default `ROUND_PARENTS`) of them (fewer when the
budget is short) are halved along their widest read coordinate (width relative to the box),
and the round's children are cut into equal work units of at least `batch` cells (when the
round has that many) that `executor` maps (serially in this process by default, or on local
processes or a dask cluster: `certify.executor`). Children
inherit their parent's certified and counterexample statuses. The run ends when every cell is
decided ("complete"), when `max_cells` evaluations are spent ("cells"), when `stall_cells`
evaluations have certified no cell for any condition ("stalled": a deterministic rule, read
between rounds, that spares the rest of a budget the enclosures cannot use; 0 turns it off), or,
between rounds, when the wall-time cap passes ("time": every round evaluated so far is kept).
The order, the
rounds, the units and the probes depend on the settings alone, and every unit computes its
cells from its own inputs, so the result is the same, bit for bit, on every backend, and does
not depend on time unless the cap stopped the run.

With a `frontier` path the tree is written there (`certify.worst_case.frontier`) at least every
`save_every_s` seconds between rounds and whenever the run is stopped short (the time cap,
Ctrl-C, a lost worker); a run that completes, spends its budget or stalls removes it (resuming
it at the same settings would add nothing). `resume=True` loads it and goes
on from the round it holds, which gives the same result as a run never stopped.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from tqdm.auto import tqdm

from certify.executor.base import Executor
from certify.executor.payload import checkpoint_payload
from certify.executor.serial import SerialExecutor
from certify.worst_case.bounds import CONDITIONS, Gain
from certify.worst_case.frontier import load_frontier, run_settings, save_frontier
from certify.worst_case.model import CellModel
from certify.worst_case.plants import model_for
from certify.worst_case.result import ConditionVolume, WorstCaseResult
from certify.worst_case.rounds import check_search_settings, equal_cuts, halve_widest
from certify.worst_case.units import (
    CERTIFIED, COUNTEREXAMPLE, UNDECIDED, CellUnit, FoundPoint, UnitContext, evaluate_unit)
from rccm_verify.errors import InputError

__all__ = ["worst_case", "ROUND_PARENTS", "WORST_KEPT"]

ROUND_PARENTS = 2048  # leaves halved per round (worst first), unless `round_parents` says
WORST_KEPT = 10  # counterexample points kept in the result
_DT = torch.float64


@dataclass
class _Run:
    """One search's fixed context, its executor and the counterexample points found."""

    context: UnitContext
    executor: Any
    chunk: int
    round_parents: int
    stall_cells: int
    start: float
    time_cap_s: float | None
    bar: Any
    points: list[FoundPoint] = field(default_factory=list)

    @property
    def model(self) -> CellModel:
        return self.context.model

    def out_of_time(self) -> bool:
        """Whether the wall-time cap has passed."""
        return self.time_cap_s is not None and time.monotonic() - self.start > self.time_cap_s

    def evaluate(self, lo: Tensor, hi: Tensor, inherited: Tensor,
                 ids: Tensor) -> tuple[Tensor, Tensor]:
        """Statuses `(B, 3) int8` and bounds `(B, 3)` of new cells `[lo, hi] (B, 2 n)`, cut into
        `max(1, B // chunk)` units of equal size (each at least `chunk` cells when `B` is: a
        round of 4096 cells is 4 units of 1024, which two workers share evenly) mapped by the
        executor; the points found join `points`."""
        units = [CellUnit(lo[a:b].clone(), hi[a:b].clone(), inherited[a:b].clone(),
                          ids[a:b].clone()) for a, b in equal_cuts(lo.shape[0], self.chunk)]
        sizes = iter([u.lo.shape[0] for u in units])
        results = self.executor.map(evaluate_unit, units, shared=self.context,
                                    on_done=lambda: self.bar.update(next(sizes)))
        for r in results:
            self.points.extend(r.points)
        return torch.cat([r.status for r in results]), torch.cat([r.bound for r in results])


@dataclass
class _Tree:
    """Every cell evaluated so far (creation order): `lo, hi (N, d)`, `status (N, 3) int8`,
    `bound (N, 3)`, `leaf (N,) bool`."""

    lo: Tensor
    hi: Tensor
    status: Tensor
    bound: Tensor
    leaf: Tensor

    def pending(self) -> Tensor:
        """Indices of the leaves with an undecided condition."""
        return (self.leaf & (self.status == UNDECIDED).any(dim=1)).nonzero().flatten()

    def worst_first(self, pending: Tensor) -> Tensor:
        """`pending` ordered by their largest undecided bound (NaN first), then creation."""
        b = self.bound[pending]
        prio = torch.where(self.status[pending] == UNDECIDED, b, torch.full_like(b, -math.inf))
        prio = torch.nan_to_num(prio.amax(dim=1), nan=math.inf)
        return pending[torch.sort(-prio, stable=True).indices]

    def grow(self, parents: Tensor, lo: Tensor, hi: Tensor, status: Tensor,
             bound: Tensor) -> None:
        """Add the evaluated children `(2 k, .)` of the first `k` of `parents`."""
        self.leaf[parents[: lo.shape[0] // 2]] = False
        self.lo, self.hi = torch.cat([self.lo, lo]), torch.cat([self.hi, hi])
        self.status, self.bound = torch.cat([self.status, status]), torch.cat([self.bound, bound])
        self.leaf = torch.cat([self.leaf, torch.ones(lo.shape[0], dtype=torch.bool)])


def worst_case(ckpt: Any, domain: Any, lam: float, c: float, mu: float, alpha: float, *,
               max_cells: int, time_cap_s: float | None = None, seed: int = 0,
               batch: int = 1000, round_parents: int = ROUND_PARENTS,
               stall_cells: int = 0, executor: Executor | None = None,
               frontier: str | Path | None = None, resume: bool = False,
               save_every_s: float = 60.0, progress: bool = False,
               desc: str = "worst case: cells") -> WorstCaseResult:
    """Branch and bound of Ccm, R1 and R2 at `(lam, c, mu, alpha)` (metric `c M`) over the
    chart box of `domain` (module docstring); `InputError` ("not applicable: ...") for plants
    other than `linear` and `pvtol` (`certify.worst_case.plants.not_applicable_reason`), bad
    settings, or a frontier that cannot be resumed. `stall_cells`: stop as "stalled" once that
    many cells are evaluated and none is certified for any condition (0: never)."""
    check_search_settings(max_cells, time_cap_s, seed, batch, round_parents, stall_cells)
    if resume and frontier is None:
        raise InputError("resume needs a frontier file")
    start = time.monotonic()
    gain = Gain(lam, c, mu, alpha)
    model = model_for(ckpt, domain)
    runner = executor if executor is not None else SerialExecutor()
    source = ckpt if isinstance(runner, SerialExecutor) else checkpoint_payload(ckpt)
    context = UnitContext(source, domain, model, gain,
                          torch.tensor([True, model.robust, model.robust]), seed)
    settings = run_settings(model, gain, seed=seed, max_cells=max_cells, batch=batch,
                            round_parents=round_parents, stall_cells=stall_cells)
    dims = (model.n, model.m, model.p)
    path = None if frontier is None else Path(frontier)
    with torch.no_grad(), tqdm(total=max_cells, unit="cell", desc=desc,
                               disable=not progress, leave=False) as bar:
        run = _Run(context, runner, batch, round_parents, stall_cells, start, time_cap_s, bar)
        if resume:
            fr = load_frontier(path, settings, dims, chart_dim=len(model.names))
            tree = _Tree(fr.lo, fr.hi, fr.status, fr.bound, fr.leaf)
            run.points.extend(fr.points)
            counts = (fr.evaluated, fr.rounds)
            bar.update(fr.evaluated)
        else:
            lo, hi = model.lower[None].clone(), model.upper[None].clone()
            status, bound = run.evaluate(lo, hi, torch.zeros(1, 3, dtype=torch.int8),
                                         torch.zeros(1, dtype=torch.int64))
            tree, counts = _Tree(lo, hi, status, bound, torch.ones(1, dtype=torch.bool)), (1, 0)
        saver = _Saver(path, settings, dims, save_every_s)
        evaluated, rounds, stopped = _refine(run, tree, max_cells, counts, saver)
    return _result(run, tree, stopped, evaluated, rounds, max_cells, time.monotonic() - start,
                   resumed_cells=counts[0] if resume else 0)


@dataclass
class _Saver:
    """Writes the frontier (when a path is set) every `every_s` seconds and on early stops."""

    path: Path | None
    settings: dict[str, Any]
    dims: tuple[int, int, int]
    every_s: float
    last: float = field(default_factory=time.monotonic)

    def save(self, run: _Run, tree: _Tree, evaluated: int, rounds: int, *,
             force: bool = False) -> None:
        if self.path is None or not (force or time.monotonic() - self.last >= self.every_s):
            return
        save_frontier(self.path, self.settings, tree, run.points, evaluated, rounds, self.dims)
        self.last = time.monotonic()

    def done(self) -> None:
        """A complete run needs no frontier: remove a stale one."""
        if self.path is not None:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()


def _refine(run: _Run, tree: _Tree, max_cells: int, counts: tuple[int, int],
            saver: _Saver) -> tuple[int, int, str]:
    """Rounds of halving (module docstring) until done; `(evaluated, rounds, stopped_by)`.
    A round is evaluated whole or not at all, so the tree is always at a round's end."""
    width = run.model.upper - run.model.lower
    splittable = torch.tensor(run.model.read()) & (width > 0)
    rel = torch.where(width > 0, 1.0 / width.clamp_min(1e-300), torch.zeros_like(width))
    evaluated, rounds = counts
    stopped = None
    try:
        while stopped is None:
            pending = tree.pending()
            room = min(run.round_parents, (max_cells - evaluated) // 2)
            if pending.numel() == 0:
                stopped = "complete"
            elif room < 1 or not bool(splittable.any()):
                stopped = "cells"  # the budget is spent: the time cap did not shorten the run
            elif _stalled(run, tree, evaluated):
                stopped = "stalled"
            elif run.out_of_time():
                stopped = "time"
            if stopped is not None:
                break
            parents = tree.worst_first(pending)[:room]
            c_lo, c_hi = halve_widest(tree.lo[parents], tree.hi[parents], rel, splittable)
            c_inh = tree.status[parents].repeat_interleave(2, dim=0)  # decided statuses carry
            c_ids = torch.arange(tree.lo.shape[0], tree.lo.shape[0] + c_lo.shape[0])
            status, bound = run.evaluate(c_lo, c_hi, c_inh, c_ids)
            tree.grow(parents, c_lo, c_hi, status, bound)
            evaluated, rounds = evaluated + c_lo.shape[0], rounds + 1
            saver.save(run, tree, evaluated, rounds)
    except BaseException:  # Ctrl-C or a lost worker: keep every finished round for --resume
        saver.save(run, tree, evaluated, rounds, force=True)
        raise
    if stopped == "time":
        saver.save(run, tree, evaluated, rounds, force=True)
    else:  # complete, the budget spent or stalled: a resume at these settings would add nothing
        saver.done()
    return evaluated, rounds, stopped


def _stalled(run: _Run, tree: _Tree, evaluated: int) -> bool:
    """Whether `run.stall_cells` (> 0) evaluations have certified no leaf for any active
    condition (counted in cells, so the rule reads the same on every machine and backend)."""
    if run.stall_cells <= 0 or evaluated < run.stall_cells:
        return False
    return not bool((tree.status[tree.leaf][:, run.context.active] == CERTIFIED).any())


def _finite_or_none(value: Tensor) -> float | None:
    v = float(value)
    return v if math.isfinite(v) else None


def _result(run: _Run, tree: _Tree, stopped: str, evaluated: int, rounds: int,
            max_cells: int, seconds: float, resumed_cells: int) -> WorstCaseResult:
    model = run.model
    width = model.upper - model.lower
    frac = torch.where(width > 0, (tree.hi - tree.lo) / width.clamp_min(1e-300),
                       torch.ones_like(tree.lo))
    vol = frac[tree.leaf].prod(dim=1)
    st, bd = tree.status[tree.leaf], tree.bound[tree.leaf]
    # Largest value first, then the cell's creation index and the condition: no backend order.
    ranked = [p for _, _, p in sorted(run.points, key=lambda t: (-t[2].value, t[0], t[1]))]
    counts = [sum(1 for _, j, _ in run.points if j == k) for k in range(3)]
    active = run.context.active
    conds = []
    for j, name in enumerate(CONDITIONS):
        if not bool(active[j]):
            continue
        und = st[:, j] == UNDECIDED
        conds.append(ConditionVolume(
            name, float(vol[st[:, j] == CERTIFIED].sum()),
            float(vol[st[:, j] == COUNTEREXAMPLE].sum()), float(vol[und].sum()),
            counts[j], _finite_or_none(bd[und, j].max()) if bool(und.any()) else None,
            next((p for p in ranked if p.condition == name), None)))
    on = st[:, active]
    cert, cex = (on == CERTIFIED).all(dim=1), (on == COUNTEREXAMPLE).any(dim=1)
    und = ~cert & ~cex
    cells = {"evaluated": evaluated, "leaves": int(tree.leaf.sum()),
             "certified": int(cert.sum()), "counterexample": int(cex.sum()),
             "undecided": int(und.sum()), "budget": max_cells, "rounds": rounds}
    unread = tuple(nm for nm, r in zip(model.names, model.read()) if not r)
    g = run.context.gain
    return WorstCaseResult(
        lam=g.lam, scale_c=g.c, mu=g.mu, alpha=g.alpha,
        volume_certified=float(vol[cert].sum()), volume_counterexample=float(vol[cex].sum()),
        undecided_volume=float(vol[und].sum()), conditions=tuple(conds),
        counterexamples=sum(counts), worst_counterexamples=tuple(ranked[:WORST_KEPT]),
        stopped_by=stopped, cells=cells, unread=unread, names=model.names,
        seed=run.context.seed, certified_everywhere=bool(cert.all()), seconds=seconds,
        backend=getattr(run.executor, "name", "serial"), resumed_cells=resumed_cells)
