"""Counter-based uniform randoms: the same numbers for the same `(seed, index)`, wherever computed.

`counter_uniforms(seed, ids, d)` gives row `i` the `d` uniforms of item `ids[i]` (a cell's place
in the refinement's order, say) as a pure function of `(seed, ids[i], coordinate)`: no stream is
consumed, so a work unit computes the probes of its own cells in any process and in any order,
and every backend gets the same bits. Each number is splitmix64 (Steele, Lea and Flood,
"Fast splittable pseudorandom number generators", OOPSLA 2014) of the key
`splitmix64(seed) + ids[i] * d + coordinate` (mod 2^64), its top 53 bits scaled to [0, 1).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from rccm_verify.errors import InputError

__all__ = ["counter_uniforms"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _mix(z: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser of `z + golden` (uint64, wrapping)."""
    z = z + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def counter_uniforms(seed: int, ids: Tensor, d: int) -> Tensor:
    """`(B, d)` float64 uniforms in [0, 1) for the items `ids (B,)` (non-negative integers)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**64:
        raise InputError(f"seed must be an integer in [0, 2^64), got {seed!r}")
    if isinstance(d, bool) or not isinstance(d, int) or d < 1:
        raise InputError(f"d must be a positive integer, got {d!r}")
    index = ids.detach().cpu().to(torch.int64).numpy()
    if index.ndim != 1 or (index < 0).any():
        raise InputError("ids must be a 1-D tensor of non-negative integers")
    with np.errstate(over="ignore"):
        base = _mix(np.array([seed], dtype=np.uint64))
        key = base + index.astype(np.uint64)[:, None] * np.uint64(d) \
            + np.arange(d, dtype=np.uint64)[None, :]
        z = _mix(key)
    return torch.from_numpy((z >> np.uint64(11)).astype(np.float64) * 2.0**-53)
