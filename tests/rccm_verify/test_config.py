"""Tests of rccm_verify.config: TOML -> dict -> frozen dataclasses, precedence, errors."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal, Optional

import pytest

from rccm_verify.config import (
    dataclass_from_dict,
    dataclass_to_dict,
    load_dataclass,
    load_toml,
    merge_overrides,
)
from rccm_verify.errors import ConfigError


@dataclass(frozen=True)
class Optim:
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)

    def __post_init__(self) -> None:
        if self.lr <= 0:
            raise ValueError(f"lr must be positive, got {self.lr}")


@dataclass(frozen=True)
class Train:
    epochs: int
    optim: Optim = field(default_factory=Optim)
    hidden: tuple[int, ...] = (128, 128)
    estimator: Literal["exact", "random"] = "exact"
    robust: bool = True
    note: Optional[str] = None
    extra: dict = field(default_factory=dict)


def test_nested_build_converts_and_fills_defaults() -> None:
    cfg = dataclass_from_dict(Train, {"epochs": 3, "optim": {"lr": 1}, "hidden": [64]})
    assert cfg == Train(epochs=3, optim=Optim(lr=1.0), hidden=(64,))
    assert isinstance(cfg.optim.lr, float) and isinstance(cfg.hidden, tuple)
    assert dataclasses.is_dataclass(cfg) and cfg.optim.betas == (0.9, 0.999)


def test_round_trip_through_plain_dict() -> None:
    cfg = Train(epochs=2, optim=Optim(0.5, (0.8, 0.9)), hidden=(3, 4), estimator="random",
                robust=False, note="x", extra={"a": [1, 2]})
    plain = dataclass_to_dict(cfg)
    assert plain["optim"] == {"lr": 0.5, "betas": [0.8, 0.9]} and plain["hidden"] == [3, 4]
    assert dataclass_from_dict(Train, plain) == cfg


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"epochs": 1, "epoch": 2}, "'epoch'"),
        ({"epochs": 1, "optim": {"lr": 1e-3, "momentum": 0.9}}, "'optim.momentum'"),
    ],
)
def test_unknown_keys_raise_naming_the_key(data: dict, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        dataclass_from_dict(Train, data)


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({}, "missing required key 'epochs'"),
        ({"epochs": True}, "epochs: expected an integer"),
        ({"epochs": 2.0}, "epochs: expected an integer"),
        ({"epochs": 1, "optim": {"lr": "fast"}}, "optim.lr: expected a number"),
        ({"epochs": 1, "optim": {"betas": [0.9]}}, "optim.betas: expected a list of 2"),
        ({"epochs": 1, "hidden": [128, "a"]}, r"hidden\[1\]: expected an integer"),
        ({"epochs": 1, "estimator": "fancy"}, "estimator: expected one of"),
        ({"epochs": 1, "robust": 1}, "robust: expected true or false"),
        ({"epochs": 1, "note": 3}, "note: expected"),
        ({"epochs": 1, "optim": 3}, "optim: expected a table"),
        ({"epochs": 1, "optim": {"lr": -1.0}}, "optim: lr must be positive"),
    ],
)
def test_bad_values_raise_one_line(data: dict, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle) as info:
        dataclass_from_dict(Train, data)
    assert "\n" not in str(info.value)


def test_where_prefixes_the_path() -> None:
    with pytest.raises(ConfigError, match="'train.optim.wd'"):
        dataclass_from_dict(Train, {"epochs": 1, "optim": {"wd": 0}}, where="train")


def test_load_toml_reads_and_reports(tmp_path) -> None:
    good = tmp_path / "good.toml"
    good.write_text('epochs = 4\n[optim]\nlr = 0.01  # comment\nbetas = [0.5, 0.6]\n')
    assert load_toml(good) == {"epochs": 4, "optim": {"lr": 0.01, "betas": [0.5, 0.6]}}
    with pytest.raises(ConfigError, match="not found"):
        load_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("epochs = = 4\n")
    with pytest.raises(ConfigError, match="cannot parse") as info:
        load_toml(bad)
    assert "\n" not in str(info.value)


def test_merge_overrides_dotted_nested_and_none() -> None:
    data = {"epochs": 3, "optim": {"lr": 0.1, "betas": [0.9, 0.99]}}
    merged = merge_overrides(data, {"optim.lr": 0.5, "epochs": None, "train": {"seed": 1}})
    assert merged == {"epochs": 3, "optim": {"lr": 0.5, "betas": [0.9, 0.99]}, "train": {"seed": 1}}
    assert data == {"epochs": 3, "optim": {"lr": 0.1, "betas": [0.9, 0.99]}}  # not mutated
    nested = merge_overrides(data, {"optim": {"betas": [0.1, 0.2]}})
    assert nested["optim"] == {"lr": 0.1, "betas": [0.1, 0.2]}
    merged["optim"]["betas"].append(1.0)
    assert data["optim"]["betas"] == [0.9, 0.99]  # deep copy
    with pytest.raises(ConfigError, match="not a table"):
        merge_overrides(data, {"epochs.x": 1})
    with pytest.raises(ConfigError, match="invalid override key"):
        merge_overrides(data, {"optim..lr": 1})


def test_precedence_cli_over_file_over_defaults(tmp_path) -> None:
    path = tmp_path / "cfg.toml"
    path.write_text("[train]\nepochs = 4\n[train.optim]\nlr = 0.01\n")
    cfg = load_dataclass(Train, path, {"optim.lr": 0.2, "robust": None}, section="train")
    assert cfg.epochs == 4          # file
    assert cfg.optim.lr == 0.2      # CLI beats file
    assert cfg.robust is True       # default (None override = unset flag)
    assert cfg.optim.betas == (0.9, 0.999)
    with pytest.raises(ConfigError, match="'train.epoch'"):
        load_dataclass(Train, path, {"epoch": 1}, section="train")


def test_requires_python_allows_no_version_without_tomllib():
    """TOML is read with the standard library's tomllib (Python >= 3.11), so pyproject.toml must
    not admit 3.10 (which would fail on the first config file)."""
    import re
    import tomllib
    from pathlib import Path

    pyproject = Path(__file__).resolve().parents[2] / "pyproject.toml"
    spec = tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"]["requires-python"]
    found = re.fullmatch(r">=\s*3\.(\d+)", spec.strip())
    assert found is not None and int(found.group(1)) >= 11, spec
