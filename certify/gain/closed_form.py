"""Tightest RCCM gain for a fixed metric family by closed form, and its eigenvalue check.

Inputs are a `certify.gain.problem.GainProblem` at `N` points: `Ccm (N, q, q)` the
contraction block at `lam`, `M (N, q, q)` the metric (symmetric positive definite), `E_w (N, q,
p)`, `Ccal (N, l, q)`, and for the richer family `Acal (N, q, q)`.

With the scaled metric `c M` (c > 0) the conditions read, at every point,
  R1 = [[c Ccm, c M E_w], [c E_w^T M, -mu I_p]] <= 0  <=>  Ccm < 0 and mu >= c mu0,
  R2 = blockdiag(2 lam c M - Ccal^T Ccal / alpha, (alpha - mu) I_p) >= 0
     <=>  alpha c >= alpha0 and alpha >= mu,
with `mu0 = lambda_max(E_w^T M (-Ccm)^-1 M E_w)` (Schur complement) and
`alpha0 = lambda_max(Ccal^T Ccal, 2 lam M)` (generalized eigenvalue).
Over all points, with `U0 = max mu0` and `A0 = max alpha0`, minimizing alpha means minimizing
`max(c U0, A0 / c)` over c > 0: without `alpha >= mu` the infimum would be 0 (c -> inf), so that
constraint always binds at the optimum, which is `c* = sqrt(A0 / U0)`, `alpha* = mu* =
sqrt(U0 A0)`. If `U0 == 0` or `A0 == 0` the infimum 0 is not attained (c -> inf or c -> 0).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from certify.gain.problem import GainProblem, as_f64 as _f64, positive_rate as _lam, sym as _sym
from rccm_verify.errors import InputError

__all__ = [
    "FLOAT64_EIG_RTOL",
    "GainStatus",
    "GainResult",
    "GainCheck",
    "validate_gain_inputs",
    "mu0",
    "alpha0",
    "closed_form_gain",
    "corrected_blocks",
    "fixed_metric_gain",
    "check_gain",
]

# Relative tolerance for the sign of an eigenvalue of an assembled float64 LMI block, applied to
# the sum of the Frobenius norms of the terms that form the block. eigvalsh has backward error of
# about n * 2.2e-16 * ||A|| (3e-15 for n = 15); the closed-form mu0/alpha0 carry a relative error
# of about cond(-Ccm) * 2.2e-16, so 1e-11 leaves room for cond(-Ccm) up to ~5e4 at points where
# the optimum saturates a condition exactly. A point accepted at this tolerance is infeasible by
# at most 1e-11 of the block's scale; on the random 9x9 test problems that is what shrinking mu*
# and alpha* by ~4e-8 relative produces, well below the 1e-6 agreement asked between methods.
FLOAT64_EIG_RTOL = 1e-11


class GainStatus(enum.Enum):
    """Outcome of the closed-form gain; `hint` is the human-readable explanation."""

    OPTIMAL = "optimal"
    ON_PASSING_SUBSET = "on_passing_subset"
    NOT_ATTAINED = "not_attained"
    INFEASIBLE = "infeasible"

    @property
    def hint(self) -> str:
        """One line: what the status means for the gain."""
        return {
            GainStatus.OPTIMAL: "Ccm < 0 at every point; alpha*, mu*, c* attained",
            GainStatus.ON_PASSING_SUBSET: "Ccm < 0 fails at some points; the gain holds only on "
            "the points where it passes",
            GainStatus.NOT_ATTAINED: "U0 or A0 is zero; the infimum alpha* = 0 is not attained",
            GainStatus.INFEASIBLE: "Ccm < 0 fails at every point; no finite gain",
        }[self]


@dataclass(frozen=True)
class GainResult:
    """Closed-form gain. Per-point tensors have shape `(N,)`; maxima run over `ccm_ok` points."""

    status: GainStatus
    lam: float
    alpha_star: float
    mu_star: float
    c_star: float
    U0: float
    A0: float
    argmax_mu0: int  # -1 when no point passes
    argmax_alpha0: int
    ccm_ok: torch.Tensor  # (N,) bool: Ccm negative definite (Cholesky of -Ccm succeeds)
    ccm_max_eig: torch.Tensor  # (N,) largest eigenvalue of Ccm
    worst_ccm_eig: float  # max over all points of ccm_max_eig
    mu0: torch.Tensor  # (N,), NaN where not ccm_ok
    alpha0: torch.Tensor  # (N,)

    @property
    def all_ccm_ok(self) -> bool:
        """Whether Ccm is negative definite at every point."""
        return bool(self.ccm_ok.all())


@dataclass(frozen=True)
class GainCheck:
    """Eigenvalues of the full R1 and R2 at every point, `(N,)` each, and the pass masks."""

    max_eig_r1: torch.Tensor
    min_eig_r2: torch.Tensor
    tol_r1: torch.Tensor
    tol_r2: torch.Tensor
    r1_ok: torch.Tensor
    r2_ok: torch.Tensor
    ok: torch.Tensor
    rtol: float

    @property
    def all_ok(self) -> bool:
        """Whether R1 and R2 pass at every point."""
        return bool(self.ok.all())

    @property
    def n_failed(self) -> int:
        """Number of points where R1 or R2 fails."""
        return int((~self.ok).sum())

    @property
    def worst_r1(self) -> int:
        """Index of the point with the largest `max_eig_r1 / tol_r1` (R1 closest to failing)."""
        return int(torch.argmax(self.max_eig_r1 / self.tol_r1))

    @property
    def worst_r2(self) -> int:
        """Index of the point with the smallest `min_eig_r2 / tol_r2` (R2 closest to failing)."""
        return int(torch.argmin(self.min_eig_r2 / self.tol_r2))


def validate_gain_inputs(
    Ccm: Any, M: Any, E_w: Any, Ccal: Any, lam: Any
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, float]:
    """Check shapes `(N,q,q), (N,q,q), (N,q,p), (N,l,q)` and return float64 tensors and lam
    (the checks of `GainProblem`, for blocks that are not one, such as a corrected metric's)."""
    g = GainProblem(Ccm, M, E_w, Ccal, lam)
    return g.Ccm, g.M, g.E_w, g.Ccal, g.lam


def _top_sq_singular(Y: torch.Tensor) -> torch.Tensor:
    """`(N,)` largest squared singular value of `Y (N, a, b)` via the smaller Gram matrix.

    eigvalsh of the Gram matrix gets lambda_max to ~eps relative (absolute error eps ||Y||^2)
    and is several times faster than a batched SVD.
    """
    Yt = Y.transpose(-1, -2)
    G = Yt @ Y if Y.shape[-1] <= Y.shape[-2] else Y @ Yt
    return torch.linalg.eigvalsh(G)[:, -1].clamp(min=0.0)


def _chol_pd(A: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Cholesky `(N,q,q)` of symmetric A where it is PD; identity elsewhere. Returns (L, ok)."""
    L, info = torch.linalg.cholesky_ex(A)
    ok = info == 0
    eye = torch.eye(A.shape[-1], dtype=A.dtype).expand_as(A)
    return torch.where(ok[:, None, None], L, eye), ok


def _metric_cholesky(M: torch.Tensor) -> torch.Tensor:
    L, ok = _chol_pd(M)
    if not bool(ok.all()):
        rows = torch.nonzero(~ok).flatten()[:10].tolist()
        raise InputError(f"M is not positive definite at rows {rows}")
    return L


def _mu0(Ccm: torch.Tensor, M: torch.Tensor,
         E_w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """mu0 `(N,)` (NaN where -Ccm is not PD) and the ok mask, on validated tensors."""
    L, ok = _chol_pd(-Ccm)
    Y = torch.linalg.solve_triangular(L, M @ E_w, upper=False)  # L^-1 M E_w, (N, q, p)
    val = _top_sq_singular(Y)  # lambda_max(Y^T Y)
    return torch.where(ok, val, torch.full_like(val, math.nan)), ok


def _alpha0(Ccal: torch.Tensor, M: torch.Tensor, lam: float) -> torch.Tensor:
    """Largest generalized eigenvalue of (Ccal^T Ccal, 2 lam M), `(N,)`, on validated tensors."""
    L = _metric_cholesky(M)
    Z = torch.linalg.solve_triangular(L, Ccal.transpose(-1, -2), upper=False)  # L^-1 Ccal^T
    return _top_sq_singular(Z) / (2.0 * lam)


def mu0(Ccm: Any, M: Any, E_w: Any) -> torch.Tensor:
    """`(N,)` lambda_max(E_w^T M (-Ccm)^-1 M E_w) via Cholesky of -Ccm; NaN where Ccm is not < 0."""
    Ccm, M, E_w = _sym(_f64("Ccm", Ccm, 3)), _sym(_f64("M", M, 3)), _f64("E_w", E_w, 3)
    if Ccm.shape != M.shape or E_w.shape[:2] != Ccm.shape[:2]:
        raise InputError(f"shape mismatch: Ccm {tuple(Ccm.shape)}, M {tuple(M.shape)}, "
                         f"E_w {tuple(E_w.shape)}")
    return _mu0(Ccm, M, E_w)[0]


def alpha0(Ccal: Any, M: Any, lam: Any) -> torch.Tensor:
    """`(N,)` generalized eigenvalue lambda_max(Ccal^T Ccal, 2 lam M) via Cholesky of M."""
    Ccal, M = _f64("Ccal", Ccal, 3), _sym(_f64("M", M, 3))
    if Ccal.shape[0] != M.shape[0] or Ccal.shape[2] != M.shape[1]:
        raise InputError(f"shape mismatch: Ccal {tuple(Ccal.shape)}, M {tuple(M.shape)}")
    return _alpha0(Ccal, M, _lam(lam))


def closed_form_gain(problem: GainProblem) -> GainResult:
    """Tightest (alpha, mu, c) for the scaled metric `c M` over all points where Ccm < 0."""
    Ccm, M, E_w, Ccal, lam = problem.Ccm, problem.M, problem.E_w, problem.Ccal, problem.lam
    m0, ok = _mu0(Ccm, M, E_w)
    a0 = _alpha0(Ccal, M, lam)
    eig = torch.linalg.eigvalsh(Ccm)[:, -1]
    ok = ok & (eig < 0)
    m0 = torch.where(ok, m0, torch.full_like(m0, math.nan))
    common = dict(lam=lam, ccm_ok=ok, ccm_max_eig=eig, worst_ccm_eig=float(eig.max()),
                  mu0=m0, alpha0=a0)
    if not bool(ok.any()):
        inf = math.inf
        return GainResult(GainStatus.INFEASIBLE, alpha_star=inf, mu_star=inf, c_star=math.nan,
                          U0=math.nan, A0=math.nan, argmax_mu0=-1, argmax_alpha0=-1, **common)
    neg = torch.full_like(m0, -math.inf)
    i_mu = int(torch.argmax(torch.where(ok, m0, neg)))
    i_al = int(torch.argmax(torch.where(ok, a0, neg)))
    U0, A0 = float(m0[i_mu]), float(a0[i_al])
    status = GainStatus.OPTIMAL if bool(ok.all()) else GainStatus.ON_PASSING_SUBSET
    if U0 == 0.0 or A0 == 0.0:
        status = GainStatus.NOT_ATTAINED
        c = math.inf if U0 == 0.0 and A0 > 0.0 else 0.0
        alpha = 0.0
    else:
        c = math.sqrt(A0 / U0)
        alpha = math.sqrt(U0 * A0)
    # mu* = c* U0 = sqrt(U0 A0) = alpha*: set equal so that alpha - mu is exactly 0, not -eps.
    return GainResult(status, alpha_star=alpha, mu_star=alpha, c_star=c, U0=U0, A0=A0,
                      argmax_mu0=i_mu, argmax_alpha0=i_al, **common)


def corrected_blocks(
    Ccm: Any, M: Any, lam: Any, c: float, N_corr: Any = None, Acal: Any = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Contraction block and metric `(N, q, q)` of `M' = c M + N_corr` (N_corr `(q, q)`).

    `Ccm' = c Ccm + N Acal + Acal^T N + 2 lam N` because d/dt M' = c Mdot; `Acal (N, q, q)` is
    needed only when `N_corr` is given.
    """
    Ccm, M, lam = _sym(_f64("Ccm", Ccm, 3)), _sym(_f64("M", M, 3)), _lam(lam)
    Cp, Mp = float(c) * Ccm, float(c) * M
    if N_corr is None:
        return Cp, Mp
    if Acal is None:
        raise InputError("the corrected metric c M + N needs Acal (N, q, q)")
    q = M.shape[1]
    Nc = _f64("N_corr", N_corr if isinstance(N_corr, torch.Tensor) else np.asarray(N_corr), 2)
    Ac = _f64("Acal", Acal, 3)
    if Nc.shape != (q, q) or Ac.shape != M.shape:
        raise InputError(f"N_corr must be (q, q) and Acal (N, q, q) with q={q}, got "
                         f"{tuple(Nc.shape)}, {tuple(Ac.shape)}")
    Nc = _sym(Nc)
    NA = Nc @ Ac
    return Cp + NA + NA.transpose(-1, -2) + 2.0 * lam * Nc, Mp + Nc


def fixed_metric_gain(Ccm: Any, M: Any, E_w: Any, Ccal: Any, lam: Any) -> tuple[float, float]:
    """Tightest `(mu, alpha)` for the metric M exactly as given (no rescaling).

    `mu = max mu0`, `alpha = max(mu, max alpha0)`; `(inf, inf)` when Ccm < 0 or M > 0 fails at
    any point.
    """
    Ccm, M, E_w, Ccal, lam = validate_gain_inputs(Ccm, M, E_w, Ccal, lam)
    m0, ok = _mu0(Ccm, M, E_w)
    _, m_ok = _chol_pd(M)
    if not bool(ok.all() and m_ok.all()):
        return math.inf, math.inf
    mu = float(m0.max())
    return mu, max(mu, float(_alpha0(Ccal, M, lam).max()))


def check_gain(
    problem: GainProblem, c: float, mu: float, alpha: float, N_corr: Any = None, *,
    rtol: float = FLOAT64_EIG_RTOL,
) -> GainCheck:
    """Eigenvalues of the full R1 and R2 for the metric `M' = c M + N_corr` at every point.

    With `N_corr (q, q)` symmetric, `problem.Acal (N, q, q)` is required and the contraction
    block is `c Ccm + N Acal + Acal^T N + 2 lam N` (since d/dt M' = c Mdot). A point passes when
    `lambda_max(R1) <= tol_r1` and `lambda_min(R2) >= -tol_r2`, `tol = rtol * (sum of the
    Frobenius norms of the terms forming the block)`.
    """
    Ccm, M, E_w, Ccal, lam = problem.Ccm, problem.M, problem.E_w, problem.Ccal, problem.lam
    c, mu, alpha = float(c), float(mu), float(alpha)
    if not all(math.isfinite(v) for v in (c, mu, alpha)) or c < 0.0 or alpha <= 0.0:
        raise InputError(f"need finite c >= 0, alpha > 0; got c={c}, mu={mu}, alpha={alpha}")
    if N_corr is None and c == 0.0:
        raise InputError("c must be positive when N_corr is not given")
    Cp, Mp = corrected_blocks(Ccm, M, lam, c, N_corr, problem.Acal)
    parts = [_check_chunk(Cp[i:i + _CHUNK], Mp[i:i + _CHUNK], E_w[i:i + _CHUNK],
                          Ccal[i:i + _CHUNK], lam, mu, alpha, rtol)
             for i in range(0, M.shape[0], _CHUNK)]
    max_r1, min_r2, tol1, tol2 = (torch.cat(t) for t in zip(*parts))
    r1_ok, r2_ok = max_r1 <= tol1, min_r2 >= -tol2
    return GainCheck(max_eig_r1=max_r1, min_eig_r2=min_r2, tol_r1=tol1, tol_r2=tol2,
                     r1_ok=r1_ok, r2_ok=r2_ok, ok=r1_ok & r2_ok, rtol=rtol)


_CHUNK = 8192  # points per batch in check_gain: bounds memory at ~15 MB per assembled block


def _check_chunk(Cp: torch.Tensor, Mp: torch.Tensor, E_w: torch.Tensor, Ccal: torch.Tensor,
                 lam: float, mu: float, alpha: float, rtol: float) -> tuple[torch.Tensor, ...]:
    """lambda_max(R1), lambda_min(R2) and their tolerances `(n,)` for one chunk of points.

    R2 is block diagonal, so its spectrum is that of `2 lam M' - Ccal^T Ccal / alpha` together
    with `alpha - mu` (p times).
    """
    n, _, p = E_w.shape
    fro = torch.linalg.matrix_norm
    ME = Mp @ E_w
    eye_p = torch.eye(p, dtype=torch.float64).expand(n, p, p)
    R1 = torch.cat([torch.cat([Cp, ME], 2), torch.cat([ME.transpose(1, 2), -mu * eye_p], 2)], 1)
    CtC = Ccal.transpose(1, 2) @ Ccal
    ul = 2.0 * lam * Mp - CtC / alpha
    max_r1 = torch.linalg.eigvalsh(_sym(R1))[:, -1]
    min_r2 = torch.minimum(torch.linalg.eigvalsh(_sym(ul))[:, 0],
                           torch.full((n,), alpha - mu, dtype=torch.float64))
    tol1 = rtol * (fro(Cp) + 2.0 * fro(ME) + abs(mu) * math.sqrt(p))
    tol2 = rtol * (fro(2.0 * lam * Mp) + fro(CtC) / alpha + max(abs(alpha), abs(mu)))
    return max_r1, min_r2, tol1.clamp(min=1e-300), tol2.clamp(min=1e-300)
