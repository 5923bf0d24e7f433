"""Rigorous interval arithmetic (float64, batched) with optional first-order generators.

An `Interval(mid, rad, gen)` with `mid, rad (*S)` and `gen (K, *S)` or None stands for the set
`{mid + sum_k d_k gen[k] + e : d in [-1, 1]^K, |e| <= rad}`; with `gen=None` it is the
midpoint-radius interval `|y - mid| <= rad`. The `K` symbols are shared (the cell coordinates,
`Interval.cell(c, h)`: `xi = c + h * d`), so first-order dependencies cancel exactly and only
second-order terms go to `rad` (affine arithmetic / first-order Taylor models with an interval
remainder; plain intervals are the special case). Nonlinear functions take, entry by entry, the
narrower of the Taylor enclosure (remainder `0.5 sup|f''| t^2` on the range) and the range itself.

Rigor: every operation encloses the exact real result. It adds a bound on its own rounding error
in round-to-nearest float64 (`u = 2^-53`, `gamma_n = n u / (1 - n u)`, Higham ch. 3; products as
in Rump, BIT 39, 1999), so no rounding-mode control is needed. Assumed: torch's `tanh`, `sin`,
`cos` err by at most 4 ulps (absolute `4 eps` as |f| <= 1) and `eigvalsh` is backward
stable (`eig_error_bound`). The generic functions accept tensors or intervals, so one formula
serves the point evaluation and the enclosure. Products act on the last axes, torch broadcasting.

This module is the one namespace callers use (`from certify import interval as iv`); the code
lives in `certify.rounding` (error bounds), `certify.interval_core` (the `Interval` type and
arithmetic) and `certify.interval_elementary` (tanh, sin, cos, rotations).
"""

from __future__ import annotations

from certify.interval_core import (
    Interval,
    Value,
    add,
    linear,
    matmul,
    matrix_of,
    max_deviation,
    mul,
    norm2_upper,
    stack,
    sub,
    transpose,
)
from certify.interval_elementary import cos, dtanh, rotation_from_euler, sin, tanh
from certify.rounding import eig_error_bound, round_up

__all__ = [
    "Interval", "Value", "add", "sub", "mul", "matmul", "linear", "transpose", "stack",
    "matrix_of", "tanh", "dtanh", "sin", "cos", "rotation_from_euler", "eig_error_bound",
    "norm2_upper", "max_deviation", "round_up",
]
