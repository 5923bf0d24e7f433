"""The optional plant hooks: which systems provide them and what they return."""

from __future__ import annotations

import torch

from rccm_verify.systems.box_domain import BoxDomain
from rccm_verify.systems.quadrotor.domain import Box, default_domain
from rccm_verify.systems.linear import LinearSystem
from rccm_verify.systems.hooks import equilibrium, has_equilibrium_hook, has_gridding_chart
from rccm_verify.systems.quadrotor.dynamics import Quadrotor

LIN = LinearSystem([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])


def _box(lo: float, hi: float, d: int) -> Box:
    return Box.from_dict({"low": [lo] * d, "high": [hi] * d})


def test_only_the_quadrotor_has_a_gridding_chart() -> None:
    assert has_gridding_chart(Quadrotor()) and not has_gridding_chart(LIN)
    assert not has_gridding_chart(object())


def test_equilibria_are_zeros_of_the_dynamics_inside_the_domain() -> None:
    for system, domain in ((Quadrotor(), default_domain()),
                           (LIN, BoxDomain(_box(-1, 1, 2), _box(-1, 1, 2), _box(-1, 1, 1),
                                           _box(-1, 1, 1)))):
        assert has_equilibrium_hook(system)
        x, u = equilibrium(system, domain)
        assert x.shape == (system.n,) and u.shape == (system.m,)
        xdot = system.xdot(x.reshape(1, -1), u.reshape(1, -1), torch.zeros(1, system.p,
                                                                           dtype=x.dtype))
        assert float(xdot.abs().max()) == 0.0
        assert bool(domain.contains(x.reshape(1, -1), x.reshape(1, -1), u.reshape(1, -1),
                                    torch.zeros(1, system.p, dtype=x.dtype), tol=0.0)[0])


def test_a_domain_without_the_origin_has_no_linear_equilibrium() -> None:
    shifted = BoxDomain(_box(0.5, 1, 2), _box(-1, 1, 2), _box(-1, 1, 1), _box(-1, 1, 1))
    assert equilibrium(LIN, shifted) is None
    assert equilibrium(object(), shifted) is None  # no hook: None, not an error
