"""The CERTIFIED rung: the branch and bound's evidence and the metric bound's cells in the
verdict ladder, and `certify verify`'s consistency checks of the `worst_case` and
`metric_worst_case` blocks."""

from __future__ import annotations

import copy

import pytest

from certify.status import Verdict
from certify.verdict import METRIC_UNPROVED_WARNING
from certify.verification.cells_check import metric_worst_case_problems
from certify.verification.consistency import verdict_problems, worst_case_problems
from tests.certify.test_verdict import FULL, _decide, _evidence

EVERY_CELL = (True, {"ccm": 0, "r1": 0, "r2": 0}, None, "complete")
UNDECIDED = (False, {"ccm": 0, "r1": 0, "r2": 0}, None, "cells")
METRIC_PROVED = (True, 0, None, 1.0)  # (certified_everywhere, cells with cex, worst, volume)
METRIC_PART = (False, 0, None, 0.75)


def test_every_cell_certified_lifts_a_clean_run_to_certified():
    rep = _decide(_evidence(worst_case=EVERY_CELL, metric_cells=METRIC_PROVED))
    assert rep.verdict is Verdict.CERTIFIED and rep.verdict.exit_code == 0
    for name in ("Ccm", "R1", "R2"):
        claim = next(c for c in rep.claims if c.name == name)
        assert "worst_case" in claim.checks and claim.status.value == "held"
    claim = next(c for c in rep.claims if c.name == "metric_bounds")
    assert "metric_worst_case" in claim.checks and claim.status.value == "held"


@pytest.mark.parametrize("metric", [None, METRIC_PART])
def test_certified_needs_the_metric_bound_proved_on_the_whole_domain(metric):
    rep = _decide(_evidence(worst_case=EVERY_CELL, metric_cells=metric))
    assert rep.verdict is Verdict.CERTIFIED_ON_SAMPLES
    assert METRIC_UNPROVED_WARNING in rep.warnings


def test_the_weights_alone_can_prove_the_metric_bound():
    rep = _decide(_evidence(worst_case=EVERY_CELL), needed=False)
    assert rep.verdict is Verdict.CERTIFIED


def test_a_metric_cell_counterexample_is_a_violation_of_the_metric_bounds():
    rep = _decide(_evidence(metric_cells=(False, 3, 0.125, 0.5)))
    assert rep.verdict is Verdict.VIOLATED
    (v,) = rep.violations
    assert (v.claim, v.stage) == ("metric_bounds", "metric_worst_case")
    assert "3 cells" in v.detail and "+0.125" in v.detail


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
    mc = {"applicable": True, "ran": True, "certified_everywhere": True, "counterexamples": 0,
          "stopped_by": "complete"}
    return {"verdict": "CERTIFIED", "violations": [], "incomplete": [], "failures": [],
            "checkpoint": {"robust": True}, "gain": {"alpha_star": 2.0},
            "certified_gain": {"alpha": 2.02}, "worst_case": wc, "metric_worst_case": mc,
            "metric_grid": {"applicable": False, "reason": "no gridding chart"}}


def test_verify_accepts_a_consistent_certified_block():
    cert = _certified_cert()
    assert worst_case_problems(cert) == [] and verdict_problems(cert) == []
    assert metric_worst_case_problems(cert) == []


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


@pytest.mark.parametrize("edit", [
    lambda c: c["metric_worst_case"].update(certified_everywhere=False),
    lambda c: c.pop("metric_worst_case"),
])
def test_the_ladder_needs_the_metric_bound_proved_for_certified(edit):
    cert = copy.deepcopy(_certified_cert())
    edit(cert)
    assert any("the ladder gives CERTIFIED_ON_SAMPLES" in p for p in verdict_problems(cert))


def test_weights_that_prove_the_metric_bound_suffice_for_certified():
    cert = copy.deepcopy(_certified_cert())
    cert.pop("metric_worst_case")
    cert["metric_grid"] = {"method": "global bound from the weights (tanh saturation)"}
    assert verdict_problems(cert) == []


@pytest.mark.parametrize("edit, words", [
    (lambda c: c["metric_worst_case"].update(stopped_by="cells"), "did not complete"),
    (lambda c: c["metric_worst_case"].update(counterexamples=2),
     "lack one from stage metric_worst_case"),
    (lambda c: c["violations"].append({"claim": "metric_bounds", "stage": "metric_worst_case",
                                       "detail": "x"}), "hold one from stage metric_worst_case"),
])
def test_verify_refuses_an_inconsistent_metric_block(edit, words):
    cert = copy.deepcopy(_certified_cert())
    edit(cert)
    problems = metric_worst_case_problems(cert)
    assert any(words in p for p in problems), problems
