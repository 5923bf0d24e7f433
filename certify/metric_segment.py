"""The best corrected metric on the segment from the scaled optimum `c* M` to the SDP's `c M + N`.

For a fixed set of points, the triples `(M', mu, alpha)` that meet R1 and R2 with `alpha >= mu`
form a convex set: for `M' = c M + N` the contraction block `c Ccm + N Acal + Acal^T N + 2 lam N`
and every other block are linear in `(c, N, mu, alpha)`. So the least gain of a metric,
`h(c, N) = fixed_metric_gain(...)[1]`, is convex in `(c, N)` (infinite where `Ccm' < 0` fails),
and so is its restriction to a segment. On
  `theta -> ((1 - theta) c0 + theta c1, theta N1)`, `theta in [0, 1]`,
`theta = 0` is the closed-form optimum of the scaled family (vertex-exact on the pool) and
`theta = 1` the SDP's corrected metric, which the solver may return at reduced accuracy or fit
to an active set that misses other points. A golden-section search on the exact eigenvalue
gain finds the best metric in between, so the corrected family is never reported worse than
the scaled one. Every value here is an eigenvalue evaluation, not a solver's number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from certify.gain import corrected_blocks, fixed_metric_gain
from rccm_verify.errors import InputError

__all__ = ["SegmentGain", "segment_metric", "segment_gain"]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0  # 0.618...


@dataclass(frozen=True)
class SegmentGain:
    """Best point of the segment: `theta`, its metric `c`, `N (q, q)`, its tight `(mu, alpha)`
    on the given points, and the number of gain evaluations."""

    theta: float
    c: float
    N: np.ndarray
    mu: float
    alpha: float
    evaluations: int


def segment_metric(theta: float, c0: float, c1: float, N1: np.ndarray) -> tuple[float, np.ndarray]:
    """`(c, N)` at `theta`: `c = (1 - theta) c0 + theta c1`, `N = theta N1`."""
    return (1.0 - theta) * c0 + theta * c1, theta * np.asarray(N1, dtype=np.float64)


def _gain_at(parts: tuple[torch.Tensor, ...], lam: float, c: float, N: np.ndarray
             ) -> tuple[float, float]:
    Ccm, M, E_w, Ccal, Acal = parts
    if c < 0.0:
        return math.inf, math.inf
    Cp, Mp = corrected_blocks(Ccm, M, lam, c, torch.as_tensor(N), Acal)
    return fixed_metric_gain(Cp, Mp, E_w, Ccal, lam)


def segment_gain(Ccm: torch.Tensor, M: torch.Tensor, E_w: torch.Tensor, Ccal: torch.Tensor,
                 Acal: torch.Tensor, lam: float, c0: float, c1: float, N1: Any, *,
                 tol: float = 1e-3) -> SegmentGain:
    """Golden-section search of the least gain on the segment, at points `Ccm, M, Acal
    (P, q, q)`, `E_w (P, q, p)`, `Ccal (P, l, q)`; stops when the bracket is below `tol` in
    `theta`. `c0 > 0` must give a finite gain (the scaled optimum); the result is the best of
    every evaluated point, `theta = 0` included, so its alpha never exceeds that of `c0 M`."""
    N1 = np.asarray(N1, dtype=np.float64)
    q = M.shape[-1]
    if N1.shape != (q, q) or not np.isfinite(N1).all():
        raise InputError(f"N1 must be a finite ({q}, {q}) matrix, got shape {N1.shape}")
    if not (math.isfinite(c0) and c0 > 0 and math.isfinite(c1) and 0 < tol < 1):
        raise InputError(f"need c0 > 0, finite c1 and tol in (0, 1); got {c0}, {c1}, {tol}")
    parts = (Ccm, M, E_w, Ccal, Acal)
    seen: dict[float, tuple[float, float]] = {}

    def f(theta: float) -> float:
        if theta not in seen:
            seen[theta] = _gain_at(parts, lam, *segment_metric(theta, c0, c1, N1))
        return seen[theta][1]

    if not math.isfinite(f(0.0)):
        raise InputError("the segment's start c0 M has no finite gain at these points")
    a, b = 0.0, 1.0
    x1, x2 = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    while b - a > tol:
        f1, f2 = f(x1), f(x2)
        # h is convex and finite at 0: where both probes are infinite, the finite part (an
        # interval containing 0) lies left of x1.
        if f1 <= f2 and not (math.isinf(f1) and math.isinf(f2)):
            b, x2 = x2, x1
            x1 = b - _GOLDEN * (b - a)
        elif math.isinf(f1):
            b = x1
            x1, x2 = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
        else:
            a, x1 = x1, x2
            x2 = a + _GOLDEN * (b - a)
    best = min(seen, key=lambda t: (seen[t][1], t))
    c, N = segment_metric(best, c0, c1, N1)
    mu, alpha = seen[best]
    return SegmentGain(best, c, N, mu, alpha, len(seen))
