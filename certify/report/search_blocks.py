"""The certificate's blocks of the search for counterexamples and of the branch and bound:
`falsifier`, `gain.search_states`, `gain.lambda_search.search_states` and `worst_case`
(docs/certificate.md). Each reads a `certify.pipeline.CertifyResult` and returns plain data."""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["rate_refinement_block", "search_states_block", "worst_case_block",
           "metric_worst_case_block", "falsifier_block"]


def rate_refinement_block(res: Any) -> dict[str, Any] | None:
    """`gain.lambda_search.search_states`: the design side's search (`refine_rate`), its
    rounds (rate, design alpha*, counterexamples, states added); None when none ran."""
    ref = getattr(res, "rate_refinement", None)
    if ref is None:
        return None
    return {"n": ref.n_states, "max_rounds": ref.max_rounds,
            "rounds": [dataclasses.asdict(r) for r in ref.rounds]}


def search_states_block(res: Any) -> dict[str, Any] | None:
    """`gain.search_states`: the states the search for counterexamples added to the gain's
    pool (`certify.falsification.refine`), each with its worst-vertex `mu0` and `alpha0` at
    the certificate's rate, the rounds (gain tested, counterexamples found, states added) and
    why the loop ended; None when no search ran."""
    ref = getattr(res, "refinement", None)
    if ref is None:
        return None
    pool, closed = res.gain.pool, res.gain.closed
    first = pool.n_random + pool.n_vertex_samples
    rows = []
    if ref.states is not None and pool.n_search == ref.n_states:
        for i in range(ref.n_states):
            rows.append({"x": ref.states.x[i].tolist(), "x_star": ref.states.x_star[i].tolist(),
                         "u_star": ref.states.u_star[i].tolist(), "w": ref.states.w[i].tolist(),
                         "mu0": float(closed.mu0[first + i]),
                         "alpha0": float(closed.alpha0[first + i])})
    return {"n": ref.n_states, "stopped_by": ref.stopped_by, "max_rounds": ref.max_rounds,
            "rounds": [dataclasses.asdict(r) for r in ref.rounds], "states": rows}


def worst_case_block(res: Any) -> dict[str, Any] | None:
    """The `worst_case` block: the branch and bound's result with the margin it proved, or why
    it did not run; None when it was switched off (`--no-worst-case`)."""
    if not res.config.worst_case:
        return None
    skipped = getattr(res, "worst_case_skipped", None)
    wc = getattr(res, "worst_case", None)
    if wc is None:
        return {"applicable": True, "ran": False,
                "reason": skipped or "it did not run"}
    return {"applicable": True, "ran": True, "margin": res.config.worst_case_margin,
            **wc.to_dict()}


def metric_worst_case_block(res: Any) -> dict[str, Any] | None:
    """The `metric_worst_case` block: the metric bound's cells with its limit `1/m_low`; None
    when the stage was switched off (a plant it does not apply to has `applicable: false`)."""
    if not res.config.metric_worst_case:
        return None
    mc = getattr(res, "metric_worst_case", None)
    if mc is None:
        return {"applicable": True, "ran": False, "reason": "it did not run"}
    return {"applicable": True, "ran": True, "limit": 1.0 / mc.m_low, **mc.to_dict()}


def falsifier_block(res: Any) -> dict[str, Any] | None:
    """The falsifier's block (`certify.falsification.stage.falsifier_summary`), or None when
    it was skipped."""
    if res.falsification is None:
        return None
    from certify.falsification.stage import falsifier_summary

    return falsifier_summary(res.falsification, res.domain.chart().names)
