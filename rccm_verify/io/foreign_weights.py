"""Checked reading of state dicts from other people's checkpoint files (the importers of
`studies/`): every expected key present, no other key, every tensor of its expected shape and
finite, returned in float64. Each problem is one `CheckpointError` line naming `key.name`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from rccm_verify.errors import CheckpointError

__all__ = ["checked_state_dict"]


def checked_state_dict(sd: Any, key: str, shapes: Mapping[str, tuple[int, ...]]
                       ) -> dict[str, Tensor]:
    """`{name: float64 tensor}` of the state dict `sd` stored under `key`, checked against
    `shapes` (`{name: shape}`); `sd` must already be a mapping."""
    extra = sorted(set(sd) - set(shapes))
    if extra:
        raise CheckpointError(f"{key}: unexpected key {key}.{extra[0]}")
    for name, shape in shapes.items():
        if name not in sd:
            raise CheckpointError(f"{key}: missing key {key}.{name}")
        t = sd[name]
        if not isinstance(t, Tensor) or tuple(t.shape) != shape:
            got = tuple(t.shape) if isinstance(t, Tensor) else type(t).__name__
            raise CheckpointError(f"{key}.{name}: expected shape {shape}, got {got}")
        if not bool(torch.isfinite(t).all()):
            raise CheckpointError(f"{key}.{name}: contains NaN or inf")
    return {k: sd[k].detach().to(torch.float64) for k in shapes}
