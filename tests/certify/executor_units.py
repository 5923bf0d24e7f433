"""Top-level work-unit functions for the executor tests (workers import them by name)."""

from __future__ import annotations

import os

import torch

__all__ = ["square_sum", "scaled", "die_on", "refuse"]


def square_sum(unit: tuple[int, int]) -> tuple[int, float]:
    """`(i, sum of squares of a seeded float64 draw of size n)` for `unit = (i, n)`."""
    i, n = unit
    x = torch.randn(n, generator=torch.Generator().manual_seed(i), dtype=torch.float64)
    return i, float((x * x).sum())


def scaled(shared: torch.Tensor, unit: int) -> torch.Tensor:
    """`shared * unit` (tests the data every unit shares)."""
    return shared * unit


def die_on(unit: int) -> int:
    """Return `unit`, except that unit 3 ends its worker process at once (a lost worker)."""
    if unit == 3:
        os._exit(7)
    return unit


def refuse(unit: int) -> int:
    """Raise `InputError` for unit 2 (a unit's own error must reach the caller unchanged)."""
    from rccm_verify.errors import InputError

    if unit == 2:
        raise InputError("unit 2 is refused")
    return unit
