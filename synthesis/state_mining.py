"""Worst-case state mining: climb the training objective's worst condition over the domain.

The pool miner (`synthesis.hard_examples`) keeps fresh samples where they were drawn and moves
only `(u*, w)`; violations that sit where several state coordinates are at their bounds at once
(box corners of the chart) are then almost never drawn. `mine_states` searches the states too,
with the core worst-case kernel (`rccm_verify.conditions.worst_case`): projected sign-gradient
ascent in the domain's chart coordinates (`domain.chart()`, whose image is exactly the domain's
states, so every point found lies in the domain) of the objective at the worst `(u*, w)` vertex
(found exactly among all `2^(m+p)` vertices at each step).

The condition climbed (`condition`): `ccm`, `lambda_max(Ccm)` at the training rate `lam`, or
`r1`, `lambda_max(R1)` at `lam` and the model's current `(alpha, mu)` on the metric itself
(`c = 1`), the block the RCCM loss penalises. `r1` bounds `ccm` from above (`Ccm` is R1's
leading principal block: Cauchy interlacing), but at the training `mu` it is positive at almost
every chart-box corner of a model whose sampled certificate holds, and its maximum sits where
the coupling `M E_w` is large; `Ccm < 0` is what every gain a certifier may choose needs, and
`Ccm` only grows with the rate (`+ 2 lam M`), so `ccm` at the training rate also covers the
smaller rates a certifier searches. The plain CCM has `ccm` only. Starts: the `worst` training
rows by the condition at their own inputs, `corners` random corners of the chart box (each coordinate at a bound with
probability 1/2) and `random` uniform points, all from `generator`. Work: (starts) x (steps + 1)
objective rows, never time. Rows are `Samples` `(B, .)` in the model's dtype.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from rccm_verify.conditions.worst_case import (
    Condition, WorstCaseProblem, objective, projected_ascent, vertex_values)
from rccm_verify.conditions.lmi import assemble
from rccm_verify.systems.domain import Domain, Samples
from synthesis.hard_examples import violation_score

__all__ = ["worst_case_problem", "state_starts", "mine_states", "other_rows"]


def worst_case_problem(model: Any, system: Any, domain: Domain, *, lam: float, robust: bool,
                       condition: str = "r1") -> WorstCaseProblem:
    """The kernel's problem for `model` at rate `lam`: `condition` ("r1" at the model's
    `(alpha, mu)` and `c = 1`, or "ccm"; "ccm" only without `robust`), inputs in
    `domain.input_boxes()`."""
    u_box, w_box = domain.input_boxes()
    lo = torch.tensor(tuple(u_box.low) + tuple(w_box.low), dtype=torch.float64)
    hi = torch.tensor(tuple(u_box.high) + tuple(w_box.high), dtype=torch.float64)
    cond = Condition(condition) if robust else Condition.CCM
    return WorstCaseProblem(system, model.metric, model.controller, domain.chart(), lo, hi, cond,
                            lam, 1.0, float(model.mu.detach()), float(model.alpha.detach()),
                            robust=robust, chunk=32)


def _worst_rows(model: Any, system: Any, train_set: Samples, k: int, lam: float,
                robust: bool, r1: bool, chunk: int) -> Samples:
    """The `k` training rows with the largest `lambda_max(R1)` (`r1`) or `lambda_max(Ccm)` at
    their own inputs."""
    with torch.no_grad():
        scores = []
        for i in range(0, train_set.x.shape[0], chunk):
            s = Samples(*(t[i:i + chunk] for t in train_set))
            blk = assemble(system, model.metric, model.controller, *s, lam, model.alpha,
                           model.mu, robust=robust, full_jacobian=False)
            scores.append(violation_score(blk, r1))
        top = torch.cat(scores).topk(k).indices
    return Samples(*(t[top] for t in train_set))


def state_starts(model: Any, system: Any, domain: Domain, train_set: Samples | None, *,
                 worst: int, corners: int, random: int, lam: float, robust: bool,
                 generator: torch.Generator, dtype: torch.dtype, condition: str = "r1",
                 chunk: int = 4096) -> Tensor:
    """Chart coordinates `(worst + corners + random, d)` of the starts, in `dtype`."""
    chart = domain.chart()
    parts = []
    if worst > 0 and train_set is not None:
        r1 = robust and Condition(condition) is Condition.R1
        rows = _worst_rows(model, system, train_set, worst, lam, robust, r1, chunk)
        parts.append(chart.from_states(rows.x.double(), rows.x_star.double()))
    dev = generator.device
    bits = torch.rand(corners, chart.dim, generator=generator, dtype=torch.float64, device=dev)
    parts.append(chart.from_unit((bits < 0.5).to(torch.float64).cpu()))
    unit = torch.rand(random, chart.dim, generator=generator, dtype=torch.float64, device=dev)
    parts.append(chart.from_unit(unit.cpu()))
    return torch.cat(parts).to(dtype)


def mine_states(model: Any, system: Any, domain: Domain, train_set: Samples | None, *,
                worst: int, corners: int, random: int, keep: int, steps: int, step_size: float,
                lam: float, robust: bool, generator: torch.Generator, dtype: torch.dtype,
                condition: str = "r1", device: str = "cpu") -> tuple[Samples, Tensor, Tensor]:
    """The `keep` best points of a `steps`-step ascent from `state_starts`: `(Samples (keep, .)`
    at each point's worst `(u*, w)` vertex, `scores (keep,)` the objective there (full condition,
    model dtype), `start_scores (keep,)` the same rows' objective at their starts)."""
    n = worst * (train_set is not None) + corners + random
    if not 0 < keep <= n:
        raise ValueError(f"need 0 < keep <= starts, got keep={keep}, starts={n}")
    problem = worst_case_problem(model, system, domain, lam=lam, robust=robust,
                                 condition=condition)
    theta0 = state_starts(model, system, domain, train_set, worst=worst, corners=corners,
                          random=random, lam=lam, robust=robust, generator=generator,
                          dtype=dtype, condition=problem.condition.value).to(device)
    chart = problem.chart
    res = projected_ascent(lambda th: objective(problem, th)[0], theta0, chart.lower,
                           chart.upper, steps=steps, step_size=step_size)
    with torch.no_grad():
        x0, xs0 = chart.to_states(theta0)
        start = vertex_values(problem, x0, xs0).value
        x, x_star = chart.to_states(res.theta)
        vv = vertex_values(problem, x, x_star)
        top = vv.value.topk(keep).indices
        u_star, w = problem.inputs_at(vv.signs[top].to(x))
    return Samples(x[top], x_star[top], u_star, w), vv.value[top], start[top]


def other_rows(n: int, taken: Tensor | None, k: int, generator: torch.Generator) -> Tensor:
    """`k` random row indices of `range(n)` none of which is in `taken` (one permutation)."""
    free = torch.ones(n, dtype=torch.bool)
    if taken is not None:
        free[taken.cpu()] = False
    perm = torch.randperm(n, generator=generator)
    return perm[free[perm]][:k]
