"""The CERTIFIED rung: the branch and bound's evidence in the verdict ladder, and `certify
verify`'s consistency checks of the `worst_case` block."""

from __future__ import annotations

import copy

import pytest

from certify.status import Verdict
from certify.verification.consistency import verdict_problems, worst_case_problems
from tests.certify.test_verdict import FULL, _decide, _evidence

EVERY_CELL = (True, {"ccm": 0, "r1": 0, "r2": 0}, None, "complete")
UNDECIDED = (False, {"ccm": 0, "r1": 0, "r2": 0}, None, "cells")


def test_every_cell_certified_lifts_a_clean_run_to_certified():
    rep = _decide(_evidence(worst_case=EVERY_CELL))
    assert rep.verdict is Verdict.CERTIFIED and rep.verdict.exit_code == 0
    for name in ("Ccm", "R1", "R2"):
        claim = next(c for c in rep.claims if c.name == name)
        assert "worst_case" in claim.checks and claim.status.value == "held"


def test_undecided_cells_leave_the_sampled_verdict():
    assert _decide(_evidence(worst_case=UNDECIDED)).verdict is Verdict.CERTIFIED_ON_SAMPLES
    assert _decide(_evidence()).verdict is Verdict.CERTIFIED_ON_SAMPLES  # it did not run


def test_a_cell_counterexample_is_a_violation_of_its_claim():
    found = (False, {"ccm": 0, "r1": 2, "r2": 0}, 0.25, "complete")
    rep = _decide(_evidence(worst_case=found))
    assert rep.verdict is Verdict.VIOLATED
    (v,) = rep.violations
    assert (v.claim, v.stage) == ("R1", "worst_case") and "+0.25" in v.detail


def test_a_shortfall_keeps_incomplete_even_with_every_cell_certified():
    from dataclasses import replace

    rep = _decide(_evidence(worst_case=EVERY_CELL), config=replace(FULL, points=10))
    assert rep.verdict is Verdict.INCOMPLETE


def _certified_cert() -> dict:
    wc = {"applicable": True, "ran": True, "margin": 0.01, "alpha": 2.02, "mu": 2.02,
          "scale_c": 1.0, "lambda": 0.5, "certified_everywhere": True, "counterexamples": 0,
          "stopped_by": "complete"}
    return {"verdict": "CERTIFIED", "violations": [], "incomplete": [], "failures": [],
            "checkpoint": {"robust": True}, "gain": {"alpha_star": 2.0},
            "certified_gain": {"alpha": 2.02}, "worst_case": wc}


def test_verify_accepts_a_consistent_certified_block():
    cert = _certified_cert()
    assert worst_case_problems(cert) == [] and verdict_problems(cert) == []


@pytest.mark.parametrize("edit, words", [
    (lambda c: c["worst_case"].update(ran=False), "without a branch and bound"),
    (lambda c: c["worst_case"].update(stopped_by="cells"), "did not complete"),
    (lambda c: c["worst_case"].update(alpha=2.5), "is not alpha* (1 + margin)"),
    (lambda c: c["certified_gain"].update(alpha=2.0), "under CERTIFIED is not"),
    (lambda c: c["worst_case"].update(counterexamples=3), "lack one from stage worst_case"),
])
def test_verify_refuses_an_inconsistent_certified_block(edit, words):
    cert = copy.deepcopy(_certified_cert())
    edit(cert)
    problems = worst_case_problems(cert)
    assert any(words in p for p in problems), problems


def test_the_ladder_needs_every_cell_for_certified():
    cert = _certified_cert()
    cert["worst_case"]["certified_everywhere"] = False
    assert any("the ladder gives CERTIFIED_ON_SAMPLES" in p for p in verdict_problems(cert))
