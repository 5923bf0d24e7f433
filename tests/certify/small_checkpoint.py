"""A small random quadrotor checkpoint for fast tests (hidden width 16, default domain)."""

from __future__ import annotations

from pathlib import Path

import torch

from rccm_verify.io.checkpoint import save_checkpoint
from rccm_verify.systems.quadrotor.domain import default_domain
from rccm_verify.networks import Controller, DualMetric, default_quadrotor_specs
from rccm_verify.systems.quadrotor.dynamics import Quadrotor, QuadrotorParams


def small_checkpoint(path: str | Path, *, seed: int = 0, weight_scale: float = 0.3) -> Path:
    """Write a checkpoint with random (seeded) weights scaled by `weight_scale`; return its path."""
    torch.manual_seed(seed)
    system = Quadrotor(QuadrotorParams())
    specs = default_quadrotor_specs(hidden=(16,))
    metric = DualMetric(specs.metric, q=system.q, m_up=10.0).double()
    controller = Controller(specs.k1, specs.k2, system).double()
    with torch.no_grad():
        for p in list(metric.parameters()) + list(controller.parameters()):
            p.mul_(weight_scale)
    save_checkpoint(
        path, system=system, metric=metric, controller=controller,
        scalars={"alpha": 1.0, "mu": 0.5, "lam": 0.5, "m_low": 0.1, "m_up": 10.0},
        domain=default_domain(), config={"test": True}, seed=seed, robust=True,
    )
    return Path(path)
