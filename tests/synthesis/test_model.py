"""synthesis.model: scalar parametrisation and seeded construction."""

from __future__ import annotations

import math

import pytest
import torch

from rccm_verify.systems.base import make_system
from synthesis.config import TrainConfig
from synthesis.model import build_model, inverse_softplus, network_specs


@pytest.mark.parametrize("y", [1e-4, 0.5, 1.0, 7.0, 30.0])
def test_inverse_softplus_inverts_softplus(y: float) -> None:
    x = inverse_softplus(y)
    assert math.log1p(math.exp(x)) == pytest.approx(y, rel=1e-12)


def test_inverse_softplus_rejects_nonpositive() -> None:
    with pytest.raises(ValueError):
        inverse_softplus(0.0)


def test_build_model_is_seeded_float32_and_leaves_the_global_rng_alone() -> None:
    cfg, system = TrainConfig(), make_system("quadrotor", {})
    before = torch.random.get_rng_state()
    a, b, c = (build_model(cfg, system, s) for s in (5, 5, 6))
    assert torch.equal(torch.random.get_rng_state(), before)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not torch.equal(sa["metric.theta.layers.0.weight"], sc["metric.theta.layers.0.weight"])
    assert all(v.dtype == torch.float32 for v in sa.values())
    assert float(a.alpha.detach()) == pytest.approx(cfg.rccm.alpha_init, rel=1e-6)
    assert float(a.mu.detach()) == pytest.approx(cfg.rccm.mu_init, rel=1e-6)


def test_specs_follow_the_config_and_the_system() -> None:
    cfg = TrainConfig.from_dict({"model": {"width": 7, "k2": {"hidden": [3, 4]}}})
    metric, k1, k2 = network_specs(cfg, make_system("quadrotor", {}))
    assert (metric.out_rows, metric.out_cols, metric.paired) == (9, 9, False)
    assert (k1.out_rows, k1.out_cols, k1.paired) == (4, 7, True)
    assert (k2.out_rows, k2.out_cols, k2.hidden) == (7, 9, (3, 4))


def test_controller_vanishes_on_the_reference() -> None:
    cfg, system = TrainConfig(), make_system("quadrotor", {})
    model = build_model(cfg, system, 0)
    s = cfg.domain.sample(16, torch.Generator().manual_seed(0), torch.float32)
    u = model.controller(s.x_star, s.x_star, s.u_star)
    torch.testing.assert_close(u, s.u_star, rtol=0, atol=0)  # eps(x, x) = 0 exactly
