"""Tests of certify.gridding.run: C1 / metric bounds over whole boxes, checked independently.

Independent references: `rccm_verify.conditions.lmi.assemble` (autograd jvp) for C1, the metric module
itself for W, sampled difference quotients and sampled deviations for the Lipschitz and cell
bounds, an affine matrix whose largest eigenvalue over a cell is at a corner, and a hand-built
metric whose C1 eigenvalues have a closed form.
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading

import pytest
import torch

from certify.gridding import interval as iv
from certify.gridding.box import XI_WEIGHTS as _WEIGHTS
from certify.gridding.box import domain_witness as _domain_witness
from certify.gridding.conditions import Condition
from certify.gridding.conditions import _vertex_upper  # tested on a set with extra symbols
from certify.gridding.network import MetricNetwork as _Network  # tested for its tightness claims
from certify.gridding.network import lipschitz_parts as _lipschitz_parts
from certify.gridding.run import (
    C1Condition,
    CellStatus,
    MetricCondition,
    StateBox,
    StopReason,
    box_from_domain,
    error_angle_bound,
    grid_c1,
    grid_metric_upper,
)
from rccm_verify.systems.quadrotor.domain import Box, QuadrotorDomain
from rccm_verify.errors import InputError
from rccm_verify.conditions.lmi import assemble
from rccm_verify.networks import DualMetric, MLPSpec
from rccm_verify.systems.quadrotor.dynamics import Quadrotor
from rccm_verify.lie.so3 import from_euler, to_euler

DT = torch.float64
LAM = 0.5
WEIGHTS = torch.tensor([1.0, 1.0, 1.0, 2.0, 2.0, 2.0], dtype=DT)
SMALL_BOX = StateBox((-0.1, -0.1, -0.05, -0.1, -0.1, -0.2), (0.1, 0.1, 0.05, 0.1, 0.1, 0.2))
WIDE_BOX = StateBox((-1.0, -1.0, -1.0, -0.5, -0.5, -math.pi), (1.0, 1.0, 1.0, 0.5, 0.5, math.pi))


def _random_metric(seed: int = 0, hidden: tuple[int, ...] = (16, 16)) -> DualMetric:
    torch.manual_seed(seed)
    return DualMetric(MLPSpec(tuple(range(3, 15)), hidden, 9, 9), 9, 10.0).to(DT)


# Hand-built metric: Theta = Theta0 + tanh(v_z) Theta1, so per axis i (p_i, v_i coordinates)
# W = [[a, -k], [-k, w(v_z)]] with a = 4, k = 3, w = beta^2 + (gamma0 + gamma1 tanh v_z)^2 + 0.1,
# and W_rot = 1.1 I. With S_f = [[0, I, 0], 0, 0] and d_f W = -9.81 dW/dv_z, C1 (5 x 5) has the
# eigenvalues of [[x_pp, x_pv], [x_pv, x_vv]] (twice) and x_pp, where x_pp = 2 lam a - 2 k,
# x_pv = w - 2 lam k, x_vv = 2 lam w + 9.81 w' (independent of R since R e1, R e2 are orthonormal).
_ALPHA = math.sqrt(3.9)
_BETA = -3.0 / _ALPHA
_GAMMA0 = math.sqrt(3.0 - _BETA**2 - 0.1)
_GAMMA1 = -0.65


def _built_metric(in_indices: tuple[int, ...] = tuple(range(3, 15))) -> DualMetric:
    """The metric above; `in_indices` must contain 5 (v_z)."""
    metric = DualMetric(MLPSpec(in_indices, (1,), 9, 9), 9, 10.0).to(DT)
    th0, th1 = torch.zeros(9, 9, dtype=DT), torch.zeros(9, 9, dtype=DT)
    for i in range(3):
        th0[i, i], th0[i, 3 + i], th0[3 + i, 3 + i], th0[6 + i, 6 + i] = _ALPHA, _BETA, _GAMMA0, 1.0
        th1[3 + i, 3 + i] = _GAMMA1
    with torch.no_grad():
        first, last = metric.theta.layers
        first.weight.zero_()
        first.weight[0, in_indices.index(5)] = 1.0  # hidden unit tanh(v_z)
        first.bias.zero_()
        last.weight.copy_(th1.reshape(81, 1))
        last.bias.copy_(th0.reshape(81))
    return metric


def _built_c1_lambda_max(vz: torch.Tensor, lam: float = LAM) -> torch.Tensor:
    t = torch.tanh(vz)
    gamma = _GAMMA0 + _GAMMA1 * t
    w = _BETA**2 + gamma**2 + 0.1
    dw = 2.0 * gamma * _GAMMA1 * (1.0 - t**2)
    x_pp = torch.full_like(vz, 2.0 * lam * 4.0 - 6.0)
    x_pv, x_vv = w - 2.0 * lam * 3.0, 2.0 * lam * w + 9.81 * dw
    top = 0.5 * (x_pp + x_vv) + torch.sqrt(0.25 * (x_pp - x_vv) ** 2 + x_pv**2)
    return torch.maximum(x_pp, top)


def _condition(which: str, metric: DualMetric) -> Condition:
    """C1 at LAM, or the metric bound 1/m_low = 10, on WIDE_BOX."""
    if which == "c1":
        return C1Condition(metric, Quadrotor(), LAM, WIDE_BOX)
    return MetricCondition(metric, 0.1, WIDE_BOX)


def _uniform(box: StateBox, n: int, seed: int) -> torch.Tensor:
    lo, hi = box.tensors()
    gen = torch.Generator().manual_seed(seed)
    return lo + (hi - lo) * torch.rand(n, 6, generator=gen, dtype=DT)


def _states(xi: torch.Tensor, seed: int = 0) -> torch.Tensor:
    p = torch.randn(len(xi), 3, generator=torch.Generator().manual_seed(seed), dtype=DT)
    return torch.cat([p, xi[:, :3], from_euler(xi[:, 3:6]).reshape(-1, 9)], dim=1)


def test_c1_equals_lmi_assembly() -> None:
    # Same formula, independent derivative (autograd jvp in lmi vs forward-mode by hand here);
    # both float64, entries O(1): agreement to 1e-12 absolute.
    metric, system = _random_metric(), Quadrotor()
    cond = C1Condition(metric, system, LAM, WIDE_BOX)
    x = _states(_uniform(WIDE_BOX, 64, 1))
    u_star, w = torch.zeros(64, 4, dtype=DT), torch.zeros(64, 6, dtype=DT)
    blocks = assemble(system, metric, lambda x, xs, us: us + 0.0 * x[:, :4], x, x, u_star, w,
                      LAM, 1.0, 1.0)
    assert torch.allclose(cond.matrix_at_states(x), blocks.C1, rtol=0.0, atol=1e-12)
    xi = _uniform(WIDE_BOX, 64, 1)
    assert torch.allclose(cond.matrix(xi), cond.matrix_at_states(_states(xi)), rtol=0.0, atol=1e-12)


def test_metric_condition_equals_metric() -> None:
    metric = _random_metric()
    cond = MetricCondition(metric, 0.1, WIDE_BOX)
    xi = _uniform(WIDE_BOX, 64, 2)
    assert torch.allclose(cond.matrix(xi), metric(_states(xi)), rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("which", ["c1", "metric"])
def test_global_lipschitz_exceeds_difference_quotients(which: str) -> None:
    metric = _random_metric(3)
    cond = _condition(which, metric)
    a = _uniform(WIDE_BOX, 4000, 4)
    b = torch.cat([_uniform(WIDE_BOX, 2000, 5), a[2000:] + 1e-4 * torch.randn(2000, 6, dtype=DT)])
    diff = torch.linalg.matrix_norm(cond.matrix(a) - cond.matrix(b), ord=2)
    quotient = diff / torch.linalg.vector_norm((a - b) * WEIGHTS, dim=1)
    assert float(quotient.max()) <= cond.lipschitz
    assert float(quotient.max()) > 1e-3 * cond.lipschitz  # not absurdly loose either


def test_rotation_weight_bounds_euler_derivative_tightly() -> None:
    # ||d vec R||_F <= 2 |d rpy| = ||d xi||_w on the angles (module weights); equality is
    # approached at pitch -> pi/2 along (1, 0, -1), the top eigenvector of the Gram matrix
    # [[1, 0, -s], [0, 1, 0], [-s, 0, 1]], s = sin(pitch).
    gen = torch.Generator().manual_seed(10)
    span = torch.tensor([3.0, 1.57, 3.0], dtype=DT)
    rpy = (2 * torch.rand(3000, 3, generator=gen, dtype=DT) - 1) * span
    step = 1e-6 * torch.randn(3000, 3, generator=gen, dtype=DT)
    rpy[:100, 1] = math.pi / 2 - 1e-4
    step[:100] = 1e-6 * torch.tensor([1.0, 0.0, -1.0], dtype=DT)
    rot = iv.rotation_from_euler
    diff = torch.linalg.matrix_norm(rot(rpy + step) - rot(rpy))
    ratio = diff / torch.linalg.vector_norm(step * torch.tensor(_WEIGHTS[3:], dtype=DT), dim=1)
    assert float(ratio.max()) <= 1.0 + 1e-6 and float(ratio.max()) > 0.999


def test_network_lipschitz_parts_tight_for_one_neuron() -> None:
    # Theta = u tanh(s v_z): Lip(Theta) = |u| s (at v_z = 0), sup |d_g Theta| = 9.81 |u| s, and
    # Lip(d_g Theta) = 9.81 |u| s^2 max|tanh''| (at s v_z = atanh(1/sqrt 3)): all attained.
    s, u = 2.0, torch.linspace(-1.0, 1.0, 81, dtype=DT)
    metric = DualMetric(MLPSpec(tuple(range(3, 15)), (1,), 9, 9, out_bias=False), 9, 10.0).to(DT)
    with torch.no_grad():
        metric.theta.layers[0].weight.zero_()
        metric.theta.layers[0].weight[0, 2] = s
        metric.theta.layers[0].bias.zero_()
        metric.theta.layers[1].weight.copy_(u[:, None])
    box = StateBox((0.0, 0.0, -2.0, 0.0, 0.0, 0.0), (0.0, 0.0, 2.0, 0.0, 0.0, 0.0))
    net = _Network(metric)
    dz = torch.zeros(12, dtype=DT)
    dz[2] = -9.81
    parts = _lipschitz_parts(net, box, dz)
    vz = torch.linspace(-2.0, 2.0, 400001, dtype=DT)
    theta = torch.tanh(s * vz)[:, None] * u
    dtheta = (-9.81 * s * (1 - torch.tanh(s * vz) ** 2))[:, None] * u
    dvz = vz[1] - vz[0]
    observed = {
        "b_theta": float(torch.linalg.vector_norm(theta, dim=1).max()),
        "l_theta": float((torch.linalg.vector_norm(theta.diff(dim=0), dim=1) / dvz).max()),
        "b_dtheta": float(torch.linalg.vector_norm(dtheta, dim=1).max()),
        "l_dtheta": float((torch.linalg.vector_norm(dtheta.diff(dim=0), dim=1) / dvz).max()),
    }
    for key, value in observed.items():  # grid step 1e-5: quotients within 1e-4 of the sup
        assert value <= parts[key] <= value * (1 + 1e-3), key


def test_constant_metric_lipschitz_covers_e_perp_rotation() -> None:
    # Theta constant: C1 varies only through E_perp(R); the bound 2 sup||X|| must cover it.
    metric = DualMetric(MLPSpec(tuple(range(3, 15)), (2,), 9, 9), 9, 10.0).to(DT)
    with torch.no_grad():
        metric.theta.layers[1].weight.zero_()
        gen = torch.Generator().manual_seed(1)
        metric.theta.layers[1].bias.copy_(torch.randn(81, generator=gen, dtype=DT))
    cond = C1Condition(metric, Quadrotor(), LAM, WIDE_BOX)
    a, b = _uniform(WIDE_BOX, 2000, 11), _uniform(WIDE_BOX, 2000, 12)
    diff = torch.linalg.matrix_norm(cond.matrix(a) - cond.matrix(b), ord=2)
    quotient = diff / torch.linalg.vector_norm((a - b) * WEIGHTS, dim=1)
    assert 0.0 < float(quotient.max()) <= cond.lipschitz


@pytest.mark.parametrize("which", ["c1", "metric"])
def test_cell_bound_exceeds_observed_deviation(which: str) -> None:
    metric = _random_metric(4)
    cond = _condition(which, metric)
    gen = torch.Generator().manual_seed(6)
    for h in (1e-3, 3e-2, 0.3):
        c = _uniform(WIDE_BOX, 20, 7)
        hw = h * torch.rand(20, 6, generator=gen, dtype=DT)
        value, _, bound, _, _ = cond.evaluate(c, hw)
        by_interval = cond.cell_bounds(c, hw).interval  # the deviation-norm bound (+ err)
        pts = c[:, None] + hw[:, None] * (2 * torch.rand(20, 300, 6, generator=gen, dtype=DT) - 1)
        corners = torch.sign(torch.randn(20, 64, 6, generator=gen, dtype=DT))
        pts[:, :64] = c[:, None] + hw[:, None] * corners
        mats = cond.matrix(pts.reshape(-1, 6)).reshape(20, 300, *cond.matrix(c[:1]).shape[1:])
        dev = torch.linalg.matrix_norm(mats - cond.matrix(c)[:, None], ord=2).amax(dim=1)
        top = torch.linalg.eigvalsh(mats)[..., -1].amax(dim=1)
        assert torch.all(dev <= by_interval) and torch.all(top <= value + bound)
        if h == 1e-3:  # first-order tight for small cells: within 5x of what is observed
            assert torch.all(by_interval <= 5.0 * dev + 1e-9)


class _AffineCondition(Condition):
    """`A_0 + sum_k xi_k A_k` with random symmetric `A_k (n, n)`: affine in `xi`, so (lambda_max
    being convex) its largest eigenvalue over a cell is attained at one of the 64 corners."""

    name, strict, threshold, lipschitz = "affine", True, 0.0, math.inf

    def __init__(self, n: int, seed: int) -> None:
        a = torch.randn(7, n, n, generator=torch.Generator().manual_seed(seed), dtype=DT)
        self.a = a + a.transpose(-1, -2)

    def matrix(self, xi: iv.Value) -> iv.Value:
        out: iv.Value = self.a[0]
        for k in range(6):
            out = iv.add(out, iv.mul(xi[..., k, None, None], self.a[k + 1]))
        return out


@pytest.mark.parametrize("which", ["c1", "metric"])
def test_vertex_bound_covers_sampled_lambda_max(which: str) -> None:
    # lambda_max at 400 points per cell (64 of them corners) by cond.values, less its eigensolver
    # error, never exceeds value + the vertex bound; small cells, where that bound is nearly tight
    # (its excess over the samples is at most ~30 % of the deviation-norm bound's at h = 1e-3).
    metric = _random_metric(7, (8, 8))
    cond = _condition(which, metric)
    gen = torch.Generator().manual_seed(6)
    for h in (1e-3, 1e-2, 0.1):
        c = _uniform(WIDE_BOX, 30, 7)
        hw = h * torch.rand(30, 6, generator=gen, dtype=DT)
        b = cond.cell_bounds(c, hw)
        pts = c[:, None] + hw[:, None] * (2 * torch.rand(30, 400, 6, generator=gen, dtype=DT) - 1)
        pts[:, :64] = c[:, None] + hw[:, None] * torch.sign(torch.randn(30, 64, 6, generator=gen,
                                                                         dtype=DT))
        value, err, _ = cond.values(pts.reshape(-1, 6))
        top = (value - err).reshape(30, 400).amax(dim=1)
        assert torch.all(top <= b.value + b.vertex)
        assert torch.all(top <= b.value + cond.evaluate(c, hw)[2])


class _LiftedMetricCondition(MetricCondition):
    """W with the network's remainders lifted to fresh symbols (`theta(..., lift=True)`)."""

    def matrix(self, xi: iv.Value) -> iv.Value:
        R = iv.rotation_from_euler(xi[..., 3:6])
        return self.net.gram(self.net.theta(self.net.inputs(xi[..., 0:3], R), lift=True)[0])


def test_vertex_bound_treats_lifted_symbols_as_remainder() -> None:
    # Symbols beyond the cell's coordinates (iv.lift's) are bounded as remainder, not enumerated:
    # for an affine set with 6 + 2 symbols the bound covers the maximum over all 2^8 vertices,
    # and a lifted network (6 + 12 + 16 symbols, 2^34 vertices) stays sound at sampled corners.
    gen = torch.Generator().manual_seed(3)
    a = torch.randn(9, 20, 4, 4, generator=gen, dtype=DT)
    a = a + a.transpose(-1, -2)
    signs = torch.tensor([[1.0 - 2.0 * ((i >> k) & 1) for k in range(8)] for i in range(256)],
                         dtype=DT)
    corners = a[0] + torch.einsum("sk,kbij->sbij", signs, a[1:])
    exact = torch.linalg.eigvalsh(corners)[..., -1].amax(dim=0)
    assert torch.all(_vertex_upper(iv.Interval(a[0], torch.zeros_like(a[0]), a[1:]), 6) >= exact)
    cond = _LiftedMetricCondition(_random_metric(7, (8, 8)), 0.1, WIDE_BOX)
    c = _uniform(WIDE_BOX, 30, 4)
    hw = 1e-2 * torch.rand(30, 6, generator=gen, dtype=DT)
    assert iv.symbols(cond.matrix(iv.Interval.cell(c, hw))) == 6 + 12 + 16
    b = cond.cell_bounds(c, hw)
    pts = c[:, None] + hw[:, None] * torch.sign(torch.randn(30, 64, 6, generator=gen, dtype=DT))
    value, err, _ = cond.values(pts.reshape(-1, 6))
    assert torch.all((value - err).reshape(30, 64).amax(dim=1) <= b.value + b.vertex)
    assert torch.all(b.vertex < b.interval)


def test_vertex_bound_is_exact_for_affine_matrices() -> None:
    # The enclosure of an affine matrix is exact up to rounding, so value + bound must be the
    # largest corner eigenvalue. Tolerance, relative to s = ||A_0||_F + sum_k (|c_k| + h_k)
    # ||A_k||_F: the cell is widened by 2^-40 (h and |c|) before enclosing, which moves the max by
    # <= 2^-40 s = 9.1e-13 s; the eigensolver allowance 64 n^2 u ||.||_F is 1.1e-13 s (n = 4);
    # the enclosure's, the vertex sums' and the reference's own roundings are O(10 u) s.
    cond = _AffineCondition(4, 0)
    gen = torch.Generator().manual_seed(1)
    c = torch.rand(50, 6, generator=gen, dtype=DT) - 0.5
    h = 0.3 * torch.rand(50, 6, generator=gen, dtype=DT)
    value, _, bound, won, _ = cond.evaluate(c, h)
    signs = torch.tensor([[1.0 - 2.0 * ((i >> k) & 1) for k in range(6)] for i in range(64)],
                         dtype=DT)
    corners = cond.matrix((c[:, None] + h[:, None] * signs).reshape(-1, 6))
    exact = torch.linalg.eigvalsh(corners)[:, -1].reshape(50, 64).amax(dim=1)
    s = torch.linalg.matrix_norm(cond.a[0]) + (c.abs() + h) @ torch.linalg.matrix_norm(cond.a[1:])
    assert torch.all(value + bound >= exact) and torch.all(value + bound <= exact + 1.2e-12 * s)
    assert torch.all(won)  # a local bound beat the (infinite) global one
    old = value + cond.cell_bounds(c, h).interval  # lambda_max(centre) + ||deviation|| bound
    assert torch.all(old >= exact + 1e-3 * s)  # strictly, by O(h): the G_k do not align


@pytest.mark.parametrize("which", ["c1", "metric"])
def test_cell_bound_is_the_least_of_the_three(which: str) -> None:
    # On random-network cells the vertex bound is below the deviation-norm bound everywhere,
    # and the cell bound is the least of the three, never looser than the interval one.
    metric = _random_metric(4)
    cond = _condition(which, metric)
    gen = torch.Generator().manual_seed(8)
    c = _uniform(WIDE_BOX, 60, 9)
    hw = torch.logspace(-3, -0.5, 60, dtype=DT)[:, None] * torch.rand(60, 6, generator=gen,
                                                                       dtype=DT)
    b = cond.cell_bounds(c, hw)
    _, _, bound, won, _ = cond.evaluate(c, hw)
    assert torch.all(b.vertex < b.interval)
    assert torch.equal(bound, torch.fmin(torch.fmin(b.interval, b.vertex), b.lipschitz))
    assert torch.all(bound <= b.interval) and torch.all(bound <= b.lipschitz)
    assert torch.equal(won, torch.fmin(b.interval, b.vertex) < b.lipschitz)


def test_built_metric_matches_closed_form() -> None:
    cond = C1Condition(_built_metric(), Quadrotor(), LAM, WIDE_BOX)
    xi = _uniform(WIDE_BOX, 200, 8)
    value = torch.linalg.eigvalsh(cond.matrix(xi))[:, -1]
    assert torch.allclose(value, _built_c1_lambda_max(xi[:, 2]), rtol=0.0, atol=1e-12)


def test_provably_contracting_box_is_fully_certified() -> None:
    # On |v_z| <= 0.05: |x_pv| <= 0.06 and x_vv <= -6, so lambda_max(C1) <= -1.99 everywhere.
    result = grid_c1(_built_metric(), Quadrotor(), LAM, SMALL_BOX, time_budget_s=60, progress=False)
    assert result.stopped is StopReason.COMPLETE
    assert result.certified_volume_fraction == 1.0
    assert result.n_counterexample == 0 and result.max_certified_upper < 0.0
    assert result.centres.dtype == DT and result.bounds.dtype == DT


def test_violating_box_yields_verified_counterexamples() -> None:
    # For v_z below about -1.3 the v-block x_vv turns positive: C1 fails there, holds near 0.
    box = StateBox((-0.1, -0.1, -2.5, -0.1, -0.1, -0.2), (0.1, 0.1, 0.5, 0.1, 0.1, 0.2))
    result = grid_c1(_built_metric(), Quadrotor(), LAM, box, time_budget_s=60, max_cells=3000,
                     progress=False)
    assert result.n_counterexample > 0 and len(result.counterexample_values) > 0
    assert torch.all(_built_c1_lambda_max(result.counterexample_xi[:, 2]) >= 0.0)
    assert 0.0 < result.certified_volume_fraction < 1.0
    certified = result.status == CellStatus.CERTIFIED
    lo = result.centres[certified, 2] - result.half_widths[certified, 2]
    vz = torch.linspace(0, 1, 50, dtype=DT)
    for low, width in zip(lo, 2 * result.half_widths[certified, 2]):
        assert torch.all(_built_c1_lambda_max(low + width * vz) < 0.0)
    x = result.counterexample_states
    assert torch.allclose(x[:, 3:6], result.counterexample_xi[:, :3])


def test_counterexamples_need_a_verified_violation() -> None:
    # 1e-13 below the root v_z0 of lambda_max(C1) (closed form, bisection) the float value is
    # positive but within the eigensolver's error bound (~8e-13): not a verified counterexample;
    # 0.05 below the root lambda_max > 0.01 clearly is.
    lo, hi = torch.tensor(-2.0, dtype=DT), torch.tensor(-0.5, dtype=DT)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _built_c1_lambda_max(mid) < 0 else (mid, hi)
    cond = C1Condition(_built_metric(), Quadrotor(), LAM, WIDE_BOX)
    xi = torch.zeros(2, 6, dtype=DT)
    xi[0, 2], xi[1, 2] = hi - 1e-13, hi - 0.05
    value, err, mats = cond.values(xi)
    assert 0.0 < float(value[0]) < float(err[0]) and float(value[1]) > 0.01
    assert cond.violated(xi, value, err, mats).tolist() == [False, True]


def test_domain_counterexamples_get_membership_witnesses() -> None:
    # Gridding a domain: v_z in [-2.5, 0.5] reaches the violating region (v_z < -1.24); points
    # found there with small tilt are inside the domain (witness R* = R, zero error).
    sym = lambda *r: Box(tuple(-v for v in r), tuple(r))  # noqa: E731
    domain = QuadrotorDomain(
        ref_pos=sym(1.0, 1.0, 1.0), ref_vel=Box((-0.05, -0.05, -2.4), (0.05, 0.05, 0.4)),
        ref_rpy=sym(0.1, 0.1, math.pi), err_pos=sym(0.1, 0.1, 0.1), err_vel=sym(0.05, 0.05, 0.1),
        err_rpy=sym(0.02, 0.02, 0.02), u_star=sym(1.0, 1.0, 1.0, 1.0), w=sym(0, 0, 0, 0, 0, 0))
    result = grid_c1(_built_metric(), Quadrotor(), LAM, domain, time_budget_s=60,
                     max_cells=2000, progress=False)
    assert result.counterexample_in_domain is not None and len(result.counterexample_values) > 0
    inside = result.counterexample_in_domain
    assert bool(inside.any())
    x = result.counterexample_states[inside]
    assert torch.all(x[:, 5] < -1.2) and torch.all(_built_c1_lambda_max(x[:, 5]) >= 0)
    far = x[:1].clone()
    far[:, 3] = 1.0  # v_x = 1 is outside v* + e_v
    assert not bool(_domain_witness(domain, far, torch.Generator().manual_seed(0)).any())
    assert result.summary()["counterexamples_in_domain"] == int(inside.sum())


def test_metric_upper_bound_certified_and_refuted() -> None:
    # lambda_max(W) = max(3.5 + sqrt(0.25 + 9) (at w = 3), 1.1) ~ 6.54 near v_z = 0.
    ok = grid_metric_upper(_built_metric(), 1.0 / 8.0, SMALL_BOX, time_budget_s=30, progress=False)
    assert ok.certified_volume_fraction == 1.0 and ok.threshold == 8.0
    bad = grid_metric_upper(_built_metric(), 1.0 / 6.0, SMALL_BOX, time_budget_s=30, progress=False)
    assert bad.n_counterexample > 0 and bad.certified_volume_fraction == 0.0
    assert torch.all(bad.counterexample_values > 6.0)


def test_leaves_partition_the_box_and_summary_is_json() -> None:
    result = grid_c1(_built_metric(), Quadrotor(), LAM, WIDE_BOX, time_budget_s=30,
                     max_cells=300, batch_cells=64, progress=False)
    assert result.stopped is StopReason.MAX_CELLS and result.n_evaluated == 300
    lo, hi = WIDE_BOX.tensors()
    volume = torch.prod(2 * result.half_widths / (hi - lo), dim=1)
    assert float(volume.sum()) == pytest.approx(1.0, abs=1e-12)
    assert torch.all(result.centres - result.half_widths >= lo - 1e-12)
    assert torch.all(result.centres + result.half_widths <= hi + 1e-12)
    counts = result.n_certified + result.n_uncertified + result.n_counterexample
    assert counts == len(result.status) and result.cells_per_second > 0
    summary = json.loads(json.dumps(result.summary(), allow_nan=False))
    assert summary["stopped"] == "max_cells"
    assert summary["counterexamples"] == len(result.counterexample_values)


def test_same_seed_same_result() -> None:
    runs = [grid_c1(_random_metric(5), Quadrotor(), LAM, WIDE_BOX, max_cells=200, seed=3,
                    progress=False) for _ in range(2)]
    assert torch.equal(runs[0].centres, runs[1].centres)
    assert torch.equal(runs[0].counterexample_xi, runs[1].counterexample_xi)


def test_ctrl_c_returns_partial_result() -> None:
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN when the suite runs as a background job
    timer = threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        result = grid_c1(_built_metric(), Quadrotor(), LAM, WIDE_BOX, time_budget_s=60,
                         batch_cells=256, progress=False)
    finally:
        timer.cancel()
    assert result.stopped is StopReason.INTERRUPTED and result.elapsed_s < 30
    assert signal.getsignal(signal.SIGINT) is before  # the previous handler is restored


def test_box_from_domain_covers_sampled_states() -> None:
    sym = lambda *r: Box(tuple(-v for v in r), tuple(r))  # noqa: E731
    domain = QuadrotorDomain(
        ref_pos=sym(1.0, 1.0, 1.0), ref_vel=Box((-1.0, 0.0, -0.5), (1.0, 0.5, 0.5)),
        ref_rpy=Box((-0.4, -0.3, -1.0), (0.2, 0.5, 1.0)), err_pos=sym(0.1, 0.1, 0.1),
        err_vel=sym(0.2, 0.2, 0.2), err_rpy=sym(0.2, 0.1, 0.3), u_star=sym(1.0, 1.0, 1.0, 1.0),
        w=sym(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    box = box_from_domain(domain)
    theta = error_angle_bound((-0.2, -0.1, -0.3), (0.2, 0.1, 0.3))
    assert theta < 0.6  # tighter than the triangle inequality 0.2 + 0.1 + 0.3
    assert box.low[4] == pytest.approx(-0.3 - theta, abs=1e-9)  # pitch widened by theta
    assert box.high[4] == pytest.approx(0.5 + theta, abs=1e-9)
    assert box.low[3] > -math.pi and box.high[3] < math.pi  # roll range is finite here
    assert box.high[5] - box.low[5] < 2 * math.pi  # and so is yaw
    x = domain.sample(20000, torch.Generator().manual_seed(9)).x
    rpy = to_euler(x[:, 6:15].reshape(-1, 3, 3))
    lo, hi = box.tensors()
    assert torch.all((x[:, 3:6] >= lo[:3]) & (x[:, 3:6] <= hi[:3]))
    two_pi = 2 * math.pi
    shifted = rpy + two_pi * torch.ceil((lo[3:] - rpy) / two_pi)  # smallest copy >= low
    assert torch.all(shifted <= hi[3:])
    exact = box_from_domain(QuadrotorDomain(**{**domain.boxes(), "err_rpy": sym(0.0, 0.0, 0.0)}))
    assert exact.low[3:5] == pytest.approx((-0.4, -0.3), abs=1e-9)


def test_error_angle_bound_is_never_below_sampled_angles() -> None:
    """Against the angle of the actual rotations (scipy, independent of so3) on a dense sample
    including the box corners."""
    from scipy.spatial.transform import Rotation

    for amax in ((0.3, 0.3, 0.3), (0.2, 0.1, 0.3), (1.0, 0.5, 2.0), (3.0, 3.0, 3.0)):
        gen = torch.Generator().manual_seed(4)
        u = torch.rand(20000, 3, generator=gen, dtype=torch.float64) * 2 - 1
        corners = torch.tensor([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1)
                                for sz in (-1, 1)], dtype=torch.float64)
        rpy = torch.cat([u, corners]) * torch.tensor(amax, dtype=torch.float64)
        angles = Rotation.from_euler("ZYX", rpy.flip(-1).numpy()).magnitude()
        bound = error_angle_bound(tuple(-a for a in amax), amax)
        assert angles.max() <= bound + 1e-12
        assert bound <= sum(amax) + 1e-12


def test_box_from_domain_large_pitch_gives_full_attitude() -> None:
    sym = lambda *r: Box(tuple(-v for v in r), tuple(r))  # noqa: E731
    domain = QuadrotorDomain(sym(1, 1, 1), sym(1, 1, 1), sym(1.0, 1.2, 3.0), sym(1, 1, 1),
                             sym(0.5, 0.5, 0.5), sym(0.3, 0.3, 0.3), sym(1, 1, 1, 1),
                             sym(0, 0, 0, 0, 0, 0))
    box = box_from_domain(domain)
    assert box.high[3] - box.low[3] >= 2 * math.pi and box.high[4] >= math.pi / 2


def test_bad_inputs_raise_input_error() -> None:
    metric, system = _random_metric(), Quadrotor()
    with pytest.raises(InputError, match="lambda"):
        grid_c1(metric, system, float("nan"), SMALL_BOX, progress=False)
    with pytest.raises(InputError, match="m_low"):
        grid_metric_upper(metric, -1.0, SMALL_BOX, progress=False)
    with pytest.raises(InputError, match="time_budget_s"):
        grid_c1(metric, system, LAM, SMALL_BOX, time_budget_s=0, progress=False)
    with pytest.raises(InputError, match="max_cells"):
        grid_c1(metric, system, LAM, SMALL_BOX, max_cells=0, progress=False)
    with pytest.raises(InputError, match="in_indices"):
        grid_c1(DualMetric(MLPSpec(tuple(range(15)), (4,), 9, 9), 9, 10.0), system, LAM,
                SMALL_BOX, progress=False)
    with pytest.raises(InputError, match="DualMetric"):
        grid_c1(torch.nn.Linear(3, 3), system, LAM, SMALL_BOX, progress=False)
    with pytest.raises(InputError, match="empty state box"):
        StateBox((0.0,) * 6, (1.0, 1.0, -1.0, 1.0, 1.0, 1.0))
    bad = _random_metric()
    with torch.no_grad():
        bad.theta.layers[0].weight[0, 0] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        grid_c1(bad, system, LAM, SMALL_BOX, progress=False)


def test_coordinates_the_metric_does_not_read_are_not_gridded() -> None:
    """A metric of (v_z, vec R) only: v_x, v_y are fixed while refining, every leaf spans their
    whole range, the leaves still partition the box, and certified cells hold C1 < 0 at points
    drawn over their full extent (closed form, and lmi.assemble at a few of them)."""
    reduced = _built_metric(tuple(range(5, 15)))
    box = StateBox((-3.0, -2.0, -2.5, -0.1, -0.1, -0.2), (1.0, 2.0, 0.5, 0.1, 0.1, 0.2))
    cond = C1Condition(reduced, Quadrotor(), LAM, box)
    assert cond.active == (False, False, True, True, True, True)
    assert MetricCondition(reduced, 0.1, box).active == (False, False, True, True, True, True)
    result = grid_c1(reduced, Quadrotor(), LAM, box, time_budget_s=60, max_cells=3000,
                     progress=False)
    assert result.summary()["box"]["unread"] == ["vx", "vy"]
    lo, hi = box.tensors()
    assert torch.all(result.half_widths[:, :2] == (hi - lo)[:2] / 2)
    assert torch.all(result.centres[:, :2] == ((hi + lo) / 2)[:2])
    volume = torch.prod(2 * result.half_widths / (hi - lo), dim=1)
    assert float(volume.sum()) == pytest.approx(1.0, abs=1e-12)
    assert 0.0 < result.certified_volume_fraction < 1.0
    certified = result.status == CellStatus.CERTIFIED
    assert result.certified_volume_fraction == pytest.approx(float(volume[certified].sum()),
                                                             rel=1e-12)
    c, h = result.centres[certified], result.half_widths[certified]
    gen = torch.Generator().manual_seed(3)
    c, h = c.repeat(4, 1), h.repeat(4, 1)  # four points per certified cell
    xi = c + h * (2 * torch.rand(c.shape, generator=gen, dtype=DT) - 1)
    assert torch.all(_built_c1_lambda_max(xi[:, 2]) < 0.0)
    x = _states(xi[:16])
    with torch.no_grad():
        blocks = assemble(Quadrotor(), reduced, lambda x, xs, us: us, x, x,
                          torch.zeros(16, 4, dtype=DT), torch.zeros(16, 6, dtype=DT), LAM, 1.0,
                          1.0, robust=False)
    assert float(torch.linalg.eigvalsh(blocks.C1)[:, -1].max()) < 0.0
    full = grid_c1(_built_metric(), Quadrotor(), LAM, box, time_budget_s=60, max_cells=3000,
                   progress=False)
    assert result.certified_volume_fraction >= full.certified_volume_fraction


def test_small_networks_are_enclosed_with_lifted_remainders_and_that_is_tighter() -> None:
    """C1 and W lift the network's remainders when that adds <= LIFT_MAX_SYMBOLS symbols; on a
    small net that gives a smaller cell bound (both sound: covered by the sampled-maximum
    tests above, which run with it on); two 128-wide layers are enclosed as before."""
    from certify.gridding.conditions import LIFT_MAX_SYMBOLS

    small = C1Condition(_random_metric(3, (16,)), Quadrotor(), LAM, WIDE_BOX)
    assert small.lift and MetricCondition(_random_metric(3, (16,)), 0.1, WIDE_BOX).lift
    wide = _random_metric(3, (128, 128))
    assert 6 + _Network(wide).lifted_symbols(derivative=False) > LIFT_MAX_SYMBOLS
    assert not C1Condition(wide, Quadrotor(), LAM, WIDE_BOX).lift
    c = _uniform(WIDE_BOX, 40, 11)
    h = torch.full((40, 6), 0.02, dtype=DT)
    lifted = small.cell_bounds(c, h)
    small.lift = False
    plain = small.cell_bounds(c, h)
    assert torch.equal(lifted.value, plain.value)
    assert bool((lifted.vertex <= plain.vertex).all())
    assert float((lifted.vertex - plain.vertex).median()) < 0.0
