"""Search of the contraction rate lambda for the smallest closed-form gain alpha*(lambda).

Input: a `certify.gain.problem.GainProblem` (`Ccm (N, q, q)` at the rate `lam`, `M (N, q, q)`,
`E_w (N, q, p)`, `Ccal (N, l, q)`). Only the `2 lam M` term of Ccm depends on lambda and Ccal not
at all, so `Ccm(lam') = Ccm(lam) + 2 (lam' - lam) M` and `alpha0(lam') = alpha0(lam) lam / lam'`.

With `M = L L^T` and `L^-1 (-Ccm) L^-T = V diag(g) V^T` (once per point),
`mu0(lam') = lambda_max(H^T diag(1 / (g - 2 (lam' - lam))) H)` with `H = V^T L^-1 M E_w`, so
each lambda costs a `(q, p)` scaling only; Ccm(lam') < 0 at every point iff
`lam' < lam_sup = lam + min g / 2`.
`log alpha*(lam') = (log U0(lam') + log A0(lam) + log lam - log lam') / 2` is convex in lam'
(each `v^T (G - 2 d I)^-1 v` is a positive sum of log-convex `1 / (g_k - 2 d)`, and maxima
preserve log-convexity), hence unimodal in log lambda, which golden-section search needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from certify.gain.closed_form import GainResult, closed_form_gain
from certify.gain.problem import GainProblem
from rccm_verify.errors import InputError

__all__ = ["LambdaSearchResult", "shift_lambda", "max_feasible_lambda", "lambda_search"]

_GOLD = (math.sqrt(5.0) - 1.0) / 2.0  # 0.618...


@dataclass(frozen=True)
class LambdaSearchResult:
    """Best rate and the curve alpha*(lambda). `n_tried` counts every lambda evaluated.

    `feasible` is False when no positive lambda makes Ccm < 0 at every point; then `lam_star`
    is NaN, `alpha_star` inf and `gain` None.
    """

    feasible: bool
    lam_star: float
    alpha_star: float
    gain: GainResult | None
    lam_sup: float  # supremum of the lambdas with Ccm < 0 at every point
    bracket: tuple[float, float]
    curve_lam: np.ndarray  # (G,)
    curve_alpha: np.ndarray  # (G,) inf where a point fails
    n_tried: int
    converged: bool


def shift_lambda(Ccm: Any, M: Any, lam: float, lam_new: float) -> torch.Tensor:
    """`(N, q, q)` contraction block at `lam_new` from the one at `lam`."""
    Ccm, M = torch.as_tensor(Ccm), torch.as_tensor(M)
    return Ccm + 2.0 * (float(lam_new) - float(lam)) * M


class _Spectral:
    """Per-point generalized spectra so that alpha*(lambda) costs O(N q p) per lambda."""

    def __init__(self, problem: GainProblem) -> None:
        Ccm, M, E_w, Ccal, lam = problem.Ccm, problem.M, problem.E_w, problem.Ccal, problem.lam
        L, info = torch.linalg.cholesky_ex(M)
        if bool((info != 0).any()):
            rows = torch.nonzero(info != 0).flatten()[:10].tolist()
            raise InputError(f"M is not positive definite at rows {rows}")
        X = torch.linalg.solve_triangular(L, -Ccm, upper=False)  # L^-1 (-Ccm)
        G = torch.linalg.solve_triangular(L, X.transpose(1, 2), upper=False)  # L^-1 (-Ccm) L^-T
        self.g, V = torch.linalg.eigh(0.5 * (G + G.transpose(1, 2)))  # (N, q), (N, q, q)
        LME = torch.linalg.solve_triangular(L, M @ E_w, upper=False)
        self.H = V.transpose(1, 2) @ LME  # (N, q, p)
        Z = torch.linalg.solve_triangular(L, Ccal.transpose(1, 2), upper=False)
        self.a0_times_lam = float((torch.linalg.matrix_norm(Z, ord=2) ** 2).max()) / 2.0
        self.lam = lam
        self.lam_sup = lam + float(self.g[:, 0].min()) / 2.0

    def alpha_star(self, lam_new: float) -> float:
        d = self.g - 2.0 * (lam_new - self.lam)
        if lam_new <= 0.0 or not bool((d > 0).all()):
            return math.inf
        Ht = self.H.transpose(1, 2)
        U0 = float(torch.linalg.eigvalsh((Ht / d[:, None, :]) @ self.H)[:, -1].max())
        return math.sqrt(U0 * self.a0_times_lam / lam_new)


def max_feasible_lambda(problem: GainProblem) -> float:
    """Supremum of the lambdas with `Ccm(lambda) < 0` at every point (may be <= 0)."""
    return _Spectral(problem).lam_sup


def _golden(f, a: float, b: float, rtol: float, max_iter: int) -> tuple[float, float, int, bool]:
    """Minimize a unimodal `f(lambda)` on [a, b] in log lambda; returns (x, f(x), evals, ok)."""
    lo, hi = math.log(a), math.log(b)
    x1, x2 = hi - _GOLD * (hi - lo), lo + _GOLD * (hi - lo)
    f1, f2 = f(math.exp(x1)), f(math.exp(x2))
    evals = 2
    while hi - lo > rtol and evals < max_iter:
        if f1 <= f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - _GOLD * (hi - lo)
            f1 = f(math.exp(x1))
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + _GOLD * (hi - lo)
            f2 = f(math.exp(x2))
        evals += 1
    x, fx = (x1, f1) if f1 <= f2 else (x2, f2)
    return math.exp(x), fx, evals, hi - lo <= rtol


def lambda_search(
    problem: GainProblem, *, bracket: tuple[float, float] | None = None, n_grid: int = 41,
    rtol: float = 1e-8, max_iter: int = 200,
) -> LambdaSearchResult:
    """Smallest closed-form alpha* over lambda in `bracket` intersected with (0, lam_sup).

    The default bracket is `[1e-4 lam_sup, (1 - 1e-6) lam_sup]`. The curve is evaluated on
    `n_grid` log-spaced lambdas; golden section (relative width `rtol` in lambda) then refines
    between the neighbours of the best grid point.
    """
    if n_grid < 3:
        raise InputError(f"n_grid must be at least 3, got {n_grid}")
    if bracket is not None:
        lo, hi = float(bracket[0]), float(bracket[1])
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
            raise InputError(f"lambda bracket must satisfy 0 < low < high, got ({lo}, {hi})")
    sp = _Spectral(problem)
    lo_d, hi_d = 1e-4 * sp.lam_sup, (1.0 - 1e-6) * sp.lam_sup
    lo, hi = (lo_d, hi_d) if bracket is None else (lo, min(hi, hi_d))
    if sp.lam_sup <= 0.0 or lo >= hi:
        empty = np.zeros(0)
        return LambdaSearchResult(False, math.nan, math.inf, None, sp.lam_sup, (lo, hi),
                                  empty, empty, 0, False)
    grid = np.geomspace(lo, hi, n_grid)
    curve = np.array([sp.alpha_star(float(x)) for x in grid])
    k = int(np.argmin(curve))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, n_grid - 1)]
    x, fx, evals, ok = _golden(sp.alpha_star, float(a), float(b), rtol, max_iter)
    if curve[k] < fx:  # the grid point itself can win when the minimum sits at an end
        x, fx = float(grid[k]), float(curve[k])
    gain = closed_form_gain(problem.at_rate(x))
    return LambdaSearchResult(True, x, gain.alpha_star, gain, sp.lam_sup, (lo, hi), grid, curve,
                              n_grid + evals, ok)
