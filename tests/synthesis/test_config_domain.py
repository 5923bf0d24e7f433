"""The training config reads `[domain]` as the domain type registered for its system."""

from __future__ import annotations

import pytest

from rccm_verify.systems.box_domain import BoxDomain
from rccm_verify.systems.quadrotor.domain import QuadrotorDomain, default_domain
from rccm_verify.errors import ConfigError
from synthesis.cli import main
from synthesis.config import TrainConfig

LINEAR = {"name": "linear", "params": {"A": [[0.0, 1.0], [0.0, 0.0]], "B": [[0.0], [1.0]],
                                       "Bw": [[0.0], [1.0]], "C": [[1.0, 0.0]], "D": [[0.0]]}}
BOXES = {"x_star": {"low": [-1.0, -1.0], "high": [1.0, 1.0]},
         "err": {"low": [-0.1, -0.1], "high": [0.1, 0.1]},
         "u_star": {"low": [0.0], "high": [0.0]}, "w": {"low": [-0.2], "high": [0.2]}}


def test_quadrotor_domain_with_kind_keeps_the_default_boxes_it_leaves_out() -> None:
    cfg = TrainConfig.from_dict({"domain": {"kind": "quadrotor",
                                            "w": {"low": [0.0] * 6, "high": [0.0] * 6}}})
    assert isinstance(cfg.domain, QuadrotorDomain) and cfg.domain.w.high == (0.0,) * 6
    assert cfg.domain.err_pos == default_domain().err_pos
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


def test_linear_system_reads_a_box_domain() -> None:
    cfg = TrainConfig.from_dict({"system": LINEAR, "domain": BOXES})
    assert isinstance(cfg.domain, BoxDomain) and cfg.domain.to_dict() == BOXES
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(("data", "needle"), [
    ({"system": LINEAR}, "system 'linear' needs a [domain] table of kind 'box'"),
    ({"system": LINEAR, "domain": {"kind": "quadrotor"}},
     "a 'quadrotor' domain does not fit system 'linear'"),
    ({"domain": {"kind": "disc"}}, "unknown domain kind 'disc' (registered: box, pvtol, quadrotor)"),
    ({"system": {"name": "glider"}, "domain": {}},
     "unknown system 'glider' (registered: linear, pvtol, quadrotor)"),
])
def test_bad_domain_or_system_raises_config_error(data: dict, needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        TrainConfig.from_dict(data)
    assert needle in str(info.value)


def test_train_cli_config_naming_an_unknown_kind_exits_2(tmp_path, capsys) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('[domain]\nkind = "disc"\n', encoding="utf-8")
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    assert "unknown domain kind 'disc' (registered: box, pvtol, quadrotor)" in err
