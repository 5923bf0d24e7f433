"""The cutting-plane side of the gain SDP (`certify.gain.sdp`), without the solver: the data the
loop runs on, its first active points, and the checks by eigenvalues of a candidate metric at
every point (the tightest gain, the metric-bound violations, the violators to add).

A candidate is the dict `vals` the solve returns: `c` (float), `N` (`(q, q)` array or None),
`t` (bound scale, float or None), `mu`, `alpha` (the solver's values). Points are indices into
the `N` points of the `GainProblem`; tensors are float64.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from certify.gain.closed_form import (
    GainCheck,
    GainResult,
    check_gain,
    corrected_blocks,
    fixed_metric_gain,
)
from certify.gain.problem import GainProblem
from rccm_verify.errors import InputError

__all__ = ["BOUNDS_RTOL", "SdpData", "tight_gain", "metric_eigs", "bounds_violation",
           "check_at_all_points", "violators", "first_active"]

# Relative tolerance on the requested metric bounds m_low, m_up (rich family). Unlike the sign
# of R1/R2 these are not knife-edge decisions: a bound missed by 1e-7 relative changes a tube
# radius by 1e-7 relative. Clarabel meets its LMIs to ~1e-8, so 1e-7 accepts its answers and
# nothing more; the attained extremes are reported as `m_low_attained`/`m_up_attained` anyway.
BOUNDS_RTOL = 1e-7


@dataclass(frozen=True)
class SdpData:
    """One SDP problem, checked and ready: the blocks `Ccm, M (N, q, q)`, `E_w (N, q, p)`,
    `Ccal (N, l, q)` of `problem`, `Acal (N, q, q)` for the rich family (None: scaling), the
    requested metric bounds, the closed form `cf` and the variable scales `cs` (of c, N, t) and
    `as_` (of mu, alpha)."""

    problem: GainProblem
    Ccm: torch.Tensor
    M: torch.Tensor
    E_w: torch.Tensor
    Ccal: torch.Tensor
    lam: float
    Acal: torch.Tensor | None
    m_low: float | None
    m_up: float | None
    scale_bounds: bool
    cf: GainResult  # closed form: picks the first active points and the variable scales
    cs: float  # variable scale of c (and N, t)
    as_: float  # variable scale of mu and alpha


def tight_gain(d: SdpData, vals: dict[str, Any], idx: np.ndarray | None) -> tuple[float, float]:
    """Tightest (mu, alpha) for the metric in `vals` over points `idx (k,)` (all when None)."""
    sel = slice(None) if idx is None else torch.as_tensor(idx)
    Acal = None if d.Acal is None else d.Acal[sel]
    Cp, Mp = corrected_blocks(d.Ccm[sel], d.M[sel], d.lam, vals["c"], vals["N"], Acal)
    return fixed_metric_gain(Cp, Mp, d.E_w[sel], d.Ccal[sel], d.lam)


def metric_eigs(d: SdpData, vals: dict[str, Any]) -> torch.Tensor:
    """`(N, q)` eigenvalues of the returned metric M' at every point."""
    _, Mp = corrected_blocks(d.Ccm, d.M, d.lam, vals["c"], vals["N"], d.Acal)
    return torch.linalg.eigvalsh(Mp)


def bounds_violation(d: SdpData, vals: dict[str, Any]) -> torch.Tensor:
    """Per point `(N,)` relative violation of the metric bounds beyond BOUNDS_RTOL (<= 0: ok)."""
    if d.Acal is None or (d.m_low is None and d.m_up is None):
        return torch.zeros(d.M.shape[0], dtype=torch.float64)
    ev, t = metric_eigs(d, vals), vals["t"]
    scale = ev.abs().max(dim=1).values.clamp(min=1e-300)
    v = torch.full_like(scale, -math.inf)
    if d.m_low is not None:
        v = torch.maximum(v, (t * d.m_low - ev[:, 0]) / scale)
    if d.m_up is not None:
        v = torch.maximum(v, (ev[:, -1] - t * d.m_up) / scale)
    return v - BOUNDS_RTOL


def check_at_all_points(d: SdpData, vals: dict[str, Any], mu: float, alpha: float,
                        rtol: float) -> GainCheck | None:
    """`check_gain` of the metric in `vals` with `(mu, alpha)` at every point; None unless both
    are finite and `alpha > 0`."""
    if not (math.isfinite(mu) and math.isfinite(alpha) and alpha > 0.0):
        return None
    return check_gain(d.problem, vals["c"], mu, alpha, vals["N"], rtol=rtol)


def violators(d: SdpData, vals: dict[str, Any], idx: np.ndarray, rtol: float) -> np.ndarray:
    """Points `(j,)` outside `idx` that fail at the tight gain of the active set, worst first."""
    mu, alpha = tight_gain(d, vals, idx)
    if not math.isfinite(alpha):  # solver slop at an active point: judge by the solver's values
        mu, alpha = vals["mu"] * (1 + 1e-6), max(vals["alpha"], vals["mu"]) * (1 + 1e-6)
    chk = check_at_all_points(d, vals, mu, max(alpha, 1e-300), rtol)
    if chk is None:
        return np.zeros(0, dtype=np.int64)
    score = torch.maximum(chk.max_eig_r1 / chk.tol_r1, -chk.min_eig_r2 / chk.tol_r2)
    score = torch.where(chk.ok, torch.full_like(score, -math.inf), score)
    bv = bounds_violation(d, vals)
    score = torch.where(bv > 0, torch.full_like(score, math.inf), score)
    score[torch.as_tensor(idx, dtype=torch.long)] = -math.inf
    order = torch.argsort(score, descending=True)
    return order[score[order] > -math.inf].numpy()


def _initial_active(d: SdpData, k: int, max_active: int) -> np.ndarray:
    """Worst points of the closed form: the top-k of mu0, alpha0 and lambda_max(Ccm), taken in
    turn (worst first) and capped at `max_active`."""
    g = d.cf
    k = min(k, d.M.shape[0])
    mu0 = torch.nan_to_num(g.mu0, nan=-math.inf)
    tops = [torch.topk(v, k).indices for v in (mu0, g.alpha0, g.ccm_max_eig)]
    order = torch.stack(tops, dim=1).flatten().tolist()  # interleaved: 1st of each, 2nd, ...
    picked = list(dict.fromkeys(order))[: max(max_active, 1)]
    return np.sort(np.asarray(picked, dtype=np.int64))


def first_active(d: SdpData, k_init: int, max_active: int, initial: Any) -> np.ndarray:
    """Sorted int64 indices `(k,)` of the first solve: the closed form's `k_init` worst points by
    each measure, or the distinct indices `initial` (`InputError` for one out of range)."""
    if initial is None:
        return _initial_active(d, k_init, max_active)
    idx = np.unique(np.asarray(initial, dtype=np.int64).ravel())
    if idx.size == 0 or idx[0] < 0 or idx[-1] >= d.M.shape[0]:
        raise InputError(f"initial active points must be indices in [0, {d.M.shape[0]})")
    return idx
