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
from dataclasses import dataclass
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
class _Found:
    """Counterexample points found so far (creation order) and their count per condition."""

    points: list[tuple[int, CounterexamplePoint]]
    counts: list[int]


def _evaluate(ckpt: Any, domain: Any, model: LinearModel, gain: Gain, active: Tensor,
              lo: Tensor, hi: Tensor, inherited: Tensor, ids: Tensor, seed: int,
              found: _Found) -> tuple[Tensor, Tensor]:
    """Statuses `(B, 3) int8` and bounds `(B, 3)` of new cells `[lo, hi] (B, 2 n)` with ids."""
    bound = cell_bounds(model, lo, hi, gain)
    status = inherited.clone()
    fresh = (inherited == UNDECIDED) & active
    status[fresh & (bound < 0.0)] = CERTIFIED
    status[:, ~active] = CERTIFIED  # conditions of no claim (a plain CCM's R1, R2)
    open_rows = (status == UNDECIDED).any(dim=1).nonzero().flatten()
    if open_rows.numel() == 0:
        return status, bound
    l, h = lo[open_rows], hi[open_rows]
    pts = torch.cat([0.5 * (l + h), l + (h - l) * _probe_uniforms(seed, ids[open_rows],
                                                                   lo.shape[1])])
    pv = plain_values(ckpt, domain, model, pts, gain)
    k = open_rows.numel()
    bad = (pv.value > pv.tol) & pv.inside[..., None]  # (2k, V, 3)
    score = torch.where(bad, pv.value, torch.full_like(pv.value, -math.inf))
    score = torch.cat([score[:k], score[k:]], dim=1)  # (k, 2V, 3): centre then probe
    flat = lambda t: torch.cat([t[:k], t[k:]], dim=1)  # noqa: E731
    best = score.argmax(dim=1)  # (k, 3)
    for j in range(3):
        rows = (torch.isfinite(score[:, :, j]).any(dim=1)
                & (status[open_rows, j] == UNDECIDED)).nonzero().flatten()
        for r in rows.tolist():
            v = int(best[r, j])
            status[open_rows[r], j] = COUNTEREXAMPLE
            found.counts[j] += 1
            pick = lambda t: tuple(flat(t)[r, v].tolist())  # noqa: E731
            found.points.append((len(found.points), CounterexamplePoint(
                CONDITIONS[j], float(flat(pv.value)[r, v, j]), float(flat(pv.tol)[r, v, j]),
                pick(pv.x), pick(pv.x_star), pick(pv.u_star), pick(pv.w))))
    return status, bound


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
    active = torch.tensor([True, model.robust, model.robust])
    width = model.upper - model.lower
    read = torch.tensor(model.read())
    splittable = read & (width > 0)
    rel = torch.where(width > 0, 1.0 / width.clamp_min(1e-300), torch.zeros_like(width))
    found = _Found([], [0, 0, 0])
    chunk = batch + batch % 2  # whole pairs of children per batch
    with torch.no_grad():
        lo, hi = model.lower[None].clone(), model.upper[None].clone()
        ids = torch.zeros(1, dtype=torch.int64)
        status, bound = _evaluate(ckpt, domain, model, gain, active, lo, hi,
                                  torch.zeros(1, 3, dtype=torch.int8), ids, seed, found)
        leaf = torch.ones(1, dtype=torch.bool)
        evaluated, rounds, stopped = 1, 0, "complete"
        while True:
            pending = (leaf & (status == UNDECIDED).any(dim=1)).nonzero().flatten()
            if pending.numel() == 0:
                break
            if time_cap_s is not None and time.monotonic() - start > time_cap_s:
                stopped = "time"
                break
            room = min(ROUND_PARENTS, (max_cells - evaluated) // 2)
            if room < 1 or not bool(splittable.any()):
                stopped = "cells"
                break
            prio = torch.where(status[pending] == UNDECIDED, bound[pending],
                               torch.full_like(bound[pending], -math.inf)).amax(dim=1)
            prio = torch.nan_to_num(prio, nan=math.inf)
            order = torch.sort(-prio, stable=True).indices  # worst first, then creation order
            parents = pending[order[:room]]
            c_lo, c_hi = _split(lo[parents], hi[parents], rel, splittable)
            c_inh = status[parents].repeat_interleave(2, dim=0)  # decided statuses carry over
            c_ids = torch.arange(lo.shape[0], lo.shape[0] + c_lo.shape[0])
            new_status, new_bound, done = [], [], 0
            for s in range(0, c_lo.shape[0], chunk):
                sl = slice(s, s + chunk)
                st, bd = _evaluate(ckpt, domain, model, gain, active, c_lo[sl], c_hi[sl],
                                   c_inh[sl], c_ids[sl], seed, found)
                new_status.append(st)
                new_bound.append(bd)
                done = s + st.shape[0]
                if time_cap_s is not None and time.monotonic() - start > time_cap_s:
                    stopped = "time"
                    break
            evaluated += done
            rounds += 1
            leaf[parents[: done // 2]] = False
            lo, hi = torch.cat([lo, c_lo[:done]]), torch.cat([hi, c_hi[:done]])
            status = torch.cat([status, *new_status])
            bound = torch.cat([bound, *new_bound])
            leaf = torch.cat([leaf, torch.ones(done, dtype=torch.bool)])
            if stopped == "time":
                if not bool((leaf & (status == UNDECIDED).any(dim=1)).any()):
                    stopped = "complete"
                break
    return _result(model, gain, active, lo, hi, status, bound, leaf, found, stopped,
                   evaluated, rounds, max_cells, seed, time.monotonic() - start)


def _finite_or_none(value: Tensor) -> float | None:
    v = float(value)
    return v if math.isfinite(v) else None


def _result(model: LinearModel, gain: Gain, active: Tensor, lo: Tensor, hi: Tensor,
            status: Tensor, bound: Tensor, leaf: Tensor, found: _Found, stopped: str,
            evaluated: int, rounds: int, max_cells: int, seed: int,
            seconds: float) -> WorstCaseResult:
    width = model.upper - model.lower
    frac = torch.where(width > 0, (hi - lo) / width.clamp_min(1e-300), torch.ones_like(lo))
    vol = frac[leaf].prod(dim=1)
    st, bd = status[leaf], bound[leaf]
    conds = []
    for j, name in enumerate(CONDITIONS):
        if not bool(active[j]):
            continue
        und = st[:, j] == UNDECIDED
        conds.append(ConditionVolume(
            name, float(vol[st[:, j] == CERTIFIED].sum()),
            float(vol[st[:, j] == COUNTEREXAMPLE].sum()), float(vol[und].sum()),
            found.counts[j], _finite_or_none(bd[und, j].max()) if bool(und.any()) else None))
    on = st[:, active]
    cert = (on == CERTIFIED).all(dim=1)
    cex = (on == COUNTEREXAMPLE).any(dim=1)
    und = ~cert & ~cex
    worst = sorted(found.points, key=lambda t: (-t[1].value, t[0]))[:WORST_KEPT]
    cells = {"evaluated": evaluated, "leaves": int(leaf.sum()), "certified": int(cert.sum()),
             "counterexample": int(cex.sum()), "undecided": int(und.sum()),
             "budget": max_cells, "rounds": rounds}
    unread = tuple(nm for nm, r in zip(model.names, model.read()) if not r)
    return WorstCaseResult(
        lam=gain.lam, scale_c=gain.c, mu=gain.mu, alpha=gain.alpha,
        volume_certified=float(vol[cert].sum()), volume_counterexample=float(vol[cex].sum()),
        undecided_volume=float(vol[und].sum()), conditions=tuple(conds),
        counterexamples=sum(found.counts), worst_counterexamples=tuple(p for _, p in worst),
        stopped_by=stopped, cells=cells, unread=unread, names=model.names, seed=seed,
        certified_everywhere=bool(cert.all()), seconds=seconds)
