"""The trainable model: dual metric, controller and the learnable scalars `alpha`, `mu`.

`alpha = softplus(theta_alpha)` and `mu = softplus(theta_mu)` stay positive for every parameter
value; `lam`, `m_low`, `m_up` are fixed by the config. Network shapes come from
`synthesis.config.ModelConfig` and the system's dimensions: `Theta (q, q)` on `x[metric.in]`,
`K1 (m, width)` and `K2 (width, q)` on `cat(x[in], x*[in])`.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from rccm_verify.networks import Controller, DualMetric, MLPSpec
from synthesis.config import NetConfig, TrainConfig

__all__ = ["RCCMModel", "inverse_softplus", "network_specs", "build_model"]


def inverse_softplus(y: float) -> float:
    """`x` with `softplus(x) = log(1 + e^x) = y`, for `y > 0`: `x = y + log(1 - e^-y)`."""
    if not y > 0:
        raise ValueError(f"inverse_softplus needs y > 0, got {y!r}")
    return y + math.log(-math.expm1(-y))


class RCCMModel(nn.Module):
    """`metric(x) -> W (B, q, q)`, `controller(x, x*, u*) -> u (B, m)`, scalars `alpha`, `mu`."""

    def __init__(self, metric: DualMetric, controller: Controller,
                 alpha_init: float, mu_init: float) -> None:
        super().__init__()
        self.metric = metric
        self.controller = controller
        self.theta_alpha = nn.Parameter(torch.tensor(inverse_softplus(alpha_init)))
        self.theta_mu = nn.Parameter(torch.tensor(inverse_softplus(mu_init)))

    @property
    def alpha(self) -> Tensor:
        """The L2-gain bound, a 0-d tensor (differentiable)."""
        return nn.functional.softplus(self.theta_alpha)

    @property
    def mu(self) -> Tensor:
        """The disturbance weight, a 0-d tensor (differentiable)."""
        return nn.functional.softplus(self.theta_mu)


def _spec(net: NetConfig, rows: int, cols: int, paired: bool) -> MLPSpec:
    return MLPSpec(in_indices=tuple(net.in_indices), hidden=tuple(net.hidden), out_rows=rows,
                   out_cols=cols, activation=net.activation, paired=paired)


def network_specs(cfg: TrainConfig, system) -> tuple[MLPSpec, MLPSpec, MLPSpec]:
    """`(metric, k1, k2)` specs for `system` (dimensions `q`, `m`) from `cfg.model`."""
    q, m, width = system.q, system.m, cfg.model.width
    return (_spec(cfg.model.metric, q, q, paired=False),
            _spec(cfg.model.k1, m, width, paired=True),
            _spec(cfg.model.k2, width, q, paired=True))


def build_model(cfg: TrainConfig, system, seed: int, dtype: torch.dtype = torch.float32) -> RCCMModel:
    """A freshly initialised model; `seed` fixes the initial weights without touching the
    global RNG (PyTorch's default layer initialisation runs inside `fork_rng`)."""
    metric_spec, k1_spec, k2_spec = network_specs(cfg, system)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        metric = DualMetric(metric_spec, system.q, cfg.rccm.m_up)
        controller = Controller(k1_spec, k2_spec, system)
    model = RCCMModel(metric, controller, cfg.rccm.alpha_init, cfg.rccm.mu_init)
    return model.to(dtype)
