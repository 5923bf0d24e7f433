"""The worst-case kernel (`rccm_verify.conditions.worst_case`): the vertex maximum equals brute
force over every vertex of the `(u*, w)` box, the objective's gradient matches finite
differences, R2's state part is its non-constant block, and the projected ascent climbs to the
maximiser of a concave function in a box.

Tolerances: the vertex maximum is reconstructed from `1 + m + p` assembled blocks, so it differs
from a direct assembly by rounding of that sum, and `eigvalsh` has a backward error of about
`n eps ||A||`; `64 eps (1 + sum of the Frobenius norms involved)` bounds both (eps = 2.2e-16).
"""

from __future__ import annotations

import pytest
import torch

from rccm_verify.conditions.lmi import assemble
from rccm_verify.conditions.worst_case import (
    Condition, WorstCaseProblem, all_signs, condition_values, objective, projected_ascent,
    vertex_values)
from rccm_verify.errors import InputError
from rccm_verify.networks import Controller, DualMetric, default_quadrotor_specs
from rccm_verify.systems.base import make_system
from rccm_verify.systems.quadrotor.domain import default_domain
from tests.certify.system_examples import EXAMPLES, generic_specs

EPS64 = torch.finfo(torch.float64).eps
GAIN = dict(lam=0.5, c=1.3, mu=0.7, alpha=0.9)


def _nets(system, specs, seed: int):
    torch.manual_seed(seed)
    metric = DualMetric(specs.metric, q=system.q, m_up=10.0).double()
    controller = Controller(specs.k1, specs.k2, system).double()
    with torch.no_grad():
        for p in list(metric.parameters()) + list(controller.parameters()):
            p.mul_(0.3)
    return metric, controller


def _problem(name: str, condition: str, seed: int = 0) -> tuple[WorstCaseProblem, object]:
    if name == "linear":
        system = make_system("linear", EXAMPLES["linear"].params)
        domain, specs = EXAMPLES["linear"].domain(), generic_specs(12, system)
    else:
        system = make_system("quadrotor", {})
        domain, specs = default_domain(), default_quadrotor_specs(hidden=(12,))
    metric, controller = _nets(system, specs, seed)
    u_box, w_box = domain.input_boxes()
    lo = torch.tensor(u_box.low + w_box.low, dtype=torch.float64)
    hi = torch.tensor(u_box.high + w_box.high, dtype=torch.float64)
    return WorstCaseProblem(system, metric, controller, domain.chart(), lo, hi, condition,
                            **GAIN), domain


def _brute_force(problem: WorstCaseProblem, x, x_star) -> tuple[torch.Tensor, torch.Tensor]:
    """Max over every vertex by one direct assembly per vertex; `(value (B,), scale (B,))`."""
    signs = all_signs(problem.n_inputs)
    V, B = signs.shape[0], x.shape[0]
    rep = lambda t: t.unsqueeze(0).expand(V, *t.shape).reshape(-1, t.shape[1])  # noqa: E731
    u, w = problem.inputs_at(signs.unsqueeze(1).expand(V, B, -1).reshape(-1, signs.shape[1]))
    blk = assemble(problem.system, problem.metric, problem.controller, rep(x), rep(x_star), u, w,
                   problem.lam, 1.0, 1.0)
    vals = condition_values(problem.condition, blk.Ccm, blk.M, blk.E_w, blk.Ccal, problem.lam,
                            problem.c, problem.mu, problem.alpha).reshape(V, B)
    fro = torch.linalg.matrix_norm
    scale = (fro(blk.Ccm) + fro(blk.M @ blk.E_w) + fro(blk.Ccal) ** 2 + fro(blk.M)).reshape(V, B)
    return vals.max(dim=0).values, (1 + problem.n_inputs) * scale.max(dim=0).values


@pytest.mark.parametrize("condition", ["ccm", "r1", "r2"])
@pytest.mark.parametrize("name, n_states", [("linear", 40), ("quadrotor", 2)])
def test_vertex_maximum_equals_brute_force_over_every_vertex(name, n_states, condition) -> None:
    problem, domain = _problem(name, condition)
    s = domain.sample(n_states, torch.Generator().manual_seed(1))
    with torch.no_grad():
        got = vertex_values(problem, s.x, s.x_star)
        want, scale = _brute_force(problem, s.x, s.x_star)
        at_vertex = problem.values_at(s.x, s.x_star, got.signs)
    tol = 64 * EPS64 * (1 + scale)
    assert torch.all((got.value - want).abs() <= tol)
    assert torch.all((at_vertex - want).abs() <= tol)  # the chosen vertex is a maximiser
    assert bool((got.signs.abs() == 1).all())


def test_objective_gradient_matches_central_differences() -> None:
    problem, domain = _problem("linear", "r1", seed=2)
    chart = problem.chart
    theta = chart.from_unit(torch.rand(6, chart.dim, generator=torch.Generator().manual_seed(4),
                                       dtype=torch.float64) * 0.6 + 0.2)
    var = theta.clone().requires_grad_(True)
    value, signs, gap = objective(problem, var)
    (grad,) = torch.autograd.grad(value.sum(), var)
    h = 1e-6 * (chart.upper - chart.lower)
    for i in range(chart.dim):
        e = torch.zeros_like(theta)
        e[:, i] = h[i]
        with torch.no_grad():  # same vertex: a smooth function of theta near an interior point
            up = problem.values_at(*chart.to_states(theta + e), signs, state_part=True)
            down = problem.values_at(*chart.to_states(theta - e), signs, state_part=True)
        fd = (up - down) / (2 * h[i])
        # central differences: truncation O(h^2) ~ 1e-12, cancellation eps |f| / h ~ 1e-10
        assert torch.allclose(grad[:, i], fd, rtol=1e-6, atol=1e-7), chart.names[i]
    assert float(gap.max()) <= 1e-12


def test_r2_state_part_drops_only_the_constant_block() -> None:
    problem, domain = _problem("linear", "r2")
    s = domain.sample(30, torch.Generator().manual_seed(0))
    signs = torch.ones(30, problem.n_inputs, dtype=torch.float64)
    with torch.no_grad():
        full = problem.values_at(s.x, s.x_star, signs)
        part = problem.values_at(s.x, s.x_star, signs, state_part=True)
    assert torch.equal(full, torch.maximum(part, torch.full_like(part, GAIN["mu"] - GAIN["alpha"])))


def test_projected_ascent_reaches_the_maximiser_of_a_concave_function_in_a_box() -> None:
    lower = torch.tensor([0.0, -1.0, 2.0], dtype=torch.float64)
    upper = torch.tensor([1.0, 1.0, 5.0], dtype=torch.float64)
    peak = torch.tensor([[0.3, 3.0, 4.0], [-2.0, 0.5, 2.5]], dtype=torch.float64)
    fn = lambda t: -(((t - peak) / (upper - lower)) ** 2).sum(1)  # noqa: E731
    theta0 = torch.stack([lower, upper])
    steps = 80
    res = projected_ascent(fn, theta0, lower, upper, steps=steps, step_size=0.2)
    best = torch.minimum(torch.maximum(peak, lower), upper)  # the box maximiser of fn
    assert torch.allclose(res.theta, best, atol=5e-3 * float((upper - lower).max()))
    assert bool((res.trace[1:] >= res.trace[:-1]).all()) and bool((res.value >= fn(theta0)).all())
    assert bool(((res.theta >= lower) & (res.theta <= upper)).all())
    assert res.evaluations == 2 * (steps + 1)


def test_problem_refuses_bad_input() -> None:
    problem, _ = _problem("linear", "ccm")
    args = (problem.system, problem.metric, problem.controller, problem.chart)
    with pytest.raises(InputError, match="input_low"):
        WorstCaseProblem(*args, problem.input_low[:1], problem.input_high, "ccm", lam=0.5)
    with pytest.raises(InputError, match="robust"):
        WorstCaseProblem(*args, problem.input_low, problem.input_high, "r1", lam=0.5,
                         robust=False)
    with pytest.raises(ValueError):
        WorstCaseProblem(*args, problem.input_low, problem.input_high, "r3", lam=0.5)
    assert Condition("r2").hint.startswith("-lambda_min")
