"""Bounds on float64 rounding errors, the base of the rigorous interval arithmetic.

Round-to-nearest float64 with unit roundoff `u = 2^-53`; `gamma_n = n u / (1 - n u)` bounds the
relative error of `n` roundings (Higham, Accuracy and Stability of Numerical Algorithms, ch. 3).
Assumed: torch's `tanh`, `sin`, `cos` err by at most `ELEMENTARY_ULPS` ulps (absolute
`ELEMENTARY_ULPS * ULP_ONE` as |f| <= 1) and `eigvalsh` is backward stable (`eig_error_bound`).
No rounding-mode control is needed: every bound adds its own rounding error.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["UNIT_ROUNDOFF", "ULP_ONE", "UNDERFLOW_PAD", "ELEMENTARY_ULPS", "gamma", "round_up",
           "abs_sum_upper", "eig_error_bound"]

UNIT_ROUNDOFF = 2.0**-53  # u of float64
ULP_ONE = 2.0**-52  # ulp of 1.0
UNDERFLOW_PAD = 1e-290  # covers every underflow error of the interval products
ELEMENTARY_ULPS = 4.0  # assumed accuracy of torch.tanh / sin / cos, in ulps


def gamma(n: int) -> float:
    """`gamma_n = n u / (1 - n u)`: relative error bound of `n` roundings."""
    return n * UNIT_ROUNDOFF / (1.0 - n * UNIT_ROUNDOFF)


def round_up(value: Tensor, n: int = 4) -> Tensor:
    """Upper bound of the exact value of a nonnegative `value` computed with <= n roundings."""
    return value * (1.0 + 2.0 * gamma(n)) + UNDERFLOW_PAD


def abs_sum_upper(gen: Tensor) -> Tensor:
    """Upper bound of `sum_k |gen[k]|` for `gen (K, *S)`, shape `(*S)`."""
    return round_up(gen.abs().sum(dim=0), gen.shape[0] + 1)


def eig_error_bound(a: Tensor) -> Tensor:
    """Bound on |eigvalsh(a) - exact eigenvalues| for symmetric `a (..., n, n)`, shape `(...)`.

    LAPACK's symmetric eigensolvers are backward stable: the computed eigenvalues are exact for
    `a + e` with `||e||_2 <= p(n) u ||a||_2`; by Weyl each eigenvalue moves at most that much. We
    take the generous `p(n) = 64 n^2` and `||a||_F >= ||a||_2`.
    """
    n = a.shape[-1]
    return round_up(64.0 * n * n * UNIT_ROUNDOFF * torch.linalg.matrix_norm(a), n * n + 4)
