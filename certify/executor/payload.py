"""A checkpoint as plain data for worker processes, and back.

A loaded `Checkpoint` holds modules whose attributes need not pickle (functions in tables, for
one); its plain checkpoint dict (`rccm_verify.io.checkpoint.checkpoint_to_dict`: specs, float
state dicts, scalars, the domain as a table) always does, and `checkpoint_from_dict` rebuilds
the same networks from it with the same bits in the same dtype. It is our own in-memory data
sent to processes we started, not a file.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from rccm_verify.io.checkpoint import Checkpoint, checkpoint_from_dict, checkpoint_to_dict

__all__ = ["CheckpointPayload", "checkpoint_payload"]


@dataclass(frozen=True)
class CheckpointPayload:
    """The checkpoint dict `data` and the dtype its networks had (`rebuild` restores it)."""

    data: dict[str, Any]
    dtype: torch.dtype

    def rebuild(self) -> Checkpoint:
        """The checkpoint, networks in `dtype` (eval mode, no grad)."""
        return checkpoint_from_dict(self.data, dtype=self.dtype, source="executor payload")


def checkpoint_payload(ckpt: Checkpoint) -> CheckpointPayload:
    """`ckpt` as plain data (its metrics history, provenance and extra records left out)."""
    dtype = next(ckpt.metric.parameters()).dtype
    data = checkpoint_to_dict(
        system=ckpt.system, metric=ckpt.metric, controller=ckpt.controller,
        scalars={k: getattr(ckpt, k) for k in ("alpha", "mu", "lam", "m_low", "m_up")},
        domain=ckpt.domain, config=ckpt.config, seed=ckpt.seed, robust=ckpt.robust,
        versions=ckpt.versions, git_commit=ckpt.git_commit)
    return CheckpointPayload(data, dtype)
