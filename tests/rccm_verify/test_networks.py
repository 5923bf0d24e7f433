"""Tests of rccm_verify.networks against independent numpy evaluations of the formulas."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rccm_verify.systems.quadrotor.domain import default_domain
from rccm_verify.errors import ConfigError, InputError
from rccm_verify.networks import (
    MLP,
    Controller,
    DualMetric,
    MLPSpec,
    default_quadrotor_specs,
    select_inputs,
)
from rccm_verify.systems.base import make_system

# numpy and torch evaluate the same float64 products and tanh; differences are summation-order
# round-off of ~1e-15 relative to entries of size <= ~1e2 here; 1e-11 leaves wide margin.
F64_TOL = 1e-11


def _randomize(module: torch.nn.Module, std: float, seed: int) -> None:
    """Random parameters (biases included) so that nothing is zero by accident."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(std * torch.randn(p.shape, generator=gen, dtype=p.dtype))


def _np_mlp(net: MLP, z: np.ndarray) -> np.ndarray:
    """Independent evaluation: tanh layers, affine last layer, row-major reshape by index."""
    params = [(l.weight.detach().numpy(), None if l.bias is None else l.bias.detach().numpy())
              for l in net.layers]
    h = z
    for k, (W, b) in enumerate(params):
        h = h @ W.T + (0.0 if b is None else b)
        if k < len(params) - 1:
            h = np.tanh(h)
    rows, cols = net.spec.out_rows, net.spec.out_cols
    out = np.empty((z.shape[0], rows, cols))
    for i in range(rows):
        for j in range(cols):
            out[:, i, j] = h[:, i * cols + j]
    return out


def _np_eps(x: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """eps = [p - p*, v - v*, 0.5 vee(R*^T R - R^T R*)], vee(S) = (S21, S02, S10)."""
    R, Rs = x[:, 6:].reshape(-1, 3, 3), xs[:, 6:].reshape(-1, 3, 3)
    A = np.einsum("bji,bjk->bik", Rs, R)
    S = 0.5 * (A - np.transpose(A, (0, 2, 1)))
    return np.concatenate([x[:, :6] - xs[:, :6], np.stack([S[:, 2, 1], S[:, 0, 2], S[:, 1, 0]], 1)], 1)


@pytest.fixture(scope="module")
def quad():
    return make_system("quadrotor", {})


@pytest.fixture(scope="module")
def points():
    return default_domain().sample(64, torch.Generator().manual_seed(11))


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"in_indices": ()}, "in_indices"),
        ({"in_indices": (0, -1)}, "in_indices"),
        ({"in_indices": (1, 1)}, "repeated"),
        ({"hidden": (128, 0)}, "hidden"),
        ({"out_rows": 0}, "out_rows"),
        ({"out_cols": 2.0}, "out_cols"),
        ({"activation": "gelu"}, "activation"),
        ({"paired": 1}, "paired"),
    ],
)
def test_spec_validation_names_the_field(kwargs: dict, needle: str) -> None:
    base = {"in_indices": (0, 1), "hidden": (4,), "out_rows": 2, "out_cols": 3}
    with pytest.raises(ConfigError, match=needle):
        MLPSpec(**{**base, **kwargs})


def test_spec_dict_round_trip_and_unknown_key() -> None:
    spec = MLPSpec((3, 5, 4), (7, 2), 2, 3, out_bias=False, activation="relu", paired=True)
    data = spec.to_dict()
    assert data["in_indices"] == [3, 5, 4] and data["hidden"] == [7, 2]
    assert MLPSpec.from_dict(data) == spec
    with pytest.raises(ConfigError, match="'metric.width'"):
        MLPSpec.from_dict({**data, "width": 3}, where="metric")
    with pytest.raises(ConfigError, match="metric.hidden"):
        MLPSpec.from_dict({**data, "hidden": [7, "a"]}, where="metric")


@pytest.mark.parametrize("hidden", [(16, 8), (128,), ()])
@pytest.mark.parametrize("out_bias", [True, False])
def test_mlp_matches_numpy(hidden: tuple, out_bias: bool) -> None:
    spec = MLPSpec((0, 1, 2, 3), hidden, 3, 5, out_bias=out_bias)
    net = MLP(spec).double()
    _randomize(net, 0.7, seed=1)
    assert len(net.layers) == len(hidden) + 1
    assert (net.layers[-1].bias is None) == (not out_bias)
    keys = {f"layers.{k}.weight" for k in range(len(hidden) + 1)}
    keys |= {f"layers.{k}.bias" for k in range(len(hidden) + (1 if out_bias else 0))}
    assert set(net.state_dict()) == keys
    z = torch.randn(9, 4, dtype=torch.float64)
    out = net(z)
    assert out.shape == (9, 3, 5)
    np.testing.assert_allclose(out.detach().numpy(), _np_mlp(net, z.numpy()), rtol=0, atol=F64_TOL)
    with pytest.raises(InputError, match="MLP expects"):
        net(z[:, :3])


def test_select_inputs_order_and_pairing() -> None:
    x = torch.arange(20.0).reshape(2, 10)
    xs = -x
    spec = MLPSpec((7, 2, 3), (), 1, 1, paired=True)
    got = select_inputs(spec, x, xs)
    assert torch.equal(got, torch.cat([x[:, [7, 2, 3]], xs[:, [7, 2, 3]]], 1))
    contiguous = MLPSpec(tuple(range(3, 8)), (), 1, 1)
    assert torch.equal(select_inputs(contiguous, x), x[:, 3:8])
    with pytest.raises(InputError, match="x_star"):
        select_inputs(spec, x)
    with pytest.raises(InputError, match="states"):
        select_inputs(MLPSpec((12,), (), 1, 1), x)


def test_default_quadrotor_specs_match_the_system(quad) -> None:
    specs = default_quadrotor_specs()
    n, q, m = quad.n, quad.q, quad.m
    assert specs.metric.in_indices == tuple(range(3, 15)) and not specs.metric.paired
    assert (specs.metric.out_rows, specs.metric.out_cols) == (q, q)
    assert (specs.k1.out_rows, specs.k1.out_cols) == (m, 3 * n)
    assert (specs.k2.out_rows, specs.k2.out_cols) == (3 * n, q)
    assert specs.k1.paired and specs.k2.paired and specs.k1.in_features == 24
    assert all(s.hidden == (128, 128) for s in specs)
    assert default_quadrotor_specs((128,)).k2.hidden == (128,)


@pytest.mark.parametrize("hidden", [(128, 128), (128,)])
def test_metric_formula_symmetry_and_lower_bound(quad, points, hidden: tuple) -> None:
    spec = default_quadrotor_specs(hidden).metric
    metric = DualMetric(spec, quad.q, 10.0).double()
    _randomize(metric, 0.5, seed=2)
    x = points.x
    W = metric(x).detach()
    theta = _np_mlp(metric.theta, x[:, 3:15].numpy())
    expected = np.einsum("bki,bkj->bij", theta, theta) + 0.1 * np.eye(9)
    np.testing.assert_allclose(W.numpy(), expected, rtol=1e-12, atol=F64_TOL)
    assert torch.equal(W, W.mT)
    # eigenvalues of Theta^T Theta are >= 0 exactly; eigvalsh's backward error is ~1e-15 ||W||
    eig = torch.linalg.eigvalsh(W)
    assert torch.all(eig >= 0.1 - 1e-13 * eig.abs().amax(-1, keepdim=True))
    assert eig.amax() > 1.0  # the random Theta is far from zero: the bound is not trivially met
    shifted = x.clone()
    shifted[:, :3] += 100.0  # translation invariance: W ignores position
    assert torch.equal(metric(shifted), metric(x))


def test_metric_rejects_bad_shapes() -> None:
    with pytest.raises(ConfigError, match="9 x 9"):
        DualMetric(MLPSpec((0,), (), 9, 8), 9, 10.0)
    with pytest.raises(ConfigError, match="paired"):
        DualMetric(MLPSpec((0,), (), 9, 9, paired=True), 9, 10.0)
    with pytest.raises(ConfigError, match="m_up"):
        DualMetric(MLPSpec((0,), (), 9, 9), 9, 0.0)


def _controller(quad, hidden=(128, 128), dtype=torch.float64, std=0.5, seed=3) -> Controller:
    specs = default_quadrotor_specs(hidden)
    ctrl = Controller(specs.k1, specs.k2, quad).to(dtype)
    _randomize(ctrl, std, seed)
    return ctrl


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("std", [0.1, 3.0])
def test_controller_is_zero_at_the_reference(quad, points, dtype, std: float) -> None:
    ctrl = _controller(quad, dtype=dtype, std=std, seed=int(10 * std))
    x = points.x.to(dtype)
    u_star = points.u_star.to(dtype)
    u = ctrl(x, x, u_star)
    assert torch.equal(u, u_star)  # exactly, for every parameter value
    assert not torch.equal(ctrl(x, points.x_star.to(dtype), u_star), u_star)  # not trivially zero


@pytest.mark.parametrize("hidden", [(128, 128), (128,)])
def test_controller_matches_numpy(quad, points, hidden: tuple) -> None:
    ctrl = _controller(quad, hidden)
    x, xs, us = points.x, points.x_star, points.u_star
    u = ctrl(x, xs, us).detach().numpy()
    q_in = np.concatenate([x[:, 3:15].numpy(), xs[:, 3:15].numpy()], 1)
    K1 = _np_mlp(ctrl.k1, q_in)
    K2 = _np_mlp(ctrl.k2, q_in)
    e = _np_eps(x.numpy(), xs.numpy())
    expected = np.einsum("bmh,bh->bm", K1, np.tanh(np.einsum("bhq,bq->bh", K2, e))) + us.numpy()
    np.testing.assert_allclose(u, expected, rtol=0, atol=F64_TOL)
    K1t, K2t = ctrl.gains(x, xs)
    assert K1t.shape == (64, 4, 45) and K2t.shape == (64, 45, 9) and ctrl.hidden_dim == 45


def test_controller_rejects_mismatched_specs(quad) -> None:
    specs = default_quadrotor_specs((8,))
    with pytest.raises(ConfigError, match="m = 4 rows"):
        Controller(specs.k2, specs.k2, quad)
    with pytest.raises(ConfigError, match="must equal K2 rows"):
        Controller(MLPSpec(specs.k1.in_indices, (8,), 4, 44, paired=True), specs.k2, quad)
    with pytest.raises(ConfigError, match="state dimension"):
        Controller(MLPSpec((15,), (8,), 4, 45), specs.k2, quad)
    ctrl = Controller(specs.k1, specs.k2, quad).double()
    x = torch.zeros(2, 15, dtype=torch.float64)
    with pytest.raises(InputError, match="u_star"):
        ctrl(x, x, torch.zeros(2, 3, dtype=torch.float64))


def test_networks_work_with_forward_mode(quad, points) -> None:
    """torch.func.jvp of W and u along a direction equals a central difference (float64)."""
    specs = default_quadrotor_specs((32, 32))
    metric = DualMetric(specs.metric, 9, 10.0).double()
    ctrl = _controller(quad, (32, 32))
    _randomize(metric, 0.5, seed=5)
    x, xs, us = points.x, points.x_star, points.u_star
    d = torch.randn_like(x)
    h = 1e-6  # central difference error ~h^2 * |third derivative| ~1e-11, round-off ~1e-16/h
    for fn in (metric, lambda z: ctrl(z, xs, us)):
        _, tangent = torch.func.jvp(fn, (x,), (d,))
        fd = (fn(x + h * d) - fn(x - h * d)) / (2 * h)
        torch.testing.assert_close(tangent, fd, rtol=1e-6, atol=1e-7)


# --------------------------------------------------------------------------------------------
# Analytic derivatives (what rccm_verify.conditions.lmi uses) against torch.func forward/reverse mode
# --------------------------------------------------------------------------------------------
# Same float64 products summed in another order: ~1e-15 relative on entries of size <= ~1e2.
AD_TOL = 1e-12


def _jvps(fn, x: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """`(B, r, *out)`: torch.func.jvp of `fn` at `x (B, k)` along each `dirs[:, j] (B, k)`."""
    return torch.stack([torch.func.jvp(fn, (x,), (dirs[:, j],))[1] for j in range(dirs.shape[1])], 1)


@pytest.mark.parametrize("activation", ["tanh", "relu", "softplus"])
@pytest.mark.parametrize("hidden", [(), (7,), (8, 6)])
def test_mlp_forward_and_jvp_and_pullback_match_autodiff(activation: str, hidden: tuple) -> None:
    spec = MLPSpec((0, 1, 2, 3, 4), hidden, 3, 2, activation=activation, paired=True)
    net = MLP(spec).double()
    _randomize(net, 0.7, seed=21)
    gen = torch.Generator().manual_seed(22)
    z = torch.randn(6, 10, generator=gen, dtype=torch.float64)
    dz = torch.randn(6, 4, 5, generator=gen, dtype=torch.float64)  # the first 5 inputs only
    out, dout = net.forward_and_jvp(z, dz)
    padded = torch.nn.functional.pad(dz, (0, 5))
    torch.testing.assert_close(out, net(z), rtol=0, atol=AD_TOL)
    torch.testing.assert_close(dout, _jvps(net, z, padded), rtol=0, atol=AD_TOL)
    assert float(dout.detach().abs().amax()) > 1e-3
    # reverse mode: g dh/dz for 3 cotangent rows against torch.func.vjp of the last hidden layer
    h, pullback = net.hidden_and_pullback(z)
    g = torch.randn(6, 3, h.shape[1], generator=gen, dtype=torch.float64)
    _, vjp_fn = torch.func.vjp(lambda y: net.hidden_and_pullback(y)[0], z)
    ref = torch.stack([vjp_fn(g[:, i])[0] for i in range(3)], 1)
    torch.testing.assert_close(pullback(g), ref, rtol=0, atol=AD_TOL)


def test_metric_forward_and_jvp_matches_jvp(quad, points) -> None:
    """Non-contiguous inputs; directions with and without components on them."""
    metric = DualMetric(MLPSpec((3, 7, 5, 14, 10), (16, 16), 9, 9), 9, 10.0).double()
    _randomize(metric, 0.5, seed=23)
    x = points.x[:8]
    gen = torch.Generator().manual_seed(24)
    dirs = torch.randn(8, 4, 15, generator=gen, dtype=torch.float64)
    dirs[:, 0, 3:] = 0.0  # position only: W does not move
    W, dW = metric.forward_and_jvp(x, dirs)
    ref = _jvps(metric, x, dirs)
    torch.testing.assert_close(W, metric(x), rtol=0, atol=AD_TOL)
    torch.testing.assert_close(dW, ref, rtol=0, atol=AD_TOL)
    dW = dW.detach()
    assert torch.equal(dW, dW.transpose(-1, -2)) and float(dW[:, 1:].abs().amax()) > 1e-3
    assert float(dW[:, 0].abs().amax()) == 0.0


@pytest.mark.parametrize("hidden", [(16, 16), ()])
def test_controller_forward_and_jvp_matches_jvp(quad, points, hidden: tuple) -> None:
    """K1 and K2 read different, non-contiguous entries; every direction and all at once."""
    k1 = MLPSpec((4, 3, 9, 12), hidden, 4, 5, paired=True)
    k2 = MLPSpec(tuple(range(15)), hidden, 5, 9, paired=True)
    ctrl = Controller(k1, k2, quad).double()
    _randomize(ctrl, 0.5, seed=25)
    x, xs, us = points.x[:8], points.x_star[:8], points.u_star[:8]
    gen = torch.Generator().manual_seed(26)
    dirs = torch.cat([torch.eye(15, dtype=torch.float64).expand(8, 15, 15),
                      torch.randn(8, 2, 15, generator=gen, dtype=torch.float64)], 1)
    u, du = ctrl.forward_and_jvp(x, xs, us, dirs)
    ref = _jvps(lambda y: ctrl(y, xs, us), x, dirs)  # (B, r, m)
    torch.testing.assert_close(u, ctrl(x, xs, us), rtol=0, atol=AD_TOL)
    torch.testing.assert_close(du, ref.transpose(1, 2), rtol=0, atol=AD_TOL)
    assert float(du.detach().abs().amax()) > 1e-3
    with pytest.raises(InputError, match="u_star"):
        ctrl.forward_and_jvp(x, xs, us[:, :3], dirs)
