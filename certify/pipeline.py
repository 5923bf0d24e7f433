"""`certify run` as a library function: every stage, in order, returning a typed result.

Stages: sample fresh points from the domain; assemble every block in float64; vertex data of the
`(u*, w)` box at a subset of states; the gain stage (lambda, closed form, SDP, corrected metric,
trained values); metric bounds, C1, C2/C3 residuals at the points; the verdict; the scenario
bound; gridding of C1 and of the metric upper bound over the state box; geodesic tubes.
Nothing here writes files (see `certify.report.certificate`).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from certify.sampling.evaluate import PointData, VertexData, evaluate_points, evaluate_vertices
from certify.evidence import PointChecks, decide_verdict
from certify.falsification.refine import refine_gain, refine_rate
from certify.gain.floor import floor_summary
from certify.gain.stage import GainStageResult, choose_lambda, run_gain_stage
from certify.run_config import CertifyConfig
from certify.stages import (
    run_gridding, run_metric_worst_case, run_tube_and_simulation, run_worst_case)
from certify.gain.scenario import eps as scenario_eps
from certify.status import Verdict
from certify.verdict import VerdictReport
from rccm_verify.io.checkpoint import Checkpoint
from rccm_verify.systems.domain import Domain, Samples
from rccm_verify.errors import InputError
from rccm_verify.systems.hooks import NO_CHART_REASON, has_gridding_chart
from rccm_verify.io.provenance import git_commit

__all__ = ["SCENARIO_D", "METRIC_BOUND_RTOL", "CertifyResult", "certify_checkpoint"]

SCENARIO_D = 3  # decision variables (c, mu, alpha) for a fixed lambda
DESIGN_SEED_OFFSET = 2  # the lambda design sample uses the certification seed + 2
# W >= I/m_up holds by construction; eigvalsh of a 9x9 symmetric matrix is accurate to about
# 9 * 2.2e-16 * ||W||, so the bounds are checked with a relative slack of 1e-12 of the bound.
METRIC_BOUND_RTOL = 1e-12


@dataclass
class CertifyResult:
    """Everything `certify run` found; `certificate.build_certificate` turns it into JSON."""

    config: CertifyConfig
    ckpt: Checkpoint
    domain: Domain
    samples: Samples
    points: PointData
    vertices: VertexData | None
    gain: GainStageResult
    checks: PointChecks
    report: VerdictReport
    scenario: dict[str, Any]
    c1_grid: Any = None
    metric_grid: Any = None
    tube: dict[str, Any] | None = None
    simulation: Any = None
    simulation_arrays: dict[str, Any] | None = None
    metric_global_bound: float | None = None  # sup_x lambda_max(W) from the weights alone
    gain_floor: dict[str, Any] | None = None  # certify.gain.floor.floor_summary at gain.lam
    falsification: Any = None  # certify.falsification.FalsificationResult (None: not run)
    refinement: Any = None  # certify.falsification.refine.Refinement (None: no search ran)
    rate_refinement: Any = None  # certify.falsification.refine.RateRefinement (None: none ran)
    metric_worst_case: Any = None  # certify.worst_case.MetricWorstCase (None: it did not run)
    worst_case: Any = None  # certify.worst_case.WorstCaseResult (None: it did not run)
    worst_case_skipped: str | None = None  # why an applicable branch and bound did not run
    backend: str = "serial"  # the executor that evaluated the points (same result for any)
    # stage name ("c1_grid", "metric_grid", "tube", "simulation") -> why it does not apply to
    # this plant (`rccm_verify.systems.hooks`); such a stage is not applicable, not skipped
    not_applicable: dict[str, str] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    git_commit: str | None = None  # of the code when the run started (the tree may change after)

    @property
    def verdict(self) -> Verdict:
        """The verdict of the ladder (`report.verdict`)."""
        return self.report.verdict

    def certified_values(self) -> tuple[float, float, float, float]:
        """`(alpha, mu, c, lam)` of the certified gain: the branch and bound's (the closed form
        relaxed by the margin it proved) under CERTIFIED, else the closed form's."""
        if self.verdict is Verdict.CERTIFIED and self.worst_case is not None:
            w = self.worst_case
            return float(w.alpha), float(w.mu), float(w.scale_c), float(w.lam)
        closed = self.gain.closed
        return (float(closed.alpha_star), float(closed.mu_star), float(closed.c_star),
                float(self.gain.lam))

    @property
    def failures(self) -> list[str]:
        """One line per counterexample found (`report.failures`)."""
        return self.report.failures


def _point_checks(pd: PointData, lam: float, m_low: float, m_up: float,
                  ccm_max_eig: torch.Tensor) -> PointChecks:
    """Per-point checks at rate `lam`; `ccm_max_eig (N,)` comes from the gain stage, which has
    already taken the eigenvalues of the same shifted Ccm at these points."""
    C1 = pd.C1 + 2.0 * (lam - pd.lam) * pd.C1_W
    lower, upper = 1.0 / m_up, 1.0 / m_low
    w_min, w_max = pd.W_eig[:, 0], pd.W_eig[:, -1]
    ok = (w_min >= lower * (1 - METRIC_BOUND_RTOL)) & (w_max <= upper * (1 + METRIC_BOUND_RTOL))
    return PointChecks(ccm_max_eig, torch.linalg.eigvalsh(C1)[:, -1],
                       w_min, w_max, ok, lower, upper)


def _design_lambda(ckpt: Checkpoint, config: CertifyConfig, domain: Domain,
                   executor: Any = None) -> tuple[float, Any, Any]:
    """Choose lambda on a design sample drawn with another seed, independent of the points,
    with the search's states on the design side (`refine_rate`; None when no search runs):
    `(lam, lambda search, rate refinement)`."""
    n = min(config.lambda_design_points, config.points)
    gen = torch.Generator().manual_seed(config.seed + DESIGN_SEED_OFFSET)
    design = domain.sample(n, gen, torch.float64)
    pd = evaluate_points(ckpt, design, ckpt.lam, chunk=config.chunk, progress=config.progress,
                         desc="[2/5] design sample: assembly", executor=executor)
    vd = None
    k = min(config.lambda_design_vertex_states, n) if config.vertices else 0
    if k > 0:
        vd = evaluate_vertices(ckpt, design, torch.arange(k), ckpt.lam, progress=config.progress,
                               desc="[2/5] design sample: vertex assembly", domain=domain)
    def choose(search_states: Any) -> tuple[float, Any]:
        return choose_lambda(pd, vd, margin=config.lambda_design_margin,
                             progress=config.progress and search_states is None,
                             desc="[2/5] design sample: vertex eigenvalues",
                             search_states=search_states)

    if not (config.falsify and callable(getattr(domain, "chart", None))):
        lam, search = choose(None)
        return lam, search, None
    return refine_rate(ckpt, config, domain, design, pd, vd, choose, executor)


SEARCH_STATES_ASSUMPTION = (
    "the gain is computed over the samples and the states the search for counterexamples "
    "added; at the closed-form optimum a point fails iff Ccm < 0 fails, mu0 > U0 or alpha0 > A0, "
    "and added states only raise U0 and A0, so every point that fails this gain fails the "
    "samples-only optimum too: the bound, proven for that optimum, holds for this gain")


def _scenario(config: CertifyConfig, gain: GainStageResult) -> dict[str, Any]:
    n_search = gain.pool.n_search
    extra = [SEARCH_STATES_ASSUMPTION] if n_search else []
    return {
        "N": config.points, "d": SCENARIO_D, "confidence": config.confidence,
        "n_hypotheses": 1,
        "eps": scenario_eps(config.points, SCENARIO_D, config.confidence, 1),
        "assumptions": [
            "points are drawn i.i.d. and uniformly from the stated domain (the seed is recorded)",
            "the decision (c, mu, alpha) for the fixed lambda is the unique optimum of a convex "
            "program over the sampled constraints, with zero violated samples",
            "lambda is chosen on a separate design sample (another seed) before the points are "
            "used, so no union bound over lambda is needed",
            "the statement concerns a fresh point of the same distribution, not the worst case",
        ] + extra,
        "search_states": n_search,
    }


def certify_checkpoint(ckpt: Checkpoint, config: CertifyConfig,
                       domain: Domain | None = None,
                       ccm_path: str | None = None, executor: Any = None,
                       frontier_dir: str | Path | None = None,
                       resume: bool = False) -> CertifyResult:
    """Run every stage of the certification of `ckpt` (float64) and return the result.

    `ccm_path`: CCM checkpoint for the simulation's CCM case (only with `config.simulate`).
    `executor` (`certify.executor`; default: this process) evaluates the points, the design
    sample, the falsifier's starts, the gridding's and the branch and bound's cells; every
    backend gives the same result. `frontier_dir`: the folder where the gridding and the
    branch and bound keep their frontier files when they stop short
    (`certify.stages.FRONTIER_FILES`); with `resume` each stage whose file is there goes on
    from it.
    """
    commit = git_commit()
    if not ckpt.robust:  # plain CCM: no disturbance channel, no gain; Ccm < 0 at its own rate
        config = dataclasses.replace(config, lambda_mode="fixed", sdp=False,
                                     metric_correction=False, tube=False)
    domain = domain if domain is not None else ckpt.domain
    if domain is None:
        raise InputError("the checkpoint stores no domain: pass --domain FILE.toml")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    gen = torch.Generator().manual_seed(config.seed)
    samples = domain.sample(config.points, gen, torch.float64)
    timings["sampling"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    pd = evaluate_points(ckpt, samples, ckpt.lam, chunk=config.chunk, progress=config.progress,
                         desc="[1/5] points: assembly", executor=executor)
    timings["assembly"] = time.perf_counter() - t0
    vd = None
    if config.vertices and config.vertex_states > 0:
        t0 = time.perf_counter()
        index = torch.arange(min(config.vertex_states, config.points))
        vd = evaluate_vertices(ckpt, samples, index, ckpt.lam, progress=config.progress,
                               desc="[1/5] points: vertex assembly", domain=domain)
        timings["vertex_assembly"] = time.perf_counter() - t0

    search = rate_refinement = None
    lam = config.lambda_value if config.lambda_value > 0 else ckpt.lam
    if config.lambda_mode == "auto":
        t0 = time.perf_counter()
        lam, search, rate_refinement = _design_lambda(ckpt, config, domain, executor)
        timings["lambda_search"] = time.perf_counter() - t0
    sample_pass = None

    def gain_stage(search_states: Any = None, full: bool = True) -> GainStageResult:
        return run_gain_stage(pd, vd, lam=lam, alpha_trained=ckpt.alpha, mu_trained=ckpt.mu,
                              lam_trained=ckpt.lam, lambda_mode=config.lambda_mode,
                              search=search, sdp=config.sdp and full,
                              metric_correction=config.metric_correction and full,
                              sdp_max_active=config.sdp_max_active, robust=ckpt.robust,
                              progress=config.progress and full,
                              desc="[3/5] gain: vertex eigenvalues",
                              search_states=search_states, sample_pass=sample_pass)

    # With the search on, the SDP and the corrected metric run once, on the final pool
    searching = config.falsify and callable(getattr(domain, "chart", None))
    gain = gain_stage(full=not searching)
    sample_pass = gain.sample_pass
    timings.update({f"gain_{k}": v for k, v in gain.timings.items()})
    checks = _point_checks(pd, gain.lam, ckpt.m_low, ckpt.m_up,
                           gain.closed.ccm_max_eig[: pd.n])
    not_applicable: dict[str, str] = {}
    chart = has_gridding_chart(ckpt.system)
    if chart:
        c1_grid, metric_grid, global_bound = run_gridding(ckpt, config, domain, gain.lam,
                                                           timings, executor, frontier_dir,
                                                           resume)
    else:
        c1_grid = metric_grid = global_bound = None
        not_applicable.update(c1_grid=NO_CHART_REASON, metric_grid=NO_CHART_REASON)
    metric_cells, reason = run_metric_worst_case(ckpt, config, domain, timings, executor)
    if reason is not None:
        not_applicable["metric_worst_case"] = reason
    falsification = refinement = None
    if config.falsify:
        t0 = time.perf_counter()
        gain, falsification, reason, refinement = refine_gain(
            ckpt, config, domain, samples, gain, lambda st: gain_stage(st, full=False),
            vertex_lam=ckpt.lam, executor=executor)
        if reason is not None:
            not_applicable["falsification"] = reason
        timings["falsification"] = time.perf_counter() - t0
        t0 = time.perf_counter()  # the full stage (SDP, corrected metric) on the final pool
        gain = gain_stage(gain.search_states)
        timings["gain_final"] = time.perf_counter() - t0
    floor = None
    if ckpt.robust:
        t0 = time.perf_counter()
        alpha = float(gain.closed.alpha_star)
        floor = floor_summary(ckpt.system, domain, gain.lam,
                              alpha if gain.closed.all_ccm_ok and np.isfinite(alpha) else None)
        timings["gain_floor"] = time.perf_counter() - t0
    scenario = _scenario(config, gain)
    needed = not (global_bound is not None and global_bound <= 1.0 / ckpt.m_low)
    def verdict(worst: Any = None) -> VerdictReport:
        return decide_verdict(gain, checks, robust=ckpt.robust, floor=floor, config=config,
                              metric_grid=metric_grid, metric_grid_needed=needed,
                              domain=domain, scenario_eps=scenario["eps"],
                              metric_grid_applicable=chart, falsification=falsification,
                              falsifier_applicable=callable(getattr(domain, "chart", None)),
                              worst_case=worst, metric_cells=metric_cells)

    report = verdict()
    worst = skipped = None
    if config.worst_case:
        t0 = time.perf_counter()
        worst, skipped, reason = run_worst_case(ckpt, config, domain, gain, report,
                                                executor=executor,
                                                frontier_dir=frontier_dir, resume=resume)
        if reason is not None:
            not_applicable["worst_case"] = reason
        if worst is not None:
            report = verdict(worst)
            timings["worst_case"] = time.perf_counter() - t0
    result = CertifyResult(config, ckpt, domain, samples, pd, vd, gain, checks, report,
                           scenario, c1_grid=c1_grid, metric_grid=metric_grid,
                           metric_global_bound=global_bound, timings=timings,
                           gain_floor=floor, git_commit=commit, not_applicable=not_applicable,
                           falsification=falsification, refinement=refinement,
                           rate_refinement=rate_refinement, worst_case=worst,
                           metric_worst_case=metric_cells,
                           worst_case_skipped=skipped,
                           backend=getattr(executor, "name", "serial"))
    run_tube_and_simulation(result, ccm_path)
    return result
