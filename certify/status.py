"""Verdicts and check statuses of a certificate, each with a one-line human-readable hint.

Statuses are enums, never strings matched by substring. The verdict ladder (certify.verdict):
`VIOLATED` when any stage found a counterexample to a claim, else `INCOMPLETE` when a check a
claim rests on was skipped or ran below the default strength, else `CERTIFIED` when the branch
and bound proved Ccm, R1 and R2 on every cell of the domain, else `CERTIFIED_ON_SAMPLES`.
"""

from __future__ import annotations

import enum

__all__ = ["Verdict", "CheckKind", "EXIT_CODES"]


class Verdict(enum.Enum):
    """Overall verdict of `certify run`; the exit code follows it (see `EXIT_CODES`)."""

    CERTIFIED = "CERTIFIED"
    CERTIFIED_ON_SAMPLES = "CERTIFIED_ON_SAMPLES"
    INCOMPLETE = "INCOMPLETE"
    VIOLATED = "VIOLATED"

    @property
    def hint(self) -> str:
        """One line: what the verdict means."""
        return _VERDICT_HINTS[self]

    @property
    def exit_code(self) -> int:
        """0 certified (worst case or on samples), 1 violated, 3 incomplete (2 is bad input, 4 an
        internal error, 130 Ctrl-C)."""
        return {Verdict.CERTIFIED: 0, Verdict.CERTIFIED_ON_SAMPLES: 0, Verdict.VIOLATED: 1,
                Verdict.INCOMPLETE: 3}[self]


EXIT_CODES = (
    (0, "CERTIFIED (worst case over every cell of the domain) or CERTIFIED_ON_SAMPLES: every "
        "claim held at every check, each at default strength"),
    (1, "VIOLATED: a counterexample to a claim was found (or a certificate failed verification)"),
    (2, "bad input: unreadable or corrupt file, wrong shapes, invalid flag"),
    (3, "INCOMPLETE: no counterexample, but a check was skipped or ran below default strength"),
    (4, "internal error: a defect of the software, reported in one line"),
    (130, "interrupted (Ctrl-C)"),
)


_VERDICT_HINTS = {
    Verdict.CERTIFIED: (
        "worst case: the branch and bound proved Ccm < 0, R1 <= 0 and R2 >= 0 on every cell of "
        "the domain at the certified gain, with every (u*, w) of their boxes, in rigorous "
        "float64 interval arithmetic; every sampled and searched check held as well (the "
        "metric bounds keep their own label: see that claim's checks)"
    ),
    Verdict.CERTIFIED_ON_SAMPLES: (
        "every claim held at every check, each run at default strength or stronger: at every "
        "sampled point and input/disturbance vertex, with no counterexample from the metric "
        "gridding; by the scenario bound the claims fail on at most a fraction eps of the "
        "domain. Not a worst case over every state."
    ),
    Verdict.INCOMPLETE: (
        "no counterexample was found, but a check the claims rest on was skipped or ran below "
        "default strength (listed under 'incomplete'): nothing is certified until it is rerun"
    ),
    Verdict.VIOLATED: (
        "a stage found a counterexample to a claim (listed under 'violations'); no gain is "
        "certified (numbers on the passing subset are for information only)"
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
        """One line: what a number from this kind of check means."""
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
