"""The quadrotor's hooks for the tube stage: its manifold R^6 x SO(3) and its benchmark start.

The benchmark is the spiral of the case study: the reference `x*(0)` is the default `Spiral`
planned at t = 0 (`rccm_verify.systems.quadrotor.planner`), the start `x(0)` the public
reference implementation's seed-0 start on it (`REFERENCE_X0`).
"""

from __future__ import annotations

import numpy as np
import torch

from rccm_verify.systems.hooks import Benchmark
from rccm_verify.systems.manifold import EuclideanFactor, GroupFactor, Manifold
from rccm_verify.systems.quadrotor.planner import Spiral, plan

__all__ = ["REFERENCE_X0", "quadrotor_manifold", "spiral_benchmark"]

# The public reference implementation's seed-0 start on the spiral benchmark.
REFERENCE_X0 = (
    0.3863079741, 3.2131033879, 0.5524491868, 0.5703016352, 0.1193267318, 2.8436908762,
    0.9994058032, -0.0163160997, 0.0303615765, 0.0266893223, 0.9237259548, -0.3821230699,
    -0.0218110182, 0.3827063435, 0.9236125455,
)


def quadrotor_manifold(rotation_scale: float) -> Manifold:
    """`x = [p, v, vec(R)] (15,)`, `v = [pdot, vdot, rotation_scale * omega] (9,)`."""
    return Manifold(15, 9, (EuclideanFactor(tuple(range(6)), tuple(range(6))),
                            GroupFactor("SO3", tuple(range(6, 15)), (6, 7, 8), rotation_scale)))


def spiral_benchmark() -> Benchmark:
    """`REFERENCE_X0` and the default spiral's reference state at t = 0."""
    ref = plan(Spiral()(torch.zeros(1, dtype=torch.float64)))
    return Benchmark("spiral (reference start, seed 0)", np.asarray(REFERENCE_X0),
                     ref.x_star[0].numpy())
