"""Tests of certify.gridding.interval: every enclosure contains the values it encloses.

Members are sampled inside each input set (random points and the extreme corners) and the
operation is applied to them pointwise in float64; the enclosure must contain every result. A
point evaluation in float64 differs from the exact value by a few ulps, far below the enclosures'
own rounding pads only where the enclosure is tight, so exact rational arithmetic (`fractions`)
checks the rounding pads themselves. Tightness tests make sure the enclosures are not trivially
wide (a `[-inf, inf]` answer would pass every containment test).
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from certify.gridding import interval as iv
DT = torch.float64


def _members(x: iv.Interval, n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """`n` members per entry: `(n, *shape)` values and the shared symbols `d (n, K)` used."""
    k = 0 if x.gen is None else x.gen.shape[0]
    d = 2.0 * torch.rand(n, k, generator=gen, dtype=DT) - 1.0
    d[: min(n, 2)] = torch.sign(d[: min(n, 2)])  # corners of the symbol cube
    e = 2.0 * torch.rand(n, *x.shape, generator=gen, dtype=DT) - 1.0
    e[0], e[1] = 1.0, -1.0  # extreme remainders
    y = x.mid + e * x.rad
    if x.gen is not None:
        y = y + torch.einsum("k...,nk->n...", x.gen, d)
    return y, d


def _random_interval(shape: tuple[int, ...], k: int, gen: torch.Generator,
                     scale: float = 0.3) -> iv.Interval:
    mid = torch.randn(*shape, generator=gen, dtype=DT)
    rad = scale * torch.rand(*shape, generator=gen, dtype=DT)
    g = None if k == 0 else scale * torch.randn(k, *shape, generator=gen, dtype=DT) / k
    return iv.Interval(mid, rad, g)


def _members_shared(xs: list[iv.Interval], n: int, gen: torch.Generator) -> list[torch.Tensor]:
    """Members of several intervals drawn with the SAME symbols d (dependency is exercised)."""
    k = next(x.gen.shape[0] for x in xs if x.gen is not None)
    d = 2.0 * torch.rand(n, k, generator=gen, dtype=DT) - 1.0
    d[0], d[1] = 1.0, -1.0
    out = []
    for x in xs:
        e = 2.0 * torch.rand(n, *x.shape, generator=gen, dtype=DT) - 1.0
        out.append(x.mid + e * x.rad + torch.einsum("k...,nk->n...", x.gen, d))
    return out


def _assert_contains(enc: iv.Interval, values: torch.Tensor) -> None:
    assert torch.isfinite(enc.mid).all() and torch.isfinite(enc.radius()).all()
    inside = enc.contains(values)
    assert bool(inside.all()), f"{int((~inside).sum())} values outside the enclosure"


@pytest.mark.parametrize("k", [0, 3])
def test_arithmetic_encloses_sampled_values(k: int) -> None:
    gen = torch.Generator().manual_seed(1)
    a, b = _random_interval((4, 3), k, gen), _random_interval((4, 3), k, gen)
    if k == 0:
        ya, yb = _members(a, 500, gen)[0], _members(b, 500, gen)[0]
    else:
        ya, yb = _members_shared([a, b], 500, gen)
    _assert_contains(iv.add(a, b), ya + yb)
    _assert_contains(iv.sub(a, b), ya - yb)
    _assert_contains(iv.mul(a, b), ya * yb)
    _assert_contains(iv.mul(a, 2.5), ya * 2.5)
    c = torch.randn(3, 5, generator=gen, dtype=DT)
    _assert_contains(iv.matmul(a, c), ya @ c)
    _assert_contains(iv.matmul(iv.transpose(a), b), ya.transpose(-1, -2) @ yb)
    w, bias = torch.randn(6, 3, generator=gen, dtype=DT), torch.randn(6, generator=gen, dtype=DT)
    _assert_contains(iv.linear(a, w, bias), ya @ w.T + bias)


@pytest.mark.parametrize("k", [0, 2])
@pytest.mark.parametrize("name", ["tanh", "dtanh", "sin", "cos"])
def test_unary_functions_enclose_sampled_values(name: str, k: int) -> None:
    gen = torch.Generator().manual_seed(2)
    f = {"tanh": torch.tanh, "dtanh": lambda t: 1 - torch.tanh(t) ** 2,
         "sin": torch.sin, "cos": torch.cos}[name]
    for scale in (0.01, 0.5, 4.0):  # narrow (Taylor branch) to wide (range branch)
        x = _random_interval((200,), k, gen, scale)
        y = _members(x, 300, gen)[0]
        _assert_contains(getattr(iv, name)(x), f(y))


def test_trig_ranges_catch_interior_extrema() -> None:
    lo = torch.tensor([0.0, -0.1, 3.0, -10.0], dtype=DT)
    hi = torch.tensor([math.pi, 0.1, 3.3, 0.0], dtype=DT)
    s, c = iv.sin(iv.Interval.from_bounds(lo, hi)), iv.cos(iv.Interval.from_bounds(lo, hi))
    assert s.upper()[0] >= 1.0 and s.lower()[0] == pytest.approx(0.0, abs=1e-12)
    assert c.upper()[1] >= 1.0 and c.lower()[2] <= -1.0  # cos peaks at 0, troughs at pi
    assert s.lower()[3] <= -1.0 and s.upper()[3] >= 1.0  # width >= 2 pi


def test_narrow_enclosures_are_first_order_tight() -> None:
    # For radius r the exact range of f has radius |f'(m)| r + O(r^2); the enclosure may exceed it
    # only by the second-order remainder and rounding pads (r = 1e-6: relative excess < 1e-4).
    gen = torch.Generator().manual_seed(3)
    m, r = torch.randn(50, generator=gen, dtype=DT), 1e-6
    x = iv.Interval(m, torch.zeros_like(m), torch.full((1, 50), r, dtype=DT))
    for f, df in ((iv.tanh, lambda t: 1 - torch.tanh(t) ** 2), (iv.sin, torch.cos),
                  (iv.cos, lambda t: -torch.sin(t))):
        out = f(x)
        exact = df(m).abs() * r
        assert torch.all(out.radius() <= exact * (1 + 1e-4) + 1e-14)


def test_dependency_cancels_to_first_order() -> None:
    # x - x is exactly 0; with generators the enclosure collapses to rounding level, unlike a
    # plain interval (radius 2 r).
    gen = torch.Generator().manual_seed(4)
    x = _random_interval((10,), 4, gen)
    assert torch.all(iv.sub(x, x).spread() < 1e-15)
    y = iv.sin(x)
    assert torch.all(iv.sub(y, y).spread() < 1e-15)


def _exact_contains(enc: iv.Interval, index: tuple[int, ...], exact: Fraction) -> bool:
    """`|exact - mid| <= rad` in exact rational arithmetic (no outward rounding helps)."""
    mid, rad = Fraction(enc.mid[index].item()), Fraction(enc.radius()[index].item())
    return abs(exact - mid) <= rad


def test_rounding_pads_cover_exact_rational_results() -> None:
    # Point inputs: `mid +- rad` of a float product/sum must contain the EXACT rational result.
    gen = torch.Generator().manual_seed(5)
    a = torch.randn(3, 7, generator=gen, dtype=DT) * 1e3
    b = torch.randn(7, 4, generator=gen, dtype=DT) * 1e-3
    enc = iv.matmul(iv.Interval.point(a), b)
    fa = [[Fraction(v) for v in row] for row in a.tolist()]
    fb = [[Fraction(v) for v in row] for row in b.tolist()]
    for i in range(3):
        for j in range(4):
            assert _exact_contains(enc, (i, j), sum(fa[i][k] * fb[k][j] for k in range(7)))
    x = torch.tensor([0.1, 1e16, 3.0, 0.7], dtype=DT)
    y = torch.tensor([0.2, 1.0, 1.0 / 3.0, 0.1], dtype=DT)
    for op, exact_op in ((iv.add, lambda p, q: p + q), (iv.mul, lambda p, q: p * q)):
        enc = op(iv.Interval.point(x), y)
        for i in range(4):
            exact = exact_op(Fraction(x[i].item()), Fraction(y[i].item()))
            assert _exact_contains(enc, (i,), exact)


def test_rotation_matches_scipy_and_encloses_cells() -> None:
    gen = torch.Generator().manual_seed(6)
    span = torch.tensor([3.0, 1.5, 3.0], dtype=DT)
    rpy = (2 * torch.rand(100, 3, generator=gen, dtype=DT) - 1) * span
    expected = Rotation.from_euler("ZYX", rpy.flip(-1).numpy()).as_matrix()
    np.testing.assert_allclose(iv.rotation_from_euler(rpy).numpy(), expected, rtol=0, atol=1e-14)
    for h in (1e-3, 0.2, 1.0):
        cell = iv.Interval.cell(rpy[:20], torch.full((20, 3), h, dtype=DT))
        enc = iv.rotation_from_euler(cell)
        pts = rpy[:20, None] + h * (2 * torch.rand(20, 200, 3, generator=gen, dtype=DT) - 1)
        _assert_contains(enc[:, None], iv.rotation_from_euler(pts))
        plain = iv.rotation_from_euler(iv.Interval.from_bounds(rpy[:20] - h, rpy[:20] + h))
        _assert_contains(plain[:, None], iv.rotation_from_euler(pts))


def test_mlp_through_intervals_encloses_outputs() -> None:
    gen = torch.Generator().manual_seed(7)
    rand = lambda *shape: torch.randn(*shape, generator=gen, dtype=DT)  # noqa: E731
    layers = [(rand(16, 4), rand(16)), (rand(16, 16) / 4, rand(16)),
              (rand(5, 16) / 4, None)]

    def net(z):
        for w, b in layers[:-1]:
            z = iv.tanh(iv.linear(z, w, b))
        return iv.linear(z, *layers[-1])

    c = torch.randn(30, 4, generator=gen, dtype=DT)
    for h in (1e-3, 0.1):
        enc = net(iv.Interval.cell(c, torch.full((30, 4), h, dtype=DT)))
        pts = c[:, None] + h * (2 * torch.rand(30, 100, 4, generator=gen, dtype=DT) - 1)
        _assert_contains(enc[:, None], net(pts))


def test_norm2_upper_bounds_every_dominated_matrix() -> None:
    gen = torch.Generator().manual_seed(8)
    d = torch.rand(200, 5, 5, generator=gen, dtype=DT)
    d = 0.5 * (d + d.transpose(-1, -2))
    bound = iv.norm2_upper(d)
    signs = torch.sign(torch.randn(200, 50, 5, 5, generator=gen, dtype=DT))
    scale = torch.rand(200, 50, 5, 5, generator=gen, dtype=DT)
    a = signs * scale * d[:, None]
    assert torch.all(torch.linalg.matrix_norm(a, ord=2).amax(dim=1) <= bound)
    # tight: for d itself (nonnegative symmetric) the norm is lambda_max(d)
    np.testing.assert_allclose(bound, torch.linalg.eigvalsh(d)[:, -1], rtol=1e-12)


def test_eig_error_bound_covers_eigensolver_error() -> None:
    # A = Q diag(lam) Q^T with an orthogonal Q from a Householder reflector built in exact-ish
    # arithmetic: the computed eigenvalues of the rounded A differ from lam by the construction's
    # rounding (~1e-15 ||A||) plus the solver's; the bound (~2e-13 ||A||) must cover both.
    gen = torch.Generator().manual_seed(9)
    lam = torch.randn(100, 5, generator=gen, dtype=DT).sort(dim=-1).values
    v = torch.randn(100, 5, 1, generator=gen, dtype=DT)
    q = torch.eye(5, dtype=DT) - 2 * v @ v.transpose(-1, -2) / (v.transpose(-1, -2) @ v)
    a = q @ torch.diag_embed(lam) @ q.transpose(-1, -2)
    a = 0.5 * (a + a.transpose(-1, -2))
    err = (torch.linalg.eigvalsh(a) - lam).abs().amax(dim=-1)
    bound = iv.eig_error_bound(a)
    assert torch.all(err <= bound) and torch.all(bound < 1e-11 * lam.abs().amax(dim=-1) + 1e-280)


def test_interval_rejects_float32_and_bad_shapes() -> None:
    with pytest.raises(ValueError, match="float64"):
        iv.Interval(torch.zeros(2), torch.zeros(2, dtype=torch.float32))
    with pytest.raises(ValueError, match="shapes"):
        iv.Interval(torch.zeros(2, dtype=DT), torch.zeros(3, dtype=DT))
    x = iv.Interval.point(torch.tensor([1.0, -2.0], dtype=DT))
    assert torch.all(x.lower() < x.mid) and torch.all(x.upper() > x.mid)  # outward rounded


def test_lift_is_the_same_set_and_mixed_symbol_counts_combine_soundly() -> None:
    """`lift` moves the remainder into fresh symbols without changing the set (its box radius
    is the same up to the rounding pads of summing K symbols); values with fewer symbols
    combine with lifted ones by zero padding, and the results enclose members drawn with
    shared symbols."""
    gen = torch.Generator().manual_seed(21)
    c, h = torch.randn(6, 3, generator=gen, dtype=DT), torch.full((6, 3), 0.2, dtype=DT)
    x = iv.tanh(iv.Interval.cell(c, h))
    y = iv.lift(x)
    assert iv.symbols(y) == 3 + 3 and float(y.rad.abs().max()) == 0.0
    # radius() rounds the sum over K <= 6 generators up by gamma-type pads: ~K + 2 ulps, < 1e-14
    torch.testing.assert_close(y.radius(), x.radius(), rtol=1e-14, atol=0.0)
    later = iv.lift(x, 9)  # numbered from 9: symbols 3..8 unused by it
    assert iv.symbols(later) == 12 and float(later.gen[3:9].abs().max()) == 0.0
    with pytest.raises(ValueError, match="reuse"):
        iv.lift(y, 2)
    # members: cell symbols d (shared), y's extra symbols from x's remainder draws
    n = 400
    d = 2.0 * torch.rand(n, 3, generator=gen, dtype=DT) - 1.0
    d[0], d[1] = 1.0, -1.0
    e = 2.0 * torch.rand(n, 6, 3, generator=gen, dtype=DT) - 1.0
    xs = x.mid + e * x.rad + torch.einsum("k...,nk->n...", x.gen, d)
    zs = c + h * d[:, None, :]  # the cell point itself (3 symbols, no remainder)
    z = iv.Interval.cell(c, h)
    for op in (iv.add, iv.sub, iv.mul):
        _assert_contains(op(y, z), op(xs, zs))
        _assert_contains(op(z, y), op(zs, xs))
    m = iv.matmul(iv.stack([y, z], dim=-1), iv.transpose(iv.stack([z, y], dim=-1)))
    _assert_contains(m, torch.stack([xs, zs], -1) @ torch.stack([zs, xs], -1).transpose(-1, -2))
    # the point of lifting: x - x is exactly 0, with its remainder lifted the enclosure knows it
    assert float(iv.sub(x, x).radius().min()) > 0.0
    assert float(iv.sub(y, y).radius().max()) < 1e-15


def test_lifted_network_encloses_outputs_and_is_tighter() -> None:
    from certify.gridding.network import MetricNetwork
    from rccm_verify.networks import DualMetric, MLPSpec

    torch.manual_seed(3)
    metric = DualMetric(MLPSpec((5, 6, 7, 8), (12, 12), 3, 3), 3, m_up=10.0).double()
    net = MetricNetwork(metric)
    assert net.lifted_symbols(derivative=True) == 4 + 2 * 24
    gen = torch.Generator().manual_seed(4)
    c = torch.randn(20, 4, generator=gen, dtype=DT)
    dz = torch.tensor([1.0, -0.5, 0.0, 2.0], dtype=DT)
    widths = {}
    for lift in (False, True):
        cell = iv.Interval.cell(c, torch.full((20, 4), 0.05, dtype=DT))
        theta, dtheta = net.theta(cell, dz, lift=lift)
        pts = c[:, None] + 0.05 * (2 * torch.rand(20, 200, 4, generator=gen, dtype=DT) - 1)
        p_theta, p_dtheta = net.theta(pts.reshape(-1, 4), dz)
        _assert_contains(theta[:, None], p_theta.reshape(20, 200, 3, 3))
        _assert_contains(dtheta[:, None], p_dtheta.reshape(20, 200, 3, 3))
        widths[lift] = float(theta.radius().sum() + dtheta.radius().sum())
    assert widths[True] < widths[False]
