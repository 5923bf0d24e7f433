"""Tests of certify.worst_case: enclosures, bounds and the congruence, on a small random model.

Independent computations: the plain assembly (`rccm_verify.conditions.lmi.assemble`, analytic
network derivatives, no intervals) at random points and at every vertex of random cells; the
primal blocks as `check_gain` defines them (`R1`, `R2` on the metric `c M`); and mpmath's
interval arithmetic (120 bits, outward rounded) for W and Wdot at points, which checks the
rounding pads that a float64 point evaluation cannot. Tolerances: containment is exact
(the enclosures are rigorous); the congruence identities hold to float64 rounding (1e-9
relative to the blocks' size, far above the ~1e-15 of these 2x2 products).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
import torch
from mpmath import iv as mpiv

from certify.gridding import interval as iv
from certify.gridding.conditions import lambda_max_upper
from certify.worst_case import (
    Gain, LinearModel, cell_bounds, enclose_cells, not_applicable_reason, worst_case)
from certify.worst_case.bounds import balance
from rccm_verify.conditions.lmi import assemble
from rccm_verify.errors import InputError
from tests.certify.test_every_system import example_checkpoint

DT = torch.float64
LAM, C, MU, ALPHA = 0.5, 0.8, 1.2, 2.0


@pytest.fixture(scope="module")
def random_linear(tmp_path_factory: pytest.TempPathFactory):
    _, ckpt = example_checkpoint("linear", tmp_path_factory.mktemp("wc"))
    return ckpt, LinearModel.from_checkpoint(ckpt, ckpt.domain)


@pytest.fixture(scope="module")
def deep_linear(random_linear):
    """The same plant and domain with two hidden layers in every net (widths 6, 5)."""
    import dataclasses

    from rccm_verify.networks import Controller, DualMetric, MLPSpec

    ckpt, _ = random_linear
    torch.manual_seed(3)
    idx = (0, 1)
    metric = DualMetric(MLPSpec(idx, (6, 5), 2, 2), q=2, m_up=10.0).double()
    ctrl = Controller(MLPSpec(idx, (6, 5), 1, 4, paired=True),
                      MLPSpec(idx, (6, 5), 4, 2, paired=True), ckpt.system).double()
    with torch.no_grad():
        for prm in list(metric.parameters()) + list(ctrl.parameters()):
            prm.mul_(0.5)
    deep = dataclasses.replace(ckpt, metric=metric, controller=ctrl)
    return deep, LinearModel.from_checkpoint(deep, deep.domain)


def test_deeper_networks_are_enclosed_too(deep_linear):
    ckpt, model = deep_linear
    gen = torch.Generator().manual_seed(11)
    lo, hi = _cells(model, 5, 0.05, gen)
    blk = enclose_cells(model, lo, hi, LAM, C, MU, ALPHA)
    pts = _points(lo, hi, 30, gen)
    P = pts.shape[1]
    for v, vertex in enumerate(model.input_vertices()):
        b = _assembled(ckpt, model, pts.reshape(-1, 4), vertex.expand(5 * P, -1))
        for name, enc, value in (("W", blk.W, b.W), ("K", blk.K, b.K),
                                 ("Wdot", blk.Wdot[v], b.Wdot),
                                 ("dual_ccm", blk.dual_ccm[v], b.dual_ccm)):
            assert bool(enc[:, None].contains(value.reshape(5, P, *value.shape[1:])).all()), name
            spread = value.reshape(5, P, -1).amax(dim=1) - value.reshape(5, P, -1).amin(dim=1)
            width = (enc.upper() - enc.lower()).reshape(5, -1)
            assert bool((width <= 10 * spread + 1e-9).all()), name  # not trivially wide


def _cells(model: LinearModel, n: int, rel: float, gen: torch.Generator):
    width = model.upper - model.lower
    half = 0.5 * rel * width * (0.5 + torch.rand(n, width.shape[0], generator=gen, dtype=DT))
    c = model.lower + half + (width - 2 * half) * torch.rand(n, width.shape[0], generator=gen,
                                                             dtype=DT)
    return c - half, c + half


def _points(lo: torch.Tensor, hi: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    """`(B, n + 2^d, d)`: random points and every vertex of each cell."""
    d = lo.shape[1]
    corners = torch.tensor(list(itertools.product((0.0, 1.0), repeat=d)), dtype=DT)
    u = torch.cat([torch.rand(lo.shape[0], n, d, generator=gen, dtype=DT),
                   corners.expand(lo.shape[0], -1, -1)], dim=1)
    return lo[:, None] + (hi - lo)[:, None] * u


def _assembled(ckpt, model, theta: torch.Tensor, inputs: torch.Tensor):
    n, m = model.n, model.m
    xs, err = theta[:, :n], theta[:, n:]
    return assemble(ckpt.system, ckpt.metric, ckpt.controller, xs + err, xs,
                    inputs[:, :m].contiguous(), inputs[:, m:].contiguous(), LAM, 1.0, 1.0)


def _schur(W: torch.Tensor, Ccal: torch.Tensor, alpha: float = ALPHA) -> torch.Tensor:
    """`[[2 lam c W, W Ccal^T], [Ccal W, alpha I]]` at points."""
    l = Ccal.shape[1]  # noqa: E741
    WC = W @ Ccal.transpose(1, 2)
    top = torch.cat([2 * LAM * C * W, WC], dim=2)
    eye = torch.eye(l, dtype=DT).expand(W.shape[0], l, l)
    bottom = torch.cat([WC.transpose(1, 2), alpha * eye], dim=2)
    return torch.cat([top, bottom], dim=1)


def _negated(x: iv.Interval) -> iv.Interval:
    return iv.Interval(-x.mid, x.rad, -x.gen)


def _raw_bound(encs: list[iv.Interval]) -> torch.Tensor:
    """The gridding's lambda_max bound of unbalanced enclosures, max over input vertices."""
    return torch.stack([lambda_max_upper(e, 4) for e in encs]).amax(dim=0)


@pytest.mark.parametrize("rel", [0.01, 0.05, 0.2])
def test_the_enclosures_contain_the_assembled_blocks_at_points_and_vertices(random_linear, rel):
    """Containment of every block, the lambda_max bound of the raw enclosure, the balanced
    enclosure `T^T Y T` and the sign of `cell_bounds`, at random points and cell vertices."""
    ckpt, model = random_linear
    gen = torch.Generator().manual_seed(int(rel * 1000))
    lo, hi = _cells(model, 6, rel, gen)
    blk = enclose_cells(model, lo, hi, LAM, C, MU, ALPHA)
    signs = cell_bounds(model, lo, hi, Gain(LAM, C, MU, ALPHA))
    pts = _points(lo, hi, 30, gen)  # (6, 46, 4)
    P = pts.shape[1]
    verts = model.input_vertices()
    eig = torch.linalg.eigvalsh
    worst = torch.full((6, 3), -float("inf"), dtype=DT)
    for v in range(verts.shape[0]):
        b = _assembled(ckpt, model, pts.reshape(-1, 4), verts[v].expand(pts.shape[0] * P, -1))
        per_cell = lambda t: t.reshape(pts.shape[0], P, *t.shape[1:])  # noqa: E731
        r1 = b.dual_R1.clone()
        r1[:, model.n:, model.n:] = -MU / C * torch.eye(model.p, dtype=DT)
        neg_schur = -_schur(b.W, b.Ccal)
        for name, enc, value in (("W", blk.W, b.W), ("K", blk.K, b.K),
                                 ("Wdot", blk.Wdot[v], b.Wdot),
                                 ("dual_ccm", blk.dual_ccm[v], b.dual_ccm),
                                 ("dual_r1", blk.dual_r1[v], r1),
                                 ("r2_schur", _negated(blk.r2_schur), neg_schur)):
            assert bool(enc[:, None].contains(per_cell(value)).all()), name
        for j, (enc, value) in enumerate(((blk.dual_ccm[v], b.dual_ccm), (blk.dual_r1[v], r1),
                                          (_negated(blk.r2_schur), neg_schur))):
            top = per_cell(eig(value)[:, -1])
            assert bool((_raw_bound([enc])[:, None] >= top).all()), j
            bal, T = balance(enc)
            moved = T[:, None].transpose(-1, -2) @ per_cell(value) @ T[:, None]
            assert bool(bal[:, None].contains(moved).all()), j
            assert bool((lambda_max_upper(bal, 4)[:, None] >= eig(moved)[..., -1]).all()), j
            assert torch.equal(eig(moved)[..., -1] > 0, top > 0)  # Sylvester, at the points
            worst[:, j] = torch.maximum(worst[:, j], top.amax(dim=1))
    assert bool(((signs < 0) <= (worst < 0)).all())  # a negative bound: no sampled violation
    assert bool(((worst > 0) <= (signs > 0)).all())


def test_the_bounds_hold_inside_the_input_box_not_only_at_its_vertices(random_linear):
    ckpt, model = random_linear
    gen = torch.Generator().manual_seed(5)
    lo, hi = _cells(model, 4, 0.05, gen)
    blk = enclose_cells(model, lo, hi, LAM, C, MU, ALPHA)
    bounds = _raw_bound(blk.dual_ccm)
    pts = _points(lo, hi, 40, gen).reshape(-1, 4)
    u = torch.rand(pts.shape[0], model.m + model.p, generator=gen, dtype=DT)
    inputs = model.input_lower + (model.input_upper - model.input_lower) * u
    b = _assembled(ckpt, model, pts, inputs)
    top = torch.linalg.eigvalsh(b.dual_ccm)[:, -1].reshape(4, -1)
    assert bool((bounds[:, None] >= top).all())


def test_the_bounds_are_tight_on_small_cells(random_linear):
    """A bound of +inf would pass every soundness test: on cells of 1e-3 of the box the excess
    over the worst sampled value is below 1e-2 (second order in the width, measured ~1e-4)."""
    ckpt, model = random_linear
    gen = torch.Generator().manual_seed(6)
    lo, hi = _cells(model, 4, 1e-3, gen)
    bounds = _raw_bound(enclose_cells(model, lo, hi, LAM, C, MU, ALPHA).dual_ccm)
    pts = _points(lo, hi, 10, gen).reshape(-1, 4)
    worst = torch.full((pts.shape[0],), -float("inf"), dtype=DT)
    for vertex in model.input_vertices():
        b = _assembled(ckpt, model, pts, vertex.expand(pts.shape[0], -1))
        worst = torch.maximum(worst, torch.linalg.eigvalsh(b.dual_ccm)[:, -1])
    excess = bounds - worst.reshape(4, -1).amax(dim=1)
    assert bool((excess >= 0).all()) and bool((excess < 1e-2).all()), excess


def _inertia(t: torch.Tensor, tol: float = 1e-9) -> torch.Tensor:
    e = torch.linalg.eigvalsh(t)
    scale = e.abs().amax(dim=-1, keepdim=True)
    return torch.stack([(e > tol * scale).sum(-1), (e < -tol * scale).sum(-1)], dim=-1)


def test_dual_and_primal_blocks_are_congruent(random_linear):
    ckpt, model = random_linear
    gen = torch.Generator().manual_seed(7)
    n, p = model.n, model.p
    theta = model.lower + (model.upper - model.lower) * torch.rand(400, 4, generator=gen, dtype=DT)
    u = torch.rand(400, 2, generator=gen, dtype=DT)
    inputs = model.input_lower + (model.input_upper - model.input_lower) * u
    b = _assembled(ckpt, model, theta, inputs)
    size = b.dual_ccm.abs().amax()
    assert torch.allclose(b.W @ b.Ccm @ b.W, b.dual_ccm, rtol=0, atol=1e-9 * float(size))
    assert torch.equal(_inertia(b.Ccm), _inertia(b.dual_ccm))
    seen = set()
    for c, mu in ((0.5, 0.05), (1.0, 0.5), (2.0, 4.0)):  # R1 on c M, as check_gain has it
        r1 = torch.cat([torch.cat([c * b.Ccm, c * b.M @ b.E_w], 2),
                        torch.cat([c * b.E_w.transpose(1, 2) @ b.M,
                                   -mu * torch.eye(p, dtype=DT).expand(400, p, p)], 2)], 1)
        dual = b.dual_R1.clone()
        dual[:, n:, n:] = -mu / c * torch.eye(p, dtype=DT)
        assert torch.equal(_inertia(r1), _inertia(dual))
        seen |= set((torch.linalg.eigvalsh(r1)[:, -1] > 0).tolist())
    for alpha in (0.05, 0.3, 3.0):  # R2's state block against the Schur form
        top = 2 * LAM * C * b.M - b.Ccal.transpose(1, 2) @ b.Ccal / alpha
        schur = _schur(b.W, b.Ccal, alpha)
        assert torch.equal(_inertia(top)[:, 1], _inertia(schur)[:, 1])  # Haynsworth
        seen |= set((torch.linalg.eigvalsh(top)[:, 0] < 0).tolist())
    assert seen == {True, False}  # both signs occur: the comparison is not vacuous


def _mp_tanh(a):
    return 1 - 2 / (mpiv.exp(2 * a) + 1)


def _mp_mlp(layers, z, dz):
    """mpmath output and derivative along `dz` of a one-hidden-layer tanh MLP."""
    (w1, b1), (w2, b2) = [([[mpiv.mpf(float(v)) for v in row] for row in w.tolist()],
                          [mpiv.mpf(float(v)) for v in b.tolist()]) for w, b in layers]
    a = [sum((w1[i][k] * z[k] for k in range(len(z))), b1[i]) for i in range(len(b1))]
    da = [sum(w1[i][k] * dz[k] for k in range(len(z))) for i in range(len(b1))]
    t = [_mp_tanh(v) for v in a]
    dt = [(1 - t[i] * t[i]) * da[i] for i in range(len(t))]
    out = [sum((w2[o][i] * t[i] for i in range(len(t))), b2[o]) for o in range(len(b2))]
    dout = [sum(w2[o][i] * dt[i] for i in range(len(t))) for o in range(len(b2))]
    return out, dout


def test_w_and_wdot_contain_mpmaths_values_at_points_of_a_cell(random_linear):
    ckpt, model = random_linear
    assert len(model.metric) == 2 and len(model.k1) == 2  # the formulas below: one hidden layer
    mpiv.prec = 120
    gen = torch.Generator().manual_seed(9)
    lo, hi = _cells(model, 1, 0.05, gen)
    blk = enclose_cells(model, lo, hi, LAM, C, MU, ALPHA)
    vertex = model.input_vertices()[1]  # u* high, w low
    pts = _points(lo, hi, 4, gen)[0]
    n, H = model.n, model.hidden
    mp = lambda v: mpiv.mpf(float(v))  # noqa: E731
    A, B, Bw = ([[mp(v) for v in row] for row in t.tolist()] for t in (model.A, model.B, model.Bw))
    for theta in pts.tolist():
        xs = [mp(v) for v in theta[:n]]
        e = [mp(v) for v in theta[n:]]
        x = [xs[i] + e[i] for i in range(n)]
        k1, _ = _mp_mlp(model.k1, x + xs, [0] * (2 * n))
        k2, _ = _mp_mlp(model.k2, x + xs, [0] * (2 * n))
        s = [sum(k2[h * n + j] * e[j] for j in range(n)) for h in range(H)]
        u = [sum(k1[i * H + h] * _mp_tanh(s[h]) for h in range(H)) + mp(vertex[i])
             for i in range(model.m)]
        w = [mp(v) for v in vertex[model.m:].tolist()]
        xdot = [sum(A[i][j] * x[j] for j in range(n)) + sum(B[i][j] * u[j] for j in range(model.m))
                + sum(Bw[i][j] * w[j] for j in range(model.p)) for i in range(n)]
        th, dth = _mp_mlp(model.metric, x, xdot)
        q = n
        W = [[sum(th[k * q + i] * th[k * q + j] for k in range(q)) + (1 / mp(model.m_up)
              if i == j else 0) for j in range(q)] for i in range(q)]
        Wd = [[sum(dth[k * q + i] * th[k * q + j] + th[k * q + i] * dth[k * q + j]
                   for k in range(q)) for j in range(q)] for i in range(q)]
        for enc, exact in ((blk.W, W), (blk.Wdot[1], Wd)):
            lo_f, hi_f = enc.lower()[0], enc.upper()[0]
            for i, j in itertools.product(range(q), repeat=2):
                value = exact[i][j]
                assert mpiv.mpf(float(lo_f[i, j])) <= value.a
                assert value.b <= mpiv.mpf(float(hi_f[i, j]))


def test_not_applicable_for_other_plants(tmp_path: Path):
    _, quad = example_checkpoint("quadrotor", tmp_path)
    reason = not_applicable_reason(quad, quad.domain)
    assert reason is not None and reason.startswith("not applicable:") and "quadrotor" in reason
    with pytest.raises(InputError, match="not applicable"):
        worst_case(quad, quad.domain, LAM, C, MU, ALPHA, max_cells=10)


def test_bad_settings_are_input_errors(random_linear):
    ckpt, _ = random_linear
    for kwargs in ({"max_cells": 0}, {"max_cells": 10, "batch": 0},
                   {"max_cells": 10, "time_cap_s": -1.0},
                   {"max_cells": 10, "round_parents": 0}):
        with pytest.raises(InputError):
            worst_case(ckpt, ckpt.domain, LAM, C, MU, ALPHA, **kwargs)
    with pytest.raises(InputError, match="lam"):
        worst_case(ckpt, ckpt.domain, -1.0, C, MU, ALPHA, max_cells=10)


def test_a_plain_ccm_is_judged_on_ccm_alone(random_linear):
    import dataclasses

    ckpt, _ = random_linear
    plain = dataclasses.replace(ckpt, robust=False)
    res = worst_case(plain, plain.domain, 0.05, C, MU, ALPHA, max_cells=20)
    assert [c.name for c in res.conditions] == ["ccm"]
    assert set(res.to_dict()["volume_certified"]) == {"overall", "ccm"}
