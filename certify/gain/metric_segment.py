"""The best corrected metric on the segment from the scaled optimum `c* M` to the SDP's `c M + N`.

For a fixed set of points, the triples `(M', mu, alpha)` that meet R1 and R2 with `alpha >= mu`
form a convex set: for `M' = c M + N` the contraction block `c Ccm + N Acal + Acal^T N + 2 lam N`
and every other block are linear in `(c, N, mu, alpha)` (R2 after a Schur complement). So the
least gain of a metric, `h(c, N)` (`certify.gain.closed_form.fixed_metric_gain`), is convex in `(c, N)`
(infinite where `Ccm' < 0` fails), and so is its restriction to a segment. On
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
from typing import Any, Callable

import numpy as np
import torch

from certify.gain.closed_form import alpha0, corrected_blocks, mu0
from certify.gain.problem import GainProblem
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


def _per_point(parts: tuple[torch.Tensor, ...], lam: float, c: float, N: np.ndarray
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """`(mu0, gain)`, each `(P,)`, for the metric `c M + N`: `mu0` the least mu of each point
    (inf where `Ccm' < 0` fails), `gain = max(mu0, alpha0)` the least alpha the point allows
    (inf where `Ccm' < 0` or `M' > 0` fails). Their maxima are `fixed_metric_gain`'s `(mu,
    alpha)`."""
    Ccm, M, E_w, Ccal, Acal = parts
    inf = torch.full((M.shape[0],), math.inf, dtype=torch.float64)
    if c < 0.0:
        return inf, inf.clone()
    Cp, Mp = corrected_blocks(Ccm, M, lam, c, torch.as_tensor(N), Acal)
    m = torch.nan_to_num(mu0(Cp, Mp, E_w), nan=math.inf)
    m_ok = torch.linalg.cholesky_ex(Mp).info == 0
    a = inf.clone()
    if bool(m_ok.any()):
        a[m_ok] = alpha0(Ccal[m_ok], Mp[m_ok], lam)
    return m, torch.maximum(m, a)


def _golden(f: Callable[[float], float], tol: float) -> None:
    """Golden-section search of a convex `f` on [0, 1], finite at 0; `f` records its values."""
    a, b = 0.0, 1.0
    x1, x2 = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    while b - a > tol:
        f1, f2 = f(x1), f(x2)
        # f is convex and finite at 0: where both probes are infinite, the finite part (an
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


def _worst(score: torch.Tensor, k: int, exclude: torch.Tensor | None = None) -> torch.Tensor:
    """Indices of the `k` largest scores (inf first), leaving out `exclude`."""
    s = score.clone()
    if exclude is not None:
        s[exclude] = -math.inf
    k = min(k, int((s > -math.inf).sum()))
    return torch.topk(s, k).indices if k > 0 else torch.zeros(0, dtype=torch.long)


def segment_gain(problem: GainProblem, c0: float, c1: float, N1: Any, *,
                 tol: float = 1e-3, k: int = 512, max_rounds: int = 10) -> SegmentGain:
    """Least gain on the segment at the points of `problem` (`Acal (P, q, q)` required).
    `c0 > 0` must give a finite gain (the scaled optimum).

    Cutting planes over the points: the golden-section search (bracket below `tol` in `theta`)
    runs on an active set, first the `k` worst points of each end, then every round adds the
    `k` worst points of the full set that exceed the active set's gain at its optimum, until
    none does (then that optimum is the full set's) or `max_rounds` pass. Every candidate is
    evaluated on all points; the result is the best of them and of `theta = 0`, so its alpha
    never exceeds that of `c0 M`."""
    if problem.Acal is None:
        raise InputError("the segment search needs Acal (P, q, q)")
    lam = problem.lam
    N1 = np.asarray(N1, dtype=np.float64)
    q = problem.M.shape[-1]
    if N1.shape != (q, q) or not np.isfinite(N1).all():
        raise InputError(f"N1 must be a finite ({q}, {q}) matrix, got shape {N1.shape}")
    if not (math.isfinite(c0) and c0 > 0 and math.isfinite(c1) and 0 < tol < 1 and k >= 1):
        raise InputError(f"need c0 > 0, finite c1, tol in (0, 1) and k >= 1; got {c0}, {c1}, "
                         f"{tol}, {k}")
    parts = (problem.Ccm, problem.M, problem.E_w, problem.Ccal, problem.Acal)
    full: dict[float, tuple[float, float]] = {}  # theta -> (mu, alpha) on every point
    n_eval = 0

    def on_all(theta: float) -> torch.Tensor:
        nonlocal n_eval
        n_eval += 1
        m, g = _per_point(parts, lam, *segment_metric(theta, c0, c1, N1))
        full[theta] = (float(m.max()), float(g.max()))
        return g

    g0 = on_all(0.0)
    if not math.isfinite(full[0.0][1]):
        raise InputError("the segment's start c0 M has no finite gain at these points")
    idx = torch.unique(torch.cat([_worst(g0, k), _worst(on_all(1.0), k)]))
    for _ in range(max_rounds):
        sub = tuple(t[idx] for t in parts)
        seen: dict[float, float] = {}

        def f(theta: float) -> float:
            nonlocal n_eval
            if theta not in seen:
                n_eval += 1
                seen[theta] = float(_per_point(sub, lam, *segment_metric(theta, c0, c1, N1))[1]
                                    .max())
            return seen[theta]

        f(0.0)
        _golden(f, tol)
        theta = min(seen, key=lambda t: (seen[t], t))
        g = on_all(theta)
        above = g > seen[theta] * (1.0 + 1e-12)
        if not bool(above.any()):
            break
        mask = torch.zeros_like(above)
        mask[idx] = True
        new = _worst(torch.where(above, g, torch.full_like(g, -math.inf)), k, exclude=mask)
        if new.numel() == 0:
            break
        idx = torch.unique(torch.cat([idx, new]))
    best = min(full, key=lambda t: (full[t][1], t))
    c, N = segment_metric(best, c0, c1, N1)
    mu, alpha = full[best]
    return SegmentGain(best, c, N, mu, alpha, n_eval)
