"""Branch and bound over the chart box for Ccm, R1 and R2: `worst_case(...) -> WorstCaseResult`.

Cells are boxes of the chart coordinates `(x_star, err)` (`certify.worst_case.model`). Each new
cell gets, per condition, a sound bound (`certify.worst_case.bounds.cell_bounds`): negative
certifies the condition on the whole cell and the whole `(u*, w)` box. A cell with a condition
left undecided is checked by the plain evaluator at its centre and at one seeded probe point
(both at every `(u*, w)` vertex); a violation there, in the domain, makes it a counterexample
cell for that condition. Refinement runs in rounds: the leaves with an undecided condition are
ordered worst first (their largest undecided bound, then creation order), the first
`ROUND_PARENTS` of them (fewer when the budget is short) are halved along their widest read
coordinate (width relative to the box), and the children are evaluated in batches of at least
`batch` cells. Children inherit their parent's certified and counterexample statuses. The run
ends when every cell is decided ("complete"), when `max_cells` evaluations are spent ("cells"),
or, between batches, when the wall-time cap passes ("time": the pairs of children evaluated so
far are kept). The order, the rounds and the probes depend on the settings alone (probes come
from a counter-based hash of the seed and the cell's creation index), so the result does not
depend on `batch` or on time unless the cap stopped the run.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from certify.worst_case.bounds import CONDITIONS, Gain, cell_bounds, plain_values
from certify.worst_case.model import LinearModel
from certify.worst_case.result import ConditionVolume, CounterexamplePoint, WorstCaseResult
from rccm_verify.errors import InputError

__all__ = ["worst_case", "ROUND_PARENTS", "WORST_KEPT"]

ROUND_PARENTS = 2048  # leaves halved per round (worst first)
WORST_KEPT = 10  # counterexample points kept in the result
_DT = torch.float64
UNDECIDED, CERTIFIED, COUNTEREXAMPLE = 0, 1, 2


def _probe_uniforms(seed: int, ids: Tensor, d: int) -> Tensor:
    """`(B, d)` uniforms in [0, 1) from splitmix64 of `(seed, cell id, coordinate)`."""
    with np.errstate(over="ignore"):
        key = (np.uint64(seed) << np.uint64(40)) + ids.numpy().astype(np.uint64)[:, None] \
            * np.uint64(d) + np.arange(d, dtype=np.uint64)[None, :]
        z = key + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return torch.from_numpy((z >> np.uint64(11)).astype(np.float64) * 2.0**-53)


@dataclass
class _Run:
    """One search's fixed context and the counterexample points found (creation order)."""

    ckpt: Any
    domain: Any
    model: LinearModel
    gain: Gain
    active: Tensor  # (3,) bool: the conditions judged (a plain CCM: Ccm alone)
    seed: int
    start: float
    time_cap_s: float | None
    points: list[tuple[int, CounterexamplePoint]] = field(default_factory=list)
    counts: list[int] = field(default_factory=lambda: [0, 0, 0])

    def out_of_time(self) -> bool:
        """Whether the wall-time cap has passed."""
        return self.time_cap_s is not None and time.monotonic() - self.start > self.time_cap_s

    def evaluate(self, lo: Tensor, hi: Tensor, inherited: Tensor,
                 ids: Tensor) -> tuple[Tensor, Tensor]:
        """Statuses `(B, 3) int8` and bounds `(B, 3)` of new cells `[lo, hi] (B, 2 n)`."""
        bound = cell_bounds(self.model, lo, hi, self.gain)
        status = inherited.clone()
        fresh = (inherited == UNDECIDED) & self.active
        status[fresh & (bound < 0.0)] = CERTIFIED
        status[:, ~self.active] = CERTIFIED  # conditions of no claim (a plain CCM's R1, R2)
        rows = (status == UNDECIDED).any(dim=1).nonzero().flatten()
        if rows.numel() > 0:
            self._probe(lo[rows], hi[rows], ids[rows], rows, status)
        return status, bound

    def _probe(self, lo: Tensor, hi: Tensor, ids: Tensor, rows: Tensor, status: Tensor) -> None:
        """The plain evaluator at the centres and seeded probes of cells `rows` of `status`:
        a violation in the domain makes the condition a counterexample there (in place)."""
        k = rows.numel()
        pts = torch.cat([0.5 * (lo + hi), lo + (hi - lo) * _probe_uniforms(self.seed, ids,
                                                                            lo.shape[1])])
        pv = plain_values(self.ckpt, self.domain, self.model, pts, self.gain)
        both = lambda t: torch.cat([t[:k], t[k:]], dim=1)  # noqa: E731  (k, 2V, ...)
        value, tol, inside = both(pv.value), both(pv.tol), both(pv.inside)
        score = torch.where((value > tol) & inside[..., None], value,
                            torch.full_like(value, -math.inf))
        best = score.argmax(dim=1)  # (k, 3)
        for j in range(3):
            hit = torch.isfinite(score[:, :, j]).any(dim=1) & (status[rows, j] == UNDECIDED)
            for r in hit.nonzero().flatten().tolist():
                v = int(best[r, j])
                status[rows[r], j] = COUNTEREXAMPLE
                self.counts[j] += 1
                pick = lambda t: tuple(both(t)[r, v].tolist())  # noqa: E731
                self.points.append((len(self.points), CounterexamplePoint(
                    CONDITIONS[j], float(value[r, v, j]), float(tol[r, v, j]), pick(pv.x),
                    pick(pv.x_star), pick(pv.u_star), pick(pv.w))))


@dataclass
class _Tree:
    """Every cell evaluated so far (creation order): `lo, hi (N, 2 n)`, `status (N, 3) int8`,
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


def _split(lo: Tensor, hi: Tensor, rel: Tensor, splittable: Tensor) -> tuple[Tensor, Tensor]:
    """Children `(2 B, d)` of cells `(B, d)`, halved along the widest splittable coordinate
    relative to the box (`rel = 1 / box width`); child `2 i` the lower half of parent `i`."""
    size = torch.where(splittable, (hi - lo) * rel, torch.full_like(lo, -1.0))
    dim = size.argmax(dim=1)  # the first of equal widths
    rows = torch.arange(lo.shape[0])
    mid = 0.5 * (lo[rows, dim] + hi[rows, dim])
    lo_a, hi_a, lo_b, hi_b = lo.clone(), hi.clone(), lo.clone(), hi.clone()
    hi_a[rows, dim] = mid
    lo_b[rows, dim] = mid
    return (torch.stack([lo_a, lo_b], 1).reshape(-1, lo.shape[1]),
            torch.stack([hi_a, hi_b], 1).reshape(-1, lo.shape[1]))


def _check_settings(max_cells: Any, time_cap_s: Any, seed: Any, batch: Any) -> None:
    for name, value in (("max_cells", max_cells), ("batch", batch)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InputError(f"{name} must be a positive integer, got {value!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**23:
        raise InputError(f"seed must be an integer in [0, 2^23), got {seed!r}")
    if time_cap_s is not None and (isinstance(time_cap_s, bool)
                                   or not isinstance(time_cap_s, (int, float))
                                   or not time_cap_s > 0 or not math.isfinite(time_cap_s)):
        raise InputError(f"time_cap_s must be a positive number or None, got {time_cap_s!r}")


def worst_case(ckpt: Any, domain: Any, lam: float, c: float, mu: float, alpha: float, *,
               max_cells: int, time_cap_s: float | None = None, seed: int = 0,
               batch: int = 1000) -> WorstCaseResult:
    """Branch and bound of Ccm, R1 and R2 at `(lam, c, mu, alpha)` (metric `c M`) over the
    chart box of `domain` (module docstring); `InputError` ("not applicable: ...") for plants
    other than `linear` (`certify.worst_case.model.not_applicable_reason`) or bad settings."""
    _check_settings(max_cells, time_cap_s, seed, batch)
    start = time.monotonic()
    gain = Gain(lam, c, mu, alpha)
    model = LinearModel.from_checkpoint(ckpt, domain)
    run = _Run(ckpt, domain, model, gain, torch.tensor([True, model.robust, model.robust]),
               seed, start, time_cap_s)
    with torch.no_grad():
        lo, hi = model.lower[None].clone(), model.upper[None].clone()
        status, bound = run.evaluate(lo, hi, torch.zeros(1, 3, dtype=torch.int8),
                                     torch.zeros(1, dtype=torch.int64))
        tree = _Tree(lo, hi, status, bound, torch.ones(1, dtype=torch.bool))
        evaluated, rounds, stopped = _refine(run, tree, max_cells, batch + batch % 2)
    return _result(run, tree, stopped, evaluated, rounds, max_cells, time.monotonic() - start)


def _refine(run: _Run, tree: _Tree, max_cells: int, chunk: int) -> tuple[int, int, str]:
    """Rounds of halving (module docstring) until done; `(evaluated, rounds, stopped_by)`.
    `chunk` (even) children are evaluated per batch, so a time stop keeps whole pairs."""
    width = run.model.upper - run.model.lower
    splittable = torch.tensor(run.model.read()) & (width > 0)
    rel = torch.where(width > 0, 1.0 / width.clamp_min(1e-300), torch.zeros_like(width))
    evaluated, rounds = 1, 0
    while True:
        pending = tree.pending()
        if pending.numel() == 0:
            return evaluated, rounds, "complete"
        if run.out_of_time():
            return evaluated, rounds, "time"
        room = min(ROUND_PARENTS, (max_cells - evaluated) // 2)
        if room < 1 or not bool(splittable.any()):
            return evaluated, rounds, "cells"
        parents = tree.worst_first(pending)[:room]
        c_lo, c_hi = _split(tree.lo[parents], tree.hi[parents], rel, splittable)
        c_inh = tree.status[parents].repeat_interleave(2, dim=0)  # decided statuses carry over
        c_ids = torch.arange(tree.lo.shape[0], tree.lo.shape[0] + c_lo.shape[0])
        parts, done, timed_out = [], 0, False
        for s in range(0, c_lo.shape[0], chunk):
            sl = slice(s, s + chunk)
            parts.append(run.evaluate(c_lo[sl], c_hi[sl], c_inh[sl], c_ids[sl]))
            done = min(s + chunk, c_lo.shape[0])
            if run.out_of_time():
                timed_out = True
                break
        tree.grow(parents, c_lo[:done], c_hi[:done], torch.cat([p[0] for p in parts]),
                  torch.cat([p[1] for p in parts]))
        evaluated, rounds = evaluated + done, rounds + 1
        if timed_out:
            return evaluated, rounds, "time" if tree.pending().numel() else "complete"


def _finite_or_none(value: Tensor) -> float | None:
    v = float(value)
    return v if math.isfinite(v) else None


def _result(run: _Run, tree: _Tree, stopped: str, evaluated: int, rounds: int,
            max_cells: int, seconds: float) -> WorstCaseResult:
    model = run.model
    width = model.upper - model.lower
    frac = torch.where(width > 0, (tree.hi - tree.lo) / width.clamp_min(1e-300),
                       torch.ones_like(tree.lo))
    vol = frac[tree.leaf].prod(dim=1)
    st, bd = tree.status[tree.leaf], tree.bound[tree.leaf]
    ranked = [p for _, p in sorted(run.points, key=lambda t: (-t[1].value, t[0]))]
    conds = []
    for j, name in enumerate(CONDITIONS):
        if not bool(run.active[j]):
            continue
        und = st[:, j] == UNDECIDED
        conds.append(ConditionVolume(
            name, float(vol[st[:, j] == CERTIFIED].sum()),
            float(vol[st[:, j] == COUNTEREXAMPLE].sum()), float(vol[und].sum()),
            run.counts[j], _finite_or_none(bd[und, j].max()) if bool(und.any()) else None,
            next((p for p in ranked if p.condition == name), None)))
    on = st[:, run.active]
    cert, cex = (on == CERTIFIED).all(dim=1), (on == COUNTEREXAMPLE).any(dim=1)
    und = ~cert & ~cex
    cells = {"evaluated": evaluated, "leaves": int(tree.leaf.sum()),
             "certified": int(cert.sum()), "counterexample": int(cex.sum()),
             "undecided": int(und.sum()), "budget": max_cells, "rounds": rounds}
    unread = tuple(nm for nm, r in zip(model.names, model.read()) if not r)
    g = run.gain
    return WorstCaseResult(
        lam=g.lam, scale_c=g.c, mu=g.mu, alpha=g.alpha,
        volume_certified=float(vol[cert].sum()), volume_counterexample=float(vol[cex].sum()),
        undecided_volume=float(vol[und].sum()), conditions=tuple(conds),
        counterexamples=sum(run.counts), worst_counterexamples=tuple(ranked[:WORST_KEPT]),
        stopped_by=stopped, cells=cells, unread=unread, names=model.names, seed=run.seed,
        certified_everywhere=bool(cert.all()), seconds=seconds)
