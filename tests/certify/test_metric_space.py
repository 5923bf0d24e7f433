"""Tests of the box of the metric's state coordinates (`certify.worst_case.metric_space`).

Independent computations: the state coordinates `t` of a chart point read off its state, as the
domain's own chart maps it (`x` itself for the linear plant; `chart_coordinates(x)` for pvtol,
whose chart clips the tracked state into the state box); the plain `W = ckpt.metric(x)`; and
Monte Carlo fractions of uniform chart points for the volumes. Tolerances: containment is
exact; `W` at two chart points of the same `t` agrees to float64 rounding of `t` (1e-12, the
map `ref + (t - ref)` rounds once, and `W` is a smooth net of O(1) gain); a Monte Carlo fraction
of `N = 200000` points agrees with the exact one to 5 standard deviations
(`5 sqrt(p (1 - p) / N) <= 0.0056`).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
import torch

from certify.gridding.conditions import lambda_max_upper
from certify.worst_case import LinearModel, PvtolModel
from certify.worst_case.metric_space import MetricSpace
from certify.worst_case.plants import enclose_metric
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.pvtol.domain import chart_coordinates
from tests.certify.test_every_system import example_checkpoint

DT = torch.float64
SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints" / "pvtol_rccm.pt"
N = 200_000


@pytest.fixture(scope="module", params=["linear", "pvtol"])
def plant(request):
    """`(ckpt, model, space, t_of)`: `t_of(x)` reads the metric's coordinates off states."""
    if request.param == "linear":
        _, ckpt = example_checkpoint("linear", Path(tempfile.mkdtemp()))
        model = LinearModel.from_checkpoint(ckpt, ckpt.domain)
        space = MetricSpace.of(model)
        return ckpt, model, space, lambda x: x[:, list(space.coords.ref)]
    ckpt = load_checkpoint(SHIPPED, DT)
    model = PvtolModel.from_checkpoint(ckpt, ckpt.domain)
    space = MetricSpace.of(model)
    return ckpt, model, space, lambda x: chart_coordinates(x)[:, list(space.coords.ref)]


def _uniform(model, n: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return model.lower + (model.upper - model.lower) * torch.rand(n, len(model.names),
                                                                  generator=gen, dtype=DT)


def test_the_box_holds_every_chart_points_coordinates_and_is_reached(plant):
    ckpt, model, space, t_of = plant
    t = t_of(model.to_states(_uniform(model, N, 1))[0])
    assert bool((t >= space.lower).all() and (t <= space.upper).all())
    width = space.upper - space.lower
    assert bool((t.amin(dim=0) < space.lower + 0.01 * width).all())
    assert bool((t.amax(dim=0) > space.upper - 0.01 * width).all())


def test_chart_points_are_in_the_domain_and_carry_their_coordinates(plant):
    ckpt, model, space, t_of = plant
    gen = torch.Generator().manual_seed(2)
    width = space.upper - space.lower
    t = space.lower + width * torch.rand(500, width.shape[0], generator=gen, dtype=DT)
    t = torch.cat([t, space.lower[None], space.upper[None]])
    theta = space.chart_points(t)
    assert bool(((theta >= model.lower) & (theta <= model.upper)).all())
    x, x_star = model.to_states(theta)
    vertex = model.input_vertices()[0].expand(x.shape[0], -1)
    assert bool(ckpt.domain.contains(x, x_star, vertex[:, :model.m].contiguous(),
                                     vertex[:, model.m:].contiguous()).all())
    assert torch.allclose(t_of(x), t, rtol=0.0, atol=1e-12)
    other = _uniform(model, t.shape[0], 3)  # W sees t alone: any chart point with the same t
    other[:, list(space.coords.ref)], other[:, list(space.coords.err)] = (
        theta[:, list(space.coords.ref)], theta[:, list(space.coords.err)])
    W = ckpt.metric(x)
    assert torch.allclose(ckpt.metric(model.to_states(other)[0]), W, rtol=0.0, atol=1e-12)


def test_a_cells_chart_cell_encloses_w_at_every_chart_point_of_its_coordinates(plant):
    """Chart points drawn anywhere in the chart box with `t` in the cell: `ref_k` uniform where
    `t_k - ref_k` is a valid error, `err_k = t_k - ref_k`, the other coordinates uniform."""
    ckpt, model, space, t_of = plant
    gen = torch.Generator().manual_seed(4)
    B, P, width = 30, 40, space.upper - space.lower
    rel = 0.02 + 0.3 * torch.rand(B, 1, generator=gen, dtype=DT)
    lo = space.lower + (width * (1 - rel)) * torch.rand(B, width.shape[0], generator=gen,
                                                         dtype=DT)
    hi = lo + rel * width
    bound = lambda_max_upper(enc := enclose_metric(model, *space.chart_cells(lo, hi)),
                             len(model.names))
    t = lo[:, None] + (hi - lo)[:, None] * torch.rand(B, P, width.shape[0], generator=gen,
                                                        dtype=DT)
    a = torch.maximum(space.ref_lo, t - space.err_hi)
    b = torch.minimum(space.ref_hi, t - space.err_lo)
    ref = a + (b - a) * torch.rand(t.shape, generator=gen, dtype=DT)
    theta = _uniform(model, B * P, 5).reshape(B, P, -1)
    theta[..., list(space.coords.ref)], theta[..., list(space.coords.err)] = ref, t - ref
    x = model.to_states(theta.reshape(B * P, -1))[0]
    W = ckpt.metric(x).reshape(B, P, *enc.shape[1:])
    assert bool(enc[:, None].contains(W).all())
    assert bool((torch.linalg.eigvalsh(W)[..., -1] <= bound[:, None]).all())


def test_volumes_are_the_chart_boxs_fractions(plant):
    ckpt, model, space, t_of = plant
    t = t_of(model.to_states(_uniform(model, N, 6))[0])
    width = space.upper - space.lower
    r = width.shape[0]
    cuts = [space.lower, space.lower + 0.3 * width, space.lower + 0.55 * width, space.upper]
    lo, hi = [], []
    for idx in torch.cartesian_prod(*[torch.arange(3)] * r).reshape(-1, r):  # a 3^r tiling
        lo.append(torch.stack([cuts[int(i)][k] for k, i in enumerate(idx)]))
        hi.append(torch.stack([cuts[int(i) + 1][k] for k, i in enumerate(idx)]))
    lo, hi = torch.stack(lo), torch.stack(hi)
    vol = space.volume(lo, hi)
    assert float(vol.sum()) == pytest.approx(1.0, abs=1e-12)
    first = lo <= space.lower  # a cell at the lower end holds the clip's mass there
    inside = ((t[None] > lo[:, None]) | first[:, None]) & (t[None] <= hi[:, None])
    frac = inside.all(dim=2).to(DT).mean(dim=1)
    assert torch.allclose(frac, vol, rtol=0.0, atol=5 * (0.25 / N) ** 0.5)
