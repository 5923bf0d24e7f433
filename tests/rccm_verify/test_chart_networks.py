"""Networks that read the plant's chart coordinates (`MLPSpec(inputs="chart")`): the default
stays the state kind (its spec dict and every older checkpoint unchanged), a chart checkpoint
round-trips bit for bit, a plant without the chart hook refuses it in one line, the analytic
derivatives through the chart map equal the generic jvp/vjp of `assemble` (1e-12 relative:
the same float64 products in another order), and the tube reports such a metric as not
applicable."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from certify.tube.stage import not_applicable_reason
from rccm_verify.conditions.lmi import assemble
from rccm_verify.errors import CheckpointError, ConfigError
from rccm_verify.io.checkpoint import (checkpoint_from_dict, checkpoint_to_dict, load_checkpoint,
                                       save_checkpoint)
from rccm_verify.networks import Controller, DualMetric, MLPSpec
from rccm_verify.systems.pvtol.domain import default_domain
from rccm_verify.systems.pvtol.dynamics import PVTOL

SCALARS = {"alpha": 1.5, "mu": 1.0, "lam": 0.25, "m_low": 0.01, "m_up": 10.0}


def _models(seed: int = 0) -> tuple[PVTOL, DualMetric, Controller]:
    system = PVTOL()
    metric = DualMetric(MLPSpec((2, 3), (8,), 6, 6, inputs="chart"), 6, SCALARS["m_up"],
                        chart=system.state_to_chart).double()
    controller = Controller(MLPSpec((2, 3), (8,), 2, 12, paired=True, inputs="chart"),
                            MLPSpec((2, 3), (8,), 12, 6, paired=True, inputs="chart"),
                            system).double()
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in [*metric.parameters(), *controller.parameters()]:
            p.copy_(0.5 * torch.randn(p.shape, generator=gen, dtype=p.dtype))
    return system, metric, controller


def _fields() -> dict:
    system, metric, controller = _models()
    return dict(system=system, metric=metric, controller=controller, scalars=dict(SCALARS),
                domain=default_domain(), config={}, seed=0, robust=True, metrics_history=[])


def test_state_kind_is_the_default_and_writes_no_key() -> None:
    spec = MLPSpec((0, 1), (4,), 2, 2)
    assert spec.inputs == "state" and "inputs" not in spec.to_dict()
    assert MLPSpec.from_dict(spec.to_dict()) == spec
    assert MLPSpec.from_dict({**spec.to_dict(), "inputs": "chart"}).inputs == "chart"
    with pytest.raises(ConfigError, match="inputs: expected one of state, chart"):
        MLPSpec((0,), (4,), 2, 2, inputs="angles")


def test_chart_checkpoint_round_trips(tmp_path: Path) -> None:
    fields = _fields()
    save_checkpoint(tmp_path / "c.pt", **fields)
    ckpt = load_checkpoint(tmp_path / "c.pt")
    s = default_domain().sample(16, torch.Generator().manual_seed(2), torch.float64)
    with torch.no_grad():
        assert torch.equal(ckpt.metric(s.x), fields["metric"](s.x))
        assert torch.equal(ckpt.controller(s.x, s.x_star, s.u_star),
                           fields["controller"](s.x, s.x_star, s.u_star))
    assert ckpt.metric.spec.inputs == "chart"


def test_a_plant_without_the_chart_hook_refuses_chart_networks() -> None:
    data = checkpoint_to_dict(**_fields())
    zeros = lambda r, c: [[0.0] * c for _ in range(r)]  # noqa: E731
    B = zeros(6, 2)
    B[4][0] = B[5][1] = 1.0
    data["system"] = {"name": "linear", "params": {"A": zeros(6, 6), "B": B,
                                                   "Bw": zeros(6, 1), "C": zeros(1, 6),
                                                   "D": zeros(1, 2)}}
    data["domain"] = None
    with pytest.raises(CheckpointError, match="has no chart hook") as info:
        checkpoint_from_dict(data)
    assert "\n" not in str(info.value)


def test_analytic_derivatives_through_the_chart_equal_the_generic_path() -> None:
    system, metric, controller = _models(1)
    s = default_domain().sample(12, torch.Generator().manual_seed(3), torch.float64)
    args = (s.x, s.x_star, s.u_star, s.w, 0.25, 1.5, 1.0)
    with torch.no_grad():
        fast = assemble(system, metric, controller, *args)
        slow = assemble(system, lambda y: metric(y), lambda y, ys, us: controller(y, ys, us),
                        *args)
    for name in ("W", "Wdot", "K", "Ccm", "R1", "R2", "C1"):
        a, b = getattr(fast, name), getattr(slow, name)
        assert float((a - b).abs().max()) <= 1e-12 * float(b.abs().max()), name


def test_tube_is_not_applicable_to_a_chart_metric() -> None:
    system, metric, _ = _models()
    reason = not_applicable_reason(system, default_domain(), metric)
    assert reason is not None and "chart coordinates" in reason
    assert not_applicable_reason(system, default_domain()) is None
