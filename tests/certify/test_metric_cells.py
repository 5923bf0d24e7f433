"""Tests of the metric's worst case over cells (`certify.worst_case.metric_cells`) and of the
enclosure of `W` alone over chart cells (`plants.enclose_metric`, `plants.metric_reads`).

Independent computations: the plain evaluator (`ckpt.metric`, `torch.linalg.eigvalsh`, no
intervals) at random points and corners of random cells, mapped by the domain's own chart;
numpy's forward pass of the metric net from its raw weights at a counterexample; and the
closed form of a constant metric (`W = Theta^T Theta + I/m_up` at every state, so the true
maximum of `lambda_max(W)` is one eigenvalue). Containment is exact (the enclosures are rigorous
and the bound includes the eigensolver's error): no tolerance.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from certify.executor import ProcessExecutor
from certify.gridding.conditions import lambda_max_upper
from certify.worst_case import Gain, LinearModel, PvtolModel
from certify.worst_case.metric_cells import metric_worst_case, plain_lambda_max
from certify.worst_case.plants import enclose, enclose_metric, metric_reads
from rccm_verify.errors import InputError
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.networks import DualMetric, MLPSpec
from tests.certify.test_every_system import example_checkpoint
from tests.certify.test_worst_case_models import BUMP_AT, BUMP_WIDTH, _save

DT = torch.float64
SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints" / "pvtol_rccm.pt"


@pytest.fixture(scope="module")
def linear(tmp_path_factory: pytest.TempPathFactory):
    _, ckpt = example_checkpoint("linear", tmp_path_factory.mktemp("mc"))
    return ckpt, LinearModel.from_checkpoint(ckpt, ckpt.domain)


@pytest.fixture(scope="module")
def pvtol():
    ckpt = load_checkpoint(SHIPPED, DT)
    return ckpt, PvtolModel.from_checkpoint(ckpt, ckpt.domain)


@pytest.fixture(scope="module")
def constant(tmp_path_factory: pytest.TempPathFactory):
    """The constant metric of `test_worst_case_models` and its `lambda_max(W)` (closed form)."""
    ckpt = _save(tmp_path_factory.mktemp("mc_const"))
    net = ckpt.metric.theta
    theta = net.layers[-1].bias.detach().reshape(2, 2)  # the zero weights leave the bias
    W = theta.T @ theta + torch.eye(2, dtype=DT) / ckpt.metric.m_up
    return ckpt, float(torch.linalg.eigvalsh(W)[-1])


@pytest.fixture(scope="module")
def bumped(tmp_path_factory: pytest.TempPathFactory):
    return _save(tmp_path_factory.mktemp("mc_bump"), bump=True)


def _cells(model, n: int, gen: torch.Generator, widest: float = 0.3):
    """`n` random cells of the chart box, each 1 % to `widest` of the box wide per coordinate."""
    width = model.upper - model.lower
    rel = 0.01 + (widest - 0.01) * torch.rand(n, 1, generator=gen, dtype=DT)
    half = 0.5 * rel * width * (0.5 + torch.rand(n, width.shape[0], generator=gen, dtype=DT))
    c = model.lower + half + (width - 2 * half) * torch.rand(n, width.shape[0], generator=gen,
                                                             dtype=DT)
    return c - half, c + half


def _points(model, lo, hi, n: int, gen: torch.Generator) -> torch.Tensor:
    """`(B, n + 2^r, d)`: random points of each cell and every corner over the `r` read
    coordinates (the unread ones at random values)."""
    reads = torch.tensor(metric_reads(model))
    r = int(reads.sum())
    u = torch.rand(lo.shape[0], n + 2**r, lo.shape[1], generator=gen, dtype=DT)
    corners = torch.tensor(list(itertools.product((0.0, 1.0), repeat=r)), dtype=DT)
    u[:, n:, reads] = corners
    return lo[:, None] + (hi - lo)[:, None] * u


@pytest.mark.parametrize("which", ["linear", "pvtol"])
def test_the_cell_bound_holds_at_random_points_and_corners(which, linear, pvtol):
    ckpt, model = {"linear": linear, "pvtol": pvtol}[which]
    gen = torch.Generator().manual_seed(5)
    lo, hi = _cells(model, 40, gen)
    enc = enclose_metric(model, lo, hi)
    bound = lambda_max_upper(enc, len(model.names))
    pts = _points(model, lo, hi, 20, gen)
    P = pts.shape[1]
    x, _ = model.to_states(pts.reshape(-1, lo.shape[1]))
    W = ckpt.metric(x).reshape(40, P, *enc.shape[1:])
    assert bool(enc[:, None].contains(W).all())
    lam = torch.linalg.eigvalsh(W)[..., -1]
    assert bool((lam <= bound[:, None]).all())


@pytest.mark.parametrize("which", ["linear", "pvtol"])
def test_the_cell_bound_converges_as_cells_shrink(which, linear, pvtol):
    """Not trivially wide: the bound's excess over the largest value at the cell's points (both
    at the same 40 centres) at least halves each time the cells halve, from 4 % of the box
    wide down to 1 % (a first-order enclosure: the excess is O(width), O(width^2) for much
    of it)."""
    ckpt, model = {"linear": linear, "pvtol": pvtol}[which]
    gen = torch.Generator().manual_seed(6)
    width = model.upper - model.lower
    centre = model.lower + width * (0.1 + 0.8 * torch.rand(40, width.shape[0], generator=gen,
                                                           dtype=DT))
    excess = []
    for rel in (0.04, 0.02, 0.01):
        lo, hi = centre - 0.5 * rel * width, centre + 0.5 * rel * width
        bound = lambda_max_upper(enclose_metric(model, lo, hi), len(model.names))
        x, _ = model.to_states(_points(model, lo, hi, 20, gen).reshape(-1, lo.shape[1]))
        top = torch.linalg.eigvalsh(ckpt.metric(x))[:, -1].reshape(40, -1).amax(dim=1)
        assert bool((bound >= top).all())
        excess.append(float((bound - top).mean()))
    assert excess[1] < 0.5 * excess[0] and excess[2] < 0.5 * excess[1]


@pytest.mark.parametrize("which", ["linear", "pvtol"])
def test_the_metric_enclosure_is_the_one_of_the_dual_blocks(which, linear, pvtol):
    _, model = {"linear": linear, "pvtol": pvtol}[which]
    lo, hi = _cells(model, 6, torch.Generator().manual_seed(2))
    alone, blocks = enclose_metric(model, lo, hi), enclose(model, lo, hi, Gain(0.5, 1, 1, 2)).W
    assert torch.equal(alone.mid, blocks.mid) and torch.equal(alone.rad, blocks.rad)
    assert torch.equal(alone.gen, blocks.gen)


def _reads_by_perturbation(ckpt, model, gen: torch.Generator) -> tuple[bool, ...]:
    """Which chart coordinates move the plain `W` when moved alone (an independent read-out)."""
    theta = model.lower + (model.upper - model.lower) * torch.rand(50, len(model.names),
                                                                   generator=gen, dtype=DT)
    base = ckpt.metric(model.to_states(theta)[0])
    moved = []
    for j in range(len(model.names)):
        other = theta.clone()
        other[:, j] = model.lower[j] + (model.upper[j] - model.lower[j]) * torch.rand(
            50, generator=gen, dtype=DT)
        moved.append(not torch.equal(base, ckpt.metric(model.to_states(other)[0])))
    return tuple(moved)


def test_the_read_coordinates_are_those_that_move_w(linear, pvtol):
    gen = torch.Generator().manual_seed(9)
    for ckpt, model in (linear, pvtol):
        assert metric_reads(model) == _reads_by_perturbation(ckpt, model, gen)
    ckpt, _ = pvtol  # a metric on p_x, v_z and phi_dot: the mask follows the net's inputs
    torch.manual_seed(4)
    metric = DualMetric(MLPSpec((0, 3, 8), (8,), 6, 6), q=6, m_up=10.0).double()
    other = dataclasses.replace(ckpt, metric=metric)
    model = PvtolModel.from_checkpoint(other, other.domain)
    assert metric_reads(model) == (True, False, False, True, False, True) * 2
    assert metric_reads(model) == _reads_by_perturbation(other, model, gen)


@pytest.mark.parametrize("name", ["pvtol_rccm", "pvtol_ccm"])
def test_the_shipped_pvtol_metrics_are_certified_on_the_whole_domain(name):
    """At the checkpoints' own `m_low` (the CCM's `W` comes within 0.7 % of `1/m_low`)."""
    ckpt = load_checkpoint(SHIPPED.with_name(f"{name}.pt"), DT)
    res = metric_worst_case(ckpt, ckpt.domain, ckpt.m_low, max_cells=8000)
    assert res.stopped_by == "complete" and res.certified_everywhere
    assert res.volume_certified == pytest.approx(1.0, abs=1e-12) and res.counterexamples == 0
    assert res.probed_max <= res.certified_bound <= 1.0 / ckpt.m_low
    assert res.names == ("v_x", "phi")
    assert res.unread == ("p_x*", "p_z*", "v_z*", "phi_dot*", "e_p_x", "e_p_z", "e_v_z",
                          "e_phi_dot")


def test_the_shipped_pvtol_metric_is_bounded_within_one_percent_of_its_samples(pvtol):
    ckpt, model = pvtol
    theta = model.lower + (model.upper - model.lower) * torch.rand(
        20000, 12, generator=torch.Generator().manual_seed(3), dtype=DT)
    sampled = float(plain_lambda_max(ckpt, ckpt.domain, model, theta)[0].max())
    res = metric_worst_case(ckpt, ckpt.domain, 1.0 / (1.01 * sampled), max_cells=8000)
    assert res.stopped_by == "complete" and res.certified_everywhere
    assert sampled <= res.certified_bound <= 1.01 * sampled


def test_just_above_the_true_maximum_the_search_certifies(constant):
    ckpt, top = constant
    res = metric_worst_case(ckpt, ckpt.domain, 1.0 / (top * (1 + 1e-9)), max_cells=64)
    assert res.stopped_by == "complete" and res.certified_everywhere
    assert top <= res.certified_bound <= top * (1 + 1e-9)


def test_just_below_the_true_maximum_the_search_finds_a_counterexample(constant):
    ckpt, top = constant
    m_low = 1.0 / (top * (1 - 1e-9))
    res = metric_worst_case(ckpt, ckpt.domain, m_low, max_cells=64)
    assert not res.certified_everywhere and res.volume_certified == 0.0
    assert res.counterexamples > 0 and res.worst_counterexample.value > 0


def _numpy_lambda_max(ckpt, x: np.ndarray) -> float:
    """`lambda_max(W(x))` from the metric net's raw weights in numpy (one hidden tanh layer)."""
    (w1, b1), (w2, b2) = ((lin.weight.detach().numpy(), lin.bias.detach().numpy())
                          for lin in ckpt.metric.theta.layers)
    z = x[list(ckpt.metric.spec.in_indices)]
    theta = (w2 @ np.tanh(w1 @ z + b1) + b2).reshape(ckpt.metric.q, ckpt.metric.q)
    return float(np.linalg.eigvalsh(theta.T @ theta + np.eye(ckpt.metric.q) / ckpt.metric.m_up)[-1])


def test_on_a_random_metric_the_search_certifies_above_and_refutes_below(linear):
    ckpt, model = linear
    gen = torch.Generator().manual_seed(1)
    theta = model.lower + (model.upper - model.lower) * torch.rand(20000, 4, generator=gen,
                                                                   dtype=DT)
    sampled = float(plain_lambda_max(ckpt, ckpt.domain, model, theta)[0].max())
    above = metric_worst_case(ckpt, ckpt.domain, 1.0 / (1.02 * sampled), max_cells=2000)
    assert above.stopped_by == "complete" and above.certified_everywhere
    assert sampled <= above.certified_bound <= 1.02 * sampled
    below = metric_worst_case(ckpt, ckpt.domain, 1.0 / (0.98 * sampled), max_cells=2000)
    assert not below.certified_everywhere and below.counterexamples > 0
    cex = below.worst_counterexample
    x, x_star = model.to_states(torch.tensor([cex.theta], dtype=DT))
    zero = torch.zeros(1, 1, dtype=DT)
    assert bool(ckpt.domain.contains(x, x_star, zero, zero).all())
    assert _numpy_lambda_max(ckpt, x[0].numpy()) > 0.98 * sampled
    assert cex.lambda_max == pytest.approx(_numpy_lambda_max(ckpt, x[0].numpy()), rel=1e-12)


def test_a_narrow_bump_is_found_and_never_certified(bumped, constant):
    """On the slab `x_0 in [a, a + 1e-4]` the bump makes `W ~ 2.25 W0`: with `1/m_low` twice
    the bump-free maximum, only the slab (a set that random samples miss) violates."""
    _, top = constant
    m_low = 1.0 / (2.0 * top)
    model = LinearModel.from_checkpoint(bumped, bumped.domain)
    theta = model.lower + (model.upper - model.lower) * torch.rand(
        1000, 4, generator=torch.Generator().manual_seed(0), dtype=DT)
    assert float(plain_lambda_max(bumped, bumped.domain, model, theta)[0].max()) < 2.0 * top
    res = metric_worst_case(bumped, bumped.domain, m_low, max_cells=20000)
    assert not res.certified_everywhere and res.volume_certified > 0.9
    assert res.counterexamples > 0
    x0 = res.worst_counterexample.x[0]
    assert BUMP_AT <= x0 <= BUMP_AT + BUMP_WIDTH
    assert res.worst_counterexample.lambda_max > 2.0 * top


def test_results_do_not_depend_on_the_batch_size(bumped, constant):
    _, top = constant
    runs = [metric_worst_case(bumped, bumped.domain, 1.0 / (2.0 * top), max_cells=300,
                              batch=b, round_parents=16) for b in (1, 7, 1000)]
    dicts = [r.to_dict() for r in runs]
    for d in dicts:
        d.pop("seconds")
    assert dicts[0] == dicts[1] == dicts[2]
    assert runs[0].cells["rounds"] > 3


def test_local_processes_give_the_same_bits_as_serial(bumped, constant):
    _, top = constant
    kwargs = dict(max_cells=300, batch=20, round_parents=16)
    serial = metric_worst_case(bumped, bumped.domain, 1.0 / (2.0 * top), **kwargs).to_dict()
    with ProcessExecutor(2) as ex:
        got = metric_worst_case(bumped, bumped.domain, 1.0 / (2.0 * top), executor=ex,
                                **kwargs).to_dict()
    assert got.pop("backend") == "processes" and serial.pop("backend") == "serial"
    serial.pop("seconds"), got.pop("seconds")
    assert got == serial and serial["cells"]["rounds"] > 3


def test_a_time_cap_only_stops_early(bumped, constant):
    _, top = constant
    res = metric_worst_case(bumped, bumped.domain, 1.0 / (2.0 * top), max_cells=10**6,
                            time_cap_s=1e-9)
    assert res.stopped_by == "time" and res.cells["evaluated"] == 1
    assert res.volume_certified + res.volume_counterexample + res.undecided_volume == 1.0


@pytest.mark.parametrize("m_low, word", [(0.0, "m_low"), (-1.0, "m_low"),
                                         (float("nan"), "m_low"), (float("inf"), "m_low"),
                                         (True, "m_low"), ("0.1", "m_low")])
def test_a_bad_m_low_is_refused_in_one_line(linear, m_low, word):
    ckpt, _ = linear
    with pytest.raises(InputError, match=word) as err:
        metric_worst_case(ckpt, ckpt.domain, m_low, max_cells=10)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("setting", [{"max_cells": 0}, {"batch": 0}, {"seed": -1},
                                     {"time_cap_s": float("nan")}, {"round_parents": 1.5}])
def test_bad_settings_are_refused_in_one_line(linear, setting):
    ckpt, _ = linear
    with pytest.raises(InputError) as err:
        metric_worst_case(ckpt, ckpt.domain, 0.1, **{"max_cells": 10, **setting})
    assert next(iter(setting)) in str(err.value) and "\n" not in str(err.value)


def test_a_plant_without_a_cell_model_is_refused_in_one_line(tmp_path):
    _, ckpt = example_checkpoint("quadrotor", tmp_path)
    with pytest.raises(InputError, match="not applicable") as err:
        metric_worst_case(ckpt, ckpt.domain, 0.1, max_cells=10)
    assert "\n" not in str(err.value)
