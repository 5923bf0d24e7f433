"""Worst-case state mining (synthesis.state_mining) and its use in training."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
import torch

from rccm_verify.conditions.lmi import assemble
from rccm_verify.errors import ConfigError
from rccm_verify.systems.base import make_system
from rccm_verify.systems.quadrotor.domain import Samples
from synthesis.config import TrainConfig
from synthesis.hard_examples import violation_score
from synthesis.model import build_model
from synthesis.state_mining import mine_states, state_starts
from synthesis.train import make_datasets, train
from tests.synthesis.tiny import interrupted_then_resumed, tiny_config

torch.set_num_threads(1)

# The kernel's scores come from the affine reconstruction of the blocks over the input box
# (11 float64 block differences, entries up to ~1e3 for the untrained tiny model: rounding
# ~1e-12 relative); 1e-9 relative is far above that and far below any real difference.
RTOL64 = 1e-9
_KW = {"worst": 4, "corners": 6, "random": 6, "keep": 8, "steps": 4, "step_size": 0.2}


def _model64(cfg: TrainConfig):
    system = make_system("quadrotor", {})
    return build_model(cfg, system, 3, torch.float64), system


def _scores(model, system, s: Samples, cfg: TrainConfig, robust: bool = True) -> torch.Tensor:
    with torch.no_grad():
        blk = assemble(system, model.metric, model.controller, *s, cfg.rccm.lam, model.alpha,
                       model.mu, robust=robust, full_jacobian=False)
        return violation_score(blk, robust)


def _mine(cfg: TrainConfig, seed: int = 5, robust: bool = True, **kw):
    model, system = _model64(cfg)
    train_set = cfg.domain.sample(64, torch.Generator().manual_seed(1), torch.float64)
    found, scores, start = mine_states(
        model, system, cfg.domain, train_set, lam=cfg.rccm.lam, robust=robust,
        generator=torch.Generator().manual_seed(seed), dtype=torch.float64, **{**_KW, **kw})
    return model, system, train_set, found, scores, start


def test_mined_points_lie_in_the_domain_at_their_worst_vertex() -> None:
    cfg = tiny_config()
    model, system, _, found, scores, _ = _mine(cfg)
    assert found.x.shape == (8, 15) and bool(cfg.domain.contains(*found).all())
    # reported scores are lambda_max(R1) of the returned points, by the plain assembly
    again = _scores(model, system, found, cfg)
    torch.testing.assert_close(scores, again, rtol=RTOL64, atol=0)
    # and their (u*, w) is the worst of all 2^10 vertices (checked one vertex at a time)
    lo_u, hi_u = cfg.domain.u_star.tensors(torch.float64)
    lo_w, hi_w = cfg.domain.w.tensors(torch.float64)
    lo, hi = torch.cat([lo_u, lo_w]), torch.cat([hi_u, hi_w])
    verts = lo + (hi - lo) * torch.tensor(list(itertools.product((0.0, 1.0), repeat=10)),
                                          dtype=torch.float64)
    for i in range(2):
        rep = lambda t: t[i:i + 1].repeat(len(verts), 1)  # noqa: E731
        every = _scores(model, system, Samples(rep(found.x), rep(found.x_star), verts[:, :4],
                                               verts[:, 4:]), cfg)
        assert abs(float(every.max()) - float(scores[i])) <= RTOL64 * abs(float(scores[i]))


def test_ascent_raises_the_score_and_beats_the_starts() -> None:
    cfg = tiny_config()
    model, system, train_set, found, scores, start = _mine(cfg)
    assert bool((scores >= start).all()) and bool((scores > start).any())
    # the best point found beats the worst training row even at its worst vertex
    assert float(scores.max()) > float(_scores(model, system, train_set, cfg).max())


def test_starts_are_a_function_of_the_seed() -> None:
    cfg = tiny_config()
    model, system = _model64(cfg)
    kw = {"worst": 0, "corners": 5, "random": 5, "lam": cfg.rccm.lam, "robust": True,
          "dtype": torch.float64}
    a, b, c = (state_starts(model, system, cfg.domain, None,
                            generator=torch.Generator().manual_seed(s), **kw) for s in (3, 3, 4))
    assert torch.equal(a, b) and not torch.equal(a, c)
    chart = cfg.domain.chart()
    at_bound = (a[:5] == chart.lower) | (a[:5] == chart.upper)
    assert bool(at_bound.all()) and not bool(((a[5:] == chart.lower) | (a[5:] == chart.upper)).any())
    *_, found_a, scores_a, _ = _mine(cfg, seed=7)
    *_, found_b, scores_b, _ = _mine(cfg, seed=7)
    assert torch.equal(found_a.x, found_b.x) and torch.equal(scores_a, scores_b)


def test_plain_ccm_climbs_the_contraction_block() -> None:
    cfg = tiny_config(rccm={"robust": False})
    model, system, _, found, scores, _ = _mine(cfg, robust=False)
    torch.testing.assert_close(scores, _scores(model, system, found, cfg, robust=False),
                               rtol=RTOL64, atol=0)


def test_ccm_condition_climbs_the_contraction_block_of_a_robust_model() -> None:
    cfg = tiny_config()
    model, system, train_set, found, scores, start = _mine(cfg, condition="ccm")
    assert bool(cfg.domain.contains(*found).all()) and bool((scores >= start).all())
    with torch.no_grad():
        blk = assemble(system, model.metric, model.controller, *found, cfg.rccm.lam,
                       model.alpha, model.mu, robust=True, full_jacobian=False)
    ccm = torch.linalg.eigvalsh(0.5 * (blk.Ccm + blk.Ccm.transpose(-1, -2)))[:, -1]
    torch.testing.assert_close(scores, ccm, rtol=RTOL64, atol=0)
    # R1 interlaces Ccm: the R1 search's values bound these from above at the same points
    assert bool((violation_score(blk, True) >= ccm).all())


def test_state_mining_off_leaves_training_unchanged(tmp_path: Path) -> None:
    """With `state_keep = 0` the other state keys do nothing: the same run bit for bit."""
    plain = train(tiny_config(2), tmp_path / "plain", progress=False)
    other = tiny_config(2, mine={"state_starts": 7, "state_worst": 3, "state_steps": 2})
    off = train(other, tmp_path / "off", progress=False)
    strip = lambda h: [{k: v for k, v in r.items() if k != "elapsed_s"} for r in h]  # noqa: E731
    assert strip(plain.history) == strip(off.history)
    assert all("mine_states" not in r for r in off.history)
    a = torch.load(tmp_path / "plain" / "state.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "off" / "state.pt", weights_only=True)["model"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert torch.load(tmp_path / "off" / "state.pt", weights_only=True).get("train_set") is None


def test_state_mining_replaces_rows_apart_from_the_pool_miner_and_resumes(tmp_path: Path) -> None:
    mine = {"pool": 96, "keep": 32, "steps": 0, "state_keep": 8, "state_starts": 8,
            "state_worst": 4, "state_steps": 2, "state_condition": "ccm"}
    cfg = tiny_config(2, mine=mine)
    run = train(cfg, tmp_path / "one", progress=False)
    assert "mine_states" in run.history[0] and "mine_states" not in run.history[1]
    stored = torch.load(tmp_path / "one" / "state.pt", weights_only=True)["train_set"]
    drawn = make_datasets(cfg)[0]
    changed = (stored["x"] != drawn.x).any(-1)
    assert int(changed.sum()) == 32 + 8  # disjoint rows, none appended or lost
    stored_s = Samples(*(stored[k].double() for k in Samples._fields))
    assert bool(cfg.domain.contains(*Samples(*(t[changed] for t in stored_s)), tol=1e-5).all())
    cfg3 = tiny_config(3, mine=mine)
    straight = train(cfg3, tmp_path / "straight", progress=False)
    resumed = interrupted_then_resumed(cfg3, tmp_path / "cut", at=(1, 1))
    strip = lambda h: [{k: v for k, v in r.items() if k != "elapsed_s"}  # noqa: E731
                       for r in h]
    drop = lambda h: [{**r, "mine_states": {k: v for k, v in r.get("mine_states", {}).items()  # noqa
                                            if k != "seconds"}} for r in strip(h)]
    assert drop(resumed.history) == drop(straight.history)


@pytest.mark.parametrize("mine, message", [
    ({"state_keep": -1}, "state_keep"),
    ({"state_keep": 50, "state_starts": 30, "state_worst": 10}, "mine.state_keep"),
    ({"state_step_size": 0.0}, "state_step_size"),
    ({"state_step_size": 1.5}, "state_step_size"),
    ({"state_steps": -2}, "state_steps"),
    ({"state_starts": -1}, "state_starts"),
    ({"pool": 150, "keep": 150, "state_keep": 60}, "n_train"),
    ({"state_condition": "r2"}, "state_condition"),
])
def test_bad_state_mining_settings_are_config_errors(mine: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        tiny_config(mine=mine)


def test_plain_ccm_has_no_r1_to_mine() -> None:
    with pytest.raises(ConfigError, match="state_condition"):
        tiny_config(rccm={"robust": False}, mine={"state_keep": 4, "state_condition": "r1"})
    assert tiny_config(rccm={"robust": False},
                       mine={"state_keep": 4, "state_condition": "ccm"}).mine.state_keep == 4
