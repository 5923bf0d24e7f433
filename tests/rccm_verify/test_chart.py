"""Domain charts (`rccm_verify.systems.chart`, `QuadrotorDomain.chart`, `BoxDomain.chart`): the
coordinates reproduce `domain.sample` bit for bit, every image lies in the domain, a point
pushed out of the box leaves it, the inverse gives the coordinates back, and the map is
differentiable."""

from __future__ import annotations

import math

import pytest
import torch

from rccm_verify.errors import InputError
from rccm_verify.systems.chart import DomainChart
from rccm_verify.systems.quadrotor.domain import Box, QuadrotorDomain, default_domain
from tests.certify.system_examples import EXAMPLES

N_UNIFORM = {"quadrotor": 28, "box": 2 + 2 + 1 + 1}


def _narrow_quadrotor() -> QuadrotorDomain:
    """A quadrotor domain whose angle boxes are far from wrapping (every push leaves it)."""
    sym = lambda *r: Box(tuple(-v for v in r), tuple(r))  # noqa: E731
    return QuadrotorDomain(
        ref_pos=Box((-1.5, -4.5, -4.5), (9.0, 4.5, 4.5)), ref_vel=sym(1.0, 3.15, 3.15),
        ref_rpy=Box((-0.36, -0.13, -0.07), (0.44, 0.05, 0.065)), err_pos=sym(0.8, 0.8, 0.8),
        err_vel=sym(0.4, 0.4, 0.4), err_rpy=sym(0.2, 0.2, 0.2),
        u_star=Box((6.4, -0.5, -0.1, -0.1), (13.0, 0.3, 0.1, 0.1)), w=sym(0.1, 0.1, 0.1, 0, 0, 0))


DOMAINS = {"quadrotor_default": default_domain, "quadrotor_narrow": _narrow_quadrotor,
           "box": EXAMPLES["linear"].domain}


@pytest.mark.parametrize("name", DOMAINS)
def test_chart_of_the_uniforms_reproduces_sample_bit_for_bit(name: str) -> None:
    domain = DOMAINS[name]()
    chart = domain.chart()
    n_unif = N_UNIFORM[domain.kind]
    s = domain.sample(500, torch.Generator().manual_seed(11))
    unit = torch.rand(500, n_unif, generator=torch.Generator().manual_seed(11),
                      dtype=torch.float64)
    x, x_star = chart.to_states(chart.from_unit(unit[:, :chart.dim]))
    assert torch.equal(x, s.x) and torch.equal(x_star, s.x_star)
    assert chart.lower.dtype == torch.float64 and len(chart.names) == chart.dim


def test_quadrotor_chart_names_the_eighteen_state_coordinates() -> None:
    chart = default_domain().chart()
    assert chart.dim == 18
    assert chart.names[5] == "ref_vel[2]" and chart.names[-1] == "err_rpy[2]"
    assert float(chart.upper[5]) == default_domain().ref_vel.high[2]


def _inputs(domain, n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    u_box, w_box = domain.input_boxes()
    return (u_box.scale(torch.rand(n, u_box.dim, generator=gen, dtype=torch.float64)),
            w_box.scale(torch.rand(n, w_box.dim, generator=gen, dtype=torch.float64)))


@pytest.mark.parametrize("name", DOMAINS)
def test_every_image_lies_in_the_domain_and_the_inverse_returns_the_coordinates(name) -> None:
    domain = DOMAINS[name]()
    chart = domain.chart()
    gen = torch.Generator().manual_seed(3)
    unit = torch.rand(400, chart.dim, generator=gen, dtype=torch.float64)
    unit[:100] = (unit[:100] < 0.5).to(torch.float64)  # corners too
    theta = chart.from_unit(unit)
    x, x_star = chart.to_states(theta)
    assert bool(domain.contains(x, x_star, *_inputs(domain, 400, gen)).all())
    back = chart.from_states(x, x_star)
    x2, x_star2 = chart.to_states(back)  # float64 Euler round trip: rounding only
    assert torch.allclose(x2, x, rtol=0, atol=1e-12)
    assert torch.allclose(x_star2, x_star, rtol=0, atol=1e-12)
    if name != "quadrotor_default":  # a yaw box of [-pi, pi] names one rotation twice
        assert torch.allclose(back, theta, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ["quadrotor_narrow", "box"])
def test_a_point_pushed_out_of_the_box_leaves_the_domain(name: str) -> None:
    domain = DOMAINS[name]()
    chart = domain.chart()
    gen = torch.Generator().manual_seed(5)
    theta = chart.from_unit(torch.rand(1, chart.dim, generator=gen, dtype=torch.float64))
    u, w = _inputs(domain, 1, gen)
    width = chart.upper - chart.lower
    for i in range(chart.dim):
        for sign, edge in ((1.0, chart.upper), (-1.0, chart.lower)):
            pushed = theta.clone()
            pushed[0, i] = edge[i] + sign * max(0.01 * float(width[i]), 1e-3)
            assert not bool(domain.contains(*chart.to_states(pushed), u, w)), chart.names[i]


def test_chart_map_is_differentiable() -> None:
    chart = _narrow_quadrotor().chart()
    theta = chart.from_unit(torch.full((2, chart.dim), 0.3, dtype=torch.float64))
    assert torch.autograd.gradcheck(lambda t: torch.cat(chart.to_states(t), 1), (
        theta.requires_grad_(True),))


def test_chart_refuses_bad_shapes_and_empty_boxes() -> None:
    chart = default_domain().chart()
    with pytest.raises(InputError, match=r"\(B, 18\)"):
        chart.to_states(torch.zeros(3, 17, dtype=torch.float64))
    with pytest.raises(InputError, match="empty"):
        DomainChart(("a",), torch.ones(1, dtype=torch.float64),
                    torch.zeros(1, dtype=torch.float64), lambda t: (t, t))
    with pytest.raises(InputError, match="no inverse"):
        DomainChart(("a",), torch.zeros(1, dtype=torch.float64),
                    torch.ones(1, dtype=torch.float64), lambda t: (t, t)).from_states(
            torch.zeros(1, 1), torch.zeros(1, 1))
    assert math.isclose(float(chart.clamp(chart.upper[None] + 1)[0, 0]), float(chart.upper[0]))
