"""The falsifier (`certify.falsification`): the kernel's objective equals the plain evaluator's
condition values, starts and results are a function of the seed, only confirmed in-domain
points are counterexamples, and the known corner violation of the fixture checkpoint (its
certificate's lambda_max(Ccm) < 0 on samples, > 0.5 at a corner of the domain) is found within
the default budget.

Tolerance kernel vs evaluator: both assemble the same float64 blocks with the same call; the
R1/R2 matrices are then formed with products in another order (`c (M E_w)` vs `(c M) E_w`), so
they differ by rounding, and `eigvalsh` has a backward error of about `n eps ||A||`:
`64 eps (1 + ||A||_F)` bounds both.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from certify.falsification import falsify, start_points
from certify.falsification.search import plain_values
from rccm_verify.conditions.lmi import assemble
from rccm_verify.conditions.worst_case import Condition, WorstCaseProblem
from rccm_verify.io.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from rccm_verify.networks import Controller, DualMetric
from rccm_verify.systems.base import make_system
from rccm_verify.systems.domain import Samples
from tests.certify.system_examples import EXAMPLES, generic_specs

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
CORNER_CKPT = FIXTURES / "quadrotor_rccm_corner_violation.pt"
CORNER_GAIN = FIXTURES / "quadrotor_rccm_corner_violation.json"
EPS64 = torch.finfo(torch.float64).eps
GAIN = dict(lam=0.5, c=1.3, mu=0.7, alpha=0.9)


@pytest.fixture(scope="module")
def linear_ckpt(tmp_path_factory) -> Checkpoint:
    """A small random robust checkpoint of the linear example system (hidden width 12)."""
    system = make_system("linear", EXAMPLES["linear"].params)
    specs = generic_specs(12, system)
    torch.manual_seed(0)
    metric = DualMetric(specs.metric, q=system.q, m_up=10.0).double()
    controller = Controller(specs.k1, specs.k2, system).double()
    with torch.no_grad():
        for p in list(metric.parameters()) + list(controller.parameters()):
            p.mul_(0.3)
    path = tmp_path_factory.mktemp("falsify") / "linear.pt"
    save_checkpoint(path, system=system, metric=metric, controller=controller,
                    scalars={"alpha": 1.0, "mu": 0.5, "lam": 0.5, "m_low": 0.1, "m_up": 10.0},
                    domain=EXAMPLES["linear"].domain(), config={"test": True}, seed=0,
                    robust=True)
    return load_checkpoint(path, torch.float64)


@pytest.fixture(scope="module")
def corner() -> tuple[Checkpoint, dict]:
    """The fixture checkpoint and the certified gain of its certificate (sha256 checked)."""
    gain = json.loads(CORNER_GAIN.read_text(encoding="utf-8"))
    assert hashlib.sha256(CORNER_CKPT.read_bytes()).hexdigest() == gain["checkpoint_sha256"]
    return load_checkpoint(CORNER_CKPT, torch.float64), gain


def _kernel_problem(ckpt: Checkpoint, condition: str, gain: dict) -> WorstCaseProblem:
    u_box, w_box = ckpt.domain.input_boxes()
    return WorstCaseProblem(
        ckpt.system, ckpt.metric, ckpt.controller, ckpt.domain.chart(),
        torch.tensor(u_box.low + w_box.low, dtype=torch.float64),
        torch.tensor(u_box.high + w_box.high, dtype=torch.float64), condition, **gain)


def _kernel_equals_evaluator(ckpt: Checkpoint, gain: dict, n: int) -> None:
    s = ckpt.domain.sample(n, torch.Generator().manual_seed(7))
    theta = ckpt.domain.chart().from_states(s.x, s.x_star)
    for cond in ("ccm", "r1", "r2"):
        problem = _kernel_problem(ckpt, cond, gain)
        signs = torch.ones(n, problem.n_inputs, dtype=torch.float64)
        signs[::2] = -1.0
        u, w = problem.inputs_at(signs)
        with torch.no_grad():
            x, x_star = problem.chart.to_states(theta)
            got = problem.values_at(x, x_star, signs)
            want, _ = plain_values(Condition(cond), Samples(x, x_star, u, w), ckpt, **gain)
            blk = assemble(ckpt.system, ckpt.metric, ckpt.controller, x, x_star, u, w,
                           gain["lam"], 1.0, 1.0)
        scale = 1 + gain["c"] * (torch.linalg.matrix_norm(blk.R1) + torch.linalg.matrix_norm(
            blk.M)) + torch.linalg.matrix_norm(blk.Ccal) ** 2 / gain["alpha"]
        assert torch.all((got - want).abs() <= 64 * EPS64 * scale), cond


def test_kernel_objective_equals_the_plain_evaluator_linear(linear_ckpt) -> None:
    _kernel_equals_evaluator(linear_ckpt, GAIN, 64)


def test_kernel_objective_equals_the_plain_evaluator_quadrotor(corner) -> None:
    ckpt, g = corner
    _kernel_equals_evaluator(ckpt, dict(lam=g["lambda"], c=g["c"], mu=g["mu"],
                                        alpha=g["alpha"]), 16)


def test_starts_are_a_function_of_the_seed_and_cover_faces_and_corners(linear_ckpt) -> None:
    chart = linear_ckpt.domain.chart()
    s = linear_ckpt.domain.sample(3, torch.Generator().manual_seed(0))
    a = start_points(chart, n_random=5, n_corners=4, seed=3, worst_states=(s.x, s.x_star))
    b = start_points(chart, n_random=5, n_corners=4, seed=3, worst_states=(s.x, s.x_star))
    c = start_points(chart, n_random=5, n_corners=4, seed=4)
    assert torch.equal(a.theta, b.theta) and not torch.equal(a.theta[-5:], c.theta[-5:])
    assert a.kind == ("worst",) * 3 + ("face",) * 2 * chart.dim + ("corner",) * 4 + ("random",) * 5
    assert torch.allclose(a.theta[:3, :chart.dim // 2], s.x_star)  # the worst states' x*
    at_bound = (a.theta == chart.lower) | (a.theta == chart.upper)
    kinds = torch.tensor([k == "corner" for k in a.kind])
    assert bool(at_bound[kinds].all())
    assert bool((at_bound[torch.tensor([k == "face" for k in a.kind])].sum(1) == 1).all())


def test_falsify_is_deterministic_and_confirms_every_counterexample(linear_ckpt) -> None:
    kw = dict(n_random=8, n_corners=8, steps=6, seed=1)
    # at a rate this high 2 lam M dominates Ccm: every point violates Ccm < 0 and R1 <= 0
    gain = dict(GAIN, lam=50.0)
    a = falsify(linear_ckpt, None, **gain, **kw)
    b = falsify(linear_ckpt, linear_ckpt.domain, **gain, **kw)
    assert a.to_dict() == b.to_dict()
    worst = linear_ckpt.domain.sample(2, torch.Generator().manual_seed(9))
    with_worst = falsify(linear_ckpt, None, **gain, **kw, worst_points=worst, conditions=("ccm",))
    assert with_worst.condition("ccm").n_starts == 2 + a.condition("ccm").n_starts
    assert a.violated and a.condition("ccm").counterexamples and a.condition("r1").counterexamples
    for r in a.conditions:
        assert r.n_starts == 4 * 2 + 8 + 8 and r.evaluations == r.n_starts * 7
        assert r.max_affine_gap <= 1e-12
        points = list(r.counterexamples) + [r.worst]
        s = Samples(*(torch.tensor([getattr(p, k) for p in points], dtype=torch.float64)
                      for k in ("x", "x_star", "u_star", "w")))
        value, tol = plain_values(Condition(r.condition), s, linear_ckpt, **gain)
        assert torch.allclose(value, torch.tensor([p.value for p in points]), rtol=0,
                              atol=1e-12)
        assert all(p.value > p.tolerance and p.in_domain for p in r.counterexamples)
        assert bool(linear_ckpt.domain.contains(*s).all())
        assert r.worst.value == max(p.value for p in points)


class _Nowhere:
    """A domain that holds the linear example's states but accepts no point."""

    def __init__(self, inner) -> None:
        self.inner = inner

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def contains(self, x, x_star, u_star, w, tol: float = 1e-9) -> torch.Tensor:
        return torch.zeros(x.shape[0], dtype=torch.bool)


def test_points_the_domain_refuses_are_never_counterexamples(linear_ckpt) -> None:
    res = falsify(linear_ckpt, _Nowhere(linear_ckpt.domain), **dict(GAIN, lam=50.0),
                  n_random=4, n_corners=4, steps=2, conditions=("ccm",))
    r = res.condition("ccm")
    assert r.worst.value > 0 and not r.worst.in_domain and not r.counterexamples


@pytest.mark.slow  # about 45 s on one core
def test_falsifier_finds_the_corner_violation_of_the_fixture_checkpoint(corner) -> None:
    ckpt, g = corner
    res = falsify(ckpt, ckpt.domain, g["lambda"], g["c"], g["mu"], g["alpha"],
                  conditions=("ccm",), seed=0)
    r = res.condition("ccm")
    assert r.worst.value > 0.3 and r.counterexamples
    best = r.counterexamples[0]
    x, x_star, u, w = (torch.tensor([getattr(best, k)], dtype=torch.float64)
                       for k in ("x", "x_star", "u_star", "w"))
    assert bool(ckpt.domain.contains(x, x_star, u, w).all())
    with torch.no_grad():  # an independent recomputation, outside the falsifier's code
        blk = assemble(ckpt.system, ckpt.metric, ckpt.controller, x, x_star, u, w, g["lambda"],
                       1.0, 1.0)
    assert float(torch.linalg.eigvalsh(blk.Ccm)[0, -1]) > 0.3
    assert "ref_vel[2]" in best.at_upper


def test_falsify_refuses_bad_input(linear_ckpt) -> None:
    from rccm_verify.errors import InputError

    with pytest.raises(InputError, match="unknown condition"):
        falsify(linear_ckpt, None, **GAIN, conditions=("c4",), n_random=1, n_corners=0, steps=0)
    with pytest.raises(InputError, match="steps"):
        falsify(linear_ckpt, None, **GAIN, steps=-1)
    with pytest.raises(InputError, match="chart"):
        falsify(replace(linear_ckpt, domain=None), None, **GAIN)
