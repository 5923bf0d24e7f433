"""The falsifier: climb each RCCM condition over the domain from many starts, then confirm.

For each condition (`ccm`, `r1`, `r2`; see `rccm_verify.conditions.worst_case`) all starts
(`certify.falsification.starts`) run as one batch of `projected_ascent` on the kernel's
`objective` (the worst `(u*, w)` vertex at each state, found exactly among all `2^(m+p)`
vertices). At the final point of every start the worst vertex is found again (full condition
definition), and the point `(x, x*, u*, w)` is evaluated afresh in float64 by the plain
evaluator (`certify.sampling.evaluate.evaluate_points`, not the ascent's graph) and judged as
the gain stage judges it: `ccm` violated when `lambda_max(Ccm) > 0`, `r1`/`r2` when
`check_gain` fails them (its eigenvalue tolerance). Only points that `domain.contains` accepts
count. The budget is in units of work (starts x steps); a seed fixes every start, so the
result does not depend on time or load.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from tqdm.auto import tqdm

from certify.falsification.result import ConditionResult, FalsificationResult, FoundPoint
from certify.falsification.starts import start_points
from certify.gain.closed_form import check_gain
from certify.gain.problem import GainProblem
from certify.sampling.evaluate import evaluate_points
from rccm_verify.conditions.worst_case import (
    Condition, WorstCaseProblem, objective, projected_ascent, vertex_values)
from rccm_verify.errors import InputError
from rccm_verify.io.checkpoint import Checkpoint
from rccm_verify.systems.domain import Samples

__all__ = ["falsify", "plain_values", "DEFAULT_STEPS", "DEFAULT_STEP_SIZE"]

DEFAULT_STEPS = 30
DEFAULT_STEP_SIZE = 0.2  # a fifth of the box width per sign step (measured: see bench/falsifier.py)


def _problem(ckpt: Checkpoint, domain: Any, condition: Condition, lam: float, c: float,
             mu: float, alpha: float) -> WorstCaseProblem:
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


def _edges(theta: Tensor, lower: Tensor, upper: Tensor, names: tuple[str, ...]
           ) -> tuple[tuple[str, ...], tuple[str, ...]]:
    slack = 1e-9 * (upper - lower)
    low = [n for n, on in zip(names, (theta <= lower + slack).tolist()) if on]
    high = [n for n, on in zip(names, (theta >= upper - slack).tolist()) if on]
    return tuple(low), tuple(high)


def _point(i: int, value: Tensor, tol: Tensor, s: Samples, theta: Tensor, inside: Tensor,
           chart: Any) -> FoundPoint:
    low, high = _edges(theta[i], chart.lower, chart.upper, chart.names)
    return FoundPoint(value=float(value[i]), x=s.x[i].tolist(), x_star=s.x_star[i].tolist(),
                      u_star=s.u_star[i].tolist(), w=s.w[i].tolist(), theta=theta[i].tolist(),
                      at_lower=low, at_upper=high, in_domain=bool(inside[i]),
                      tolerance=float(tol[i]))


def _distinct(rows: list[int], theta: Tensor, s: Samples, chart: Any) -> list[int]:
    """`rows` less repeats of one point (starts that climbed to the same place): equal chart
    coordinates to 1e-6 of the box width and the same inputs."""
    width = (chart.upper - chart.lower).clamp(min=1e-300)
    key = torch.cat([torch.round((theta - chart.lower) / width * 1e6),
                     torch.cat([s.u_star, s.w], 1)], 1)
    seen: set[tuple[float, ...]] = set()
    out = []
    for i in rows:
        k = tuple(key[i].tolist())
        if k not in seen:
            seen.add(k)
            out.append(i)
    return out


def _search(ckpt: Checkpoint, domain: Any, problem: WorstCaseProblem, theta0: Tensor,
            steps: int, step_size: float) -> ConditionResult:
    chart = problem.chart
    res = projected_ascent(lambda th: objective(problem, th)[0], theta0, chart.lower,
                           chart.upper, steps=steps, step_size=step_size)
    with torch.no_grad():
        _, _, gap = objective(problem, res.theta)
        x, x_star = chart.to_states(res.theta)
        signs = vertex_values(problem, x, x_star).signs
        s = Samples(x, x_star, *problem.inputs_at(signs))
        value, tol = plain_values(problem.condition, s, ckpt, problem.lam, problem.c,
                                  problem.mu, problem.alpha)
        inside = domain.contains(*s)
    order = torch.argsort(value, descending=True, stable=True).tolist()
    bad = [i for i in order if bool(value[i] > tol[i]) and bool(inside[i])]
    ranked = [i for i in order if bool(inside[i])] or order
    positive = torch.nonzero(res.trace > 0).flatten()
    return ConditionResult(
        condition=problem.condition.value,
        worst=_point(ranked[0], value, tol, s, res.theta, inside, chart),
        counterexamples=tuple(_point(i, value, tol, s, res.theta, inside, chart)
                              for i in _distinct(bad, res.theta, s, chart)),
        n_starts=int(theta0.shape[0]), steps=steps, evaluations=res.evaluations,
        first_violation_step=int(positive[0]) if positive.numel() else None,
        max_affine_gap=float(gap.max()))


def falsify(ckpt: Checkpoint, domain: Any, lam: float, c: float, mu: float, alpha: float, *,
            worst_points: Samples | None = None, n_random: int = 32, n_corners: int = 32,
            steps: int = DEFAULT_STEPS, step_size: float = DEFAULT_STEP_SIZE, seed: int = 0,
            conditions: tuple[str, ...] | None = None,
            progress: bool = False) -> FalsificationResult:
    """Search `domain` (default: `ckpt.domain`; it must have a `chart()`) for violations of
    each condition (default: ccm, r1, r2 for a robust model, ccm alone otherwise) at the rate
    `lam` and gain `(c, mu, alpha)` on the metric `c M`. Starts: `worst_points` (their states),
    the chart box's face centres, `n_corners` corners and `n_random` uniform points, all from
    `seed`; each climbs `steps` sign-gradient steps of `step_size` times the box width."""
    domain = ckpt.domain if domain is None else domain
    if domain is None or not callable(getattr(domain, "chart", None)):
        raise InputError("the falsifier needs a domain with a chart() (none given or stored)")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise InputError(f"steps must be a non-negative integer, got {steps!r}")
    names = conditions or (("ccm", "r1", "r2") if ckpt.robust else ("ccm",))
    try:
        conds = [Condition(n) for n in names]
    except ValueError:
        raise InputError(f"unknown condition in {list(names)} (known: ccm, r1, r2)") from None
    chart = domain.chart()
    worst = None if worst_points is None else (worst_points.x, worst_points.x_star)
    starts = start_points(chart, n_random=n_random, n_corners=n_corners, seed=seed,
                          worst_states=worst)
    results = []
    for cond in tqdm(conds, desc="falsification", unit="condition", disable=not progress):
        problem = _problem(ckpt, domain, cond, lam, c, mu, alpha)
        results.append(_search(ckpt, domain, problem, starts.theta, steps, step_size))
    return FalsificationResult(lam=float(lam), c=float(c), mu=float(mu), alpha=float(alpha),
                               seed=int(seed), n_random=n_random, n_corners=n_corners,
                               steps=steps, step_size=float(step_size),
                               conditions=tuple(results))
