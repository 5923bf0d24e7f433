"""Starting and stopping a training run: refusing to overwrite a run folder, checking that a
resumed run has the same config (up to the keys that may change on resume), and deferring
Ctrl-C to the next step boundary so that the run can save a resumable state.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Any, Callable, Iterator

import torch

from rccm_verify.errors import ConfigError, UserError
from synthesis.config import TrainConfig
from synthesis.run_files import RunPaths, load_state

__all__ = ["MAY_CHANGE_ON_RESUME", "deferred_sigint", "config_differences", "prepare_run"]

MAY_CHANGE_ON_RESUME = ("optim.epochs", "runtime.device")


@contextlib.contextmanager
def deferred_sigint() -> Iterator[Callable[[], bool]]:
    """While active, a first Ctrl-C only sets a flag (checked between steps); a second one
    interrupts at once. Outside the main thread signals cannot be caught: a no-op there."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    hit = {"flag": False}

    def handler(signum: int, frame: Any) -> None:
        if hit["flag"]:
            raise KeyboardInterrupt
        hit["flag"] = True

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield lambda: hit["flag"]
    finally:
        signal.signal(signal.SIGINT, previous)


def config_differences(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys (sorted, nested tables walked) whose values differ between the plain configs
    `a` and `b`, except `MAY_CHANGE_ON_RESUME`."""
    keys = sorted(set(a) | set(b))
    out = []
    for k in keys:
        path = f"{prefix}{k}"
        if isinstance(a.get(k), dict) and isinstance(b.get(k), dict):
            out += config_differences(a[k], b[k], path + ".")
        elif a.get(k) != b.get(k) and path not in MAY_CHANGE_ON_RESUME:
            out.append(path)
    return out


def prepare_run(cfg: TrainConfig, paths: RunPaths, resume: bool) -> dict[str, Any] | None:
    """The saved state to resume from (None for a fresh run) after checking the device, that a
    fresh run does not overwrite one, and that a resumed run has the same config."""
    if cfg.runtime.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("runtime.device = 'cuda' but no CUDA device is available")
    if not resume:
        if any(p.exists() for p in (paths.state, paths.best, paths.last, paths.metrics)):
            raise UserError(f"{paths.root} already holds a run; pass --resume or another --out")
        return None
    state = load_state(paths.state)
    diff = config_differences(state["config"], cfg.to_dict())
    if diff:
        raise ConfigError(f"config differs from the run being resumed at {diff[0]!r}")
    return state
