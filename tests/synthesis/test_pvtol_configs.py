"""The planar quadrotor's shipped configs (synthesis/configs/pvtol_rccm.toml, pvtol_ccm.toml):
each parses and round-trips, comments every key, trains on the plant's default domain (the
published peer's) with the full-state output, and runs two epochs (so the mining after the
first one runs too) at a tiny data size into a checkpoint that loads with that domain."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.pvtol.domain import PVTOLDomain, default_domain
from synthesis.config import TrainConfig, load_train_config
from synthesis.train import train

CONFIGS = Path(__file__).resolve().parents[2] / "synthesis" / "configs"
ROBUST = {"pvtol_rccm": True, "pvtol_ccm": False}

# Sizes only: every other key (networks, rates, losses, mining's kind) stays the file's.
TINY = {"data.n_train": 256, "data.n_val": 128, "data.batch_size": 128,
        "data.val_batch_size": 128, "optim.epochs": 2, "mine.pool": 128, "mine.keep": 32,
        "mine.state_keep": 8, "mine.state_starts": 8, "mine.state_worst": 4,
        "mine.state_steps": 2}


@pytest.mark.parametrize("name", sorted(ROBUST))
def test_config_parses_on_the_peer_domain(name: str) -> None:
    cfg = load_train_config(CONFIGS / f"{name}.toml")
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.system.name == "pvtol" and cfg.system.params["output"] == "state"
    assert isinstance(cfg.domain, PVTOLDomain) and cfg.domain == default_domain()
    assert cfg.rccm.robust is ROBUST[name]
    assert cfg.runtime.threads == 1 and cfg.runtime.device == "cpu"


@pytest.mark.parametrize("name", sorted(ROBUST))
def test_every_key_has_a_comment(name: str) -> None:
    for number, line in enumerate((CONFIGS / f"{name}.toml").read_text().splitlines(), 1):
        if re.match(r"^\s*[A-Za-z_][\w.]*\s*=", line) or line.startswith("["):
            assert "#" in line, f"{name}.toml:{number} has no comment: {line!r}"


@pytest.mark.parametrize("name", sorted(ROBUST))
def test_config_trains_at_a_tiny_size(name: str, tmp_path: Path) -> None:
    cfg = load_train_config(CONFIGS / f"{name}.toml", TINY)
    result = train(cfg, tmp_path / "run", progress=False)
    assert [r["epoch"] for r in result.history] == [1, 2]
    assert "mine_states" in result.history[0]  # the worst-case state search ran
    ckpt = load_checkpoint(result.paths.best)
    assert ckpt.system.name == "pvtol" and ckpt.robust is ROBUST[name]
    assert ckpt.domain == default_domain() and ckpt.lam == cfg.rccm.lam


@pytest.mark.parametrize("name", sorted(ROBUST))
def test_shipped_checkpoint_was_trained_from_the_config(name: str) -> None:
    path = CONFIGS.parents[1] / "checkpoints" / f"{name}.pt"
    ckpt = load_checkpoint(path)
    assert ckpt.config == load_train_config(CONFIGS / f"{name}.toml").to_dict()
    assert ckpt.provenance["epoch"] == ckpt.config["optim"]["epochs"]  # select_on = "last"
