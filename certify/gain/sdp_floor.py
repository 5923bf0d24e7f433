"""The gain-floor SDP (cvxpy + Clarabel) at one state or with one (W, Y) common to several;
see `certify.gain.floor`.

Variables `W (q, q)` symmetric, `Y (m, q)`, `mu`, `alpha`; for a fixed rate `lam` and data
`S0_i, E_i, E_w_i, CS_i, D_i` at states `i = 1..k`:
  minimize alpha  s.t.  [[S0_i W + W S0_i^T + E_i Y + Y^T E_i^T + 2 lam W, E_w_i],
                         [E_w_i^T, -mu I]] <= 0,
                        [[2 lam W, Z_i^T], [Z_i, alpha I]] >= 0 with Z_i = CS_i W + D_i Y,
                        alpha >= mu,  W >= 0   (every i).
No bound on `W` is needed (scaling `W, Y` trades the E_w term against the output term). At one
state its optimum is the infimum over every (metric, gain) pair there (`solve_floor`); at
several (`solve_common_floor`) it is the best constant metric `W` with the linear tangent gain
`K = Y W^-1`, for which the blocks read the state only through the plant's data.

Inputs enter as data: each row `i` is one (state, input, disturbance) point, with
`S0_i = S_f + sum_j u_j S_{b_j} + sum_j w_j S_{bw_j}` already summed by the caller. The blocks
are affine in `(u, w)` and the LMIs convex in them, so over a box of `(u, w)` the caller passes
its vertices as extra rows (for plants whose input fields have `S_b != 0` the `u`-vertices are
the range of the applied input, not of `u*` alone). Clarabel solves to a relative duality gap
of ~1e-8; each solution is checked by eigenvalues (`FloorSolution.residual`). A status other
than "optimal" is returned, never raised; `infeasibility_certificate` then gives a dual proof.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from rccm_verify.errors import InputError

__all__ = ["FloorSolution", "InfeasibilityCertificate", "solve_floor", "solve_common_floor",
           "floor_violation", "infeasibility_certificate", "certificate_defects"]


@dataclass(frozen=True)
class FloorSolution:
    """Solver status, optimum `alpha`, `mu`, the optimal `W (q, q)`, `Y (m, q)` (or `None`), and
    `residual`: the largest eigenvalue violation of the two LMIs at the returned values over
    every state, relative to their scale (0 when met exactly)."""

    status: str
    alpha: float
    mu: float
    W: np.ndarray | None
    Y: np.ndarray | None
    residual: float


@dataclass(frozen=True)
class InfeasibilityCertificate:
    """Multipliers `P (k, q, q)` with `P_i >= 0`, `sum_i E_i^T P_i = 0` and
    `G = sum_i (P_i S0_i + S0_i^T P_i + 2 lam P_i) >= 0`; `margin = sum_i tr(E_w_i^T P_i E_w_i)`.
    With `margin > 0` no `W >= 0, Y, mu` meets the first LMI at every row: summing
    `<P_i, .>` over the rows' Schur complements `X_i + E_w_i E_w_i^T / mu <= 0` gives
    `<G, W> + margin / mu <= 0`, while the left side is positive. `defects`
    (`certificate_defects`, float64) are how far the three conditions fail: `P_min` (most
    negative eigenvalue of a `P_i`, as a positive number), `EP` (largest entry of
    `sum E_i^T P_i`), `G_min` (most negative eigenvalue of `G`); the status is the solver's."""

    status: str
    P: np.ndarray | None
    margin: float
    defects: dict[str, float]


def _stacks(S0, E, E_w, CS, D) -> tuple[np.ndarray, ...]:
    """The five arrays as float64 `(k, ., .)` stacks with matching shapes; `InputError` else."""
    arrays = [np.asarray(a, dtype=np.float64) for a in (S0, E, E_w, CS, D)]
    names = ("S0", "E", "E_w", "CS", "D")
    for name, a in zip(names, arrays):
        if a.ndim != 3 or a.shape[0] == 0:
            raise InputError(f"{name} must be a (k, ., .) stack with k >= 1, got {a.shape}")
        if not np.isfinite(a).all():
            raise InputError(f"{name} has non-finite entries")
    S0, E, E_w, CS, D = arrays
    k, q, m = E.shape
    p, l = E_w.shape[2], CS.shape[1]
    want = {"S0": (k, q, q), "E": (k, q, m), "E_w": (k, q, p), "CS": (k, l, q), "D": (k, l, m)}
    for name, a in zip(names, arrays):
        if a.shape != want[name]:
            raise InputError(f"{name} must have shape {want[name]}, got {a.shape}")
    return S0, E, E_w, CS, D


def _check_rate(lam: float) -> float:
    if not (np.isfinite(lam) and lam > 0):
        raise InputError(f"the floor's rate must be positive and finite, got {lam!r}")
    return float(lam)


def _blocks(S0, E, E_w, CS, D, lam, W, Y, mu, alpha):
    """The two LMIs' matrices at one state (numpy or cvxpy expressions)."""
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


def _violations(data: tuple[np.ndarray, ...], lam: float, W: np.ndarray, Y: np.ndarray,
                mu: float, alpha: float) -> tuple[np.ndarray, float]:
    """Per state `max(lambda_max(R1), -lambda_min(R2), 0) (k,)` and the blocks' largest entry."""
    worst, scale = np.zeros(data[0].shape[0]), 0.0
    for i, row in enumerate(zip(*data)):
        R1, R2 = _blocks(*row, lam, W, Y, mu, alpha)
        R1, R2 = 0.5 * (R1 + R1.T), 0.5 * (R2 + R2.T)
        worst[i] = max(float(np.linalg.eigvalsh(R1)[-1]), -float(np.linalg.eigvalsh(R2)[0]), 0.0)
        scale = max(scale, float(np.abs(R1).max()), float(np.abs(R2).max()))
    return worst, scale


def floor_violation(S0: np.ndarray, E: np.ndarray, E_w: np.ndarray, CS: np.ndarray,
                    D: np.ndarray, lam: float, W: np.ndarray, Y: np.ndarray, mu: float,
                    alpha: float) -> np.ndarray:
    """`(k,)`: `max(lambda_max(R1), -lambda_min(R2), 0)` at each state of the stacks (shapes as
    `solve_common_floor`) for given `W (q, q)`, `Y (m, q)`, `mu`, `alpha` (absolute, float64)."""
    data = _stacks(S0, E, E_w, CS, D)
    return _violations(data, _check_rate(lam), np.asarray(W, np.float64),
                       np.asarray(Y, np.float64), float(mu), float(alpha))[0]


def _failed(status: str) -> FloorSolution:
    return FloorSolution(status, float("nan"), float("nan"), None, None, float("nan"))


def _solve(problem: cp.Problem) -> str | None:
    """Solve with Clarabel; the solver error's text, or None."""
    try:
        with warnings.catch_warnings():  # an inaccurate solve is reported by its status
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver="CLARABEL")
    except cp.error.SolverError as exc:
        return f"solver error: {exc}"
    return None


def solve_common_floor(S0: np.ndarray, E: np.ndarray, E_w: np.ndarray, CS: np.ndarray,
                       D: np.ndarray, lam: float, *,
                       max_condition: float | None = None) -> FloorSolution:
    """The floor SDP with one `(W, Y, mu, alpha)` for every state: `S0 (k, q, q)`,
    `E (k, q, m)`, `E_w (k, q, p)`, `CS (k, l, q)`, `D (k, l, m)` at `lam > 0` (rows as in the
    module docstring). `max_condition`: if set, also `s I <= W <= max_condition s I` for some
    `s >= 0` (a metric of bounded condition number; without it the optimum may be approached
    only as `W` turns singular, which Clarabel solves less reliably; with a bound of 1e4 its
    alpha repeats to ~1e-5 relative between solves of one optimum). An infeasible or failed
    solve is a status other than "optimal"; "optimal_inaccurate" keeps its values (alpha, W, Y
    and the residual, which the caller judges)."""
    data = _stacks(S0, E, E_w, CS, D)
    lam = _check_rate(lam)
    if max_condition is not None and not (np.isfinite(max_condition) and max_condition >= 1):
        raise InputError(f"max_condition must be a finite number >= 1, got {max_condition!r}")
    q, m = data[1].shape[1:]
    W = cp.Variable((q, q), symmetric=True)
    Y = cp.Variable((m, q))
    mu, alpha = cp.Variable(), cp.Variable()
    constraints, seen = [alpha >= mu, W >> 0], set()
    if max_condition is not None:  # s I <= W <= kappa s I: homogeneous, so the scale stays free
        s = cp.Variable(nonneg=True)
        constraints += [W >> s * np.eye(q), W << max_condition * s * np.eye(q)]
    for row in zip(*data):
        R1, R2 = _blocks(*row, lam, W, Y, mu, alpha)
        constraints.append(0.5 * (R1 + R1.T) << 0)
        key = (row[3].tobytes(), row[4].tobytes())  # R2 reads (CS, D) only: each pair once
        if key not in seen:
            seen.add(key)
            constraints.append(0.5 * (R2 + R2.T) >> 0)
    problem = cp.Problem(cp.Minimize(alpha), constraints)
    error = _solve(problem)
    if error is not None:
        return _failed(error)
    if problem.status not in ("optimal", "optimal_inaccurate") or W.value is None:
        return _failed(str(problem.status))
    Wv, Yv = 0.5 * (W.value + W.value.T), np.asarray(Y.value)
    worst, scale = _violations(data, lam, Wv, Yv, float(mu.value), float(alpha.value))
    return FloorSolution(str(problem.status), float(alpha.value), float(mu.value), Wv, Yv,
                         float(worst.max()) / max(1.0, scale))


def solve_floor(S0: np.ndarray, E: np.ndarray, E_w: np.ndarray, CS: np.ndarray, D: np.ndarray,
                lam: float) -> FloorSolution:
    """Solve the floor SDP for `S0 (q, q)`, `E (q, m)`, `E_w (q, p)`, `CS (l, q)`, `D (l, m)` at
    `lam > 0`. A status other than "optimal" reports a failure (alpha NaN, except for
    "optimal_inaccurate", which keeps the solver's values)."""
    return solve_common_floor(*(np.asarray(a)[None] for a in (S0, E, E_w, CS, D)), lam)


def certificate_defects(P: np.ndarray, S0: np.ndarray, E: np.ndarray,
                        lam: float) -> dict[str, float]:
    """The float64 defects of multipliers `P (k, q, q)` for `S0 (k, q, q)`, `E (k, q, m)` at
    rate `lam` (see `InfeasibilityCertificate`)."""
    P = 0.5 * (P + P.transpose(0, 2, 1))
    PS = np.einsum("kab,kbc->ac", P, S0)  # sum_i P_i S0_i
    G = PS + PS.T + 2 * lam * P.sum(0)
    return {"P_min": max(0.0, -float(np.linalg.eigvalsh(P)[:, 0].min())),
            "EP": float(np.abs(np.einsum("kam,kab->mb", E, P)).max()),
            "G_min": max(0.0, -float(np.linalg.eigvalsh(G)[0]))}


def _split_inputs(E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal `(E_perp (q, q - r), E_hat (q, r))`: the complement and range of the rows'
    common `E (q, m)` of rank `r`; `InputError` if the rows' `E` differ."""
    if not (E == E[0]).all():
        raise InputError("the infeasibility certificate needs one E for every row")
    U, sv, _ = np.linalg.svd(E[0])
    rank = int((sv > sv[0] * E.shape[1] * np.finfo(np.float64).eps).sum()) if sv[0] > 0 else 0
    return U[:, rank:], U[:, :rank]


def infeasibility_certificate(S0: np.ndarray, E: np.ndarray, E_w: np.ndarray,
                              lam: float) -> InfeasibilityCertificate:
    """Dual multipliers proving that no `W >= 0, Y, mu` meets the first LMI at every row of
    `S0 (k, q, q)`, `E (k, q, m)` (the same at every row), `E_w (k, q, p)`, hence that the common
    floor is infeasible there. With one `E`, `sum E^T P_i = 0` and `P_i >= 0` force
    `P_i = E_perp Q_i E_perp^T`, and `G >= 0` (zero on range E) splits into
    `sum_i Q_i E_perp^T S0_i E_hat = 0` and `E_perp^T G E_perp >= 0`: the SDP maximises `margin`
    over `Q_i >= 0` with `sum tr Q_i = 1`. The certificate holds when its margin is positive and
    its defects are at round-off; the caller judges both (an inaccurate solve is kept)."""
    k, q = np.asarray(S0).shape[:2]
    S0, E, E_w, _, _ = _stacks(S0, E, E_w, np.zeros((k, 1, q)), np.zeros((k, 1, E.shape[2])))
    lam = _check_rate(lam)
    Ep, Eh = _split_inputs(E)
    A11, A12 = Ep.T @ S0 @ Ep, Ep.T @ S0 @ Eh  # (k, q - r, q - r), (k, q - r, r)
    Q = [cp.Variable((Ep.shape[1],) * 2, symmetric=True) for _ in range(k)]
    G11 = sum(Q[i] @ A11[i] + A11[i].T @ Q[i] + 2 * lam * Q[i] for i in range(k))
    EwP = Ep.T @ E_w  # (k, q - r, p)
    margin = sum(cp.trace(EwP[i].T @ Q[i] @ EwP[i]) for i in range(k))
    constraints = [c >> 0 for c in Q] + [0.5 * (G11 + G11.T) >> 0,
                                          sum(cp.trace(c) for c in Q) == 1]
    if Eh.shape[1]:
        constraints.append(sum(Q[i] @ A12[i] for i in range(k)) == 0)
    problem = cp.Problem(cp.Maximize(margin), constraints)
    error = _solve(problem)
    if error is not None or Q[0].value is None:  # an inaccurate solve is judged by its defects
        return InfeasibilityCertificate(error or str(problem.status), None, float("nan"), {})
    vals, vecs = np.linalg.eigh(np.stack([0.5 * (c.value + c.value.T) for c in Q]))
    Qv = np.einsum("kab,kb,kcb->kac", vecs, np.clip(vals, 0.0, None), vecs)  # onto Q_i >= 0
    Pv = Ep @ Qv @ Ep.T
    value = float(np.einsum("kap,kab,kbp->", E_w, Pv, E_w))
    return InfeasibilityCertificate(str(problem.status), Pv, value,
                                    certificate_defects(Pv, S0, E, lam))
