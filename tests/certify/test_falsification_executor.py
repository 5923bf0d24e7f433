"""The falsifier on the executor seam: every backend gives the same result bit for bit (floats
compared by their hex form, so -0.0, 0.0 and NaN count too), whatever domain it is given;
all (condition, unit) pairs go to one map; a unit at least as large as the starts is the
single batch of a direct `projected_ascent`, and the merge of several units keeps the work,
the trace and the ranking of the single batch."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from certify.executor import ProcessExecutor, SerialExecutor
from certify.falsification import falsify, start_points
from certify.falsification.search import plain_values
from rccm_verify.conditions.worst_case import (
    Condition, WorstCaseProblem, objective, projected_ascent)
from rccm_verify.errors import InputError
from rccm_verify.io.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from rccm_verify.networks import Controller, DualMetric
from rccm_verify.systems.base import make_system
from rccm_verify.systems.domain import Samples
from rccm_verify.systems.quadrotor.domain import Box
from tests.certify.small_checkpoint import small_checkpoint
from tests.certify.system_examples import EXAMPLES, generic_specs

# lam = 0.01: most starts violate Ccm and R1, two R2; lam = 0.5: R2 holds at every start
LOW_RATE = dict(lam=0.01, c=1.3, mu=0.7, alpha=0.9)
MID_RATE = dict(LOW_RATE, lam=0.5)
BUDGET = dict(n_random=8, n_corners=8, steps=6, seed=1)  # 8 faces + 16 = 24 starts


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
    path = tmp_path_factory.mktemp("falsify_exec") / "linear.pt"
    save_checkpoint(path, system=system, metric=metric, controller=controller,
                    scalars={"alpha": 1.0, "mu": 0.5, "lam": 0.5, "m_low": 0.1, "m_up": 10.0},
                    domain=EXAMPLES["linear"].domain(), config={"test": True}, seed=0,
                    robust=True)
    return load_checkpoint(path, torch.float64)


@pytest.fixture(scope="module")
def quad_ckpt(tmp_path_factory) -> Checkpoint:
    """The small random quadrotor checkpoint (hidden width 16, default domain)."""
    path = small_checkpoint(tmp_path_factory.mktemp("falsify_exec") / "quad.pt")
    return load_checkpoint(path, torch.float64)


@pytest.fixture(scope="module")
def linear_refs(linear_ckpt) -> dict:
    """The serial results at both rates, in units of 7 starts (4 per condition, the last
    shorter)."""
    return {g["lam"]: falsify(linear_ckpt, None, **g, **BUDGET, unit_starts=7)
            for g in (LOW_RATE, MID_RATE)}


@pytest.fixture(scope="module")
def processes():
    with ProcessExecutor(2) as ex:
        yield ex


@pytest.fixture(scope="module")
def dask_local():
    pytest.importorskip("distributed", reason="the dask backend needs dask.distributed")
    from certify.executor.dask_backend import DaskExecutor

    with DaskExecutor.local(2) as ex:
        yield ex


@pytest.fixture(params=["processes", "dask"])
def parallel(request):
    return request.getfixturevalue({"processes": "processes", "dask": "dask_local"}[
        request.param])


def _bits(obj):
    """`obj` with every float as its hex form (bitwise comparison, NaN and -0.0 included)."""
    if isinstance(obj, float):
        return obj.hex()
    if isinstance(obj, dict):
        return {k: _bits(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_bits(v) for v in obj]
    return obj


class _Recording(SerialExecutor):
    """The serial executor, counting its map calls and their units."""

    def __init__(self) -> None:
        self.calls: list[int] = []

    def map(self, fn, units, *, shared=None, on_done=None):
        self.calls.append(len(units))
        return super().map(fn, units, shared=shared, on_done=on_done)


def test_linear_result_is_bitwise_equal_on_every_backend(linear_ckpt, linear_refs,
                                                         parallel) -> None:
    for gain in (LOW_RATE, MID_RATE):
        got = falsify(linear_ckpt, None, **gain, **BUDGET, unit_starts=7, executor=parallel)
        assert _bits(got.to_dict()) == _bits(linear_refs[gain["lam"]].to_dict())
    low, mid = linear_refs[LOW_RATE["lam"]], linear_refs[MID_RATE["lam"]]
    assert all(low.condition(c).counterexamples for c in ("ccm", "r1", "r2"))
    assert mid.condition("r2").first_violation_step is None  # a clean condition


def test_quadrotor_result_is_bitwise_equal_on_every_backend(quad_ckpt, parallel) -> None:
    kw = dict(lam=0.5, c=1.0, mu=0.5, alpha=1.0, n_random=2, n_corners=2, steps=2,
              conditions=("ccm", "r2"), unit_starts=16)  # 36 faces + 4 = 40 starts: 3 units
    ref = falsify(quad_ckpt, None, **kw)
    got = falsify(quad_ckpt, None, **kw, executor=parallel)
    assert ref.condition("ccm").counterexamples and not ref.condition("r2").counterexamples
    assert _bits(got.to_dict()) == _bits(ref.to_dict())


def test_a_domain_given_apart_from_the_checkpoint_reaches_the_workers(
        linear_ckpt, linear_refs, processes) -> None:
    narrow = replace(linear_ckpt.domain, err=Box(low=(-0.1, -0.1), high=(0.1, 0.1)))
    ref = falsify(linear_ckpt, narrow, **LOW_RATE, **BUDGET, unit_starts=7)
    got = falsify(linear_ckpt, narrow, **LOW_RATE, **BUDGET, unit_starts=7, executor=processes)
    assert _bits(got.to_dict()) == _bits(ref.to_dict())
    assert got.to_dict() != linear_refs[LOW_RATE["lam"]].to_dict()
    for r in got.conditions:  # every final point lies in the narrow error box
        err = [a - b for a, b in zip(r.worst.x, r.worst.x_star)]
        assert all(abs(e) <= 0.1 + 1e-12 for e in err)


def test_every_condition_and_unit_goes_to_one_map(linear_ckpt) -> None:
    rec = _Recording()
    res = falsify(linear_ckpt, None, **LOW_RATE, **BUDGET, unit_starts=7, executor=rec)
    n = res.condition("ccm").n_starts
    assert n == 24 and rec.calls == [3 * math.ceil(n / 7)]


def _one_batch(ckpt: Checkpoint, condition: str, gain: dict, theta0: torch.Tensor, steps: int):
    """`projected_ascent` of the kernel objective from all starts at once, and the plain
    values at the final points' worst vertices, without the falsifier's code."""
    u_box, w_box = ckpt.domain.input_boxes()
    problem = WorstCaseProblem(
        ckpt.system, ckpt.metric, ckpt.controller, ckpt.domain.chart(),
        torch.tensor(u_box.low + w_box.low, dtype=torch.float64),
        torch.tensor(u_box.high + w_box.high, dtype=torch.float64), condition, **gain)
    chart = problem.chart
    res = projected_ascent(lambda th: objective(problem, th)[0], theta0, chart.lower,
                           chart.upper, steps=steps, step_size=0.2)
    with torch.no_grad():
        _, signs, _ = objective(problem, res.theta, state_part=False)
        x, x_star = chart.to_states(res.theta)
        value, _ = plain_values(Condition(condition), Samples(
            x, x_star, *problem.inputs_at(signs)), ckpt, **gain)
    return res, value


def test_a_unit_larger_than_the_starts_is_the_single_batch(linear_ckpt, processes) -> None:
    starts = start_points(linear_ckpt.domain.chart(), n_random=8, n_corners=8, seed=1)
    one = falsify(linear_ckpt, None, **LOW_RATE, **BUDGET, unit_starts=10_000)
    par = falsify(linear_ckpt, None, **LOW_RATE, **BUDGET, unit_starts=10_000,
                  executor=processes)
    assert _bits(par.to_dict()) == _bits(one.to_dict())
    for r in one.conditions:
        res, value = _one_batch(linear_ckpt, r.condition, LOW_RATE, starts.theta, 6)
        positive = torch.nonzero(res.trace > 0).flatten()
        assert r.evaluations == res.evaluations == starts.n * 7
        assert r.first_violation_step == (int(positive[0]) if positive.numel() else None)
        best = int(torch.argmax(value))
        assert r.worst.theta == res.theta[best].tolist() and r.worst.value == float(value[best])
        rows = {tuple(t) for t in res.theta.tolist()}
        assert all(tuple(p.theta) in rows for p in r.counterexamples)


def test_units_merge_into_the_single_batchs_result(linear_ckpt) -> None:
    """Cut into units of 1 and 7 starts, the result has the single batch's work, trace and
    ranking; its floats agree to rounding (1e-12: the rows are the same, only batched float
    math may round differently)."""
    one = falsify(linear_ckpt, None, **LOW_RATE, **BUDGET, unit_starts=10_000)
    for size in (1, 7):
        cut = falsify(linear_ckpt, None, **LOW_RATE, **BUDGET, unit_starts=size)
        for a, b in zip(one.conditions, cut.conditions):
            assert (a.n_starts, a.evaluations, a.first_violation_step) == \
                (b.n_starts, b.evaluations, b.first_violation_step)
            assert len(a.counterexamples) == len(b.counterexamples)
            assert b.max_affine_gap <= 1e-12 and a.max_affine_gap <= 1e-12
            for p, q in zip((a.worst,) + a.counterexamples, (b.worst,) + b.counterexamples):
                assert math.isclose(p.value, q.value, rel_tol=0, abs_tol=1e-12)
                assert torch.allclose(torch.tensor(p.theta), torch.tensor(q.theta), rtol=0,
                                      atol=1e-12)


class _Unpicklable:
    """The linear example's domain with an attribute that cannot be pickled."""

    def __init__(self, inner) -> None:
        self._inner = inner
        self._hook = lambda: None

    def chart(self):
        return self._inner.chart()

    def input_boxes(self):
        return self._inner.input_boxes()

    def contains(self, *args, **kwargs):
        return self._inner.contains(*args, **kwargs)


def test_a_domain_that_cannot_travel_is_one_clear_error(linear_ckpt, processes) -> None:
    dom = _Unpicklable(linear_ckpt.domain)
    ref = falsify(linear_ckpt, dom, **LOW_RATE, n_random=1, n_corners=0, steps=1)
    assert ref.condition("ccm").n_starts == 9  # 8 faces + 1: serially, nothing is pickled
    with pytest.raises(InputError, match="cannot be sent to the executor's workers"):
        falsify(linear_ckpt, dom, **LOW_RATE, n_random=1, n_corners=0, steps=1,
                executor=processes)


@pytest.mark.parametrize("bad", [0, -3, True, 2.0])
def test_a_bad_unit_size_is_refused(linear_ckpt, bad) -> None:
    with pytest.raises(InputError, match="unit_starts must be a positive integer"):
        falsify(linear_ckpt, None, **LOW_RATE, unit_starts=bad)


@pytest.mark.slow  # about 20 s per backend
def test_fixture_corner_violation_is_bitwise_equal_on_every_backend(parallel) -> None:
    import json

    fixtures = Path(__file__).resolve().parents[1] / "fixtures"
    ckpt = load_checkpoint(fixtures / "quadrotor_rccm_corner_violation.pt", torch.float64)
    g = json.loads((fixtures / "quadrotor_rccm_corner_violation.json").read_text("utf-8"))
    kw = dict(conditions=("ccm",), seed=0, steps=10)
    ref = falsify(ckpt, None, g["lambda"], g["c"], g["mu"], g["alpha"], **kw)
    got = falsify(ckpt, None, g["lambda"], g["c"], g["mu"], g["alpha"], **kw,
                  executor=parallel)
    assert _bits(got.to_dict()) == _bits(ref.to_dict())
