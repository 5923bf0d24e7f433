"""The verdict ladder: every claim falsifiable by every stage, skipped checks never certified.

Unit tests build `StageEvidence` by hand (each rung and each stage's counterexample); the end
to end test takes the shipped checkpoint with a false metric bound (m_low raised so that it
claims lambda_max(W) <= 4.854, which the metric reaches 4.88 inside the domain): the points
miss it, the metric gridding finds it, and the verdict must say so.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from certify.run_config import CertifyConfig
from certify.status import Verdict
from certify.verdict import SCOPE_CCM, SCOPE_GAIN, StageEvidence, decide, domain_warnings
from rccm_verify.systems.quadrotor.domain import Box, default_domain

ROOT = Path(__file__).resolve().parents[2]
FULL = CertifyConfig()  # default strength


def _evidence(**over) -> StageEvidence:
    base = dict(robust=True, n_points=100_000, ccm_points=0, n_vertex_states=5000,
                ccm_vertices=0, metric_points=0, metric_grid_ran=True, metric_grid_in_domain=0,
                metric_grid_worst=None, lambda_feasible=True, gain_finite=True,
                gain_all_points=True, gain_check_failed=0, r1_failed=0, r2_failed=0,
                methods_agree=True, alpha_star=2.0, alpha_floor=1.2, floor_consistent=True)
    base.update(over)
    return StageEvidence(**base)


def _decide(ev, config=FULL, eps=1e-4, needed=True, domain=None):
    return decide(ev, config, eps, needed, domain if domain is not None else default_domain())


def test_everything_held_at_default_strength_is_certified_on_samples():
    rep = _decide(_evidence())
    assert rep.verdict is Verdict.CERTIFIED_ON_SAMPLES and rep.verdict.exit_code == 0
    assert rep.scope == SCOPE_GAIN and rep.gain_certified
    assert not rep.violations and not rep.incomplete
    assert {c.name: c.status.value for c in rep.claims} == {
        "Ccm": "held", "metric_bounds": "held", "R1": "held", "R2": "held", "gain_floor": "held"}
    ccm = next(c for c in rep.claims if c.name == "Ccm")
    assert ccm.checks == ("points", "vertices")


@pytest.mark.parametrize("over, claim, stage", [
    (dict(ccm_points=3), "Ccm", "points"),
    (dict(ccm_vertices=1), "Ccm", "vertices"),
    (dict(metric_points=2), "metric_bounds", "points"),
    (dict(metric_grid_in_domain=757, metric_grid_worst=4.88), "metric_bounds", "metric_grid"),
    (dict(gain_check_failed=4, r1_failed=4), "R1", "gain_check"),
    (dict(gain_check_failed=2, r2_failed=2), "R2", "gain_check"),
    (dict(methods_agree=False), "R2", "sdp"),
    (dict(floor_consistent=False, alpha_star=0.9), "gain_floor", "floor"),
    (dict(lambda_feasible=False), "Ccm", "lambda_search"),
    (dict(gain_finite=False), "R2", "gain_check"),
])
def test_a_counterexample_from_any_stage_is_violated_and_names_the_claim(over, claim, stage):
    # Also with checks skipped: VIOLATED beats INCOMPLETE.
    for config in (FULL, CertifyConfig(points=10, vertices=False, sdp=False, grid=False)):
        rep = _decide(_evidence(**over), config)
        assert rep.verdict is Verdict.VIOLATED and rep.verdict.exit_code == 1
        assert (claim, stage) in {(v.claim, v.stage) for v in rep.violations}
        assert next(c for c in rep.claims if c.name == claim).status.value == "violated"
        assert not rep.gain_certified
        assert rep.failures == [v.detail for v in rep.violations]


def test_metric_grid_counterexample_names_the_worst_value():
    rep = _decide(_evidence(metric_grid_in_domain=757, metric_grid_worst=4.881))
    assert "757 in-domain counterexamples of the metric gridding" in rep.failures[0]
    assert "4.881" in rep.failures[0]


def test_without_a_gain_the_gain_claims_are_not_checked():
    rep = _decide(_evidence(ccm_points=5, gain_all_points=False))
    status = {c.name: c.status.value for c in rep.claims}
    assert status["Ccm"] == "violated"
    assert status["R1"] == status["R2"] == status["gain_floor"] == "not_checked"
    assert [v.claim for v in rep.violations] == ["Ccm"]


@pytest.mark.parametrize("config, words", [
    (CertifyConfig(points=1), "--points 1"),
    (CertifyConfig(vertices=False), "--no-vertices"),
    (CertifyConfig(vertex_states=100), "--vertex-states 100"),
    (CertifyConfig(sdp=False), "--no-sdp"),
    (CertifyConfig(grid=False), "--no-grid"),
    (CertifyConfig(metric_grid_cells=1000), "--metric-grid-cells 1000"),
])
def test_a_skipped_or_weakened_check_is_incomplete_never_certified(config, words):
    rep = _decide(_evidence(), config)
    assert rep.verdict is Verdict.INCOMPLETE and rep.verdict.exit_code == 3
    assert any(words in r for r in rep.incomplete), rep.incomplete
    assert rep.gain_certified  # a gain may be quoted, labelled by the INCOMPLETE verdict


def test_the_issue_example_one_point_no_vertices_no_sdp_never_exits_0():
    config = CertifyConfig(points=1, vertices=False, sdp=False, grid=False, tube=False)
    from certify.gain.scenario import eps

    rep = _decide(_evidence(n_points=1, n_vertex_states=None, methods_agree=None), config,
                  eps=eps(1, 3, config.confidence, 1))
    assert rep.verdict.exit_code == 3
    assert any("scenario eps" in r for r in rep.incomplete)


def test_scenario_eps_above_the_threshold_is_incomplete():
    rep = _decide(_evidence(), FULL, eps=2e-3)
    assert rep.verdict is Verdict.INCOMPLETE and "scenario eps" in rep.incomplete[0]
    assert _decide(_evidence(), FULL, eps=9e-4).verdict is Verdict.CERTIFIED_ON_SAMPLES


def test_the_metric_grid_is_not_needed_when_the_weight_bound_proves_the_metric_bound():
    rep = _decide(_evidence(metric_grid_ran=False, metric_grid_in_domain=None),
                  CertifyConfig(grid=False), needed=False)
    assert rep.verdict is Verdict.CERTIFIED_ON_SAMPLES


def test_plain_ccm_claims_contraction_only_and_needs_no_sdp():
    ev = _evidence(robust=False, gain_check_failed=None, methods_agree=None,
                   floor_consistent=None, alpha_floor=None, lambda_feasible=None)
    rep = _decide(ev, CertifyConfig(sdp=False, lambda_mode="fixed"))
    assert rep.verdict is Verdict.CERTIFIED_ON_SAMPLES and rep.scope == SCOPE_CCM
    assert [c.name for c in rep.claims] == ["Ccm", "metric_bounds"]
    assert not rep.gain_certified


def test_zero_width_boxes_are_warned_and_a_point_domain_says_so():
    dom = default_domain()
    assert domain_warnings(dom) == []  # every box of the default domain has width
    flat = {f.name: Box(getattr(dom, f.name).low, getattr(dom, f.name).low)
            for f in dataclasses.fields(dom)}
    point = dataclasses.replace(dom, **flat)
    warnings = domain_warnings(point)
    assert "single state pair" in warnings[0]
    assert any("err_pos" in w for w in warnings)
    rep = _decide(_evidence(), domain=point)
    assert rep.warnings and "single state pair" in rep.warnings[0]


@pytest.mark.slow
def test_false_metric_bound_on_the_shipped_model_is_violated_by_the_metric_grid():
    """m_low 0.1 -> 0.206 claims lambda_max(W) <= 4.854; the metric reaches ~4.88 in the domain
    (the 2000 points only reach ~4.85, so the points alone would pass)."""
    from certify.report.certificate import build_certificate
    from certify.pipeline import certify_checkpoint
    from rccm_verify.io.checkpoint import load_checkpoint

    ckpt = load_checkpoint(ROOT / "checkpoints" / "quadrotor_rccm.pt", dtype=torch.float64)
    bad = dataclasses.replace(ckpt, m_low=0.206)
    cfg = CertifyConfig(points=2000, vertex_states=50, lambda_design_points=2000,
                        lambda_design_vertex_states=50, sdp=False, metric_correction=False,
                        tube=False, grid_time_s=2.0, metric_grid_time_s=30.0, progress=False,
                        falsify=False)
    res = certify_checkpoint(bad, cfg)
    assert float(res.checks.w_max_eig.max()) <= 1 / 0.206  # the samples do not see it
    assert res.verdict is Verdict.VIOLATED and res.verdict.exit_code == 1
    cert = build_certificate(res, "test")
    grid_v = [v for v in cert["violations"] if v["stage"] == "metric_grid"]
    assert grid_v and grid_v[0]["claim"] == "metric_bounds"
    assert cert["metric_grid"]["counterexamples_in_domain"] > 0
    assert cert["certified_gain"] is None and cert["tube"] is None


@pytest.mark.slow
def test_cli_run_with_one_point_and_checks_skipped_exits_3_and_says_why(tmp_path, capsys):
    from certify.cli.main import main

    out = tmp_path / "one"
    code = main(["run", str(ROOT / "checkpoints" / "quadrotor_rccm.pt"), "--points", "1",
                 "--no-vertices", "--no-sdp", "--no-grid", "--no-tube", "--no-progress",
                 "--no-falsify", "--out", str(out)])
    assert code == 3
    text = capsys.readouterr().out
    assert "INCOMPLETE" in text and "certified gain (quote this)" not in text
    assert "incomplete: --points 1 is below the default 100000" in text
    import json

    cert = json.loads((out / "certificate.json").read_text())
    assert cert["verdict"] == "INCOMPLETE" and cert["violations"] == []
