"""Files of a training run folder, all written atomically (temp file + `os.replace`).

    config.json    resolved TrainConfig (every value filled in)
    metrics.jsonl  one JSON object per finished epoch
    NAME.pt        best-on-validation model (rccm_verify.io.checkpoint format), named after the
                   run folder NAME so that its certificate is titled after the run; a folder
                   that already holds a `ckpt.pt` keeps that name, so `--resume` continues it
    last.pt        latest model, same format
    state.pt       resumable training state: model, optimizer and scheduler state dicts,
                   epoch, next step, running epoch sums, best score, history (plain data and
                   tensors only, read back with `torch.load(weights_only=True)`)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from rccm_verify.io.atomic import atomic_path, write_text_atomic
from rccm_verify.io.checkpoint import save_checkpoint
from rccm_verify.errors import CheckpointError
from rccm_verify.io.safe_load import safe_torch_load
from synthesis.config import TrainConfig
from synthesis.model import RCCMModel

__all__ = ["RunPaths", "STATE_FORMAT", "LEGACY_BEST", "save_model", "save_state", "load_state",
           "write_metrics", "write_config"]

STATE_FORMAT = "rccm-verify-train-state"
_STATE_VERSION = 1
LEGACY_BEST = "ckpt.pt"  # best-model name of run folders from earlier versions, kept there
_TAKEN = ("last", "state")  # stems of the other .pt files of a run folder


@dataclass(frozen=True)
class RunPaths:
    """The artifact paths inside a run folder `root`."""

    root: Path

    @property
    def config(self) -> Path:
        """`config.json`: the resolved `TrainConfig` of the run."""
        return self.root / "config.json"

    @property
    def metrics(self) -> Path:
        """`metrics.jsonl`: one JSON record per finished epoch."""
        return self.root / "metrics.jsonl"

    @property
    def name(self) -> str:
        """The run's name: the folder's (`runs/rccm` -> `rccm`), `NAME_best` if that is taken."""
        name = Path(os.path.abspath(self.root)).name or "model"
        return f"{name}_best" if name in _TAKEN else name

    @property
    def best(self) -> Path:
        """`NAME.pt`: the checkpoint of the epoch selected by `runtime.select_on` (`ckpt.pt`
        where the folder already holds one, so that a resumed run keeps its file)."""
        legacy = self.root / LEGACY_BEST
        return legacy if legacy.is_file() else self.root / f"{self.name}.pt"

    @property
    def last(self) -> Path:
        """`last.pt`: the checkpoint of the last finished (or interrupted) epoch."""
        return self.root / "last.pt"

    @property
    def state(self) -> Path:
        """`state.pt`: the training state that `--resume` continues from."""
        return self.root / "state.pt"


def write_config(path: Path, cfg: TrainConfig) -> None:
    """Write `cfg` as indented JSON (`TrainConfig.to_dict`), atomically."""
    write_text_atomic(path, json.dumps(cfg.to_dict(), indent=2) + "\n")


def write_metrics(path: Path, history: list[dict[str, Any]]) -> None:
    """Rewrite `metrics.jsonl` from the whole history (small), so it is never half-written."""
    write_text_atomic(path, "".join(json.dumps(rec) + "\n" for rec in history))


def save_model(path: Path, model: RCCMModel, system, cfg: TrainConfig,
               history: list[dict[str, Any]], provenance: dict[str, Any]) -> None:
    """A `rccm_verify.io.checkpoint` file of the model (networks in their training dtype)."""
    save_checkpoint(
        path, system=system, metric=model.metric, controller=model.controller,
        scalars={"alpha": float(model.alpha.detach()), "mu": float(model.mu.detach()), "lam": cfg.rccm.lam,
                 "m_low": cfg.rccm.m_low, "m_up": cfg.rccm.m_up},
        domain=cfg.domain, config=cfg.to_dict(), seed=cfg.seed, robust=cfg.rccm.robust,
        metrics_history=history, provenance=provenance,
    )


def save_state(path: Path, *, cfg: TrainConfig, model: RCCMModel,
               optimizer: torch.optim.Optimizer, scheduler: Any, epoch: int, step: int,
               sums: dict[str, float], best: float | None, best_epoch: int | None,
               history: list[dict[str, Any]], elapsed_s: float,
               train_set: dict[str, torch.Tensor] | None = None) -> None:
    """Everything needed to continue the run exactly where it stopped (`train_set`: the
    training tensors by `Samples` field, kept when mining changes them)."""
    data = {
        "format": STATE_FORMAT, "version": _STATE_VERSION, "config": cfg.to_dict(),
        "epoch": epoch, "step": step, "sums": dict(sums), "best": best, "best_epoch": best_epoch,
        "history": list(history), "elapsed_s": elapsed_s,
        "model": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
    }
    if train_set is not None:
        data["train_set"] = {k: v.detach().cpu().clone() for k, v in train_set.items()}
    with atomic_path(path) as tmp:
        torch.save(data, tmp)


def load_state(path: Path) -> dict[str, Any]:
    """Read `state.pt`; `CheckpointError` (one line) if it is missing, foreign or damaged."""
    if not path.is_file():
        raise CheckpointError(f"no resumable state in {path.parent} ({path.name} not found)")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read training state {path}: {exc.strerror or exc}") from None
    data = safe_torch_load(raw, f"training state {path}")
    if not isinstance(data, dict) or data.get("format") != STATE_FORMAT:
        raise CheckpointError(f"{path} is not a training state of this package")
    if data.get("version") != _STATE_VERSION:
        raise CheckpointError(f"{path}: unknown training-state version {data.get('version')!r}")
    missing = [k for k in ("config", "epoch", "step", "sums", "best", "best_epoch", "history",
                           "model", "optimizer", "scheduler", "elapsed_s") if k not in data]
    if missing:
        raise CheckpointError(f"{path}: training state lacks {missing[0]!r}")
    return data
