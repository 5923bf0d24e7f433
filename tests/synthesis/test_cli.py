"""`python -m synthesis --help` and `--version`: defaults from TrainConfig, exit codes, version."""

from __future__ import annotations

import importlib.metadata

import pytest

from synthesis.cli import main
from synthesis.config import TrainConfig


def _output(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 0
    return capsys.readouterr().out


def test_version_flag_was_missing(capsys: pytest.CaptureFixture) -> None:
    out = _output(["--version"], capsys)
    assert out.strip() == f"python -m synthesis {importlib.metadata.version('rccm-verify')}"


def test_train_help_shows_defaults_and_exit_codes(capsys: pytest.CaptureFixture) -> None:
    text = " ".join(_output(["train", "--help"], capsys).split())
    d = TrainConfig()
    assert f"(default {d.seed})" in text and f"(default {d.optim.epochs})" in text
    assert f"(default {d.runtime.device})" in text
    for code in ("0 done", "2 bad input", "130 interrupted"):
        assert code in text
    top = " ".join(_output(["--help"], capsys).split())
    assert "Train a neural robust control contraction metric" in top and "exit codes" in top
