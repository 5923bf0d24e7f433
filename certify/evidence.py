"""The stage results of one `certify run` reduced to the evidence the verdict reads
(`certify.verdict.StageEvidence`), and the verdict decided from it: the one place where the
pipeline's typed results meet the ladder."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from certify.falsification.stage import where
from certify.gain.stage import GainStageResult
from certify.run_config import CertifyConfig
from certify.verdict import StageEvidence, VerdictReport, decide

__all__ = ["PointChecks", "stage_evidence", "decide_verdict"]


@dataclass
class PointChecks:
    """Per-point conditions at the certificate's rate (random points only, `(N,)` each)."""

    ccm_max_eig: torch.Tensor
    c1_max_eig: torch.Tensor
    w_min_eig: torch.Tensor
    w_max_eig: torch.Tensor
    metric_ok: torch.Tensor
    lower: float
    upper: float


def stage_evidence(gain: GainStageResult, checks: PointChecks, robust: bool,
                   floor: dict[str, Any] | None, metric_grid: Any = None) -> StageEvidence:
    """Reduce the stage results to the counts the verdict reads (`certify.verdict`)."""
    vw = gain.pool.vertex_part(search=False)
    vs = gain.pool.vertex_part(search=True)
    chk = gain.check
    n = checks.ccm_max_eig.numel()
    grid_in = grid_worst = None
    if metric_grid is not None:
        inside = metric_grid.counterexample_in_domain
        values = metric_grid.counterexample_values
        mask = torch.ones_like(values, dtype=torch.bool) if inside is None else inside.bool()
        grid_in = int(mask.sum())
        grid_worst = float(values[mask].max()) if grid_in else None
    search = gain.search
    return StageEvidence(
        robust=robust, n_points=n, ccm_points=int((checks.ccm_max_eig >= 0).sum()),
        n_vertex_states=None if vw is None else int(vw.max_eig.numel()),
        ccm_vertices=0 if vw is None else int((vw.max_eig >= 0).sum()),
        n_search_states=gain.pool.n_search,
        ccm_search_states=0 if vs is None else int((vs.max_eig >= 0).sum()),
        metric_points=int((~checks.metric_ok).sum()),
        metric_grid_ran=metric_grid is not None, metric_grid_in_domain=grid_in,
        metric_grid_worst=grid_worst,
        lambda_feasible=None if search is None else bool(search.feasible),
        gain_finite=bool(np.isfinite(gain.closed.alpha_star)),
        gain_all_points=bool(gain.closed.all_ccm_ok),
        gain_check_failed=None if chk is None else chk.n_failed,
        r1_failed=None if chk is None else int((~chk.r1_ok).sum()),
        r2_failed=None if chk is None else int((~chk.r2_ok).sum()),
        methods_agree=gain.methods_agree,
        alpha_star=float(gain.closed.alpha_star) if np.isfinite(gain.closed.alpha_star) else None,
        alpha_floor=None if not floor else floor.get("alpha_floor"),
        floor_consistent=None if not floor else floor.get("consistent"),
        metric_grid_stopped_by=None if metric_grid is None else metric_grid.stopped_by)


def decide_verdict(gain: GainStageResult, checks: PointChecks, robust: bool = True,
                   floor: dict[str, Any] | None = None, *, config: CertifyConfig | None = None,
                   metric_grid: Any = None, metric_grid_needed: bool = False,
                   domain: Any = None, scenario_eps: float = 0.0,
                   metric_grid_applicable: bool = True, falsification: Any = None,
                   falsifier_applicable: bool = True, worst_case: Any = None,
                   metric_cells: Any = None) -> VerdictReport:
    """The verdict ladder (`certify.verdict.decide`) over one run's stage results.

    For a plain CCM (`robust=False`) there is no disturbance channel and no gain: only the
    contraction block (points and vertices) and the metric bounds are claimed. `floor`: the
    `certify.gain.floor.floor_summary` at the chosen rate; an alpha* below it cannot hold at the
    domain's hover point, so it is a violation too. `metric_grid`: the metric-bound gridding,
    whose in-domain counterexamples refute the metric bounds. `config` (default settings when
    None) decides which checks ran below the default strength. `metric_grid_applicable=False`:
    the plant has no gridding chart (not a skipped check; `certify.verdict.decide`).
    `falsification`: the falsifier's `FalsificationResult` (None: it did not run), whose
    confirmed counterexamples refute Ccm, R1 or R2. `worst_case`: the branch and bound's
    `certify.worst_case.WorstCaseResult` (None: it did not run): its counterexamples refute a
    claim, and every cell certified lifts a clean run to CERTIFIED (with the metric bound
    proved too). `metric_cells`: the metric bound's `certify.worst_case.MetricWorstCase` (None:
    it did not run): its counterexamples refute the metric bounds, and every cell certified
    proves them on the whole domain.
    """
    ev = stage_evidence(gain, checks, robust, floor, metric_grid)
    found = None if falsification is None else tuple(
        (r.condition, len(r.counterexamples), r.worst.value, where(r.worst))
        for r in falsification.conditions)
    bb = None
    if worst_case is not None:
        worst = worst_case.worst_counterexamples
        bb = (bool(worst_case.certified_everywhere),
              {c.name: int(c.counterexamples) for c in worst_case.conditions},
              float(worst[0].value) if worst else None, worst_case.stopped_by)
    mc = None
    if metric_cells is not None:
        cex = metric_cells.worst_counterexample
        mc = (bool(metric_cells.certified_everywhere), int(metric_cells.counterexamples),
              None if cex is None else float(cex.value), float(metric_cells.volume_certified))
    ev = dataclasses.replace(ev, falsifier=found, falsifier_applicable=falsifier_applicable,
                             worst_case=bb, metric_cells=mc)
    return decide(ev, config if config is not None else CertifyConfig(), scenario_eps,
                  metric_grid_needed, domain, metric_grid_applicable=metric_grid_applicable)
