"""The falsifier: climb each RCCM condition over the domain from many starts, then confirm.

For each condition (`ccm`, `r1`, `r2`; see `rccm_verify.conditions.worst_case`) the starts
(`certify.falsification.starts`) are cut into units of `unit_starts` starts, and each unit
(`certify.falsification.units.search_unit`) runs as one batch of `projected_ascent` on the
kernel's `objective` (the worst `(u*, w)` vertex at each state, found exactly among all
`2^(m+p)` vertices). At the final point of every start the worst vertex is found again (full
condition definition), and the point `(x, x*, u*, w)` is evaluated afresh in float64 by the
plain evaluator (`certify.sampling.evaluate.evaluate_points`, not the ascent's graph) and judged
as the gain stage judges it: `ccm` violated when `lambda_max(Ccm) > 0`, `r1`/`r2` when
`check_gain` fails them (its eigenvalue tolerance). Only points that `domain.contains` accepts
count. All (condition, unit) pairs go to one executor map (`certify.executor`), so the
conditions run side by side too; the per-start results are joined in unit order and ranked
here. The budget is in units of work (starts x steps); a seed fixes every start, so the result
does not depend on time, load or the executor.
"""

from __future__ import annotations

import pickle
from typing import Any

import torch
from torch import Tensor
from tqdm.auto import tqdm

from certify.executor.base import Executor
from certify.executor.payload import checkpoint_payload
from certify.executor.serial import SerialExecutor
from certify.falsification.result import ConditionResult, FalsificationResult, FoundPoint
from certify.falsification.starts import start_points
from certify.falsification.units import (
    SearchContext, StartUnit, UnitResult, plain_values, search_problem, search_unit)
from rccm_verify.conditions.worst_case import Condition
from rccm_verify.errors import InputError
from rccm_verify.io.checkpoint import Checkpoint
from rccm_verify.systems.domain import Samples

__all__ = ["falsify", "plain_values", "DEFAULT_STEPS", "DEFAULT_STEP_SIZE", "DEFAULT_UNIT_STARTS"]

DEFAULT_STEPS = 30
DEFAULT_STEP_SIZE = 0.2  # a fifth of the box width per sign step (measured: see bench/falsifier.py)
DEFAULT_UNIT_STARTS = 64  # starts per work unit (a setting of the search, like the budget)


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


def _merge(condition: Condition, parts: list[UnitResult], chart: Any, steps: int
           ) -> ConditionResult:
    """One condition's result from its units' results, in unit order: the starts' rows
    joined, the trace the best over the units after each step, the work summed."""
    theta = torch.cat([p.theta for p in parts])
    value = torch.cat([p.value for p in parts])
    tol = torch.cat([p.tolerance for p in parts])
    inside = torch.cat([p.inside for p in parts])
    s = Samples(*(torch.cat([getattr(p.samples, k) for p in parts]) for k in Samples._fields))
    trace = torch.stack([p.trace for p in parts]).amax(0)
    gap = torch.cat([p.affine_gap for p in parts])
    order = torch.argsort(value, descending=True, stable=True).tolist()
    bad = [i for i in order if bool(value[i] > tol[i]) and bool(inside[i])]
    ranked = [i for i in order if bool(inside[i])] or order
    positive = torch.nonzero(trace > 0).flatten()
    return ConditionResult(
        condition=condition.value,
        worst=_point(ranked[0], value, tol, s, theta, inside, chart),
        counterexamples=tuple(_point(i, value, tol, s, theta, inside, chart)
                              for i in _distinct(bad, theta, s, chart)),
        n_starts=int(theta.shape[0]), steps=steps,
        evaluations=sum(p.evaluations for p in parts),
        first_violation_step=int(positive[0]) if positive.numel() else None,
        max_affine_gap=float(gap.max()))


def _shipped_domain(domain: Any, ckpt: Checkpoint) -> Any:
    """The domain as it travels to workers: None for the checkpoint's own (its payload holds
    it as a table), else the domain itself, which must pickle (the shipped domains, frozen
    dataclasses of float boxes, do); `InputError` otherwise."""
    if domain is ckpt.domain:
        return None
    try:
        pickle.dumps(domain)
    except Exception as exc:  # whatever pickling raises, the domain cannot travel
        raise InputError(f"the domain ({type(domain).__name__}) cannot be sent to the "
                         f"executor's workers ({type(exc).__name__}): use the serial "
                         "executor") from None
    return domain


def _check_settings(steps: Any, step_size: Any, unit_starts: Any) -> None:
    for name, v, low in (("steps", steps, 0), ("unit_starts", unit_starts, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            kind = "non-negative" if low == 0 else "positive"
            raise InputError(f"{name} must be a {kind} integer, got {v!r}")
    if isinstance(step_size, bool) or not isinstance(step_size, (int, float)) \
            or not 0 < step_size < float("inf"):
        raise InputError(f"step_size must be a positive number, got {step_size!r}")


def falsify(ckpt: Checkpoint, domain: Any, lam: float, c: float, mu: float, alpha: float, *,
            worst_points: Samples | None = None, n_random: int = 32, n_corners: int = 32,
            steps: int = DEFAULT_STEPS, step_size: float = DEFAULT_STEP_SIZE, seed: int = 0,
            conditions: tuple[str, ...] | None = None, progress: bool = False,
            executor: Executor | None = None,
            unit_starts: int = DEFAULT_UNIT_STARTS) -> FalsificationResult:
    """Search `domain` (default: `ckpt.domain`; it must have a `chart()`) for violations of
    each condition (default: ccm, r1, r2 for a robust model, ccm alone otherwise) at the rate
    `lam` and gain `(c, mu, alpha)` on the metric `c M`. Starts: `worst_points` (their states),
    the chart box's face centres, `n_corners` corners and `n_random` uniform points, all from
    `seed`; each climbs `steps` sign-gradient steps of `step_size` times the box width.

    Each condition's starts are cut into units of `unit_starts` starts (the last one shorter),
    each climbed as one batch; `executor` runs the units (default: serially in this process).
    The result is the same on every executor, bit for bit. It may depend on `unit_starts` in
    the last bits (batched float math), which is why the unit size is a setting like the
    budget, never derived from the number of workers; `unit_starts` at least the number of
    starts climbs every start in one batch."""
    domain = ckpt.domain if domain is None else domain
    if domain is None or not callable(getattr(domain, "chart", None)):
        raise InputError("the falsifier needs a domain with a chart() (none given or stored)")
    _check_settings(steps, step_size, unit_starts)
    names = conditions or (("ccm", "r1", "r2") if ckpt.robust else ("ccm",))
    try:
        conds = [Condition(n) for n in names]
    except ValueError:
        raise InputError(f"unknown condition in {list(names)} (known: ccm, r1, r2)") from None
    for cond in conds:  # refuse a bad rate, gain or condition here, before any work
        search_problem(ckpt, domain, cond, lam, c, mu, alpha)
    worst = None if worst_points is None else (worst_points.x, worst_points.x_star)
    starts = start_points(domain.chart(), n_random=n_random, n_corners=n_corners, seed=seed,
                          worst_states=worst)
    runner = executor if executor is not None else SerialExecutor()
    serial = isinstance(runner, SerialExecutor)
    context = SearchContext(ckpt if serial else checkpoint_payload(ckpt),
                            domain if serial else _shipped_domain(domain, ckpt), float(lam),
                            float(c), float(mu), float(alpha), steps, float(step_size))
    cuts = range(0, starts.n, unit_starts)
    units = [StartUnit(cond.value, starts.theta[a:a + unit_starts].clone())
             for cond in conds for a in cuts]
    with tqdm(total=len(units), desc="falsification", unit="unit",
              disable=not progress) as bar:
        results = runner.map(search_unit, units, shared=context, on_done=bar.update)
    k = len(cuts)
    chart = domain.chart()
    return FalsificationResult(
        lam=float(lam), c=float(c), mu=float(mu), alpha=float(alpha), seed=int(seed),
        n_random=n_random, n_corners=n_corners, steps=steps, step_size=float(step_size),
        conditions=tuple(_merge(cond, results[i * k:(i + 1) * k], chart, steps)
                         for i, cond in enumerate(conds)))
