"""Tests of the pvtol worst case over cells (`certify.worst_case.pvtol_model`, `pvtol_enclosure`).

Independent computation: the plain evaluator (`rccm_verify.conditions.lmi.assemble`, analytic
network derivatives and forward mode through the plant's `f`, `B`, `B_w`, `S`, `P_S`, `C`, no
intervals; and `certify.sampling.evaluate.evaluate_points`) at random points of random cells
of the domain's chart, mapped by the domain's own chart, at every `(u*, w)` vertex; on a small
random checkpoint and on the shipped one. Cells are drawn anywhere in the chart box, so many
of them cross the clip of the tracked state into the state box. Tolerances: containment of the
assembled blocks is exact (the enclosures are rigorous and their widths, >= 1e-6 here, dwarf
the evaluator's own rounding); the congruence `W Ccm W = dual_ccm` with the evaluator's `Ccm`
and `M` holds to float64 rounding of an inverse of `M` (1e-8 relative to the blocks' size:
`cond(M) <= m_up / m_low`, here at most 3e3, times ~1e-15 per product).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest
import torch

from certify.gridding import interval as iv
from certify.sampling.evaluate import evaluate_points
from certify.worst_case import (
    Gain, PvtolModel, cell_bounds, not_applicable_reason, plain_values, worst_case)
from certify.worst_case.plants import enclose
from certify.worst_case.pvtol_enclosure import chart_states
from certify.worst_case.units import (
    CERTIFIED, COUNTEREXAMPLE, CellUnit, UnitContext, evaluate_unit)
from rccm_verify.conditions.lmi import assemble
from rccm_verify.errors import InputError
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.domain import Samples
from rccm_verify.systems.quadrotor.domain import Box
from tests.certify.test_every_system import example_checkpoint

DT = torch.float64
LAM, C, MU, ALPHA = 0.5, 0.8, 1.2, 2.0
SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints" / "pvtol_rccm.pt"
CERTIFICATE = SHIPPED.parents[1] / "reports" / "pvtol_rccm" / "certificate.json"


@pytest.fixture(scope="module")
def random_pvtol(tmp_path_factory: pytest.TempPathFactory):
    _, ckpt = example_checkpoint("pvtol", tmp_path_factory.mktemp("wcp"))
    return ckpt, PvtolModel.from_checkpoint(ckpt, ckpt.domain)


@pytest.fixture(scope="module")
def shipped():
    ckpt = load_checkpoint(SHIPPED, DT)
    return ckpt, PvtolModel.from_checkpoint(ckpt, ckpt.domain)


def _cells(model: PvtolModel, n: int, rel: float, gen: torch.Generator):
    width = model.upper - model.lower
    half = 0.5 * rel * width * (0.5 + torch.rand(n, width.shape[0], generator=gen, dtype=DT))
    c = model.lower + half + (width - 2 * half) * torch.rand(n, width.shape[0], generator=gen,
                                                             dtype=DT)
    return c - half, c + half


def _points(lo: torch.Tensor, hi: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    """`(B, n + 2, d)`: random points and two opposite corners of each cell."""
    u = torch.rand(lo.shape[0], n + 2, lo.shape[1], generator=gen, dtype=DT)
    u[:, 0], u[:, 1] = 0.0, 1.0
    return lo[:, None] + (hi - lo)[:, None] * u


def _assembled(ckpt, model, theta: torch.Tensor, vertex: torch.Tensor, lam: float = LAM):
    x, x_star = ckpt.domain.chart().to_states(theta)
    inputs = vertex.expand(theta.shape[0], -1)
    return x, assemble(ckpt.system, ckpt.metric, ckpt.controller, x, x_star,
                       inputs[:, :model.m].contiguous(), inputs[:, model.m:].contiguous(),
                       lam, 1.0, 1.0, robust=ckpt.robust)


def _schur(W: torch.Tensor, Ccal: torch.Tensor, lam: float, c: float,
           alpha: float) -> torch.Tensor:
    """`[[2 lam c W, W Ccal^T], [Ccal W, alpha I]]` at points."""
    l = Ccal.shape[1]  # noqa: E741
    WC = W @ Ccal.transpose(1, 2)
    top = torch.cat([2 * lam * c * W, WC], dim=2)
    bottom = torch.cat([WC.transpose(1, 2), alpha * torch.eye(l, dtype=DT).expand(
        W.shape[0], l, l)], dim=2)
    return torch.cat([top, bottom], dim=1)


def _contains(enc: iv.Interval, value: torch.Tensor) -> bool:
    return bool(enc[:, None].contains(value).all())


@pytest.mark.parametrize("which,rel", [("random", 0.01), ("random", 0.1),
                                       ("shipped", 0.002), ("shipped", 0.02)])
def test_the_enclosures_contain_the_assembled_blocks(random_pvtol, shipped, which, rel):
    """Every block at random points of each cell and every input vertex; the sign of the
    cell bound agrees with the points (a negative bound: no sampled violation)."""
    ckpt, model = random_pvtol if which == "random" else shipped
    gen = torch.Generator().manual_seed(int(rel * 1e4))
    k, P = 6, 30
    lo, hi = _cells(model, k, rel, gen)
    gain = Gain(LAM, C, MU, ALPHA)
    blk = enclose(model, lo, hi, gain)
    bound = cell_bounds(model, lo, hi, gain)
    pts = _points(lo, hi, P, gen).reshape(-1, 12)
    per_cell = lambda t: t.reshape(k, P + 2, *t.shape[1:])  # noqa: E731
    eig = torch.linalg.eigvalsh
    worst = torch.full((k, 3), -math.inf, dtype=DT)
    for v, vertex in enumerate(model.input_vertices()):
        x, b = _assembled(ckpt, model, pts, vertex)
        KS = b.K @ ckpt.system.S(x)
        r1 = b.dual_R1.clone()
        r1[:, 6:, 6:] = -MU / C * torch.eye(1, dtype=DT)
        schur = _schur(b.W, b.Ccal, LAM, C, ALPHA)
        for name, enc, value in (("W", blk.W, b.W), ("KS", blk.K, KS),
                                 ("Wdot", blk.Wdot[v], b.Wdot),
                                 ("dual_ccm", blk.dual_ccm[v], b.dual_ccm),
                                 ("dual_r1", blk.dual_r1[v], r1),
                                 ("r2_schur", blk.r2_schur, schur)):
            assert _contains(enc, per_cell(value)), (name, v)
        for j, value in enumerate((b.dual_ccm, r1, -schur)):
            worst[:, j] = torch.maximum(worst[:, j], per_cell(eig(value)[:, -1]).amax(dim=1))
    assert bool(((bound < 0) <= (worst < 0)).all())
    assert bool(((worst > 0) <= (bound > 0)).all())


def test_the_state_enclosures_hold_the_charts_states(shipped):
    """`x`, `x*` and `eps` of `chart_states` contain the chart map's states and the plant's
    `eps`, also on cells where the clip into the state box is partly active."""
    ckpt, model = shipped
    gen = torch.Generator().manual_seed(3)
    lo, hi = _cells(model, 36, 0.05, gen)
    # and four cells where each coordinate's ref + err lies below, above, inside the state
    # box and across its upper bound
    low, high = model.clip_low, model.clip_high
    ref = torch.stack([low, high, 0.5 * (low + high), high - 0.01 * (high - low)])
    err = torch.tensor([-0.5, 0.5, 0.0, 0.0], dtype=DT)[:, None].expand(4, 6)
    w = 0.02 * (model.upper - model.lower)[None]
    lo = torch.cat([lo, torch.cat([ref, err], 1) - w / 2]).clamp(model.lower, model.upper)
    hi = torch.cat([hi, torch.cat([ref, err], 1) + w / 2]).clamp(model.lower, model.upper)
    x_enc, xs_enc, eps_enc = chart_states(model, iv.Interval.cell(
        0.5 * (lo + hi), iv.round_up(0.5 * (hi - lo), 2)))
    pts = _points(lo, hi, 50, gen)
    x, x_star = ckpt.domain.chart().to_states(pts.reshape(-1, 12))
    eps = ckpt.system.eps(x, x_star)
    for i in range(9):
        assert _contains(x_enc[i], x[:, i].reshape(40, -1)), i
        assert _contains(xs_enc[i], x_star[:, i].reshape(40, -1)), i
    # The plant's eps_i = fl(fl(ref_i + err_i) - ref_i) is the exact err_i (enclosed) up to its
    # two roundings, 2 u (|ref_i| + |err_i|) + u |err_i| <= 4 u (|ref_i| + |err_i|); its angle
    # log(R*^T R) of float rotations is within 8 u more (entries within 2 u, atan2 4 ulps).
    slack = 4 * 2.0**-53 * (pts[..., :6].abs() + pts[..., 6:].abs()) + 8 * 2.0**-53
    eps = eps.reshape(40, -1, 6)
    assert bool(((eps >= eps_enc.lower()[:, None] - slack)
                 & (eps <= eps_enc.upper()[:, None] + slack)).all())
    s = pts[-4:, :, :6] + pts[-4:, :, 6:]
    assert bool((s[0] < low).all() and (s[1] > high).all()), "clipped to a bound"
    assert bool(((s[2] > low) & (s[2] < high)).all()), "not clipped"
    assert bool(((s[3] > high).any(dim=0) & (s[3] < high).any(dim=0)).all()), "partly clipped"


def test_plain_values_map_chart_points_by_the_domains_chart(shipped):
    ckpt, model = shipped
    gen = torch.Generator().manual_seed(4)
    lo, hi = _cells(model, 3, 0.5, gen)
    theta = _points(lo, hi, 2, gen).reshape(-1, 12)
    pv = plain_values(ckpt, ckpt.domain, model, theta, Gain(0.18, 1.0, 2.6, 2.6))
    x, x_star = ckpt.domain.chart().to_states(theta)
    V = model.input_vertices().shape[0]
    assert torch.equal(pv.x, x[:, None].expand(-1, V, -1))
    assert torch.equal(pv.x_star, x_star[:, None].expand(-1, V, -1))
    assert torch.equal(pv.u_star[0], model.input_vertices()[:, :2])
    assert bool(pv.inside.all())


def test_the_dual_blocks_are_congruent_to_the_evaluators_primal_ones(shipped):
    """`W Ccm W = dual_ccm` with `Ccm`, `M` of `evaluate_points`, and `Ccal` (its angle row
    from `d atan2`) within rounding of the exact `C S = I6` the enclosure uses."""
    ckpt, model = shipped
    gen = torch.Generator().manual_seed(8)
    theta = model.lower + (model.upper - model.lower) * torch.rand(200, 12, generator=gen,
                                                                   dtype=DT)
    vertex = model.input_vertices()[5]
    x, b = _assembled(ckpt, model, theta, vertex, lam=0.18)
    x_star = ckpt.domain.chart().to_states(theta)[1]
    inputs = vertex.expand(200, -1)
    pd = evaluate_points(ckpt, Samples(x, x_star, inputs[:, :2].contiguous(),
                                       inputs[:, 2:].contiguous()), 0.18, progress=False)
    W = torch.linalg.inv(pd.M)
    dual = W @ pd.Ccm @ W
    size = b.dual_ccm.abs().amax()
    assert float((dual - b.dual_ccm).abs().max()) <= 1e-8 * float(size)
    assert float((pd.Ccal - torch.eye(6, dtype=DT)).abs().max()) <= 1e-12
    assert torch.allclose(pd.E_w, b.E_w, rtol=0.0, atol=0.0)


def test_a_violated_point_is_never_certified(shipped):
    """R2 planted: `alpha` 1 % below what R2 needs at one point (`Ccal = I`: `alpha >=
    lambda_max(W) / (2 lam c)`); the cell around it is a counterexample, never certified, and
    so is every cell the search visits that holds a violating sampled point."""
    ckpt, model = shipped
    theta = 0.5 * (model.lower + model.upper)[None]
    lam, c = 0.18, 1.0
    W = _assembled(ckpt, model, theta, model.input_vertices()[0], lam)[1].W
    alpha = 0.99 * float(torch.linalg.eigvalsh(W)[0, -1]) / (2 * lam * c)
    gain = Gain(lam, c, alpha, alpha)
    half = 1e-4 * (model.upper - model.lower)
    lo, hi = theta - half, theta + half
    context = UnitContext(ckpt, ckpt.domain, model, gain, torch.tensor([True, True, True]), 0)
    res = evaluate_unit(context, CellUnit(lo, hi, torch.zeros(1, 3, dtype=torch.int8),
                                          torch.zeros(1, dtype=torch.int64)))
    assert int(res.status[0, 2]) == COUNTEREXAMPLE and float(res.bound[0, 2]) > 0
    point = next(p for _, j, p in res.points if j == 2)
    assert point.value > point.tolerance
    wc = worst_case(ckpt, ckpt.domain, lam, c, alpha, alpha, max_cells=40, batch=20)
    assert not wc.certified_everywhere and wc.counterexamples > 0


def test_r2_certifies_on_small_cells_at_the_shipped_gain(shipped):
    """Not vacuous: at the certificate's gain raised by 1 %, small cells around the hover
    reference certify R2 (`certify.worst_case.bounds`), and `evaluate_unit` says so."""
    ckpt, model = shipped
    cert = json.loads(CERTIFICATE.read_text())["certified_gain"]
    a = 1.01 * cert["alpha"]
    gain = Gain(cert["lambda"], cert["c"], 1.01 * cert["mu"], a)
    centre = 0.5 * (model.lower + model.upper)
    lo, hi = centre - 1e-4 * (model.upper - model.lower), centre + 1e-4 * (
        model.upper - model.lower)
    context = UnitContext(ckpt, ckpt.domain, model, gain, torch.tensor([True, True, True]), 0)
    res = evaluate_unit(context, CellUnit(lo[None], hi[None], torch.zeros(1, 3, dtype=torch.int8),
                                          torch.zeros(1, dtype=torch.int64)))
    assert int(res.status[0, 2]) == CERTIFIED


def test_dispatch_and_scope(random_pvtol, tmp_path):
    ckpt, model = random_pvtol
    assert not_applicable_reason(ckpt, ckpt.domain) is None
    assert model.read() == (True,) * 12  # the state box clips p too
    free = dataclasses.replace(ckpt.domain, state=None)
    assert PvtolModel.from_checkpoint(ckpt, free).read() == (False, False) + (True,) * 10
    wide = dataclasses.replace(ckpt.domain, state=None, err=Box(
        (-1.0,) * 4 + (-3.2, -1.0), (1.0,) * 4 + (3.2, 1.0)))  # |phi - phi*| up to 3.2 > pi
    reason = not_applicable_reason(ckpt, wide)
    assert reason is not None and "angle error" in reason
    circle = dataclasses.replace(free, ref=Box(ckpt.domain.ref.low[:4] + (-3.1, -1.0),
                                               ckpt.domain.ref.high[:4] + (3.1, 1.0)))
    assert not_applicable_reason(ckpt, circle) is None  # phi - phi* = e_phi in [-1, 1]
    outside = dataclasses.replace(circle, state=ckpt.domain.state)  # phi* beyond the state box
    assert "angle error" in not_applicable_reason(ckpt, outside)
    with pytest.raises(InputError, match="not applicable"):
        worst_case(ckpt, wide, LAM, C, MU, ALPHA, max_cells=4)
    _, quad = example_checkpoint("quadrotor", tmp_path)
    assert "quadrotor" in not_applicable_reason(quad, quad.domain)


def test_a_stopped_pvtol_search_resumes_to_the_same_result(random_pvtol, tmp_path):
    ckpt, _ = random_pvtol
    frontier = tmp_path / "frontier.npz"
    full = worst_case(ckpt, ckpt.domain, LAM, C, MU, ALPHA, max_cells=61, batch=10,
                      round_parents=10)
    part = worst_case(ckpt, ckpt.domain, LAM, C, MU, ALPHA, max_cells=61, batch=10,
                      round_parents=10, time_cap_s=1e-9, frontier=frontier)
    assert part.stopped_by == "time" and frontier.is_file()
    again = worst_case(ckpt, ckpt.domain, LAM, C, MU, ALPHA, max_cells=61, batch=10,
                       round_parents=10, frontier=frontier, resume=True)
    assert again == full


def test_a_small_domain_around_the_box_centre_is_certified_everywhere(shipped):
    """The whole chain on the shipped model at its certificate's gain raised by 1 %: on the
    domain of 1 % of each side of the shipped boxes around their centres (clip inactive) the
    search completes with every cell certified (measured: 4095 cells, 11 rounds)."""
    ckpt, _ = shipped
    cert = json.loads(CERTIFICATE.read_text())["certified_gain"]
    dom = ckpt.domain
    mid = [0.5 * (lo + hi) for lo, hi in zip(dom.ref.low, dom.ref.high)]
    half = [0.005 * (hi - lo) for lo, hi in zip(dom.ref.low, dom.ref.high)]
    ref = Box(tuple(m - h for m, h in zip(mid, half)), tuple(m + h for m, h in zip(mid, half)))
    small = dataclasses.replace(dom, ref=ref, err=Box(tuple(0.01 * v for v in dom.err.low),
                                                      tuple(0.01 * v for v in dom.err.high)))
    res = worst_case(ckpt, small, cert["lambda"], cert["c"], 1.01 * cert["mu"],
                     1.01 * cert["alpha"], max_cells=8000, seed=5)
    assert res.stopped_by == "complete" and res.certified_everywhere
    assert res.cells["rounds"] > 3 and res.counterexamples == 0
