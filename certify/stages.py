"""The optional stages of `certify run` (`certify.pipeline.certify_checkpoint`): C1 and
metric-bound gridding, the metric bound over cells, the branch and bound, the tube and the case
study. Each is a function of
the run's settings and earlier results; none writes files."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from certify.frontier_file import FRONTIER_FILES
from certify.gain.stage import GainStageResult
from certify.gridding.metric_bound import metric_saturation_bound
from certify.run_config import CertifyConfig
from certify.status import Verdict
from certify.verdict import VerdictReport
from rccm_verify.io.checkpoint import Checkpoint
from rccm_verify.systems.domain import Domain

__all__ = ["METRIC_SEED_OFFSET", "WORST_CASE_SEED_OFFSET", "WORST_CASE_SEEDS",
           "frontier_path", "run_gridding",
           "run_metric_worst_case", "run_worst_case", "run_tube_and_simulation",
           "run_simulation"]

WORST_CASE_SEED_OFFSET = 5  # the branch and bound's probes: seed + 5 modulo WORST_CASE_SEEDS
WORST_CASE_SEEDS = 2**23  # the seeds `certify.worst_case` accepts
METRIC_SEED_OFFSET = 6  # the metric bound's cell probes: seed + 6 modulo WORST_CASE_SEEDS


def frontier_path(folder: str | Path | None, stage: str,
                  resume: bool) -> tuple[Path | None, bool]:
    """`(path, resume)` for `stage`'s frontier in `folder` (None: no frontier): a stage resumes
    only when its file is there; the others run from the start (they are deterministic, so
    the result is that of a run never stopped either way)."""
    if folder is None:
        return None, False
    path = Path(folder) / FRONTIER_FILES[stage]
    return path, resume and path.is_file()


def run_worst_case(ckpt: Checkpoint, config: CertifyConfig, domain: Domain,
                   gain: GainStageResult, report: VerdictReport, *, executor: Any = None,
                   frontier_dir: str | Path | None = None, resume: bool = False
                   ) -> tuple[Any, str | None, str | None]:
    """The branch and bound (`certify.worst_case`) at the rate and the closed-form gain with
    mu and alpha raised by `config.worst_case_margin` (at the exact optimum R1 and R2 are tight
    at the worst point, so no cell around it can be proved): `(result, skipped, not_applicable)`,
    two of them None. It runs only where it can lift the verdict: on a run that is
    CERTIFIED_ON_SAMPLES without it (not VIOLATED, not INCOMPLETE) with a finite gain.
    `executor` maps its cells; its frontier file in `frontier_dir` keeps its tree when it
    stops short, and `resume` goes on from it (`certify.worst_case.search`)."""
    from certify.worst_case import not_applicable_reason, worst_case

    reason = not_applicable_reason(ckpt, domain)
    if reason is not None:
        return None, None, reason
    if report.verdict is not Verdict.CERTIFIED_ON_SAMPLES:  # CERTIFIED is out of reach
        return None, f"the verdict is already {report.verdict.value}", None
    closed = gain.closed
    if ckpt.robust:
        if not (closed.all_ccm_ok and np.isfinite(closed.alpha_star)
                and np.isfinite(closed.c_star) and closed.c_star > 0):
            return None, "no finite gain to prove", None
        up = 1.0 + config.worst_case_margin
        c, mu, alpha = float(closed.c_star), float(closed.mu_star) * up, \
            float(closed.alpha_star) * up
    else:
        c = mu = alpha = 1.0  # a plain CCM: Ccm alone, which reads only the rate
    frontier, again = frontier_path(frontier_dir, "worst_case", resume)
    res = worst_case(ckpt, domain, gain.lam, c, mu, alpha, max_cells=config.worst_case_cells,
                     time_cap_s=config.worst_case_time_s,
                     seed=(config.seed + WORST_CASE_SEED_OFFSET) % WORST_CASE_SEEDS,
                     batch=config.worst_case_batch, round_parents=config.worst_case_round,
                     stall_cells=config.worst_case_stall_cells, executor=executor,
                     frontier=frontier, resume=again, progress=config.progress,
                     desc="[5/5] worst case: cells")
    return res, None, None


def run_metric_worst_case(ckpt: Checkpoint, config: CertifyConfig, domain: Domain,
                          timings: dict[str, float], executor: Any = None
                          ) -> tuple[Any, str | None]:
    """The metric's upper bound `lambda_max(W) <= 1/m_low` over cells
    (`certify.worst_case.metric_worst_case`, seed `config.seed + METRIC_SEED_OFFSET` modulo
    2^23): `(result, not_applicable)`, one of them None; both None when the stage is off."""
    if not config.metric_worst_case:
        return None, None
    from certify.worst_case import metric_worst_case, not_applicable_reason

    reason = not_applicable_reason(ckpt, domain)
    if reason is not None:
        return None, reason
    t0 = time.perf_counter()
    res = metric_worst_case(ckpt, domain, ckpt.m_low, max_cells=config.metric_worst_case_cells,
                            seed=(config.seed + METRIC_SEED_OFFSET) % WORST_CASE_SEEDS,
                            executor=executor, progress=config.progress,
                            desc="[4/5] metric bound: cells")
    timings["metric_worst_case"] = time.perf_counter() - t0
    return res, None


def run_simulation(result: Any, study: Any, ccm_path: str | None) -> None:
    """The case study registered for the checkpoint's system (`certify.plugins`)."""
    result.simulation, result.simulation_arrays = study.run(result, ccm_path)


def run_gridding(ckpt: Checkpoint, config: CertifyConfig, domain: Domain, lam: float,
                 timings: dict[str, float], executor: Any = None,
                 frontier_dir: str | Path | None = None, resume: bool = False
                 ) -> tuple[Any, Any, float | None]:
    """C1 and metric-bound gridding over the domain's state box: `(c1, metric, global_bound)`;
    the metric grid runs only when the weight-only bound does not already prove the bound.
    `executor` evaluates the cells (`certify.gridding.run`); with `frontier_dir` each keeps its
    frontier file there (`FRONTIER_FILES`) and, with `resume`, goes on from it."""
    if not config.grid:
        return None, None, None
    from certify.gridding.run import grid_c1, grid_metric_upper

    t0 = time.perf_counter()
    path, again = frontier_path(frontier_dir, "c1_grid", resume)
    c1 = grid_c1(ckpt.metric, ckpt.system, lam, domain, max_cells=config.grid_cells,
                 time_budget_s=config.grid_time_s, seed=config.seed,
                 progress=config.progress, desc="[4/5] grid: C1", executor=executor,
                 frontier=path, resume=again)
    timings["c1_grid"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    bound = metric_saturation_bound(ckpt.metric)
    metric = None
    if not bound <= 1.0 / ckpt.m_low:
        path, again = frontier_path(frontier_dir, "metric_grid", resume)
        metric = grid_metric_upper(ckpt.metric, ckpt.m_low, domain,
                                   max_cells=config.metric_grid_cells,
                                   time_budget_s=config.metric_grid_time_s, seed=config.seed,
                                   progress=config.progress,
                                   desc="[5/5] grid: metric bound", executor=executor,
                                   frontier=path, resume=again)
    timings["metric_grid"] = time.perf_counter() - t0
    return c1, metric, bound


def run_tube_and_simulation(result: Any, ccm_path: str | None) -> None:
    """Tube and simulation (each optional, each timed), only with a certified gain: a VIOLATED
    certificate has no gain to draw a tube with. A plant without the tube's hooks, or without a
    registered case study, has the stage "not applicable"."""
    from certify.plugins import case_study_for
    from certify.tube import stage as tube_stage
    config, ckpt, timings = result.config, result.ckpt, result.timings
    tube_reason = tube_stage.not_applicable_reason(ckpt.system, result.domain, ckpt.metric)
    study = case_study_for(ckpt.system.name) if config.simulate else None
    if config.tube and tube_reason is not None:
        result.not_applicable["tube"] = tube_reason
    if config.simulate and study is None:
        result.not_applicable["simulation"] = (f"no case study is registered for system "
                                               f"{ckpt.system.name!r} (entry points "
                                               "rccm_verify.case_studies)")
    if not (result.report.gain_certified and np.isfinite(result.gain.closed.alpha_star)):
        return
    if config.tube and tube_reason is None:
        t0 = time.perf_counter()
        result.tube = tube_stage.run_tube_stage(result)
        timings["tube"] = time.perf_counter() - t0
    if study is not None:
        t0 = time.perf_counter()
        run_simulation(result, study, ccm_path)
        timings["simulation"] = time.perf_counter() - t0
