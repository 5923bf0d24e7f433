"""The `Domain` protocol, its two implementations and the per-system domain registry."""

from __future__ import annotations

import math

import pytest
import torch

import rccm_verify.systems.base as system_registry
from rccm_verify.systems.box_domain import BoxDomain
from rccm_verify.systems.quadrotor.domain import Box, QuadrotorDomain, default_domain
from rccm_verify.systems.domain import (
    Domain,
    check_domain_fits,
    domain_from_dict,
    domain_to_dict,
    domain_type,
    domain_type_of_kind,
    register_domain,
    registered_domain_kinds,
)
from rccm_verify.errors import ConfigError
from rccm_verify.systems.linear import LinearSystem
from rccm_verify.systems.quadrotor.dynamics import Quadrotor
from rccm_verify.lie.so3 import from_euler

PROTOCOL_METHODS = ("sample", "contains", "input_boxes", "units", "to_dict", "from_dict")


def _box_domain(n: int = 2) -> BoxDomain:
    return BoxDomain(x_star=Box((-1.0,) * n, (1.0,) * n), err=Box((-0.1,) * n, (0.2,) * n),
                     u_star=Box((0.0,), (1.0,)), w=Box((-0.5,), (0.5,)))


def _linear(n: int = 2) -> LinearSystem:
    A = [[0.0] * n for _ in range(n)]
    B = [[0.0]] * (n - 1) + [[1.0]]
    return LinearSystem(A, B, B, [[1.0] + [0.0] * (n - 1)], [[0.0]])


def test_quadrotor_domain_satisfies_the_protocol_with_documented_shapes() -> None:
    dom = default_domain()
    assert isinstance(dom, Domain) and dom.kind == "quadrotor"
    for name in PROTOCOL_METHODS:
        assert callable(getattr(dom, name)), name
    s = dom.sample(7, torch.Generator().manual_seed(0), torch.float64)
    assert [tuple(t.shape) for t in s] == [(7, 15), (7, 15), (7, 4), (7, 6)]
    assert all(t.dtype == torch.float64 for t in s)
    inside = dom.contains(*s)
    assert inside.shape == (7,) and inside.dtype == torch.bool and bool(inside.all())
    u_box, w_box = dom.input_boxes()
    assert (u_box, w_box) == (dom.u_star, dom.w) and (u_box.dim, w_box.dim) == (4, 6)
    assert set(dom.units()) == set(dom.to_dict()) and all(dom.units().values())


def test_quadrotor_contains_rejects_a_point_outside_one_box() -> None:
    dom = default_domain()
    s = dom.sample(4, torch.Generator().manual_seed(1))
    w = s.w.clone()
    w[2, 0] = dom.w.high[0] + 1e-3  # just beyond the widened box (tol 1e-9)
    assert dom.contains(s.x, s.x_star, s.u_star, w).tolist() == [True, True, False, True]


@pytest.mark.parametrize("make", [default_domain, _box_domain])
def test_to_dict_from_dict_round_trip_with_and_without_kind(make) -> None:
    dom = make()
    cls = type(dom)
    assert "kind" not in dom.to_dict()
    assert cls.from_dict(dom.to_dict()) == dom
    assert cls.from_dict({"kind": cls.kind, **dom.to_dict()}) == dom
    stored = domain_to_dict(dom)
    assert stored["kind"] == cls.kind
    system = {QuadrotorDomain: "quadrotor", BoxDomain: "linear"}[cls]
    assert domain_from_dict(stored, system=system) == dom
    assert domain_from_dict(dom.to_dict(), system=system) == dom


def test_from_dict_refuses_another_kind_naming_the_key() -> None:
    with pytest.raises(ConfigError, match=r"domain\.kind: expected 'quadrotor', got 'box'"):
        QuadrotorDomain.from_dict({"kind": "box", **default_domain().to_dict()}, where="domain")


def test_box_domain_samples_lie_in_their_boxes() -> None:
    dom = _box_domain(3)
    assert isinstance(dom, Domain)
    s = dom.sample(200, torch.Generator().manual_seed(2), torch.float32)
    assert [tuple(t.shape) for t in s] == [(200, 3), (200, 3), (200, 1), (200, 1)]
    err = s.x - s.x_star
    assert float(err.min()) >= -0.1 - 1e-6 and float(err.max()) <= 0.2 + 1e-6
    assert float(s.x_star.abs().max()) <= 1.0 and float(s.w.abs().max()) <= 0.5
    assert bool(dom.contains(*(t.double() for t in s)).all())
    outside = s.x.double().clone()
    outside[0, 1] = s.x_star[0, 1].double() + 0.25
    assert dom.contains(outside, *(t.double() for t in s[1:])).tolist()[:2] == [False, True]
    with pytest.raises(ConfigError, match="err: expected 3 entries"):
        BoxDomain(x_star=dom.x_star, err=Box((0.0,), (0.0,)), u_star=dom.u_star, w=dom.w)


def test_box_domain_samples_match_the_uniform_draw() -> None:
    """Independent recomputation: x* and err are the first 2 n columns of one float64 draw."""
    dom = _box_domain(2)
    s = dom.sample(5, torch.Generator().manual_seed(4))
    unit = torch.rand(5, 6, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    x_star = -1.0 + 2.0 * unit[:, :2]
    err = -0.1 + 0.3 * unit[:, 2:4]
    torch.testing.assert_close(s.x_star, x_star, rtol=0, atol=1e-15)
    torch.testing.assert_close(s.x, x_star + err, rtol=0, atol=1e-15)


def test_registry_maps_each_system_to_its_domain_type() -> None:
    assert domain_type("quadrotor") is QuadrotorDomain
    assert domain_type("linear") is BoxDomain
    assert registered_domain_kinds() == ("box", "pvtol", "quadrotor")
    assert domain_type_of_kind("box") is BoxDomain
    register_domain("quadrotor", QuadrotorDomain)  # the same class again is a no-op
    with pytest.raises(ValueError, match="already has domain type"):
        register_domain("quadrotor", BoxDomain)


def test_registry_errors_list_the_registered_names(monkeypatch) -> None:
    with pytest.raises(ConfigError, match=r"unknown system 'glider' \(registered: linear, "
                                          r"pvtol, quadrotor\)"):
        domain_type("glider")
    with pytest.raises(ConfigError, match=r"unknown domain kind 'disc' \(registered: box, "
                                          r"pvtol, quadrotor\)"):
        domain_from_dict({"kind": "disc"}, system="quadrotor")
    with pytest.raises(ConfigError, match="a 'box' domain does not fit system 'quadrotor' "
                                          r"\(its domain kind is 'quadrotor'\)"):
        domain_from_dict(domain_to_dict(_box_domain()), system="quadrotor")
    monkeypatch.setitem(system_registry._REGISTRY, "bare", lambda params: None)
    with pytest.raises(ConfigError, match="no domain type registered for system 'bare'"):
        domain_type("bare")


def test_domain_must_fit_the_system_dimensions() -> None:
    check_domain_fits(default_domain(), Quadrotor())
    check_domain_fits(_box_domain(2), _linear(2))
    with pytest.raises(ConfigError, match=r"widths \(2, 2, 1, 1\).*needs \(3, 3, 1, 1\)"):
        check_domain_fits(_box_domain(2), _linear(3))


def test_quadrotor_samples_rotations_from_the_euler_boxes() -> None:
    """The reference rotation of a sample is the Euler map of a point of the ref_rpy box."""
    dom = QuadrotorDomain(**{**default_domain().boxes(), "ref_rpy": Box((0.2, 0.0, 0.0),
                                                                        (0.2, 0.0, 0.0))})
    s = dom.sample(3, torch.Generator().manual_seed(5))
    expected = from_euler(torch.tensor([[0.2, 0.0, 0.0]], dtype=torch.float64)).reshape(1, 9)
    torch.testing.assert_close(s.x_star[:, 6:], expected.expand(3, 9), rtol=0, atol=1e-15)
    assert math.isclose(float(s.x_star[0, 10]), math.cos(0.2), abs_tol=1e-15)
