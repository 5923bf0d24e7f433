"""Consistency checks of the two searches over cells in a certificate (pure functions of the
`certificate.json` dict, docs/certificate.md): the branch and bound (`worst_case`) against the
verdict, the violations and the certified gain, and the metric bound's cells
(`metric_worst_case`) against the violations; `metric_proved` says whether the certificate
proves the metric's upper bound on the whole domain, which CERTIFIED needs."""

from __future__ import annotations

import math
from typing import Any

from certify.verification.recorded_numbers import REL_TOL, finite_number

__all__ = ["metric_proved", "metric_worst_case_problems", "worst_case_problems"]


def metric_proved(cert: dict[str, Any]) -> bool:
    """Whether the certificate proves the metric's upper bound on the whole domain: every cell
    of `metric_worst_case` certified, or the weights alone (`metric_grid.method`)."""
    mc, mg = cert.get("metric_worst_case"), cert.get("metric_grid")
    by_cells = isinstance(mc, dict) and mc.get("ran") is True \
        and mc.get("certified_everywhere") is True
    by_weights = isinstance(mg, dict) and str(mg.get("method", "")).startswith("global bound")
    return by_cells or by_weights


def _ran(block: Any) -> bool:
    return isinstance(block, dict) and block.get("applicable") is not False \
        and bool(block.get("ran"))


def _cells_problems(cert: dict[str, Any], stage: str) -> list[str]:
    """A search over cells (`stage` names its block and its violations' stage) against the
    violations: its counterexamples are recorded as a violation of that stage, and every cell
    certified needs a complete run with none found."""
    block = cert[stage]
    found = block.get("counterexamples")
    recorded = any(v.get("stage") == stage for v in cert["violations"])
    out = []
    if (found not in (0, None)) != recorded:
        out.append(f"{stage}.counterexamples = {found!r} but the violations "
                   f"{'lack' if found else 'hold'} one from stage {stage}")
    if block.get("certified_everywhere") and (block.get("stopped_by") != "complete" or found):
        out.append(f"{stage}.certified_everywhere with a run that did not complete or found "
                   "counterexamples")
    return out


def metric_worst_case_problems(cert: dict[str, Any]) -> list[str]:
    """The `metric_worst_case` block against the violations (`_cells_problems`)."""
    return _cells_problems(cert, "metric_worst_case") if _ran(cert.get("metric_worst_case")) \
        else []


def worst_case_problems(cert: dict[str, Any]) -> list[str]:
    """The `worst_case` block against the verdict, the violations and the certified gain: a
    CERTIFIED verdict needs a complete run with every cell certified and no counterexample,
    and its certified gain is the block's (the closed form raised by the recorded margin)."""
    wc = cert.get("worst_case")
    if not _ran(wc):
        return (["verdict CERTIFIED without a branch and bound that ran"]
                if cert["verdict"] == "CERTIFIED" else [])
    out = _cells_problems(cert, "worst_case")
    g, cg = cert["gain"], cert.get("certified_gain")
    margin = wc.get("margin")
    if cert["checkpoint"]["robust"] and finite_number(g.get("alpha_star")) \
            and finite_number(margin) and finite_number(wc.get("alpha")):
        want = g["alpha_star"] * (1 + margin)
        if not math.isclose(wc["alpha"], want, rel_tol=REL_TOL):
            out.append(f"worst_case.alpha = {wc['alpha']!r} is not alpha* (1 + margin) = "
                       f"{want!r}")
    if cert["verdict"] == "CERTIFIED" and cg is not None and cert["checkpoint"]["robust"] \
            and cg.get("alpha") != wc.get("alpha"):
        out.append(f"certified_gain.alpha = {cg.get('alpha')!r} under CERTIFIED is not the "
                   f"branch and bound's {wc.get('alpha')!r}")
    return out
