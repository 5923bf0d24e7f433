"""Tests of synthesis.config and the shipped TOML files."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from rccm_verify.errors import ConfigError
from synthesis.config import TrainConfig, load_train_config

CONFIGS = Path(__file__).resolve().parents[2] / "synthesis" / "configs"
SHIPPED = ("quadrotor_rccm", "quadrotor_ccm", "quadrotor_rccm_spiral", "quadrotor_rccm_certify",
           "quadrotor_rccm_worst", "quadrotor_ccm_certify", "quick")


def test_defaults_are_the_papers_hyperparameters() -> None:
    cfg = TrainConfig()
    assert (cfg.rccm.lam, cfg.rccm.m_low, cfg.rccm.m_up, cfg.rccm.alpha_low) == (0.5, 0.1, 10.0, 0.7)
    assert (cfg.optim.lr, cfg.optim.lr_step_epochs, cfg.optim.lr_gamma, cfg.optim.epochs) == (
        1e-3, 10, 0.1, 30)
    assert (cfg.data.n_train, cfg.data.n_val, cfg.data.batch_size) == (131072, 32768, 1024)
    assert cfg.loss.estimator == "exact" and cfg.loss.margin == pytest.approx(0.1 * 0.5)
    assert cfg.model.metric.in_indices == tuple(range(3, 15)) and cfg.model.width == 45


def _flat(data: object, prefix: str = "") -> dict[str, object]:
    if isinstance(data, dict):
        return {k: v for key, val in data.items() for k, v in _flat(val, f"{prefix}.{key}").items()}
    if isinstance(data, list):
        return {k: v for i, val in enumerate(data) for k, v in _flat(val, f"{prefix}[{i}]").items()}
    return {prefix: data}


def test_paper_toml_equals_the_defaults() -> None:
    """The TOML repeats the defaults for documentation; they must not drift apart.

    Floats compare to 1e-12 relative: the TOML writes 6.81 where the default computes 9.81 - 3.
    """
    got, want = _flat(load_train_config(CONFIGS / "quadrotor_rccm.toml").to_dict()), _flat(
        TrainConfig().to_dict())
    assert got.keys() == want.keys()
    for key, value in want.items():
        assert got[key] == (pytest.approx(value, rel=1e-12) if isinstance(value, float) else value), key


def test_ccm_toml_differs_from_the_paper_config_only_in_robust() -> None:
    ccm = load_train_config(CONFIGS / "quadrotor_ccm.toml")
    assert ccm.rccm.robust is False
    paper = load_train_config(CONFIGS / "quadrotor_rccm.toml")
    assert ccm.to_dict() | {"rccm": None} == paper.to_dict() | {"rccm": None}
    assert ccm.rccm == paper.rccm.__class__(**{**vars(paper.rccm), "robust": False})


@pytest.mark.parametrize("name", SHIPPED)
def test_every_toml_key_has_a_comment(name: str) -> None:
    for number, line in enumerate((CONFIGS / f"{name}.toml").read_text().splitlines(), 1):
        if re.match(r"^\s*[A-Za-z_][\w.]*\s*=", line) or line.startswith("["):
            assert "#" in line, f"{name}.toml:{number} has no comment: {line!r}"


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_configs_load(name: str) -> None:
    cfg = load_train_config(CONFIGS / f"{name}.toml")
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg  # resolved config round-trips


def test_overrides_take_precedence_over_the_file() -> None:
    cfg = load_train_config(CONFIGS / "quadrotor_rccm.toml",
                            {"seed": 7, "optim.epochs": 2, "runtime.device": None})
    assert (cfg.seed, cfg.optim.epochs, cfg.runtime.device) == (7, 2, "cpu")


def test_margin_default_follows_lambda() -> None:
    assert TrainConfig.from_dict({"rccm": {"lam": 2.0}}).loss.margin == pytest.approx(0.2)
    assert TrainConfig.from_dict({"rccm": {"lam": 2.0}, "loss": {"margin": 0.0}}).loss.margin == 0.0


def test_partial_domain_keeps_default_boxes() -> None:
    cfg = TrainConfig.from_dict({"domain": {"w": {"low": [0.0] * 6, "high": [0.0] * 6}}})
    assert cfg.domain.w.high == (0.0,) * 6
    assert cfg.domain.ref_rpy.high[2] == pytest.approx(math.pi)


@pytest.mark.parametrize("data, key", [
    ({"bogus": 1}, "bogus"),
    ({"optim": {"lrr": 1e-3}}, "optim.lrr"),
    ({"optim": {"lr": "fast"}}, "optim.lr"),
    ({"rccm": {"m_low": 20.0}}, "m_low"),
    ({"rccm": {"lam": -1.0}}, "lam"),
    ({"rccm": {"alpha_weight": 0.0}}, "alpha_weight"),
    ({"loss": {"estimator": "maybe"}}, "loss.estimator"),
    ({"data": {"batch_size": 10, "n_train": 5}}, "batch_size"),
    ({"runtime": {"device": "tpu"}}, "runtime.device"),
    ({"domain": {"w": {"low": [0.0] * 5, "high": [0.0] * 5}}}, "w"),
    ({"seed": -3}, "seed"),
    ({"system": {"params": {"mass": -1.0}}}, "mass"),
    ({"system": {"name": "blimp"}}, "blimp"),
    ({"loss": {"c1_box_weight": -1.0}}, "c1_box_weight"),
    ({"loss": {"c1_weight": -0.5}}, "c1_weight"),
    ({"loss": {"c1_weight": float("inf")}}, "c1_weight"),
    ({"data": {"c1_box_batch": 0}}, "c1_box_batch"),
    ({"system": {"name": "linear", "params": {"A": [[0.0, 1.0], [0.0, 0.0]], "B": [[0.0], [1.0]],
                                              "Bw": [[1.0], [0.0]], "C": [[1.0, 0.0]],
                                              "D": [[0.0]]}},
      "loss": {"c1_box_weight": 1.0}}, "c1_box_weight"),
])
def test_bad_values_raise_config_error_naming_the_key(data: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(key)) as info:
        TrainConfig.from_dict(data)
    assert "\n" not in str(info.value)


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_train_config(tmp_path / "nope.toml")
