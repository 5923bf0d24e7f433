"""The gain stage of `certify run`: lambda, the tightest (alpha, mu, c), SDP cross-checks.

Inputs are the per-point data of `certify.sampling.evaluate` at the checkpoint's rate `lam0`: the random
points (`PointData`) and, optionally, the affine vertex data of a subset of states
(`VertexData`). The pool of points on which the gain is computed is the random points plus, for
each vertex state, its worst vertex of the `(u*, w)` box (largest `mu0`, or largest
`lambda_max(Ccm)` where some vertex fails). Because `mu0` is convex in `(u*, w)` its maximum
over the box is at a vertex, so the pool's `U0` equals the maximum over every point and every
vertex: the closed form on the pool is exact for the vertex-exact statement.

The rate is chosen (`lambda_mode="auto"`) by `choose_lambda` on a separate design sample;
everything is then computed exactly at the chosen rate on the certificate's points, vertices
included.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from certify.gain.corrected_metric import CorrectedGain, blocks_at_worst_vertex, corrected_gain
from certify.sampling.evaluate import (PointData, VertexData, VertexWorst, ccm_at_lambda,
                                      concat_vertex_data, vertex_worst)
from certify.gain.closed_form import GainCheck, GainResult, check_gain, closed_form_gain
from certify.gain.pool import Pool
from certify.gain.problem import GainProblem
from certify.gain.lambda_search import LambdaSearchResult, lambda_search, max_feasible_lambda
from certify.gain.sdp import SdpResult, scaling_sdp

__all__ = ["Pool", "GainStageResult", "VertexPass", "build_pool", "vertex_pass", "choose_lambda",
           "run_gain_stage", "quantiles", "METHODS_RTOL"]

METHODS_RTOL = 1e-6  # closed form and SDP must agree to this relative difference


@dataclass(frozen=True)
class VertexPass:
    """The worst vertex per state at rate `lam`: `worst`, and the blocks there,
    `Ccm (V,q,q)`, `Acal (V,q,q)` (what the pool takes from a set of vertex states)."""

    lam: float
    worst: VertexWorst
    Ccm: Tensor
    Acal: Tensor


def vertex_pass(vd: VertexData, lam: float, progress: bool = False,
                desc: str = "gain: vertex eigenvalues") -> VertexPass:
    """Worst vertex per state of `vd` at `lam` (`desc` labels the progress bar)."""
    Ccm0 = ccm_at_lambda(vd.Ccm0, vd.M, vd.lam, lam)
    vw = vertex_worst(Ccm0, vd.dCcm, vd.M, vd.E_w, progress=progress, desc=desc)
    return VertexPass(float(lam), vw, *blocks_at_worst_vertex(vw, vd, Ccm0))


def _joined(a: VertexPass | None, b: VertexPass | None) -> VertexPass | None:
    if a is None or b is None:
        return a if b is None else b
    keys = ("max_eig", "argmax_eig", "mu0", "argmax_mu0")
    worst = VertexWorst(signs=a.worst.signs, **{k: torch.cat([getattr(a.worst, k),
                                                                getattr(b.worst, k)])
                                                 for k in keys})
    return VertexPass(a.lam, worst, torch.cat([a.Ccm, b.Ccm]), torch.cat([a.Acal, b.Acal]))


def build_pool(pd: PointData, vd: VertexData | None, lam: float, *,
               search: VertexData | None = None, progress: bool = False,
               desc: str = "gain: vertex eigenvalues",
               sample_pass: VertexPass | None = None) -> Pool:
    """The pool at rate `lam` (random points shifted exactly; vertex maxima recomputed; `desc`
    labels the progress bar of the vertex pass). `search`: states found by the search for
    counterexamples, taken as further vertex states after the sampled ones (their worst vertex
    of the `(u*, w)` box joins the pool); the vertex data must share `vd`'s rate.
    `sample_pass`: `vertex_pass(vd, lam)` computed before (it depends on neither the search
    nor the gain), so that only the search's states are passed again."""
    n_search = 0 if search is None else search.n_states
    if sample_pass is not None and sample_pass.lam != lam:
        raise ValueError(f"the vertex pass is at rate {sample_pass.lam}, not {lam}")
    if vd is not None and vd.n_states > 0 and sample_pass is None:
        sample_pass = vertex_pass(vd, lam, progress, desc)
    found = None if search is None or n_search == 0 else vertex_pass(search, lam)
    both = _joined(sample_pass if vd is not None and vd.n_states > 0 else None, found)
    vd = concat_vertex_data(vd, search)
    Ccm = ccm_at_lambda(pd.Ccm, pd.M, pd.lam, lam)
    parts = [Ccm, pd.M, pd.E_w, pd.Ccal, pd.Acal]
    vw = None
    if both is not None:
        vw = both.worst
        extra = [both.Ccm, vd.M, vd.E_w, vd.Ccal, both.Acal]
        parts = [torch.cat([a, b]) for a, b in zip(parts, extra)]
    Ccm, M, E_w, Ccal, Acal = parts
    return Pool(GainProblem(Ccm, M, E_w, Ccal, lam, Acal), pd.n, vertex=vw, n_search=n_search)


@dataclass
class GainStageResult:
    """Everything the certificate says about the gain (see docs/certificate.md, `gain`)."""

    lam: float
    lambda_mode: str
    search: LambdaSearchResult | None
    pool: Pool
    closed: GainResult
    check: GainCheck | None
    sdp: SdpResult | None
    corrected: CorrectedGain | None
    trained_check: GainCheck | None
    trained_vertex_ok: bool | None
    timings: dict[str, float] = field(default_factory=dict)
    # vertex data of the states the search added to the pool (None: the samples alone)
    search_states: VertexData | None = None
    sample_pass: VertexPass | None = None  # the sampled vertex states' pass at `lam`

    @property
    def rel_diff(self) -> float | None:
        """|alpha_closed - alpha_sdp| / max of the two; None without SDP or a finite pair."""
        if self.sdp is None:
            return None
        a, b = self.closed.alpha_star, self.sdp.alpha
        if not (math.isfinite(a) and math.isfinite(b)):
            return None
        return abs(a - b) / max(abs(a), abs(b), 1e-300)

    @property
    def methods_agree(self) -> bool | None:
        """Closed form and SDP agree to `METHODS_RTOL` (None when the SDP did not run)."""
        if self.sdp is None:
            return None
        diff = self.rel_diff
        return diff is not None and diff <= METHODS_RTOL


def choose_lambda(pd: PointData, vd: VertexData | None, *, margin: float = 0.2,
                  progress: bool = False, desc: str = "design sample: vertex eigenvalues",
                  search_states: VertexData | None = None
                  ) -> tuple[float, LambdaSearchResult]:
    """Rate with the smallest closed-form alpha* on the pool of `(pd, vd)` at their rate.

    `certify run` calls this on a separate design sample, so that the certificate's own points
    are independent of the chosen rate (the scenario bound then needs no union bound). The
    search stays below `(1 - margin)` times the design sample's largest feasible rate
    `lam_sup`: alpha*(lambda) blows up at `lam_sup`, and the optimum can sit close to it, where
    a fresh sample with a slightly worse point fails; `Ccm(lam) = Ccm(lam_sup) - 2 (lam_sup -
    lam) M` keeps every design point at least `2 margin lam_sup lambda_min(M)` inside. Falls
    back to the data's rate when no positive rate makes Ccm < 0 at every point. `desc` labels
    the progress bar. `search_states`: vertex data (at `pd`'s rate) of states the search for
    counterexamples found on the design side, added to the pool as further vertex states.
    """
    pool0 = build_pool(pd, vd, pd.lam, search=search_states, progress=progress, desc=desc)
    lam_sup = max_feasible_lambda(pool0.problem)
    bracket = None
    if lam_sup > 0:
        bracket = (1e-4 * lam_sup, (1.0 - margin) * lam_sup)
    search = lambda_search(pool0.problem, bracket=bracket)
    return (float(search.lam_star) if search.feasible else pd.lam), search


def _trained_check(pool: Pool, vd: VertexData | None, alpha: float, mu: float, lam_t: float,
                   progress: bool, desc: str) -> tuple[GainCheck, bool | None]:
    """Do the checkpoint's own (alpha, mu, lam) pass R1 and R2 (metric as trained, c = 1)?"""
    chk = check_gain(pool.random_points.at_rate(lam_t), 1.0, mu, alpha)
    if vd is None or vd.n_states == 0:
        return chk, None
    if not chk.all_ok:
        return chk, None  # already refuted at the points; the vertex pass would add nothing
    vw = vertex_worst(ccm_at_lambda(vd.Ccm0, vd.M, vd.lam, lam_t), vd.dCcm, vd.M, vd.E_w,
                      progress=progress, desc=desc)
    ok = bool((vw.max_eig < 0).all()) and bool((vw.mu0 <= mu).all())
    return chk, ok


def run_gain_stage(pd: PointData, vd: VertexData | None, *, lam: float, alpha_trained: float,
                   mu_trained: float, lam_trained: float, lambda_mode: str = "fixed",
                   search: LambdaSearchResult | None = None, sdp: bool = True,
                   metric_correction: bool = True, sdp_max_active: int = 300,
                   robust: bool = True, progress: bool = True,
                   desc: str = "gain: vertex eigenvalues",
                   search_states: VertexData | None = None,
                   sample_pass: VertexPass | None = None) -> GainStageResult:
    """Closed-form gain at rate `lam`, cross-checked by SDP, and the corrected family.

    `lambda_mode`/`search` only record how `lam` was chosen (see `choose_lambda`). With
    `robust=False` (plain CCM) the trained (alpha, mu) mean nothing and are not checked.
    `desc` labels the progress bars (the trained rate's vertex pass adds "(trained rate)").
    `search_states`: vertex data (at `vd`'s rate) of states the search for counterexamples
    found; the gain then holds at their worst vertices too (`build_pool`). `sample_pass`: the
    vertex pass of `vd` at `lam` from an earlier call (recomputed when None).
    """
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if vd is not None and vd.n_states > 0 and sample_pass is None:
        sample_pass = vertex_pass(vd, lam, progress, desc)
    pool = build_pool(pd, vd, lam, search=search_states, progress=progress, desc=desc,
                      sample_pass=sample_pass)
    vd = concat_vertex_data(vd, search_states)
    closed = closed_form_gain(pool.problem)
    check = None
    if math.isfinite(closed.alpha_star) and closed.alpha_star > 0 and closed.all_ccm_ok:
        check = check_gain(pool.problem, closed.c_star, closed.mu_star, closed.alpha_star)
    timings["closed_form"] = time.perf_counter() - t0
    sdp_res = corrected = None
    if sdp and closed.all_ccm_ok:
        t0 = time.perf_counter()
        sdp_res = scaling_sdp(pool.problem, max_active=sdp_max_active)
        timings["sdp"] = time.perf_counter() - t0
    if sdp and metric_correction:
        t0 = time.perf_counter()
        corrected = corrected_gain(pool, vd, lam, closed, sdp_max_active)
        timings["metric_correction"] = time.perf_counter() - t0
    trained = trained_vertex = None
    if robust:
        t0 = time.perf_counter()
        trained, trained_vertex = _trained_check(pool, vd, alpha_trained, mu_trained,
                                                 lam_trained, progress, f"{desc} (trained rate)")
        timings["trained_check"] = time.perf_counter() - t0
    return GainStageResult(lam, lambda_mode, search, pool, closed, check, sdp_res, corrected,
                           trained, trained_vertex, timings, search_states, sample_pass)


def quantiles(values: Tensor) -> dict[str, float | None]:
    """Quantiles of the finite entries (q0, q50, q90, q99, q999, max); None when empty."""
    v = values[torch.isfinite(values)].double().cpu().numpy()
    keys = {"q0": 0.0, "q50": 0.5, "q90": 0.9, "q99": 0.99, "q999": 0.999, "max": 1.0}
    if v.size == 0:
        return {k: None for k in keys}
    return {k: float(np.quantile(v, p)) for k, p in keys.items()}
