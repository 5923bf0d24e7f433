"""The tube stage of `certify run`: geodesic energies and the L-infinity tube.

`||z(t) - z*(t)||^2 <= alpha^2 ||w - w*||_inf^2 + beta e^(-2 lambda t)`,
`beta = 2 alpha lambda E(x(0), x*(0))`, with E the geodesic energy under the certificate's
metric `c* M`. The default pair is the plant's benchmark start (hook `benchmark(domain)`, e.g.
the quadrotor's spiral start); the random ones are fresh samples of the domain (state and
reference pairs). The geodesics run on the plant's manifold (hook `manifold()`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from certify.tube.geodesic import geodesic_energy
from certify.tube.geodesic_types import CHART_METRIC_REASON
from certify.tube.bound import disturbance_bound, domain_predicate, tube_bound
from rccm_verify.systems.hooks import benchmark_of, tube_not_applicable_reason

__all__ = ["benchmark_pair", "run_tube_stage", "not_applicable_reason"]

TUBE_RANDOM_SEED_OFFSET = 1  # random starts use the certification seed + 1


def not_applicable_reason(system: Any, domain: Any = None, metric: Any = None) -> str | None:
    """Why the tube stage does not apply to `system` (a missing manifold or benchmark hook, or
    no benchmark start in `domain`) or to `metric` (a network of chart coordinates, which the
    geodesic solver cannot build), or None when it does."""
    reason = tube_not_applicable_reason(system)
    spec = getattr(metric, "spec", None)
    if reason is None and getattr(spec, "inputs", "state") != "state":
        reason = CHART_METRIC_REASON
    if reason is None and domain is not None and benchmark_of(system, domain) is None:
        reason = "the system's benchmark hook names no start in this domain"
    return reason


def benchmark_pair(system: Any, domain: Any) -> tuple[np.ndarray, np.ndarray]:
    """`(x0, x0*) (n,)` of the plant's benchmark start in `domain` (float64)."""
    bench = benchmark_of(system, domain)
    if bench is None:
        raise ValueError(not_applicable_reason(system, domain) or "no benchmark start")
    return bench.x0.copy(), bench.x0_star.copy()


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
    cfg, ckpt = result.config, result.ckpt
    alpha, _, c, lam = result.certified_values()
    wbar = disturbance_bound(result.domain)
    x0, x0s = benchmark_pair(ckpt.system, result.domain)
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
