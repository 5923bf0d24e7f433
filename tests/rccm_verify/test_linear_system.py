"""LinearSystem: the interface identities (B = S E, E_perp^T E = 0, P_S^T S = I), the dynamics
and output against direct formulas and autograd, the registry round trip, and bad parameters."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rccm_verify.errors import ConfigError
from rccm_verify.systems.linear import LinearSystem
from rccm_verify.systems.base import StateError, SystemParamsError, make_system

# Every identity below is a handful of float64 products of O(1) numbers: 1e-13 leaves ~100 ulp.
TOL64 = 1e-13
N, M, P, L = 5, 2, 3, 4


def _matrices(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "A": rng.normal(size=(N, N)), "B": rng.normal(size=(N, M)), "Bw": rng.normal(size=(N, P)),
        "C": rng.normal(size=(L, N)), "D": rng.normal(size=(L, M)),
    }


@pytest.fixture
def system() -> LinearSystem:
    return LinearSystem(**_matrices())


def test_dimensions_and_shapes(system: LinearSystem) -> None:
    dims = (system.name, system.n, system.q, system.m, system.p, system.l)
    assert dims == ("linear", N, N, M, P, L)
    x, u = torch.randn(7, N), torch.randn(7, M)
    shapes = {
        "f": (system.f(x), (7, N)), "B": (system.B(x), (7, N, M)),
        "B_w": (system.B_w(x), (7, N, P)),
        "g": (system.g(x, u), (7, L)), "C": (system.C(x, u), (7, L, N)),
        "D": (system.D(x, u), (7, L, M)), "S": (system.S(x), (7, N, N)),
        "P_S": (system.P_S(x), (7, N, N)), "E": (system.E(x), (7, N, M)),
        "E_w": (system.E_w(x), (7, N, P)), "E_perp": (system.E_perp(x), (7, N, N - M)),
        "h": (system.h(x), (7, 0)),
    }
    for name, (value, shape) in shapes.items():
        assert tuple(value.shape) == shape, name


def test_dynamics_match_numpy(system: LinearSystem) -> None:
    mats = _matrices()
    x, u, w = torch.randn(6, N), torch.randn(6, M), torch.randn(6, P)
    expected = x.numpy() @ mats["A"].T + u.numpy() @ mats["B"].T + w.numpy() @ mats["Bw"].T
    assert np.allclose(system.xdot(x, u, w).numpy(), expected, rtol=0, atol=TOL64)
    z = x.numpy() @ mats["C"].T + u.numpy() @ mats["D"].T
    assert np.allclose(system.g(x, u).numpy(), z, rtol=0, atol=TOL64)


def test_output_jacobians_match_autograd(system: LinearSystem) -> None:
    x, u = torch.randn(3, N), torch.randn(3, M)
    jx = torch.func.vmap(torch.func.jacrev(lambda a, b: system.g(a[None], b[None])[0]))(x, u)
    ju = torch.func.vmap(torch.func.jacrev(lambda b, a: system.g(a[None], b[None])[0]))(u, x)
    assert torch.allclose(jx, system.C(x, u), rtol=0, atol=TOL64)
    assert torch.allclose(ju, system.D(x, u), rtol=0, atol=TOL64)


def test_tangent_structure(system: LinearSystem) -> None:
    x = torch.randn(4, N)
    S, E, Ep = system.S(x), system.E(x), system.E_perp(x)
    assert torch.equal(system.B(x), S @ E)
    assert torch.equal(system.B_w(x), S @ system.E_w(x))
    eye = torch.eye(N).expand(4, N, N)
    assert torch.allclose(system.P_S(x).transpose(1, 2) @ S, eye, rtol=0, atol=TOL64)
    assert torch.allclose(Ep.transpose(1, 2) @ E, torch.zeros(4, N - M, M), rtol=0, atol=TOL64)
    assert torch.allclose(Ep.transpose(1, 2) @ Ep, torch.eye(N - M).expand(4, -1, -1),
                          rtol=0, atol=TOL64)
    # E_perp spans the whole left null space: [E, E_perp] is square and invertible.
    assert torch.linalg.matrix_rank(torch.cat([E, Ep], dim=2)).eq(N).all()


def test_error_projection_and_constraint(system: LinearSystem) -> None:
    x, xs = torch.randn(5, N), torch.randn(5, N)
    assert torch.equal(system.eps(x, x), torch.zeros(5, N))
    assert torch.equal(system.eps(x, xs), x - xs)
    assert torch.equal(system.project(x), x)
    system.check_state(x)  # R^n has no constraint: any finite state is valid


def test_dtype_is_preserved(system: LinearSystem) -> None:
    x = torch.randn(2, N, dtype=torch.float32)
    for value in (system.f(x), system.B(x), system.S(x), system.E_perp(x), system.h(x)):
        assert value.dtype == torch.float32


def test_registry_round_trip(system: LinearSystem) -> None:
    rebuilt = make_system("linear", system.params_dict())
    assert isinstance(rebuilt, LinearSystem)
    x, u, w = torch.randn(3, N), torch.randn(3, M), torch.randn(3, P)
    assert torch.equal(rebuilt.xdot(x, u, w), system.xdot(x, u, w))
    assert torch.equal(rebuilt.g(x, u), system.g(x, u))


@pytest.mark.parametrize(
    "change, fragment",
    [
        ({"A": np.ones((N, N + 1))}, "LinearSystem.A must have shape"),
        ({"D": np.ones((L, M + 1))}, "LinearSystem.D must have shape"),
        ({"C": np.ones(N)}, "LinearSystem.C must be a matrix"),
        ({"B": np.full((N, M), np.nan)}, "LinearSystem.B has non-finite"),
        ({"B": np.ones((N, M))}, "full column rank"),
        ({"B": np.ones((N, N)), "D": np.ones((L, N))}, "0 < m < n"),
        ({"Bw": "abc"}, "LinearSystem.Bw is not a numeric matrix"),
    ],
)
def test_bad_parameters_raise(change: dict, fragment: str) -> None:
    mats = {**_matrices(), **change}
    with pytest.raises(SystemParamsError, match=fragment) as info:
        LinearSystem(**mats)
    assert isinstance(info.value, ValueError) and isinstance(info.value, ConfigError)


def test_registry_rejects_unknown_and_missing_keys() -> None:
    with pytest.raises(SystemParamsError, match="unknown linear-system parameter 'Q'"):
        make_system("linear", {**_matrices(), "Q": 1})
    mats = _matrices()
    del mats["Bw"]
    with pytest.raises(SystemParamsError, match="needs parameter 'Bw'"):
        make_system("linear", mats)


def test_check_state_rejects_bad_rows(system: LinearSystem) -> None:
    x = torch.randn(4, N)
    x[2, 1] = float("inf")
    with pytest.raises(StateError, match="rows 2"):
        system.check_state(x)
    with pytest.raises(StateError, match=r"shape \(B, 5\)"):
        system.check_state(torch.randn(4, N + 1))
