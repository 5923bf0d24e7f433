"""The files of a training run folder: the best model is named after the run, so that its
certificate is titled after it, and a folder holding `ckpt.pt` keeps that file on `--resume`;
a damaged `state.pt` is reported in one line."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.errors import CheckpointError
from synthesis.run_files import LEGACY_BEST, RunPaths, load_state
from synthesis.train import train
from tests.synthesis.tiny import tiny_config


def test_best_model_is_named_after_the_run_folder_not_ckpt(tmp_path: Path) -> None:
    result = train(tiny_config(epochs=1), tmp_path / "runs" / "hover_gain", progress=False)
    run = tmp_path / "runs" / "hover_gain"
    assert result.paths.best == run / "hover_gain.pt"
    assert not (run / LEGACY_BEST).exists()
    assert load_checkpoint(run / "hover_gain.pt", dtype=torch.float32).provenance["epoch"] == 1


def test_run_name_never_collides_with_the_other_run_files(tmp_path: Path) -> None:
    assert RunPaths(tmp_path / "last").best == tmp_path / "last" / "last_best.pt"
    assert RunPaths(tmp_path / "state").best == tmp_path / "state" / "state_best.pt"
    assert RunPaths(tmp_path / "a" / "..").best.name == f"{tmp_path.name}.pt"


def test_resume_continues_a_run_folder_that_holds_ckpt_pt(tmp_path: Path) -> None:
    run = tmp_path / "old"
    last = {"select_on": "last"}  # every epoch is the best: the resumed epoch must be written
    train(tiny_config(epochs=1, runtime=last), run, progress=False)
    (run / "old.pt").rename(run / LEGACY_BEST)  # a run folder with the fixed best-model name
    result = train(tiny_config(epochs=2, runtime=last), run, resume=True, progress=False)
    assert result.paths.best == run / LEGACY_BEST and not (run / "old.pt").exists()
    assert [rec["epoch"] for rec in result.history] == [1, 2]
    assert load_checkpoint(run / LEGACY_BEST, dtype=torch.float32).provenance["epoch"] == 2


def test_damaged_training_state_reads_in_one_line_without_a_torch_warning(tmp_path: Path,
                                                                          recwarn) -> None:
    state = tmp_path / "state.pt"
    state.write_bytes(b"\x80\x04" + bytes(range(256)) * 4)  # a protocol-4 header, then junk
    with pytest.raises(CheckpointError, match="not a torch checkpoint") as info:
        load_state(state)
    assert "\n" not in str(info.value) and [str(w.message) for w in recwarn] == []
