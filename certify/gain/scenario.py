"""Scenario bound (Campi and Garatti 2008) for a gain chosen from sampled points.

A convex program with `d` decision variables, solved on `N` i.i.d. samples with no violated
sample, has, with probability at least `confidence` over the sample draw, a violation probability
of at most `eps`, where `eps` solves `sum_{i<d} C(N, i) eps^i (1 - eps)^(N - i) = beta` with
`beta = (1 - confidence) / n_hypotheses`. The division by `n_hypotheses` is a union bound over a
finite set of candidate programs (e.g. one per lambda value tried), valid when that set is fixed
before the samples are drawn. Terms are summed in log space (lgamma, log1p), stable at N = 1e5
and beyond.
"""

from __future__ import annotations

import math

from rccm_verify.errors import InputError

__all__ = ["SCENARIO_ASSUMPTIONS", "log_binomial_tail", "eps"]

SCENARIO_ASSUMPTIONS = (
    "points drawn i.i.d. from the stated distribution on the domain (uniform sampling); the gain "
    "is the solution of a convex program in d decision variables at a fixed lambda with zero "
    "violated samples; the union bound over lambda values assumes the candidate set does not "
    "depend on the samples"
)


def _check_int(name: str, v: object, low: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise InputError(f"{name} must be an integer >= {low}, got {v!r}")
    return v


def log_binomial_tail(N: int, d: int, e: float) -> float:
    """`log sum_{i<d} C(N, i) e^i (1 - e)^(N - i)` for 0 < e < 1 (log-sum-exp of the terms)."""
    lgN = math.lgamma(N + 1)
    le, l1e = math.log(e), math.log1p(-e)
    terms = [lgN - math.lgamma(i + 1) - math.lgamma(N - i + 1) + i * le + (N - i) * l1e
             for i in range(min(d, N + 1))]
    top = max(terms)
    return top + math.log(sum(math.exp(t - top) for t in terms))


def eps(N: int, d: int, confidence: float, n_hypotheses: int = 1) -> float:
    """Smallest `eps` in [0, 1] with tail(eps) <= (1 - confidence) / n_hypotheses (bisection).

    The tail is decreasing in eps; the returned value is the upper end of the final bisection
    interval (relative width 1e-14) for a target lowered by the rounding bound of the log-space
    sum, so it never understates the bound. `d > N` gives 1.
    """
    N, d = _check_int("N", N, 0), _check_int("d", d, 1)
    n_hypotheses = _check_int("n_hypotheses", n_hypotheses, 1)
    confidence = float(confidence)
    if not (0.0 < confidence < 1.0):
        raise InputError(f"confidence must lie strictly between 0 and 1, got {confidence}")
    if d > N:
        return 1.0  # every binomial term is kept: the tail is 1 for every eps < 1
    # The log-space terms carry rounding of about 2.2e-16 * lgamma(N + 1); asking for a tail
    # smaller by 8x that bound keeps the returned eps on the safe side of the exact root.
    slack = 8 * 2.2e-16 * (math.lgamma(N + 1) + 1.0)
    target = math.log1p(-confidence) - math.log(n_hypotheses) - slack
    lo, hi = 0.0, 1.0  # tail(lo) = 1 > beta, tail(hi) = 0 < beta
    for _ in range(2000):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi or hi - lo <= 1e-14 * hi:
            break
        if log_binomial_tail(N, d, mid) > target:
            lo = mid
        else:
            hi = mid
    return hi
