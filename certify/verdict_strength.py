"""What the verdict ladder reads besides counterexamples: each check that ran below the default
strength (`strength_shortfalls`, which makes a run INCOMPLETE) and the domain's warnings
(`domain_warnings`, `metric_warnings`). Pure functions of the settings and the domain."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from certify.run_config import CertifyConfig

__all__ = ["strength_shortfalls", "domain_warnings", "metric_warnings", "NO_CHART_WARNING",
           "NO_FALSIFIER_WARNING", "METRIC_UNPROVED_WARNING"]

NO_CHART_WARNING = ("the metric bound is sampled only (checked at the points): the plant has no "
                    "gridding chart, so the metric-bound gridding does not apply to it")

METRIC_UNPROVED_WARNING = ("the branch and bound proved Ccm, R1 and R2 on every cell, but the "
                           "metric's upper bound is not proved on the whole domain, so the "
                           "verdict stays CERTIFIED_ON_SAMPLES")

NO_FALSIFIER_WARNING = ("no search for counterexamples: the domain has no chart, so the "
                        "falsifier does not apply and the claims rest on the samples")


def strength_shortfalls(config: CertifyConfig, robust: bool, scenario_eps: float,
                        metric_grid_needed: bool, *,
                        metric_grid_stopped_by: str | None = None,
                        falsifier_applicable: bool = True) -> list[str]:
    """Each check a claim rests on that was skipped or ran below `CertifyConfig()`'s default.

    `metric_grid_needed`: False when the weight-only global bound already proves the metric
    upper bound (then the metric gridding is not needed). The metric gridding's strength is
    its cell budget `metric_grid_cells` (a run is defined by its cells, not by the clock);
    `metric_grid_stopped_by = "time"` (its wall-time cap stopped it before the budget) is a
    shortfall too. The falsifier (`falsifier_applicable`: the domain has a chart) counts at its
    default starts and steps. The C1 gridding, the tube, the simulation and the metric
    correction carry no claim and are not listed.
    """
    ref = CertifyConfig()
    out = []
    if config.points < ref.points:
        out.append(f"--points {config.points} is below the default {ref.points}")
    if not config.vertices or config.vertex_states == 0:
        out.append("the vertex-exact check of the (u*, w) box was skipped (--no-vertices)")
    elif config.vertex_states < ref.vertex_states:
        out.append(f"--vertex-states {config.vertex_states} is below the default "
                   f"{ref.vertex_states}")
    if robust and not config.sdp:
        out.append("the SDP cross-check of the closed-form gain was skipped (--no-sdp)")
    if metric_grid_needed:
        if not config.grid:
            out.append("the metric-bound gridding was skipped (--no-grid)")
        elif config.metric_grid_cells < ref.metric_grid_cells:
            out.append(f"--metric-grid-cells {config.metric_grid_cells} is below the default "
                       f"{ref.metric_grid_cells}")
        elif metric_grid_stopped_by == "time":
            out.append(f"the metric-bound gridding stopped at its wall-time cap "
                       f"(--metric-grid-time {config.metric_grid_time_s:g} s) before its cell "
                       f"budget of {config.metric_grid_cells}")
    if falsifier_applicable:
        if not config.falsify:
            out.append("the search for counterexamples was skipped (--no-falsify)")
        else:
            for key, flag in (("falsify_steps", "--falsify-steps"),
                              ("falsify_random", "--falsify-starts"),
                              ("falsify_corners", "--falsify-corners"),
                              ("falsify_worst", "falsify_worst")):
                if getattr(config, key) < getattr(ref, key):
                    out.append(f"{flag} {getattr(config, key)} is below the default "
                               f"{getattr(ref, key)}")
    limit = getattr(config, "max_scenario_eps", 1e-3)
    if not (math.isfinite(scenario_eps) and scenario_eps <= limit):
        out.append(f"the scenario eps {scenario_eps:.3g} exceeds the threshold {limit:g} "
                   "(--max-scenario-eps)")
    return out


def metric_warnings(metric_cells: tuple[bool, int, float | None, float] | None,
                    metric_grid_applicable: bool) -> list[str]:
    """What the metric bound rests on when the plant has no gridding chart; `metric_cells` as
    `certify.verdict.StageEvidence.metric_cells` (None: the cells did not run)."""
    if metric_grid_applicable:
        return []
    if metric_cells is None:
        return [NO_CHART_WARNING]
    if metric_cells[0]:
        return []
    return [f"the metric's upper bound is proved on {metric_cells[3]:.4%} of the domain's "
            f"volume by cells; the rest rests on the points"]


def domain_warnings(domain: Any) -> list[str]:
    """One warning per domain box of zero width in some entry, and one if every state box is a
    single point (the domain is then one state pair: the certificate covers nothing else)."""
    if not hasattr(domain, "to_dict"):
        return []
    out = []
    state_boxes_flat = True
    for name, box in domain.to_dict().items():
        if not isinstance(box, dict) or "low" not in box:
            continue
        low, high = np.asarray(box["low"], float), np.asarray(box["high"], float)
        flat = np.nonzero(high - low <= 0)[0].tolist()
        if name not in ("u_star", "w") and len(flat) < low.size:
            state_boxes_flat = False
        if flat:
            out.append(f"domain box {name} has zero width in entries {flat}: the certificate "
                       "covers only that slice")
    if state_boxes_flat:
        out.insert(0, "every state box of the domain has zero width: the domain is a single "
                      "state pair, and the certificate says nothing about any other state")
    return out
