"""Tightest RCCM gain by SDP (cvxpy + Clarabel) with a cutting-plane loop over the points.

One of the two modules that import cvxpy (the other, `certify/gain/sdp_floor.py`, solves the gain
floor's SDP); Clarabel is reached only through cvxpy. Inputs are the float64 per-point blocks
of a `certify.gain.problem.GainProblem` (`Ccm, M (N, q, q)`, `E_w (N, q, p)`, `Ccal (N, l, q)`,
`Acal (N, q, q)`).

Two metric families, both with variables `mu, alpha` and objective `min alpha`:
- scaling: `M' = c M`, `c >= 0` (the closed form of `certify.gain.closed_form` solves this one exactly);
- rich: `M' = c M + N` with a constant symmetric `N >= 0`, so `d/dt M' = c Mdot` and the
  contraction block is `c Ccm + N Acal + Acal^T N + 2 lam N`; optional metric bounds
  `t m_low I <= M' <= t m_up I` with `t >= 0` free (`scale_bounds=True`, the family then contains
  every scaled metric) or `t = 1`.
Per point: `[[Ccm', M' E_w], [E_w^T M', -mu I]] <= 0`, `[[2 lam M', Ccal^T], [Ccal, alpha I]] >= 0`,
and `alpha >= mu`; each LMI is congruence-scaled (sign-preserving) so that its metric or
contraction block is the identity, which keeps Clarabel accurate on ill-conditioned points.
The problem is solved on an active set of at most a few hundred points; every
point is then checked by eigenvalues (`check_gain`) and violators are added (the active set and
these checks: `certify.gain.sdp_active_set`, which also holds `BOUNDS_RTOL`). The reported
`(mu, alpha)` are the tightest values for the returned metric over all points, recomputed by
eigenvalues and checked, never taken from the solver's status.
"""

from __future__ import annotations

import enum
import math
import time
import warnings
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from certify.gain.closed_form import FLOAT64_EIG_RTOL, GainCheck, GainResult, closed_form_gain
from certify.gain.problem import GainProblem
from certify.gain.sdp_active_set import (
    SdpData,
    bounds_violation,
    check_at_all_points,
    first_active,
    metric_eigs,
    tight_gain,
    violators,
)
from rccm_verify.errors import InputError

__all__ = ["SdpStatus", "SdpResult", "scaling_sdp", "rich_sdp"]

class SdpStatus(enum.Enum):
    """Status of the last solver call, mapped from cvxpy's strings; `hint` explains it."""

    OPTIMAL = "optimal"
    INACCURATE = "inaccurate"
    INFEASIBLE = "infeasible"
    UNBOUNDED = "unbounded"
    FAILED = "failed"

    @property
    def hint(self) -> str:
        """One line: what the solver status means for the result."""
        return {
            SdpStatus.OPTIMAL: "solver reports an optimum",
            SdpStatus.INACCURATE: "solver stopped at reduced accuracy; trust only the check",
            SdpStatus.INFEASIBLE: "no metric of the family satisfies the LMIs at the active points",
            SdpStatus.UNBOUNDED: "solver reports an unbounded problem (degenerate data)",
            SdpStatus.FAILED: "solver error or no solution returned",
        }[self]


_STATUS = {
    cp.OPTIMAL: SdpStatus.OPTIMAL,
    cp.OPTIMAL_INACCURATE: SdpStatus.INACCURATE,
    cp.INFEASIBLE: SdpStatus.INFEASIBLE,
    cp.INFEASIBLE_INACCURATE: SdpStatus.INFEASIBLE,
    cp.UNBOUNDED: SdpStatus.UNBOUNDED,
    cp.UNBOUNDED_INACCURATE: SdpStatus.UNBOUNDED,
}


@dataclass(frozen=True)
class SdpResult:
    """Outcome of the cutting-plane SDP.

    `verified`: the returned metric `(c, N_corr)` with `(mu, alpha)` passes `check_gain` (and the
    metric bounds) at every point. `converged`: the last active-set optimum had no violator
    among the other points, so `alpha` is the optimum over all points (to solver accuracy).
    `mu`, `alpha` are inf when no finite gain holds for the returned metric at every point.
    """

    status: SdpStatus
    verified: bool
    converged: bool
    c: float
    N_corr: np.ndarray | None  # (q, q) for the rich family
    bound_scale: float | None  # t of the metric bounds (rich family with bounds)
    m_low_attained: float  # smallest eigenvalue of the returned metric over all points
    m_up_attained: float  # largest one
    mu: float
    alpha: float
    mu_solver: float
    alpha_solver: float
    active: np.ndarray  # (k,) int64 indices of the points in the last solve
    iterations: int
    n_failed: int
    solve_time_s: float
    message: str
    check: GainCheck | None


# The congruence-scaled LMIs are small and dense, so Clarabel's chordal decomposition only
# splits off tiny cones; with it on, the reference model's pool stalls at "AlmostSolved".
_DEFAULT_OPTS = {"chordal_decomposition_enable": False}


def _inv_sqrt_abs(X: np.ndarray) -> np.ndarray:
    """`|X|^-1/2` of a symmetric `(q, q)` X (eigenvalue magnitudes floored at 1e-12 max)."""
    w, V = np.linalg.eigh(0.5 * (X + X.T))
    a = np.abs(w)
    a = np.maximum(a, 1e-12 * max(a.max(), 1e-300))
    return (V / np.sqrt(a)) @ V.T


def _sym(X: Any) -> Any:
    return 0.5 * (X + X.T)


def _solve_active(d: SdpData, idx: np.ndarray, solver_opts: dict) -> tuple[SdpStatus, dict, str]:
    """Build and solve the SDP on points `idx`; values in the original (unscaled) units."""
    q, p, l = d.M.shape[1], d.E_w.shape[2], d.Ccal.shape[1]
    rich = d.Acal is not None
    ct, mt, at = cp.Variable(nonneg=True), cp.Variable(), cp.Variable()
    Nt = cp.Variable((q, q), symmetric=True) if rich else None
    bounded = rich and (d.m_low is not None or d.m_up is not None)
    use_t = bounded and d.scale_bounds
    tt = cp.Variable(nonneg=True) if use_t else None
    cons = [at >= mt] + ([Nt >> 0] if rich else [])
    rho, ra = d.cs / d.as_, 1.0 / math.sqrt(d.as_)
    Ip, Il, Iq = np.eye(p), np.eye(l), np.eye(q)
    for i in idx.tolist():
        Ccm, M, E, Cc = (t[i].numpy() for t in (d.Ccm, d.M, d.E_w, d.Ccal))
        # Each LMI is congruence-scaled by blockdiag(T, I) with T = |X|^-1/2 (X = Ccm for R1,
        # X = M for R2): the sign of the LMI is unchanged, and its q x q block becomes -I
        # (where Ccm < 0) or I, so the solver's relative accuracy applies to the binding
        # directions instead of being swamped by the largest eigenvalue of Ccm or M.
        T1, T2 = _inv_sqrt_abs(Ccm), _inv_sqrt_abs(M)
        G, F, K, H = T1 @ Ccm @ T1, T1 @ M @ E, T2 @ M @ T2, Cc @ T2
        Cp, MEp, Mc = ct * _sym(G), ct * F, ct * _sym(K)
        if rich:
            T1N = T1 @ Nt
            T1NA = T1N @ (d.Acal[i].numpy() @ T1)
            T2NT2 = T2 @ Nt @ T2
            Cp = Cp + T1NA + T1NA.T + 2.0 * d.lam * (T1N @ T1)
            MEp, Mc = MEp + T1N @ E, Mc + T2NT2
        s1 = max(1.0, rho * np.linalg.norm(G), rho * np.linalg.norm(F))  # LMI / s1 > 0
        R1 = cp.bmat([[rho * Cp, rho * MEp], [rho * MEp.T, -mt * Ip]]) / s1
        cons.append(_sym(R1) << 0)
        s2 = max(1.0, 2.0 * d.lam * d.cs * np.linalg.norm(K), ra * np.linalg.norm(H))
        R2 = cp.bmat([[2.0 * d.lam * d.cs * Mc, ra * H.T], [ra * H, at * Il]]) / s2
        cons.append(_sym(R2) >> 0)
        Mp = ct * M + Nt if rich else None
        if rich and d.m_low is not None:
            lo = tt * d.m_low if use_t else d.m_low / d.cs
            cons.append(_sym(Mp) - lo * Iq >> 0)
        if rich and d.m_up is not None:
            hi = tt * d.m_up if use_t else d.m_up / d.cs
            cons.append(hi * Iq - _sym(Mp) >> 0)
    prob = cp.Problem(cp.Minimize(at), cons)
    try:
        with warnings.catch_warnings():  # cvxpy's accuracy warnings: the status says it
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.CLARABEL, **{**_DEFAULT_OPTS, **solver_opts})
    except Exception as exc:  # the contract: a failed status, never an escaping solver error
        return SdpStatus.FAILED, {}, f"solver error: {type(exc).__name__}: {exc}".splitlines()[0]
    status = _STATUS.get(prob.status, SdpStatus.FAILED)
    if status not in (SdpStatus.OPTIMAL, SdpStatus.INACCURATE) or ct.value is None:
        return status, {}, f"solver status {prob.status}"
    vals = {
        "c": d.cs * float(ct.value),
        "N": d.cs * _sym(np.asarray(Nt.value)) if rich else None,
        "t": d.cs * float(tt.value) if use_t else (1.0 if bounded else None),
        "mu": d.as_ * float(mt.value),
        "alpha": d.as_ * float(at.value),
    }
    return status, vals, f"solver status {prob.status}"


def _scales(g: GainResult) -> tuple[float, float]:
    """Variable scales from the closed form on the passing points (a preconditioner only)."""
    if math.isfinite(g.c_star) and g.c_star > 0 and g.alpha_star > 0:
        return g.c_star, g.alpha_star
    a = g.A0 if math.isfinite(g.A0) and g.A0 > 0 else float(g.alpha0.max())
    return 1.0, a if a > 0 else 1.0


def _run(d: SdpData, k_init: int, k_add: int, max_active: int, max_iter: int,
         rtol: float, solver_opts: dict, initial: Any = None) -> SdpResult:
    t0 = time.perf_counter()
    idx = first_active(d, k_init, max_active, initial)
    status, vals, msg, it, converged = SdpStatus.FAILED, {}, "not run", 0, False
    while it < max_iter:
        it += 1
        status, new_vals, msg = _solve_active(d, idx, solver_opts)
        if not new_vals:  # keep the previous metric (if any): it is still checked below
            break
        vals = new_vals
        new = violators(d, vals, idx, rtol)
        if new.size == 0:
            converged = True
            break
        room = max_active - idx.size
        if room <= 0:
            msg = f"active set full ({idx.size} points) with {new.size} violators left"
            break
        idx = np.union1d(idx, new[: min(k_add, room)])
    else:
        msg = f"iteration limit {max_iter} reached"
    elapsed = time.perf_counter() - t0
    if not vals:
        return SdpResult(status, False, False, math.nan, None, None, math.nan, math.nan,
                         math.inf, math.inf, math.nan, math.nan, idx, it, d.M.shape[0], elapsed,
                         msg, None)
    mu, alpha = tight_gain(d, vals, None)
    chk = check_at_all_points(d, vals, mu, alpha, rtol)
    bounds_ok = bool((bounds_violation(d, vals) <= 0).all())
    ev = metric_eigs(d, vals)
    verified = chk is not None and chk.all_ok and bounds_ok
    n_failed = d.M.shape[0] if chk is None else chk.n_failed
    return SdpResult(status, verified, converged, vals["c"], vals["N"], vals["t"],
                     float(ev[:, 0].min()), float(ev[:, -1].max()), mu, alpha, vals["mu"],
                     vals["alpha"], idx, it, n_failed, elapsed, msg, chk)


def _prepare(problem: GainProblem, rich: bool, m_low: float | None, m_up: float | None,
             scale_bounds: bool) -> SdpData:
    if not isinstance(problem, GainProblem):
        raise InputError(f"the SDP needs a GainProblem, got {type(problem).__name__}")
    Acal = problem.Acal if rich else None
    for name, v in (("m_low", m_low), ("m_up", m_up)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(f"{name} must be a positive finite number, got {v}")
    if m_low is not None and m_up is not None and m_low > m_up:
        raise InputError(f"m_low={m_low} exceeds m_up={m_up}")
    cf = closed_form_gain(problem)
    cs, as_ = _scales(cf)
    return SdpData(problem, problem.Ccm, problem.M, problem.E_w, problem.Ccal, problem.lam, Acal,
                 m_low, m_up, scale_bounds, cf, cs, as_)


def scaling_sdp(
    problem: GainProblem, *, k_init: int = 8, k_add: int = 32,
    max_active: int = 300, max_iter: int = 20, rtol: float = FLOAT64_EIG_RTOL,
    solver_opts: dict | None = None, initial: Any = None,
) -> SdpResult:
    """SDP over `(c, mu, alpha)` for the scaled metric `c M`; see the module docstring.

    The first active set is the `k_init` worst points of the closed form by mu0, alpha0 and
    lambda_max(Ccm), or the indices `initial`; each round adds at most `k_add` violators.
    """
    d = _prepare(problem, False, None, None, True)
    return _run(d, k_init, k_add, max_active, max_iter, rtol, dict(solver_opts or {}), initial)


def rich_sdp(
    problem: GainProblem, *, m_low: float | None = None, m_up: float | None = None,
    scale_bounds: bool = True, k_init: int = 8, k_add: int = 32, max_active: int = 300,
    max_iter: int = 20, rtol: float = FLOAT64_EIG_RTOL, solver_opts: dict | None = None,
    initial: Any = None,
) -> SdpResult:
    """SDP over `(c, N, mu, alpha[, t])` for `M' = c M + N`; the result records `(c, N)`.
    `problem.Acal` is required."""
    if problem.Acal is None:
        raise InputError("rich_sdp needs Acal (N, q, q)")
    d = _prepare(problem, True, m_low, m_up, scale_bounds)
    return _run(d, k_init, k_add, max_active, max_iter, rtol, dict(solver_opts or {}), initial)
