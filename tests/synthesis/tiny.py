"""A tiny training configuration shared by the synthesis tests (seconds per run)."""

from __future__ import annotations

from pathlib import Path

import pytest

from synthesis.config import TrainConfig
from synthesis.train import TrainResult, train


def tiny_config(epochs: int = 2, **sections: dict) -> TrainConfig:
    """Width-16 networks, 192 training and 64 validation samples; `sections` override tables."""
    net = {"hidden": [16]}
    data = {"model": {"metric": net, "k1": net, "k2": net, "width": 4},
            "data": {"n_train": 192, "n_val": 64, "batch_size": 64, "val_batch_size": 64},
            "optim": {"epochs": epochs, "lr": 1e-2, "lr_step_epochs": 1}}
    for key, value in sections.items():
        data[key] = {**data.get(key, {}), **value}
    return TrainConfig.from_dict(data)


def interrupted_then_resumed(cfg: TrainConfig, folder: Path, at: tuple[int, int]) -> TrainResult:
    """Train `cfg` into `folder`, Ctrl-C after step `at = (epoch, step)`, then resume to the end."""

    def stop(epoch: int, step: int) -> None:
        if (epoch, step) == at:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, folder, progress=False, on_step=stop)
    return train(cfg, folder, resume=True, progress=False)
