"""Worst case of an RCCM condition over a domain: a differentiable objective and its ascent.

The three conditions, as `certify.gain` judges them at a rate `lam` and a gain `(c, mu, alpha)`
on the metric `c M` (`certify.gain.closed_form.check_gain` without a metric correction):

- `ccm`: `lambda_max(Ccm)` (violated when positive);
- `r1`: `lambda_max(R1)`, `R1 = [[c Ccm, c M E_w], [c E_w^T M, -mu I_p]]` (violated when positive);
- `r2`: `-lambda_min(R2)`, `R2 = blockdiag(2 lam c M - Ccal^T Ccal / alpha, (alpha - mu) I_p)`
  (violated when positive, i.e. a negative `lambda_min(R2)`).

Each is a function of the state `(x, x*)`, given by chart coordinates `theta (B, d)`
(`rccm_verify.systems.chart`), and of the inputs `(u*, w)` in their box. At a fixed state the
blocks are affine in `(u*, w)`: `u*` and `w` enter `xdot`, `A`, `Wdot` and `Acal` linearly, and
`Ccal = C S + D K S` not at all when `C`, `D` do not read `u` (the quadrotor, the linear system;
with `C`, `D` affine in `u` it is affine). Each objective is then convex in `(u*, w)` (the largest
eigenvalue of an affine family, or of `Ccal^T Ccal / alpha - 2 lam c M` with `Ccal` affine), so
its maximum over the input box sits at one of the `2^(m+p)` vertices. `vertex_values` finds it
exactly: the blocks at the box centre and at `centre + h_k e_k` give the affine family
(`1 + m + p` assemblies), whose eigenvalues are taken at every vertex. `objective` is that
maximum as a function of `theta`; its gradient is the gradient at the maximising vertex (Danskin),
from one more assembly there, which also re-checks the affine reconstruction (`affine_gap`).

`projected_ascent` maximises any such batched objective in a box by projected sign-gradient
ascent with per-row step decay: a step is accepted for a row only where the objective rises
(the step then grows by `grow`), else the row stays and its step shrinks by `shrink`; each row
keeps its best point. Work is counted in objective evaluations (rows x steps), never in time.
Everything is float64-ready and differentiable; nothing here imports `certify` or `synthesis`.
"""

from __future__ import annotations

import enum
import itertools
from dataclasses import dataclass
from typing import Any, Callable

import torch
from torch import Tensor

from rccm_verify.conditions.lmi import assemble
from rccm_verify.errors import InputError
from rccm_verify.systems.chart import DomainChart

__all__ = ["Condition", "WorstCaseProblem", "VertexValues", "AscentResult", "condition_values",
           "all_signs", "vertex_values", "objective", "projected_ascent"]


class Condition(enum.Enum):
    """Which condition's violation is maximised; `hint` says when it is violated."""

    CCM = "ccm"
    R1 = "r1"
    R2 = "r2"

    @property
    def hint(self) -> str:
        """One line: the objective and its sign convention."""
        return {Condition.CCM: "lambda_max(Ccm) at lam; > 0 violates Ccm < 0",
                Condition.R1: "lambda_max(R1) at (lam, c, mu); > 0 violates R1 <= 0",
                Condition.R2: "-lambda_min(R2) at (lam, c, alpha, mu); > 0 violates R2 >= 0",
                }[self]


def _sym(X: Tensor) -> Tensor:
    return 0.5 * (X + X.transpose(-1, -2))


def condition_values(condition: Condition, Ccm: Tensor, M: Tensor, E_w: Tensor, Ccal: Tensor,
                     lam: float, c: float, mu: float, alpha: float, *,
                     state_part: bool = False) -> Tensor:
    """`(*B,)` objective of `condition` from `Ccm, M (*B, q, q)`, `E_w (*B, q, p)`,
    `Ccal (*B, l, q)` (blocks at the rate `lam`), with the definitions of the module docstring.

    `state_part=True` drops R2's constant block `(alpha - mu) I_p`: the value is then
    `-lambda_min(2 lam c M - Ccal^T Ccal / alpha)`, whose maximum with `mu - alpha` is the R2
    objective. At the closed-form optimum `alpha = mu` that constant floors the objective at 0
    with a zero gradient, so the ascent climbs the state part (ccm and r1 are unchanged)."""
    if condition is Condition.CCM:
        return torch.linalg.eigvalsh(_sym(Ccm))[..., -1]
    p = E_w.shape[-1]
    if condition is Condition.R1:
        ME = c * (M @ E_w)
        eye = -mu * torch.eye(p, dtype=M.dtype, device=M.device).expand(*M.shape[:-2], p, p)
        R1 = torch.cat([torch.cat([c * Ccm, ME], -1),
                        torch.cat([ME.transpose(-1, -2), eye], -1)], -2)
        return torch.linalg.eigvalsh(_sym(R1))[..., -1]
    top = 2.0 * lam * c * M - Ccal.transpose(-1, -2) @ Ccal / alpha
    low = torch.linalg.eigvalsh(_sym(top))[..., 0]
    return -low if state_part else -torch.minimum(low, torch.full_like(low, alpha - mu))


@dataclass(frozen=True)
class WorstCaseProblem:
    """One worst-case problem: the networks (`metric(x) -> W`, `controller(x, x*, u*) -> u`, as
    `assemble` takes them) of `system`, the state `chart`, the input box `input_low, input_high
    (m + p,)` (`u*` then `w`, float64), the `condition` and the rate and gain it is read at.
    `chunk` bounds the rows of one vertex-eigenvalue batch (memory)."""

    system: Any
    metric: Callable[[Tensor], Tensor]
    controller: Callable[[Tensor, Tensor, Tensor], Tensor]
    chart: DomainChart
    input_low: Tensor
    input_high: Tensor
    condition: Condition
    lam: float
    c: float = 1.0
    mu: float = 1.0
    alpha: float = 1.0
    robust: bool = True
    chunk: int = 8

    def __post_init__(self) -> None:
        object.__setattr__(self, "condition", Condition(self.condition))
        k = self.system.m + self.system.p
        for name in ("input_low", "input_high"):
            t = getattr(self, name)
            if not isinstance(t, Tensor) or t.shape != (k,) or t.dtype != torch.float64:
                raise InputError(f"{name} must be a float64 tensor of shape ({k},)")
        if not bool((self.input_low <= self.input_high).all()):
            raise InputError("input box is empty (input_low > input_high somewhere)")
        for name in ("lam", "c", "mu", "alpha"):
            value = float(getattr(self, name))
            if not value == value or abs(value) == float("inf"):
                raise InputError(f"{name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        if self.lam <= 0 or self.c <= 0 or self.alpha <= 0:
            raise InputError(f"need lam, c, alpha > 0; got {self.lam}, {self.c}, {self.alpha}")
        if self.condition is not Condition.CCM and not self.robust:
            raise InputError(f"condition {self.condition.value} needs a robust (disturbance) model")

    @property
    def n_inputs(self) -> int:
        """`m + p`: the coordinates of the input box."""
        return int(self.input_low.shape[0])

    def inputs_at(self, signs: Tensor) -> tuple[Tensor, Tensor]:
        """`(u_star (B, m), w (B, p))` at box points `centre + signs * half`, `signs (B, m+p)`."""
        lo, hi = self.input_low.to(signs), self.input_high.to(signs)
        point = (lo + hi) / 2 + signs * (hi - lo) / 2
        return point[:, :self.system.m], point[:, self.system.m:]

    def values_at(self, x: Tensor, x_star: Tensor, signs: Tensor, *,
                  state_part: bool = False) -> Tensor:
        """`(B,)` objective at the states and the box points `signs (B, m+p)` (one assembly,
        differentiable; `state_part` as in `condition_values`)."""
        u_star, w = self.inputs_at(signs)
        blk = assemble(self.system, self.metric, self.controller, x, x_star, u_star, w, self.lam,
                       1.0, 1.0, robust=self.robust)
        return condition_values(self.condition, blk.Ccm, blk.M, blk.E_w, blk.Ccal, self.lam,
                                self.c, self.mu, self.alpha, state_part=state_part)


def all_signs(k: int, dtype: torch.dtype = torch.float64) -> Tensor:
    """All `2^k` vertices `s in {-1, 1}^k` of the normalised box, `(2^k, k)`."""
    return torch.tensor(list(itertools.product((-1.0, 1.0), repeat=k)), dtype=dtype)


@dataclass(frozen=True)
class VertexValues:
    """Per state: `value (B,)` the maximum over the input box's vertices, `signs (B, m+p)` its
    vertex (the first maximiser in `all_signs` order)."""

    value: Tensor
    signs: Tensor


def _affine_family(problem: WorstCaseProblem, x: Tensor, x_star: Tensor) -> dict[str, Tensor]:
    """Blocks at the box centre and their changes to `centre + h_k e_k`: `Ccm0, Ccal0` and
    `dCcm (B, k, q, q)`, `dCcal (B, k, l, q)`, with `M, E_w` (which do not read `u*`, `w`)."""
    B, k = x.shape[0], problem.n_inputs
    signs = torch.cat([torch.zeros(1, k), torch.eye(k)]).to(x)  # (1 + k, k)
    signs = signs.unsqueeze(1).expand(1 + k, B, k).reshape(-1, k)
    rep = lambda t: t.unsqueeze(0).expand(1 + k, *t.shape).reshape(-1, t.shape[1])  # noqa: E731
    u_star, w = problem.inputs_at(signs)
    blk = assemble(problem.system, problem.metric, problem.controller, rep(x), rep(x_star),
                   u_star, w, problem.lam, 1.0, 1.0, robust=problem.robust)
    Ccm = blk.Ccm.reshape(1 + k, B, *blk.Ccm.shape[1:])
    Ccal = blk.Ccal.reshape(1 + k, B, *blk.Ccal.shape[1:])
    return {"Ccm0": Ccm[0], "dCcm": (Ccm[1:] - Ccm[0]).transpose(0, 1), "Ccal0": Ccal[0],
            "dCcal": (Ccal[1:] - Ccal[0]).transpose(0, 1), "M": blk.M[:B], "E_w": blk.E_w[:B]}


def vertex_values(problem: WorstCaseProblem, x: Tensor, x_star: Tensor, *,
                  state_part: bool = False) -> VertexValues:
    """The exact maximum of the objective over the input box's vertices at each state
    `x, x_star (B, n)` (no gradient): the affine family, then every vertex's eigenvalues
    (`state_part` as in `condition_values`)."""
    with torch.no_grad():
        fam = _affine_family(problem, x, x_star)
        signs = all_signs(problem.n_inputs, x.dtype).to(x.device)  # (V, k)
        # R2 reads the inputs through Ccal only; where Ccal does not move, one vertex suffices.
        if problem.condition is Condition.R2 and not bool(fam["dCcal"].any()):
            signs = signs[:1]
        best_v, best_i = [], []
        for sl in _row_chunks(x.shape[0], max(1, problem.chunk * 1024 // signs.shape[0])):
            ex = lambda t: t[sl].unsqueeze(1).expand(-1, signs.shape[0], *t.shape[1:])  # noqa
            Ccm = ex(fam["Ccm0"]) + torch.einsum("vk,bkij->bvij", signs, fam["dCcm"][sl])
            Ccal = ex(fam["Ccal0"]) + torch.einsum("vk,bkij->bvij", signs, fam["dCcal"][sl])
            vals = condition_values(problem.condition, Ccm, ex(fam["M"]), ex(fam["E_w"]), Ccal,
                                    problem.lam, problem.c, problem.mu, problem.alpha,
                                    state_part=state_part)
            v, i = vals.max(dim=1)
            best_v.append(v)
            best_i.append(i)
        return VertexValues(torch.cat(best_v), signs[torch.cat(best_i)])


def _row_chunks(n: int, size: int) -> list[slice]:
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]


def objective(problem: WorstCaseProblem, theta: Tensor, *,
              state_part: bool = True) -> tuple[Tensor, Tensor, Tensor]:
    """`(value (B,), signs (B, m+p), affine_gap (B,))` at chart coordinates `theta (B, d)`:
    the worst vertex's objective (by default its state part, the one to climb: see
    `condition_values`), differentiable in `theta` (gradient at that vertex); the gap is
    `|value - value of the affine reconstruction| / (1 + |value|)` (rounding only, when the
    blocks are affine in the inputs)."""
    x, x_star = problem.chart.to_states(theta)
    vv = vertex_values(problem, x.detach(), x_star.detach(), state_part=state_part)
    value = problem.values_at(x, x_star, vv.signs.to(x), state_part=state_part)
    return value, vv.signs, (value.detach() - vv.value).abs() / (1 + value.detach().abs())


@dataclass(frozen=True)
class AscentResult:
    """Best point per row: `theta (B, d)`, `value (B,)`; `evaluations` the objective rows
    evaluated (rows x (steps + 1)); `trace (steps + 1,)` the best value over all rows after
    each step (step 0: the starts)."""

    theta: Tensor
    value: Tensor
    evaluations: int
    trace: Tensor


def _value_and_grad(fn: Callable[[Tensor], Tensor], theta: Tensor) -> tuple[Tensor, Tensor]:
    var = theta.detach().clone().requires_grad_(True)
    value = fn(var)
    (grad,) = torch.autograd.grad(value.sum(), var, allow_unused=True)
    grad = torch.zeros_like(var) if grad is None else grad
    return value.detach(), grad


def projected_ascent(fn: Callable[[Tensor], Tensor], theta0: Tensor, lower: Tensor,
                     upper: Tensor, *, steps: int, step_size: float, grow: float = 1.2,
                     shrink: float = 0.5, min_step: float = 1e-4) -> AscentResult:
    """Maximise the batched `fn(theta (B, d)) -> (B,)` over the box `[lower, upper] (d,)` from
    `theta0 (B, d)` by projected steps `step * (upper - lower) * sign(grad)`, `step` starting
    at `step_size` per row; rows with `step < min_step` stop moving.

    Sign steps rather than Adam: on the shipped quadrotor checkpoint from 32 random starts, sign
    steps of 0.2 reached its known lambda_max(Ccm) = 0.50 class from both seeds tried within 8
    steps, Adam (same acceptance rule) from one of the two; on a concave quadratic Adam's stale
    moment ratio stalled short of the maximiser once the acceptance rule shrank its steps."""
    if steps < 0 or not step_size > 0 or not (0 < shrink < 1 <= grow):
        raise InputError(f"need steps >= 0, step_size > 0, 0 < shrink < 1 <= grow; got "
                         f"{steps}, {step_size}, {shrink}, {grow}")
    lo, hi = lower.to(theta0), upper.to(theta0)
    width = hi - lo
    theta = torch.minimum(torch.maximum(theta0.detach(), lo), hi)
    value, grad = _value_and_grad(fn, theta)
    step = torch.full_like(value, float(step_size))
    trace = [value.max()]
    for _ in range(steps):
        active = step >= min_step
        trial = theta + (step * active)[:, None] * width * grad.sign()
        trial = torch.minimum(torch.maximum(trial, lo), hi)
        t_value, t_grad = _value_and_grad(fn, trial)
        up = active & (t_value > value)
        theta = torch.where(up[:, None], trial, theta)
        value = torch.where(up, t_value, value)
        grad = torch.where(up[:, None], t_grad, grad)
        step = torch.where(up, step * grow, step * shrink).clamp(max=1.0)
        trace.append(value.max())
    return AscentResult(theta, value, theta0.shape[0] * (steps + 1), torch.stack(trace))
