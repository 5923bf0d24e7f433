"""The falsification stage of `certify run`: the falsifier (`falsify`) at the certificate's rate
and gain, started from the worst samples, box faces and corners and random points.

Ccm is searched at the rate lambda always; R1 and R2 only where there is a finite gain
`(c*, mu*, alpha*)` to test (Ccm negative at every sample). A domain without a chart has no
falsifier: the stage is then not applicable. Starts and steps come from the settings, so the
work is fixed by them (no clock); the seed is the certification seed + 3.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from certify.falsification.result import FalsificationResult, FoundPoint
from certify.falsification.search import falsify
from rccm_verify.systems.domain import Samples

__all__ = ["FALSIFY_SEED_OFFSET", "NO_CHART_REASON", "CLAIM_OF", "run_falsification",
           "worst_samples", "falsifier_summary", "where"]

FALSIFY_SEED_OFFSET = 3
NO_CHART_REASON = "the domain has no chart (`chart()`), so the falsifier cannot move in it"
CLAIM_OF = {"ccm": "Ccm", "r1": "R1", "r2": "R2"}
_WHAT = {"ccm": "lambda_max(Ccm)", "r1": "lambda_max(R1)", "r2": "-lambda_min(R2)"}


def worst_samples(samples: Samples, ccm_max_eig: torch.Tensor, k: int) -> Samples | None:
    """The `k` sampled points of largest `lambda_max(Ccm)`, or None for `k = 0`."""
    if k <= 0:
        return None
    idx = torch.topk(ccm_max_eig[: samples.x.shape[0]], min(k, samples.x.shape[0])).indices
    return Samples(*(t[idx] for t in samples))


def run_falsification(ckpt: Any, config: Any, domain: Any, samples: Samples, gain: Any,
                      executor: Any = None) -> tuple[FalsificationResult | None, str | None]:
    """`(result, None)`, or `(None, reason)` when the stage does not apply to the domain;
    `executor` runs the starts (`certify.falsification.search.falsify`)."""
    if not callable(getattr(domain, "chart", None)):
        return None, NO_CHART_REASON
    closed = gain.closed
    has_gain = (ckpt.robust and closed.all_ccm_ok and np.isfinite(closed.alpha_star)
                and np.isfinite(closed.c_star))
    conditions = ("ccm", "r1", "r2") if has_gain else ("ccm",)
    c, mu, alpha = ((float(closed.c_star), float(closed.mu_star), float(closed.alpha_star))
                    if has_gain else (1.0, 1.0, 1.0))  # unread: Ccm needs only the rate
    result = falsify(ckpt, domain, gain.lam, c, mu, alpha,
                     worst_points=worst_samples(samples, closed.ccm_max_eig,
                                                config.falsify_worst),
                     n_random=config.falsify_random, n_corners=config.falsify_corners,
                     steps=config.falsify_steps, seed=config.seed + FALSIFY_SEED_OFFSET,
                     conditions=conditions, progress=config.progress, executor=executor,
                     unit_starts=config.falsify_unit_starts)
    return result, None


def where(point: FoundPoint) -> str:
    """Which chart coordinates of `point` sit on the box's edges, in words."""
    parts = []
    if point.at_lower:
        parts.append("at the lower edge of " + ", ".join(point.at_lower))
    if point.at_upper:
        parts.append("at the upper edge of " + ", ".join(point.at_upper))
    return "; ".join(parts) if parts else "inside the box"


def _point(p: FoundPoint) -> dict[str, Any]:
    return {"value": p.value, "x": p.x, "x_star": p.x_star, "u_star": p.u_star, "w": p.w,
            "theta": p.theta, "at_lower": list(p.at_lower), "at_upper": list(p.at_upper),
            "in_domain": p.in_domain, "tolerance": p.tolerance, "where": where(p)}


def falsifier_summary(result: FalsificationResult, chart_names: tuple[str, ...]
                      ) -> dict[str, Any]:
    """The certificate's `falsifier` block: `counterexamples` (total count), per condition
    `worst` (value and point) and its count, and the budget (docs/certificate.md)."""
    per = {}
    gain_searched = any(r.condition != "ccm" for r in result.conditions)
    for r in result.conditions:
        per[r.condition] = {"quantity": _WHAT[r.condition], "claim": CLAIM_OF[r.condition],
                            "counterexamples": len(r.counterexamples), "worst": _point(r.worst),
                            "starts": r.n_starts, "steps": r.steps,
                            "evaluations": r.evaluations,
                            "first_violation_step": r.first_violation_step,
                            "max_affine_gap": r.max_affine_gap}
    return {"applicable": True,
            "counterexamples": sum(len(r.counterexamples) for r in result.conditions),
            "conditions": per, "lambda": result.lam,
            "scale_c": result.c if gain_searched else None,
            "mu": result.mu if gain_searched else None,
            "alpha": result.alpha if gain_searched else None, "seed": result.seed,
            "random_starts": result.n_random,
            "corner_starts": result.n_corners, "steps": result.steps,
            "step_size": result.step_size, "chart": list(chart_names),
            "method": "projected sign-gradient ascent over the domain's chart box, (u*, w) at "
                      "the worst box vertex, every counterexample re-evaluated in float64 by "
                      "the plain evaluator and kept only inside the domain"}
