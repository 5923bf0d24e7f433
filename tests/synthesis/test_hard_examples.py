"""Vertex sampling and hard-example mining (synthesis.hard_examples) and their use in training."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from rccm_verify.systems.quadrotor.domain import Samples
from rccm_verify.errors import ConfigError
from rccm_verify.conditions.lmi import assemble
from rccm_verify.systems.base import make_system
from synthesis.config import TrainConfig
from synthesis.hard_examples import mine_hard, snap_to_vertices, violation_score
from synthesis.model import build_model
from synthesis.train import train
from tests.synthesis.tiny import interrupted_then_resumed, tiny_config

torch.set_num_threads(1)


_cfg = tiny_config


def _model64(cfg: TrainConfig):
    system = make_system("quadrotor", {})
    return build_model(cfg, system, 3, torch.float64), system


def _blocks(model, system, s: Samples, cfg: TrainConfig):
    return assemble(system, model.metric, model.controller, *s, cfg.rccm.lam, model.alpha,
                    model.mu, robust=True, full_jacobian=False)


def test_snap_moves_exactly_the_requested_rows_to_vertices() -> None:
    dom = _cfg().domain
    s = dom.sample(2000, torch.Generator().manual_seed(0), torch.float64)
    out = snap_to_vertices(s, dom, 0.3, torch.Generator().manual_seed(1))
    lo_u, hi_u = dom.u_star.tensors(torch.float64)
    lo_w, hi_w = dom.w.tensors(torch.float64)
    at_u = ((out.u_star == lo_u) | (out.u_star == hi_u)).all(-1)
    at_w = ((out.w == lo_w) | (out.w == hi_w)).all(-1)
    # uniform draws never hit a corner exactly, so the vertex rows are exactly the moved rows
    assert int((at_u & at_w).sum()) == 600 and torch.equal(at_u, at_w)
    assert torch.equal(out.u_star[~at_u], s.u_star[~at_u]) and torch.equal(out.w[~at_w], s.w[~at_w])
    assert torch.equal(out.x, s.x) and torch.equal(out.x_star, s.x_star)
    assert bool(dom.contains(*out).all())
    # each coordinate is high with probability 1/2: 600 Bernoulli draws, std 0.0204; 5 sigma
    high = torch.cat([out.u_star[at_u] == hi_u, out.w[at_w] == hi_w], dim=1).double().mean(0)
    assert bool(((high - 0.5).abs() < 0.11).all())
    assert torch.equal(snap_to_vertices(s, dom, 0.0, torch.Generator()).u_star, s.u_star)


def test_contraction_block_is_affine_in_input_and_disturbance() -> None:
    """The premise of vertex sampling: Ccm and R1 are affine in (u*, w) at a fixed state, so
    the block at a midpoint is the mean of the blocks at the two ends."""
    cfg = _cfg()
    model, system = _model64(cfg)
    dom = cfg.domain
    a = dom.sample(8, torch.Generator().manual_seed(2), torch.float64)
    b = dom.sample(8, torch.Generator().manual_seed(3), torch.float64)
    end_b = Samples(a.x, a.x_star, b.u_star, b.w)
    mid = Samples(a.x, a.x_star, 0.5 * (a.u_star + b.u_star), 0.5 * (a.w + b.w))
    with torch.no_grad():
        ba, bb, bm = (_blocks(model, system, s, cfg) for s in (a, end_b, mid))
    for name in ("Ccm", "R1"):
        ref = 0.5 * (getattr(ba, name) + getattr(bb, name))
        # float64 roundings of the assembled terms; an input-nonlinear term would be O(1)
        torch.testing.assert_close(getattr(bm, name), ref, rtol=0,
                                   atol=1e-10 * float(ref.abs().max()), msg=name)


def test_violation_score_is_the_largest_eigenvalue() -> None:
    cfg = _cfg()
    model, system = _model64(cfg)
    s = cfg.domain.sample(16, torch.Generator().manual_seed(4), torch.float64)
    with torch.no_grad():
        blocks = _blocks(model, system, s, cfg)
    for robust, A in ((True, blocks.R1), (False, blocks.Ccm)):
        ref = np.linalg.eigvals(A.numpy()).real.max(axis=-1)  # general solver, no symmetry used
        np.testing.assert_allclose(violation_score(blocks, robust).numpy(), ref, rtol=0,
                                   atol=1e-9 * np.abs(A.numpy()).max())


def test_mining_keeps_the_worst_pool_points_and_only_raises_their_score() -> None:
    cfg = _cfg()
    model, system = _model64(cfg)
    dom, lam = cfg.domain, cfg.rccm.lam
    kw = {"pool": 64, "keep": 8, "lam": lam, "robust": True, "dtype": torch.float64,
          "vertex_fraction": 0.5}
    mined, scores = mine_hard(model, system, dom, generator=torch.Generator().manual_seed(5),
                              steps=2, **kw)
    # the same pool, redrawn from the same seed, scored independently with numpy
    gen = torch.Generator().manual_seed(5)
    pool = snap_to_vertices(dom.sample(64, gen, torch.float64), dom, 0.5, gen)
    with torch.no_grad():
        R1 = _blocks(model, system, pool, cfg).R1.numpy()
    pool_scores = np.linalg.eigvalsh(0.5 * (R1 + R1.transpose(0, 2, 1))).max(-1)
    top = np.argsort(-pool_scores)[:8]
    picked = [int(torch.where((pool.x == row).all(-1))[0][0]) for row in mined.x]
    assert sorted(picked) == sorted(top.tolist())
    assert np.all(scores.numpy() >= pool_scores[picked] - 1e-12)  # ascent never lowers a score
    assert bool(dom.contains(*mined).all())
    with torch.no_grad():  # reported scores are the scores of the returned points
        again = violation_score(_blocks(model, system, mined, cfg), True)
    torch.testing.assert_close(scores, again, rtol=0, atol=1e-12)
    # convex in (u*, w): the maximum over the box is at a vertex, an upper bound for the ascent
    corners = torch.tensor(list(itertools.product((0.0, 1.0), repeat=10)), dtype=torch.float64)
    lo = torch.cat([t[0] for t in (dom.u_star.tensors(torch.float64), dom.w.tensors(torch.float64))])
    hi = torch.cat([t[1] for t in (dom.u_star.tensors(torch.float64), dom.w.tensors(torch.float64))])
    verts = lo + (hi - lo) * corners
    for i in range(2):
        rep = lambda t: t[i:i + 1].repeat(len(verts), 1)  # noqa: E731
        s = Samples(rep(mined.x), rep(mined.x_star), verts[:, :4], verts[:, 4:])
        with torch.no_grad():
            best_vertex = float(violation_score(_blocks(model, system, s, cfg), True).max())
        assert float(scores[i]) <= best_vertex + 1e-9


def test_ascent_raises_the_score_of_a_centred_point() -> None:
    """From the box centre a sign step of half the width reaches a vertex; by convexity some
    vertex beats the centre, and the gradient's vertex does unless the function is flat."""
    cfg = _cfg()
    model, system = _model64(cfg)
    dom = cfg.domain
    s = dom.sample(32, torch.Generator().manual_seed(6), torch.float64)
    centre = Samples(s.x, s.x_star, 0.5 * sum(dom.u_star.tensors(torch.float64)).repeat(32, 1),
                     0.5 * sum(dom.w.tensors(torch.float64)).repeat(32, 1))
    from synthesis.hard_examples import _ascend
    with torch.no_grad():
        before = violation_score(_blocks(model, system, centre, cfg), True)
    _, after = _ascend(model, system, centre, dom, cfg.rccm.lam, True, steps=1, step_size=0.5)
    assert bool((after >= before).all()) and float((after > before).double().mean()) > 0.9


def test_training_with_vertices_and_mining_resumes_bit_for_bit(tmp_path: Path) -> None:
    cfg = _cfg(epochs=3, data={"vertex_fraction": 0.5}, mine={"pool": 96, "keep": 32, "steps": 1})
    straight = train(cfg, tmp_path / "straight", progress=False)
    assert all("mine" in rec for rec in straight.history[:2]) and "mine" not in straight.history[2]
    resumed = interrupted_then_resumed(cfg, tmp_path / "cut", at=(1, 1))
    strip = lambda h: [{k: v for k, v in r.items() if k != "elapsed_s"} for r in h]  # noqa: E731
    assert strip(resumed.history) == strip(straight.history)
    state = torch.load(tmp_path / "cut" / "state.pt", weights_only=True)
    assert state["train_set"]["x"].shape == (192, 15)


def test_mined_rows_replace_training_rows() -> None:
    """Mining overwrites `keep` rows: the stored set differs from the drawn one in exactly
    those rows (no row is appended or lost)."""
    from synthesis.train import make_datasets
    import tempfile

    cfg = _cfg(epochs=2, mine={"pool": 96, "keep": 32, "steps": 0})
    out = Path(tempfile.mkdtemp())
    train(cfg, out, progress=False)
    stored = torch.load(out / "state.pt", weights_only=True)["train_set"]
    drawn = make_datasets(cfg)[0]
    changed = (stored["x"] != drawn.x).any(-1)
    assert int(changed.sum()) == 32 and stored["x"].shape == drawn.x.shape


@pytest.mark.parametrize("section, message", [
    ({"data": {"vertex_fraction": 1.5}}, "vertex_fraction"),
    ({"mine": {"pool": 8, "keep": 16}}, "mine.keep"),
    ({"mine": {"pool": 400, "keep": 300}}, "n_train"),
    ({"loss": {"ccm_weight": -1.0}}, "ccm_weight"),
    ({"loss": {"equality_weight": float("nan")}}, "equality_weight"),
])
def test_bad_hard_example_settings_are_config_errors(section: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        _cfg(**section)


def test_mining_the_plain_ccm_leaves_the_unused_disturbance_alone() -> None:
    """Regression: the CCM's Ccm does not depend on w, so its gradient is absent; mining must
    treat it as zero (w unchanged) instead of raising."""
    cfg = _cfg(rccm={"robust": False})
    model, system = _model64(cfg)
    gen = torch.Generator().manual_seed(8)
    mined, scores = mine_hard(model, system, cfg.domain, pool=32, keep=4, lam=cfg.rccm.lam,
                              robust=False, generator=gen, dtype=torch.float64, steps=1)
    gen = torch.Generator().manual_seed(8)
    pool = cfg.domain.sample(32, gen, torch.float64)
    picked = [int(torch.where((pool.x == row).all(-1))[0][0]) for row in mined.x]
    assert torch.equal(mined.w, pool.w[picked])
    with torch.no_grad():
        blocks = assemble(system, model.metric, model.controller, *mined, cfg.rccm.lam,
                          model.alpha, model.mu, robust=False, full_jacobian=False)
    torch.testing.assert_close(scores, violation_score(blocks, False), rtol=0, atol=1e-12)
