"""`certify verify` on the certificate's `falsifier` block: its counts against the recorded
violations (consistency), and its worst points re-evaluated from the checkpoint by the plain
evaluator (recomputation), so a certificate cannot report a search that found nothing where
the point it names is a counterexample, or the reverse.

Certificates without the block (written before the falsifier existed, or with it skipped)
pass both checks; the verdict's strength rule decides whether skipping it was allowed.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from certify.falsification.search import plain_values
from certify.falsification.stage import CLAIM_OF
from rccm_verify.conditions.worst_case import Condition
from rccm_verify.io.checkpoint import Checkpoint
from rccm_verify.systems.domain import Samples

__all__ = ["falsifier_problems", "falsifier_recomputation_problem", "RECOMPUTE_TOL"]

# The worst values are the plain float64 evaluator's; recomputing them runs the same code on
# the same inputs, so they agree to rounding (eigenvalues of 9x9 to 15x15 float64 matrices of
# norm ~1e2: ~1e-13). 1e-9 absolute plus 1e-9 relative leaves room for BLAS differences.
RECOMPUTE_TOL = 1e-9


def _block(cert: dict[str, Any]) -> dict[str, Any] | None:
    block = cert.get("falsifier")
    if not isinstance(block, dict) or block.get("applicable") is False:
        return None
    return block


def falsifier_problems(cert: dict[str, Any]) -> list[str]:
    """The counts of the block against each other, the recorded violations and the rate."""
    block = _block(cert)
    if block is None:
        return []
    out = []
    conditions = block.get("conditions")
    if not isinstance(conditions, dict) or not set(conditions) <= set(CLAIM_OF):
        return ["falsifier.conditions is not a table of ccm, r1, r2"]
    counts = {k: v.get("counterexamples") for k, v in conditions.items()}
    if not all(isinstance(c, int) and c >= 0 for c in counts.values()):
        return ["falsifier.conditions[*].counterexamples must be non-negative integers"]
    if block.get("counterexamples") != sum(counts.values()):
        out.append(f"falsifier.counterexamples = {block.get('counterexamples')!r} is not the sum "
                   f"of its conditions' counts {sum(counts.values())}")
    recorded = {v.get("claim") for v in cert.get("violations", [])
                if v.get("stage") == "falsification"}
    for name, count in counts.items():
        if (count > 0) != (CLAIM_OF[name] in recorded):
            out.append(f"falsifier found {count} counterexamples to {CLAIM_OF[name]} but the "
                       f"violations {'lack' if count else 'hold'} one from stage falsification")
    lam = cert.get("gain", {}).get("lambda")
    if isinstance(lam, (int, float)) and block.get("lambda") != lam:
        out.append(f"falsifier.lambda = {block.get('lambda')!r} is not gain.lambda = {lam!r}")
    return out


def falsifier_recomputation_problem(cert: dict[str, Any], ckpt: Checkpoint) -> str | None:
    """The first worst point whose value the plain evaluator does not reproduce, or None."""
    block = _block(cert)
    if block is None:
        return None
    gain = [block.get(k) for k in ("scale_c", "mu", "alpha")]
    for name, entry in block["conditions"].items():
        p = entry["worst"]
        samples = Samples(*(torch.tensor([p[k]], dtype=torch.float64)
                            for k in ("x", "x_star", "u_star", "w")))
        c, mu, alpha = (1.0, 1.0, 1.0) if name == "ccm" else gain
        value, _ = plain_values(Condition(name), samples, ckpt, block["lambda"], c, mu, alpha)
        got, rec = float(value[0]), float(p["value"])
        if not math.isclose(got, rec, rel_tol=RECOMPUTE_TOL, abs_tol=RECOMPUTE_TOL):
            return (f"falsifier.conditions.{name}.worst.value {rec!r} but recomputed {got!r} at "
                    "the point it names")
    return None
