"""The tube stage of `certify run`: geodesic energies and the L-infinity tube.

`||z(t) - z*(t)||^2 <= alpha^2 ||w - w*||_inf^2 + beta e^(-2 lambda t)`,
`beta = 2 alpha lambda E(x(0), x*(0))`, with E the geodesic energy under the certificate's
metric `c* M`. The benchmark initial condition is the case study's start on the spiral; the
random ones are fresh samples of the domain (state and reference pairs).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from certify.tube.geodesic import geodesic_energy
from certify.simulate import REFERENCE_X0
from certify.tube.bound import disturbance_bound, domain_predicate, tube_bound
from rccm_verify.systems.quadrotor.planner import Spiral, plan
from rccm_verify.systems.quadrotor.dynamics import Quadrotor

__all__ = ["benchmark_pair", "run_tube_stage", "not_applicable_reason"]

NOT_APPLICABLE_REASON = ("the geodesic tube and the simulation are defined for the quadrotor "
                         "only (R^6 x SO(3) geodesics, the spiral benchmark)")

TUBE_RANDOM_SEED_OFFSET = 1  # random starts use the certification seed + 1


def not_applicable_reason(system: Any) -> str | None:
    """Why the tube stage (and the simulation) does not apply to `system`, or None for the
    quadrotor: no system provides a manifold or benchmark hook yet."""
    return None if isinstance(system, Quadrotor) else NOT_APPLICABLE_REASON


def benchmark_pair() -> tuple[np.ndarray, np.ndarray]:
    """`(x0, x0*)` of the case study: the reference implementation's start and the spiral at 0."""
    ref = plan(Spiral()(torch.zeros(1, dtype=torch.float64)))
    return np.asarray(REFERENCE_X0, dtype=np.float64), ref.x_star[0].numpy()


def _record(res: Any, alpha: float, lam: float) -> dict[str, Any]:
    return {
        "energy": res.energy, "energy_fine": res.energy_fine,
        "energy_straight": res.energy_straight,
        "energy_bound": res.energy_bound, "beta": 2.0 * alpha * lam * res.energy_bound,
        "status": res.status.value, "seconds": res.seconds,
        "in_domain": None if res.in_domain is None else bool(res.in_domain),
    }


def run_tube_stage(result: Any) -> dict[str, Any]:
    """Tube data for the certificate (see docs/certificate.md, `tube`)."""
    cfg, ckpt, gain = result.config, result.ckpt, result.gain
    alpha, lam, c = gain.closed.alpha_star, gain.lam, gain.closed.c_star
    wbar = disturbance_bound(result.domain)
    x0, x0s = benchmark_pair()
    default = geodesic_energy(ckpt, x0, x0s, scale_c=c,
                              in_domain=domain_predicate(result.domain, x0s))[0]
    record = _record(default, alpha, lam)
    record.update({"x0": x0.tolist(), "x0star": x0s.tolist()})
    bound = tube_bound(alpha, lam, default.energy_bound, wbar)
    randoms = []
    if cfg.tube_random > 0:
        gen = torch.Generator().manual_seed(cfg.seed + TUBE_RANDOM_SEED_OFFSET)
        s = result.domain.sample(cfg.tube_random, gen, torch.float64)
        for r in geodesic_energy(ckpt, s.x.numpy(), s.x_star.numpy(), scale_c=c):
            randoms.append(_record(r, alpha, lam))
    return {"wbar": wbar, "asymptotic_radius": alpha * wbar, "lambda": lam, "alpha": alpha,
            "scale_c": c, "default": record, "random": randoms,
            "curve": {"t": bound.t.tolist(), "bound": bound.bound.tolist()}}
