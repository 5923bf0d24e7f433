"""The gain-floor SDP at one equilibrium (cvxpy + Clarabel); see `certify.gain.floor`.

Variables `W (q, q)` symmetric, `Y (m, q)`, `mu`, `alpha`; for a fixed rate `lam`:
  minimize alpha  s.t.  [[S0 W + W S0^T + E Y + Y^T E^T + 2 lam W, E_w], [E_w^T, -mu I]] <= 0,
                        [[2 lam W, Z^T], [Z, alpha I]] >= 0 with Z = CS W + D Y,
                        alpha >= mu,  W >= 0.
The problem is homogeneous in `(W, Y)` against `mu`, so no bound on `W` is needed; its optimum is
the infimum over every (metric, gain) pair at the point. Clarabel solves it to a relative duality
gap of ~1e-8; the solution is then checked by eigenvalues (`FloorSolution.residual`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from rccm_verify.errors import InputError

__all__ = ["FloorSolution", "solve_floor"]


@dataclass(frozen=True)
class FloorSolution:
    """Solver status, optimum `alpha`, `mu`, the optimal `W (q, q)`, `Y (m, q)` (or `None`), and
    `residual`: the largest eigenvalue violation of the two LMIs at the returned values,
    relative to their scale (0 when met exactly)."""

    status: str
    alpha: float
    mu: float
    W: np.ndarray | None
    Y: np.ndarray | None
    residual: float


def _blocks(S0, E, E_w, CS, D, lam, W, Y, mu, alpha):
    """The two LMIs' matrices (numpy or cvxpy expressions)."""
    p, l = E_w.shape[1], CS.shape[0]
    X = S0 @ W + W @ S0.T + E @ Y + Y.T @ E.T + 2 * lam * W
    Z = CS @ W + D @ Y
    if isinstance(W, np.ndarray):
        R1 = np.block([[X, E_w], [E_w.T, -mu * np.eye(p)]])
        R2 = np.block([[2 * lam * W, Z.T], [Z, alpha * np.eye(l)]])
    else:
        R1 = cp.bmat([[X, E_w], [E_w.T, -mu * np.eye(p)]])
        R2 = cp.bmat([[2 * lam * W, Z.T], [Z, alpha * np.eye(l)]])
    return R1, R2


def solve_floor(S0: np.ndarray, E: np.ndarray, E_w: np.ndarray, CS: np.ndarray, D: np.ndarray,
                lam: float) -> FloorSolution:
    """Solve the floor SDP for `S0 (q, q)`, `E (q, m)`, `E_w (q, p)`, `CS (l, q)`, `D (l, m)` at
    `lam > 0`. A solver failure is returned as a status other than "optimal" (alpha NaN)."""
    if not (np.isfinite(lam) and lam > 0):
        raise InputError(f"the floor's rate must be positive and finite, got {lam!r}")
    q, m = E.shape
    W = cp.Variable((q, q), symmetric=True)
    Y = cp.Variable((m, q))
    mu, alpha = cp.Variable(), cp.Variable()
    R1, R2 = _blocks(S0, E, E_w, CS, D, lam, W, Y, mu, alpha)
    constraints = [0.5 * (R1 + R1.T) << 0, 0.5 * (R2 + R2.T) >> 0, alpha >= mu, W >> 0]
    problem = cp.Problem(cp.Minimize(alpha), constraints)
    try:
        with warnings.catch_warnings():  # an inaccurate solve is reported by its status
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver="CLARABEL")
    except cp.error.SolverError as exc:
        return FloorSolution(f"solver error: {exc}", float("nan"), float("nan"), None, None,
                             float("nan"))
    if problem.status != "optimal" or W.value is None:
        return FloorSolution(str(problem.status), float("nan"), float("nan"), None, None,
                             float("nan"))
    Wv, Yv = 0.5 * (W.value + W.value.T), Y.value
    R1v, R2v = _blocks(S0, E, E_w, CS, D, lam, Wv, Yv, float(mu.value), float(alpha.value))
    scale = max(1.0, float(np.abs(R1v).max()), float(np.abs(R2v).max()))
    worst = max(float(np.linalg.eigvalsh(0.5 * (R1v + R1v.T))[-1]),
                -float(np.linalg.eigvalsh(0.5 * (R2v + R2v.T))[0]), 0.0)
    return FloorSolution("optimal", float(alpha.value), float(mu.value), Wv, Yv, worst / scale)
