"""`python -m synthesis --help` and `--version`: defaults from TrainConfig, exit codes, version."""

from __future__ import annotations

import importlib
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
    for code in ("0 done", "2 bad input", "4 internal error", "130 interrupted"):
        assert code in text
    top = " ".join(_output(["--help"], capsys).split())
    assert "Train a neural robust control contraction metric" in top and "exit codes" in top


QUICK = __import__("pathlib").Path(__file__).resolve().parents[2] / "synthesis" / "configs" \
    / "quick.toml"


def _train_raising(monkeypatch: pytest.MonkeyPatch, exc: BaseException) -> None:
    def fail(*args, **kwargs):
        raise exc

    module = importlib.import_module("synthesis.train")  # the package exports a function too
    monkeypatch.setattr(module, "train", fail)


def test_a_defect_is_one_line_and_exit_4(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.delenv("RCCM_VERIFY_TRACEBACK", raising=False)
    _train_raising(monkeypatch, RuntimeError("broken invariant"))
    assert main(["train", "--config", str(QUICK), "--out", str(tmp_path / "r")]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: internal error RuntimeError at ")
    assert "broken invariant" in err[0] and "RCCM_VERIFY_TRACEBACK=1" in err[0]


def test_the_traceback_switch_re_raises_a_defect(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("RCCM_VERIFY_TRACEBACK", "1")
    _train_raising(monkeypatch, RuntimeError("broken invariant"))
    with pytest.raises(RuntimeError, match="broken invariant"):
        main(["train", "--config", str(QUICK), "--out", str(tmp_path / "r")])


def test_an_unwritable_folder_is_bad_input(tmp_path, capsys, monkeypatch) -> None:
    _train_raising(monkeypatch, PermissionError(13, "Permission denied", str(tmp_path / "r")))
    assert main(["train", "--config", str(QUICK), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: cannot write or read {tmp_path / 'r'}: Permission denied"
