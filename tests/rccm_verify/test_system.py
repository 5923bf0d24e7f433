"""Tests of the abstract ControlAffineSystem defaults and the system registry.

A toy system on the plane {x_2 = 0} in R^3 with a state-dependent, non-orthonormal tangent
basis exercises the defaults: P_S against numpy's pseudo-inverse, xdot against a hand sum,
check_state against hand-picked bad rows.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from rccm_verify.systems import base as system_mod
from rccm_verify.errors import ConfigError, InputError
from rccm_verify.systems.quadrotor.dynamics import Quadrotor
from rccm_verify.systems.base import (
    ControlAffineSystem,
    StateError,
    SystemParamsError,
    make_system,
    register_system,
    registered_systems,
)


class PlaneToy(ControlAffineSystem):
    """n = 3, q = 2, m = 1, p = 1, l = 2; manifold x_2 = 0."""

    name = "plane_toy"
    n, q, m, p, l = 3, 2, 1, 1, 2  # noqa: E741

    def __init__(self, k: float = 1.0) -> None:
        self.k = k

    def S(self, x: torch.Tensor) -> torch.Tensor:
        a = 1.0 + x[:, 0] ** 2
        z, o = torch.zeros_like(a), torch.ones_like(a)
        rows = (torch.stack((a, o), -1), torch.stack((z, 2 * o), -1), torch.stack((z, z), -1))
        return torch.stack(rows, -2)

    def E(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack((torch.ones_like(x[:, 0]), x[:, 1]), -1)[..., None]

    def E_w(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack((torch.zeros_like(x[:, 0]), torch.ones_like(x[:, 0])), -1)[..., None]

    def E_perp(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack((-x[:, 1], torch.ones_like(x[:, 0])), -1)[..., None]

    def f(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack((-self.k * x[:, 0], torch.sin(x[:, 1]), torch.zeros_like(x[:, 0])), -1)

    def B(self, x: torch.Tensor) -> torch.Tensor:
        return self.S(x) @ self.E(x)

    def B_w(self, x: torch.Tensor) -> torch.Tensor:
        return self.S(x) @ self.E_w(x)

    def g(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return torch.cat((x[:, :1], u), -1)

    def C(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return torch.cat((torch.eye(1, 3).expand(len(x), 1, 3), torch.zeros(len(x), 1, 3)), -2)

    def D(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return torch.tensor([[0.0], [1.0]]).expand(len(x), 2, 1)

    def h(self, x: torch.Tensor) -> torch.Tensor:
        return x[:, 2:3]

    def eps(self, x: torch.Tensor, x_star: torch.Tensor) -> torch.Tensor:
        return (x - x_star)[:, :2]

    def project(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat((x[:, :2], torch.zeros_like(x[:, 2:])), -1)

    def params_dict(self) -> dict[str, Any]:
        return {"k": self.k}


def test_abstract_class_cannot_be_instantiated() -> None:
    with pytest.raises(TypeError):
        ControlAffineSystem()  # type: ignore[abstract]


def test_default_P_S_is_the_pseudo_inverse_transpose() -> None:
    toy = PlaneToy()
    x = torch.randn(8, 3)
    P = toy.P_S(x)
    for i in range(len(x)):
        ref = np.linalg.pinv(toy.S(x)[i].numpy()).T  # SVD-based, independent of the Cholesky solve
        # cond(S) <= ~50 for |x_0| < 3: pinv and Cholesky agree to ~cond^2 eps ~ 1e-12
        torch.testing.assert_close(P[i], torch.from_numpy(ref), rtol=0, atol=1e-11)
    torch.testing.assert_close(P.mT @ toy.S(x), torch.eye(2).expand(8, 2, 2), rtol=0, atol=1e-12)


def test_default_P_S_float32_and_gradients() -> None:
    toy = PlaneToy()
    x = torch.randn(4, 3, dtype=torch.float32, requires_grad=True)
    P = toy.P_S(x)
    assert P.dtype == torch.float32
    (grad,) = torch.autograd.grad(P.sum(), x)
    assert bool(torch.isfinite(grad).all())


def test_default_xdot_is_the_control_affine_sum() -> None:
    toy = PlaneToy(k=2.0)
    x, u, w = torch.randn(5, 3), torch.randn(5, 1), torch.randn(5, 1)
    by_hand = toy.f(x) + toy.B(x)[..., 0] * u + toy.B_w(x)[..., 0] * w
    torch.testing.assert_close(toy.xdot(x, u, w), by_hand)
    torch.testing.assert_close(toy.xdot(x, u), toy.f(x) + toy.B(x)[..., 0] * u)


def test_default_field_terms_defer_to_forward_mode() -> None:
    """No closed form by default: system_terms then uses the generic jvp path, bit for bit."""
    from rccm_verify.conditions.terms import _jvp_field_terms, system_terms

    toy = PlaneToy()
    x = torch.cat((torch.randn(5, 2), torch.zeros(5, 1)), -1)
    assert toy.field_terms(x) is None
    terms = system_terms(toy, x, robust=True)
    ref = _jvp_field_terms(toy, x, True, True)
    assert terms.S_fields.shape == (5, 3, 2, 2)
    for got, want in zip((terms.fields, terms.field_jac, terms.S_fields), ref):
        assert torch.equal(got, want)


def test_default_check_state() -> None:
    toy = PlaneToy()
    x = toy.project(torch.randn(6, 3))
    toy.check_state(x)
    bad = x.clone()
    bad[2, 0] = float("inf")
    with pytest.raises(StateError, match=r"non-finite entries in rows 2$"):
        toy.check_state(bad)
    bad = x.clone()
    bad[[1, 4], 2] = 1e-3
    with pytest.raises(ValueError, match=r"off the manifold .* rows 1, 4$") as info:
        toy.check_state(bad)
    assert isinstance(info.value, InputError)
    toy.check_state(bad, tol=1e-2)
    for wrong in (torch.zeros(3), torch.zeros(2, 4), np.zeros((2, 3))):
        with pytest.raises(StateError, match=r"shape \(B, 3\)"):
            toy.check_state(wrong)  # type: ignore[arg-type]


def test_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(system_mod, "_REGISTRY", dict(system_mod._REGISTRY))

    def factory(params: dict[str, Any]) -> PlaneToy:
        return PlaneToy(**params)

    register_system("plane_toy", factory)
    register_system("plane_toy", factory)  # same factory again: no-op
    with pytest.raises(ValueError, match="already registered"):
        register_system("plane_toy", lambda params: PlaneToy())
    toy = make_system("plane_toy", {"k": 3.0})
    assert isinstance(toy, PlaneToy) and toy.k == 3.0
    assert make_system("plane_toy", toy.params_dict()).k == 3.0
    assert {"plane_toy", "quadrotor"} <= set(registered_systems())


def test_make_system_errors() -> None:
    with pytest.raises(SystemParamsError, match=r"unknown system 'rocket' \(known: .*quadrotor"):
        make_system("rocket", {})
    with pytest.raises(ConfigError, match="must be a mapping"):
        make_system("quadrotor", [("mass", 1.0)])  # type: ignore[arg-type]
    assert isinstance(make_system("quadrotor"), Quadrotor)
