"""certify.worst_case on hand-built linear models whose answer is known.

- Certifiable: a constant metric and a linear feedback (as tests/certify/test_linear_constant_
  metric.py builds them: zero weights, the constant in the last bias; `K1 = 1/s`, `K2 = s K`),
  whose blocks are the same at every state: at the closed-form gain slightly relaxed the whole
  box certifies in a handful of cells, and below the closed form the search finds R2 violated.
- A planted bug: the same metric plus a narrow bump along `x_0` (two tanh units of slope
  `BUMP_K`, a slab `BUMP_WIDTH` wide), so `Wdot ~ BUMP_K x_1` dominates Ccm on the slab's
  edges, a set of width ~1e-5 that 1000 samples of the domain miss: the search never certifies
  the whole box (it finds the counterexample or leaves cells undecided).
- Unread coordinates: nets that read `x_1` only, with `A[1, 0] = 0`, never read `x_star[0]`.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import torch

from certify.gain.closed_form import closed_form_gain
from certify.gain.problem import GainProblem
from certify.sampling.evaluate import evaluate_points
from certify.worst_case import Gain, LinearModel, cell_bounds, worst_case
from rccm_verify.io.checkpoint import load_checkpoint, save_checkpoint
from rccm_verify.networks import Controller, DualMetric, MLPSpec
from rccm_verify.systems.base import make_system
from rccm_verify.systems.domain import Samples
from tests.certify.system_examples import EXAMPLES

DT = torch.float64
LAM = 0.3
K_LIN = np.array([[-1.0, -1.5]])  # A + B K contracts at LAM (poles -0.75 +- 0.66 i)
SCALE = 1e-5  # K2 = SCALE K, K1 = 1/SCALE: the feedback is linear to (SCALE |K eps|)^2
BUMP_AT, BUMP_WIDTH, BUMP_K = 0.3, 1e-4, 1e6


def _set(net: torch.nn.Module, weights: list[tuple[np.ndarray, np.ndarray]]) -> None:
    with torch.no_grad():
        for layer, (w, b) in zip(net.layers, weights):
            layer.weight.copy_(torch.as_tensor(w, dtype=DT))
            layer.bias.copy_(torch.as_tensor(b, dtype=DT))


def _theta() -> np.ndarray:
    plant = {k: np.asarray(v, dtype=float) for k, v in EXAMPLES["linear"].params.items()}
    shifted = plant["A"] + plant["B"] @ K_LIN + LAM * np.eye(2)
    M = scipy.linalg.solve_continuous_lyapunov(shifted.T, -np.eye(2))  # Ccm = -I: contracts
    return np.linalg.cholesky(np.linalg.inv(M) - np.eye(2) / 1e3).T


def _save(folder, *, bump: bool = False, idx: tuple[int, ...] = (0, 1), hidden: int = 2):
    """A checkpoint with W = Theta^T Theta + I/m_up (plus the bump) and u = u* + K eps."""
    system = make_system("linear", EXAMPLES["linear"].params)
    metric = DualMetric(MLPSpec(idx, (hidden,), 2, 2), q=2, m_up=1e3).double()
    ctrl = Controller(MLPSpec(idx, (2,), 1, 1, paired=True),
                      MLPSpec(idx, (2,), 1, 2, paired=True), system).double()
    theta = _theta().reshape(-1)
    w1, b1 = np.zeros((hidden, len(idx))), np.zeros(hidden)
    w2 = np.zeros((4, hidden))
    if bump:  # 0.25 Theta (tanh(k (x0 - a)) - tanh(k (x0 - a - width))): ~0.5 Theta on the slab
        w1[:2, 0] = BUMP_K
        b1[:2] = -BUMP_K * np.array([BUMP_AT, BUMP_AT + BUMP_WIDTH])
        w2[:, 0], w2[:, 1] = 0.25 * theta, -0.25 * theta
    _set(metric.theta, [(w1, b1), (w2, theta)])
    zero = (np.zeros((2, 2 * len(idx))), np.zeros(2))
    _set(ctrl.k1, [zero, (np.zeros((1, 2)), np.array([1.0 / SCALE]))])
    _set(ctrl.k2, [zero, (np.zeros((2, 2)), SCALE * K_LIN.reshape(-1))])
    path = folder / ("bump.pt" if bump else "constant.pt")
    save_checkpoint(path, system=system, metric=metric, controller=ctrl,
                    scalars={"alpha": 1.0, "mu": 0.5, "lam": LAM, "m_low": 1e-3, "m_up": 1e3},
                    domain=EXAMPLES["linear"].domain(), config={"test": True}, seed=0,
                    robust=True)
    return load_checkpoint(path, DT)


def _closed_form(ckpt) -> tuple[float, float, float]:
    """(c*, mu*, alpha*) of the closed form on 64 samples at every (u*, w) vertex (the blocks
    do not depend on the state, so this is the optimum over the whole domain)."""
    s = ckpt.domain.sample(64, torch.Generator().manual_seed(0))
    verts = LinearModel.from_checkpoint(ckpt, ckpt.domain).input_vertices()
    rep = lambda t: t.repeat_interleave(verts.shape[0], 0)  # noqa: E731
    inputs = verts.repeat(64, 1)
    samples = Samples(rep(s.x), rep(s.x_star), inputs[:, :1].contiguous(),
                      inputs[:, 1:].contiguous())
    pd = evaluate_points(ckpt, samples, LAM, progress=False)
    res = closed_form_gain(GainProblem(pd.Ccm, pd.M, pd.E_w, pd.Ccal, LAM))
    return res.c_star, res.mu_star, res.alpha_star


@pytest.fixture(scope="module")
def constant(tmp_path_factory: pytest.TempPathFactory):
    return _save(tmp_path_factory.mktemp("wc_const"))


@pytest.fixture(scope="module")
def bumped(tmp_path_factory: pytest.TempPathFactory):
    return _save(tmp_path_factory.mktemp("wc_bump"), bump=True)


def test_the_constant_model_certifies_on_the_whole_box_at_its_relaxed_gain(constant):
    c, mu, alpha = _closed_form(constant)
    res = worst_case(constant, constant.domain, LAM, c, mu * 1.005, alpha * 1.01, max_cells=64)
    assert res.stopped_by == "complete" and res.cells["evaluated"] <= 64
    assert res.volume_certified == 1.0 and res.counterexamples == 0 and res.certified_everywhere
    assert all(cond.certified == 1.0 for cond in res.conditions)
    assert res.unread == ()


def test_below_the_closed_form_the_search_finds_r2_violated(constant):
    c, mu, alpha = _closed_form(constant)
    res = worst_case(constant, constant.domain, LAM, c, mu * 0.99, alpha * 0.99, max_cells=64)
    r2 = {cond.name: cond for cond in res.conditions}["r2"]
    assert res.volume_certified < 1.0 and r2.counterexamples > 0
    assert res.worst_counterexamples[0].condition in ("r1", "r2")


def test_sampling_misses_the_planted_bump_but_it_is_real(bumped):
    s = bumped.domain.sample(1000, torch.Generator().manual_seed(0))
    pd = evaluate_points(bumped, s, LAM, progress=False)
    assert float(torch.linalg.eigvalsh(pd.Ccm)[:, -1].max()) < 0  # 1000 samples see no bump
    x0 = BUMP_AT + torch.tensor([-4.0, -2.0, 0.0, 2.0, 4.0], dtype=DT) / BUMP_K
    x = torch.stack([x0, torch.full_like(x0, -0.5)], dim=1)  # x_1 < 0: on the rising edge
    zeros = torch.zeros(5, 1, dtype=DT)
    pts = evaluate_points(bumped, Samples(x, x.clone(), zeros, zeros), LAM, progress=False)
    assert float(torch.linalg.eigvalsh(pts.Ccm)[:, -1].max()) > 0


def test_the_planted_bump_is_never_certified(bumped, constant):
    c, mu, alpha = _closed_form(constant)  # the gain the bump-free metric certifies
    res = worst_case(bumped, bumped.domain, LAM, c, mu * 1.005, alpha * 1.01, max_cells=600)
    assert res.volume_certified < 1.0 and not res.certified_everywhere
    assert res.counterexamples > 0 or res.undecided_volume > 0
    assert res.volume_certified > 0.5  # away from the slab the metric is the certified one
    for p in res.worst_counterexamples:  # every counterexample sits on the slab's edges
        assert min(abs(p.x[0] - BUMP_AT), abs(p.x[0] - BUMP_AT - BUMP_WIDTH)) < 1e-3


def test_results_do_not_depend_on_the_batch_size(bumped, constant):
    c, mu, alpha = _closed_form(constant)
    runs = [worst_case(bumped, bumped.domain, LAM, c, mu * 1.005, alpha * 1.01, max_cells=200,
                       batch=b) for b in (1, 7, 1000)]
    dicts = [r.to_dict() for r in runs]
    for d in dicts:
        d.pop("seconds")
    assert dicts[0] == dicts[1] == dicts[2]
    assert runs[0].cells["rounds"] > 3 and runs[0].cells["undecided"] > 0  # not decided at once


def test_a_time_cap_only_stops_early(bumped):
    res = worst_case(bumped, bumped.domain, LAM, 1.0, 3.0, 3.0, max_cells=10**6, time_cap_s=1e-9)
    assert res.stopped_by == "time" and res.cells["evaluated"] < 10**6
    total = res.volume_certified + res.volume_counterexample + res.undecided_volume
    assert total == pytest.approx(1.0, rel=1e-12)


def test_coordinates_no_block_reads_are_reported_and_not_split(tmp_path):
    ckpt = _save(tmp_path, idx=(1,), hidden=2)
    model = LinearModel.from_checkpoint(ckpt, ckpt.domain)
    assert model.read() == (False, True, True, True)  # A[1, 0] = 0: Wdot never sees x_0
    res = worst_case(ckpt, ckpt.domain, LAM, 1.0, 3.0, 3.0, max_cells=8)
    assert res.unread == ("x_star[0]",)
    gain = Gain(LAM, 1.0, 3.0, 3.0)
    lo, hi = model.lower.clone()[None], model.upper.clone()[None]
    lo[0, 2:], hi[0, 2:] = 0.1, 0.2
    narrow_lo, narrow_hi = lo.clone(), hi.clone()
    narrow_lo[0, 0], narrow_hi[0, 0] = 0.3, 0.31
    # the bound over the whole x_star[0] range is the bound over any slice of it
    whole = cell_bounds(model, lo, hi, gain)
    assert torch.equal(whole, cell_bounds(model, narrow_lo, narrow_hi, gain))
    plant = make_system("linear", {**EXAMPLES["linear"].params, "A": [[0.0, 1.0], [1.0, 0.0]]})
    other = LinearModel.from_checkpoint(_with_system(ckpt, plant), ckpt.domain)
    assert other.read() == (True, True, True, True)  # now x_1' = x_0 + u: Wdot reads x_0


def _with_system(ckpt, system):
    import dataclasses

    return dataclasses.replace(ckpt, system=system)
