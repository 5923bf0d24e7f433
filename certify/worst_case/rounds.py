"""What the two searches over cells share (`certify.worst_case.search` for Ccm, R1 and R2,
`certify.worst_case.metric_cells` for the metric bound): the check of their settings, the
halving of cells along their widest coordinate and the cut of a round into equal work units.
Cells are boxes `[lo, hi] (B, d)`; everything is deterministic in its inputs."""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from rccm_verify.errors import InputError

__all__ = ["check_search_settings", "equal_cuts", "halve_widest"]


def check_search_settings(max_cells: Any, time_cap_s: Any, seed: Any, batch: Any,
                          round_parents: Any, stall_cells: Any = 0) -> None:
    """`InputError` (one line naming the setting) unless `max_cells`, `batch`, `round_parents`
    are positive integers, `stall_cells` a non-negative one, `seed` in `[0, 2^23)` and
    `time_cap_s` None or a positive finite number."""
    for name, value, least in (("max_cells", max_cells, 1), ("batch", batch, 1),
                               ("round_parents", round_parents, 1),
                               ("stall_cells", stall_cells, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            kind = "a positive" if least else "a non-negative"
            raise InputError(f"{name} must be {kind} integer, got {value!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**23:
        raise InputError(f"seed must be an integer in [0, 2^23), got {seed!r}")
    if time_cap_s is not None and (isinstance(time_cap_s, bool)
                                   or not isinstance(time_cap_s, (int, float))
                                   or not time_cap_s > 0 or not math.isfinite(time_cap_s)):
        raise InputError(f"time_cap_s must be a positive number or None, got {time_cap_s!r}")


def halve_widest(lo: Tensor, hi: Tensor, rel: Tensor,
                 splittable: Tensor) -> tuple[Tensor, Tensor]:
    """Children `(2 B, d)` of cells `(B, d)`, halved along the widest splittable coordinate
    relative to the box (`rel = 1 / box width`; the first of equal widths); child `2 i` is the
    lower half of parent `i`."""
    size = torch.where(splittable, (hi - lo) * rel, torch.full_like(lo, -1.0))
    dim = size.argmax(dim=1)
    rows = torch.arange(lo.shape[0])
    mid = 0.5 * (lo[rows, dim] + hi[rows, dim])
    hi_a, lo_b = hi.clone(), lo.clone()
    hi_a[rows, dim] = mid
    lo_b[rows, dim] = mid
    return (torch.stack([lo, lo_b], 1).reshape(-1, lo.shape[1]),
            torch.stack([hi_a, hi], 1).reshape(-1, lo.shape[1]))


def equal_cuts(n: int, batch: int) -> list[tuple[int, int]]:
    """`[(a, b), ...]`: `n` cells cut into `max(1, n // batch)` units of equal size (each at
    least `batch` cells when `n` is: a round of 4096 is 4 units of 1024, which two workers share
    evenly)."""
    k = max(1, n // batch)
    cuts = [n * i // k for i in range(k + 1)]
    return list(zip(cuts[:-1], cuts[1:]))
