"""The corrected metric `M' = c M + N` of the gain stage: SDP, segment search, vertex checks.

After the closed form gives the scaled optimum `c* M` on the pool (`certify.gain.stage.Pool`),
`corrected_gain` solves the SDP over `(c, N)` (`certify.gain.sdp.rich_sdp`), adding box vertices
where its metric fails, then searches the segment from `c* M` to the SDP's metric
(`certify.gain.metric_segment`) with the same vertex rounds, and re-checks the chosen metric at every
pool point. Vertex data as in `certify.sampling.evaluate.VertexData`: `Ccm`, `Acal` are affine in the
vertex signs, so each state's worst vertex is found exactly (`vertex_worst`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from certify.sampling.evaluate import VertexData, VertexWorst, ccm_at_lambda, vertex_worst
from certify.gain.closed_form import GainResult, check_gain
from certify.gain.pool import Pool
from certify.gain.problem import GainProblem
from certify.gain.metric_segment import SegmentGain, segment_gain
from certify.gain.sdp import SdpResult, rich_sdp
from rccm_verify.errors import InputError

__all__ = ["CorrectedGain", "blocks_at_worst_vertex", "vertex_failures", "sdp_with_vertices",
           "corrected_gain"]


def blocks_at_worst_vertex(vw: VertexWorst, vd: VertexData, Ccm0: Tensor
                           ) -> tuple[Tensor, Tensor]:
    """`Ccm (V,q,q)` (from the centre value `Ccm0`) and `Acal` at each state's worst vertex of
    `vw` (largest `mu0`, or largest eigenvalue where some vertex fails)."""
    pick = torch.where(torch.isnan(vw.mu0), vw.argmax_eig, vw.argmax_mu0)
    s = vw.signs[pick]  # (V, m+p)
    Ccm = Ccm0 + torch.einsum("vk,vkij->vij", s, vd.dCcm)
    Acal = vd.Acal0 + torch.einsum("vk,vkij->vij", s, vd.dAcal)
    return 0.5 * (Ccm + Ccm.transpose(-1, -2)), Acal


def vertex_failures(vd: VertexData, c: float, N: np.ndarray, mu: float, lam: float
                    ) -> tuple[Tensor, Tensor, Tensor, float]:
    """States where the corrected metric `c M + N` fails at some box vertex with `mu`.

    Returns `(failing (V,) bool, Ccm (V,q,q), Acal (V,q,q), mu_v)`: the blocks of the plain
    metric M at each state's worst vertex under `M'` (largest `mu0'`, or largest eigenvalue
    where `Ccm'` fails), ready to be added to a pool, and the largest `mu0'` over every vertex
    (inf where `Ccm' < 0` fails at one).
    """
    Nc = torch.as_tensor(N, dtype=torch.float64)
    Ccm0 = ccm_at_lambda(vd.Ccm0, vd.M, vd.lam, lam)
    sym = lambda X: X + X.transpose(-1, -2)  # noqa: E731
    base = c * Ccm0 + sym(Nc @ vd.Acal0) + 2.0 * lam * Nc
    slopes = c * vd.dCcm + sym(Nc @ vd.dAcal)
    vw = vertex_worst(base, slopes, c * vd.M + Nc, vd.E_w)
    failing = (vw.max_eig >= 0) | ~(vw.mu0 <= mu * (1 + 1e-9))
    mu_v = float(vw.mu0.max()) if bool((vw.max_eig < 0).all()) else math.inf
    return (failing, *blocks_at_worst_vertex(vw, vd, Ccm0), mu_v)


@dataclass
class CorrectedGain:
    """The corrected metric `M' = c M + N`: the SDP's metric, then the best metric on the
    segment from the scaled optimum `c* M` to it (`certify.gain.metric_segment`), checked at every
    pool point and every box vertex.

    `sdp`: the SDP's result (its own `alpha` is the SDP metric's tight gain on the pool);
    `theta`: position on the segment (0: `c* M`, 1: the SDP's metric; None when the SDP
    returned no metric); `c`, `N`: the chosen metric; `verified`: R1, R2 hold with `(mu, alpha)`
    at every pool point (`check_gain`); `vertex_ok`: `Ccm' < 0` at every vertex of every vertex
    state (None without vertex data); `mu, alpha`: tight on the pool, raised if needed to cover
    every vertex (`mu = max(mu, max mu0' over vertices)`, `alpha = max(alpha, mu)`; R2 does not
    depend on `(u*, w)`), inf when no finite gain holds.
    """

    sdp: SdpResult
    theta: float | None
    c: float
    N: np.ndarray | None
    verified: bool
    vertex_ok: bool | None
    mu: float
    alpha: float


def _with_vertices(problem: GainProblem, vd: VertexData, failing: Tensor, Cv: Tensor,
                   Av: Tensor) -> GainProblem:
    """`problem` followed by the worst vertices `Cv, Av (V, q, q)` of the `failing` states."""
    return problem.cat(GainProblem(Cv[failing], vd.M[failing], vd.E_w[failing],
                                   vd.Ccal[failing], problem.lam, Av[failing]))


def sdp_with_vertices(pool: Pool, vd: VertexData | None, lam: float, max_active: int,
                       rounds: int = 2) -> tuple[SdpResult, GainProblem]:
    """The corrected-metric SDP, re-solved with failing box vertices added (at most `rounds`);
    returns the last result and the pool's problem as it grew (`lam` is the pool's rate)."""
    problem = pool.problem
    res = None
    for _ in range(rounds):
        res = rich_sdp(problem, max_active=max_active)
        if vd is None or vd.n_states == 0 or not res.verified or res.N_corr is None:
            break
        failing, Cv, Av, _ = vertex_failures(vd, res.c, res.N_corr, res.mu, lam)
        if not bool(failing.any()):
            break
        problem = _with_vertices(problem, vd, failing, Cv, Av)
    return res, problem


def corrected_gain(pool: Pool, vd: VertexData | None, lam: float, closed: GainResult,
                   max_active: int, rounds: int = 3) -> CorrectedGain:
    """SDP for `c M + N`, then the best metric on the segment from `c* M` to the SDP's metric,
    with failing box vertices added to the segment's pool (at most `rounds` searches)."""
    res, problem = sdp_with_vertices(pool, vd, lam, max_active)
    start_ok = closed.all_ccm_ok and math.isfinite(closed.alpha_star) and closed.c_star > 0
    if res.N_corr is None or not start_ok:
        ok = bool(res.verified)
        return CorrectedGain(res, None, res.c, res.N_corr, ok, None, res.mu, res.alpha)
    vertex_ok, mu_v = None, -math.inf
    for _ in range(rounds):
        try:
            seg = segment_gain(problem, closed.c_star, res.c, res.N_corr)
        except InputError:  # c* M without a finite gain on the grown pool: keep the SDP's metric
            return CorrectedGain(res, None, res.c, res.N_corr, bool(res.verified), None, res.mu,
                                 res.alpha)
        if vd is None or vd.n_states == 0:
            break
        failing, Cv, Av, mu_v = vertex_failures(vd, seg.c, seg.N, seg.mu, lam)
        vertex_ok = math.isfinite(mu_v)
        if not bool(failing.any()):
            break
        problem = _with_vertices(problem, vd, failing, Cv, Av)
    mu = max(seg.mu, mu_v)
    alpha = max(seg.alpha, mu)
    if not math.isfinite(alpha):  # Ccm' < 0 fails at a vertex left over: the segment's start
        # c* M is the scaled optimum on a pool that holds every state's worst vertex.
        seg = SegmentGain(0.0, closed.c_star, np.zeros_like(seg.N), closed.mu_star,
                          closed.alpha_star, seg.evaluations)
        mu, alpha = closed.mu_star, closed.alpha_star
        vertex_ok = None if vd is None or vd.n_states == 0 else True
    chk = check_gain(pool.problem, seg.c, mu, alpha, seg.N)
    return CorrectedGain(res, seg.theta, seg.c, seg.N, bool(chk.all_ok), vertex_ok, mu, alpha)
