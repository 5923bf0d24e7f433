"""Rigorous interval arithmetic (float64, batched) with optional first-order generators.

The one namespace callers use (`from certify.gridding import interval as iv`). An `Interval` encloses a
set of tensors by a midpoint, first-order generators over shared symbols (the cell coordinates)
and a remainder, so first-order dependencies cancel exactly (affine arithmetic / first-order
Taylor models; plain intervals are the special case). Every operation encloses the exact real
result including its own float64 rounding, without rounding-mode control. The generic functions
accept tensors or intervals, so one formula serves the point evaluation and the enclosure.

The code lives in `certify.gridding.interval.rounding` (rounding-error bounds and the assumptions on torch's
elementary functions and eigensolver), `certify.gridding.interval.core` (the `Interval` type, its set
semantics and the arithmetic) and `certify.gridding.interval.elementary` (tanh, tanh', sin, cos, rotations).
"""

from __future__ import annotations

from certify.gridding.interval.core import (
    Interval,
    Value,
    add,
    lift,
    linear,
    matmul,
    matrix_of,
    max_deviation,
    mul,
    norm2_upper,
    stack,
    sub,
    symbols,
    transpose,
)
from certify.gridding.interval.elementary import cos, dtanh, rotation_from_euler, sin, tanh
from certify.gridding.interval.rounding import eig_error_bound, round_up

__all__ = [
    "Interval", "Value", "add", "sub", "mul", "matmul", "linear", "transpose", "stack",
    "matrix_of", "tanh", "dtanh", "sin", "cos", "rotation_from_euler", "eig_error_bound",
    "norm2_upper", "max_deviation", "round_up", "lift", "symbols",
]
