"""Random per-point gain problems and a brute-force gain search for the certify gain tests.

The brute force uses nothing from `certify`: it assembles the full R1 and R2 in numpy and only
asks for the sign of their extreme eigenvalues, so it is independent of the closed form (Schur
complements, generalized eigenvalues) and of the SDP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Problem", "random_problem", "full_r1_r2_ok", "full_r1_r2_ok_per_point",
           "brute_force_gain",
           "brute_force_fixed_gain"]


@dataclass(frozen=True)
class Problem:
    Ccm: np.ndarray  # (N, q, q)
    M: np.ndarray  # (N, q, q)
    E_w: np.ndarray  # (N, q, p)
    Ccal: np.ndarray  # (N, l, q)
    Acal: np.ndarray  # (N, q, q)
    lam: float


def _pd(rng: np.random.Generator, n: int, q: int, floor: float) -> np.ndarray:
    A = rng.standard_normal((n, q, q))
    return A @ A.transpose(0, 2, 1) / q + floor * np.eye(q)


def random_problem(seed: int, n: int = 10, q: int = 4, p: int = 2, l: int = 3,
                   lam: float = 0.5) -> Problem:
    """Stable random data: Ccm = -(random PD), M random PD, the rest Gaussian."""
    rng = np.random.default_rng(seed)
    return Problem(Ccm=-_pd(rng, n, q, 0.2), M=_pd(rng, n, q, 0.3),
                   E_w=rng.standard_normal((n, q, p)), Ccal=rng.standard_normal((n, l, q)),
                   Acal=rng.standard_normal((n, q, q)), lam=lam)


def _r1_max(pr: Problem, c: float, mu: float) -> np.ndarray:
    n, q, p = pr.E_w.shape
    ME = c * pr.M @ pr.E_w
    R1 = np.zeros((n, q + p, q + p))
    R1[:, :q, :q] = c * pr.Ccm
    R1[:, :q, q:] = ME
    R1[:, q:, :q] = ME.transpose(0, 2, 1)
    R1[:, q:, q:] = -mu * np.eye(p)
    return np.linalg.eigvalsh(R1)[:, -1]


def _r2_min(pr: Problem, c: float, mu: float, alpha: float) -> np.ndarray:
    ul = 2 * pr.lam * c * pr.M - pr.Ccal.transpose(0, 2, 1) @ pr.Ccal / alpha
    return np.minimum(np.linalg.eigvalsh(ul)[:, 0], alpha - mu)


def full_r1_r2_ok_per_point(pr: Problem, c: float, mu: float, alpha: float) -> np.ndarray:
    """`(N,)` bool: the exact sign test of the full R1 <= 0 and R2 >= 0 at each point."""
    return (_r1_max(pr, c, mu) <= 0) & (_r2_min(pr, c, mu, alpha) >= 0)


def full_r1_r2_ok(pr: Problem, c: float, mu: float, alpha: float) -> bool:
    """Exact sign test (no tolerance) of the full R1 <= 0 and R2 >= 0 at every point."""
    return bool((_r1_max(pr, c, mu) <= 0).all() and (_r2_min(pr, c, mu, alpha) >= 0).all())


def _bisect(ok, good: float, bad: float, iters: int = 200) -> float:
    """Boundary between a `good` and a `bad` value of a monotone predicate, in log space."""
    for _ in range(iters):
        mid = np.sqrt(good * bad)
        if mid in (good, bad):
            break
        good, bad = (mid, bad) if ok(mid) else (good, mid)
    return good


def brute_force_gain(pr: Problem) -> tuple[float, float]:
    """(alpha, c): smallest alpha with some c > 0 and mu = alpha passing the full matrices.

    For a trial alpha, mu = alpha is best (larger mu only helps R1, alpha >= mu caps it). R1
    holds for c in (0, c_hi] and the upper-left block of R2 grows with c, so alpha is feasible
    iff R2 holds at c_hi; both boundaries are found by bisection on the eigenvalue signs.
    """
    def c_hi(alpha: float) -> float:
        return _bisect(lambda c: bool((_r1_max(pr, c, alpha) <= 0).all()), 1e-12, 1e12)

    def feasible(alpha: float) -> bool:
        c = c_hi(alpha)
        return bool((_r2_min(pr, c, alpha, alpha) >= 0).all())

    alpha = _bisect(feasible, 1e12, 1e-12)
    return alpha, c_hi(alpha)


def brute_force_fixed_gain(pr: Problem) -> float:
    """Smallest alpha passing the full matrices with the metric exactly as given (c = 1) and
    mu = alpha (best for R1; alpha >= mu caps it); inf when no alpha up to 1e12 does."""
    def feasible(alpha: float) -> bool:
        return bool((_r1_max(pr, 1.0, alpha) <= 0).all()
                    and (_r2_min(pr, 1.0, alpha, alpha) >= 0).all())

    if not feasible(1e12):
        return float("inf")
    return _bisect(feasible, 1e12, 1e-12)
