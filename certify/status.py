"""Verdicts and check statuses of a certificate, each with a one-line human-readable hint.

Statuses are enums, never strings matched by substring. `Verdict.CERTIFIED_ON_SAMPLES` is given
only when every checked condition held (see `certify.pipeline.decide_verdict`).
"""

from __future__ import annotations

import enum

__all__ = ["Verdict", "CheckKind"]


class Verdict(enum.Enum):
    """Overall verdict of `certify run`; the exit code follows it (0 certified, 1 violated)."""

    CERTIFIED_ON_SAMPLES = "CERTIFIED_ON_SAMPLES"
    VIOLATED = "VIOLATED"

    @property
    def hint(self) -> str:
        return _VERDICT_HINTS[self]

    @property
    def exit_code(self) -> int:
        return 0 if self is Verdict.CERTIFIED_ON_SAMPLES else 1


_VERDICT_HINTS = {
    Verdict.CERTIFIED_ON_SAMPLES: (
        "the contraction block is negative definite and the metric bounds hold at every sampled "
        "point and input/disturbance vertex; the gain alpha* holds on the samples, and by the "
        "scenario bound on all but a fraction eps of the domain"
    ),
    Verdict.VIOLATED: (
        "at least one checked condition failed at a sampled point; no gain is certified for the "
        "domain (alpha* on the passing subset is reported for information only)"
    ),
}


class CheckKind(enum.Enum):
    """How a condition was checked: what its numbers mean."""

    SAMPLED = "sampled"
    VERTEX_EXACT = "vertex-exact"
    SCENARIO = "scenario"
    WORST_CASE_OVER_CELLS = "worst-case over cells"

    @property
    def hint(self) -> str:
        return _KIND_HINTS[self]


_KIND_HINTS = {
    CheckKind.SAMPLED: "checked at i.i.d. samples of the domain only",
    CheckKind.VERTEX_EXACT: (
        "worst case over the input and disturbance boxes, exact by convexity (box vertices), "
        "at sampled states"
    ),
    CheckKind.SCENARIO: "probabilistic statement over the whole domain (Campi and Garatti 2008)",
    CheckKind.WORST_CASE_OVER_CELLS: (
        "rigorous over the certified cells of the state box (Lipschitz/interval bounds)"
    ),
}
