"""One work unit of the falsifier: a batch of starts of one condition, climbed and confirmed.

`search_unit(context, unit)` is a pure top-level function, so an executor (`certify.executor`)
may run it in another process: `context` (`SearchContext`) holds what every unit of one search
shares (the checkpoint or its plain payload, the domain, the rate and gain, the ascent's
budget), `unit` (`StartUnit`) the condition and its starts `theta0 (b, d)`. The unit runs
`projected_ascent` on the kernel's `objective` from its starts as one batch, finds the worst
`(u*, w)` vertex again at each final point, evaluates the point `(x, x*, u*, w)` afresh by the
plain float64 evaluator (`plain_values`) and asks `domain.contains`. Every row of the ascent
moves on its own (its step, its acceptance), so a unit's rows are the rows the whole batch
would have; only the rounding of batched float math may depend on the batch's size, which is
why the unit size is a setting of the search, never the number of workers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from certify.executor.payload import CheckpointPayload
from certify.gain.closed_form import check_gain
from certify.gain.problem import GainProblem
from certify.sampling.evaluate import evaluate_points
from rccm_verify.conditions.worst_case import (
    Condition, WorstCaseProblem, objective, projected_ascent, vertex_values)
from rccm_verify.io.checkpoint import Checkpoint
from rccm_verify.systems.domain import Samples

__all__ = ["SearchContext", "StartUnit", "UnitResult", "plain_values", "search_problem",
           "search_unit"]


def search_problem(ckpt: Checkpoint, domain: Any, condition: Condition, lam: float, c: float,
                   mu: float, alpha: float) -> WorstCaseProblem:
    """The kernel's problem of `condition` over `domain`'s chart and `(u*, w)` box (float64)."""
    u_box, w_box = domain.input_boxes()
    lo = torch.tensor(tuple(u_box.low) + tuple(w_box.low), dtype=torch.float64)
    hi = torch.tensor(tuple(u_box.high) + tuple(w_box.high), dtype=torch.float64)
    return WorstCaseProblem(ckpt.system, ckpt.metric, ckpt.controller, domain.chart(), lo, hi,
                            condition, lam, c, mu, alpha, robust=ckpt.robust)


def plain_values(condition: Condition, samples: Samples, ckpt: Checkpoint, lam: float,
                 c: float, mu: float, alpha: float) -> tuple[Tensor, Tensor]:
    """`(value (B,), tolerance (B,))` of `condition` at `samples` by the plain evaluator:
    `lambda_max(Ccm)` with tolerance 0, or `check_gain`'s `lambda_max(R1)` / `-lambda_min(R2)`
    with its tolerances. A point is violated where `value > tolerance`."""
    pd = evaluate_points(ckpt, samples, lam, progress=False)
    if condition is Condition.CCM:
        value = torch.linalg.eigvalsh(pd.Ccm)[:, -1]
        return value, torch.zeros_like(value)
    chk = check_gain(GainProblem(pd.Ccm, pd.M, pd.E_w, pd.Ccal, lam), c, mu, alpha)
    if condition is Condition.R1:
        return chk.max_eig_r1, chk.tol_r1
    return -chk.min_eig_r2, chk.tol_r2


@dataclass(frozen=True)
class SearchContext:
    """What every unit of one search shares: `source` (the checkpoint, or its payload in other
    processes), `domain` (None: the checkpoint's own), the rate `lam` and gain `(c, mu,
    alpha)`, and the ascent's `steps` and `step_size`."""

    source: Checkpoint | CheckpointPayload
    domain: Any
    lam: float
    c: float
    mu: float
    alpha: float
    steps: int
    step_size: float

    def resolve(self) -> tuple[Checkpoint, Any]:
        """`(checkpoint, domain)`, the checkpoint rebuilt from its payload in a worker."""
        src = self.source
        ckpt = src.rebuild() if isinstance(src, CheckpointPayload) else src
        return ckpt, (ckpt.domain if self.domain is None else self.domain)


@dataclass(frozen=True)
class StartUnit:
    """The condition's name (`"ccm"`, `"r1"`, `"r2"`) and its starts `theta0 (b, d)`."""

    condition: str
    theta0: Tensor


@dataclass(frozen=True)
class UnitResult:
    """Per start of one unit: the final chart point `theta (b, d)`, its state and worst vertex
    `samples`, the plain evaluator's `value (b,)` and `tolerance (b,)`, `inside (b,) bool`
    (`domain.contains`), the kernel's `affine_gap (b,)`; `trace (steps + 1,)` the unit's best
    kernel value after each step, `evaluations` its objective rows."""

    theta: Tensor
    samples: Samples
    value: Tensor
    tolerance: Tensor
    inside: Tensor
    affine_gap: Tensor
    trace: Tensor
    evaluations: int


def search_unit(context: SearchContext, unit: StartUnit) -> UnitResult:
    """Climb, re-find the worst vertex, re-evaluate and judge membership for `unit`'s starts."""
    ckpt, domain = context.resolve()
    problem = search_problem(ckpt, domain, Condition(unit.condition), context.lam, context.c,
                             context.mu, context.alpha)
    chart = problem.chart
    res = projected_ascent(lambda th: objective(problem, th)[0], unit.theta0, chart.lower,
                           chart.upper, steps=context.steps, step_size=context.step_size)
    with torch.no_grad():
        _, _, gap = objective(problem, res.theta)
        x, x_star = chart.to_states(res.theta)
        signs = vertex_values(problem, x, x_star).signs
        s = Samples(x, x_star, *problem.inputs_at(signs))
        value, tol = plain_values(problem.condition, s, ckpt, problem.lam, problem.c,
                                  problem.mu, problem.alpha)
        inside = domain.contains(*s)
    return UnitResult(res.theta, s, value, tol, inside, gap, res.trace, res.evaluations)
