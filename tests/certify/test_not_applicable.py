"""Stages that need a per-plant hook are "not applicable" for a plant without it, never skipped
or failed: the verdict, the C1 gridding's entry, the summary and the report."""

from __future__ import annotations

import pytest
import torch

from certify.gridding.run import grid_c1
from certify.report.render import render_documents
from certify.run_config import CertifyConfig
from certify.status import Verdict
from certify.report.summary import format_summary
from certify.verdict import NO_CHART_WARNING, StageEvidence, decide
from rccm_verify.systems.box_domain import BoxDomain
from rccm_verify.systems.quadrotor.domain import Box
from rccm_verify.errors import InputError
from rccm_verify.systems.linear import LinearSystem
from rccm_verify.networks import DualMetric, MLPSpec
from tests.certify.report_fixtures import make_certificate

NO_CHART = {"applicable": False, "reason": "the system has no gridding chart"}
NO_TUBE = {"applicable": False, "reason": "defined for the quadrotor only"}


def _evidence() -> StageEvidence:
    return StageEvidence(
        robust=True, n_points=100_000, ccm_points=0, n_vertex_states=5000, ccm_vertices=0,
        metric_points=0, metric_grid_ran=False, metric_grid_in_domain=None,
        metric_grid_worst=None, lambda_feasible=True, gain_finite=True, gain_all_points=True,
        gain_check_failed=0, r1_failed=0, r2_failed=0, methods_agree=True, alpha_star=2.0,
        alpha_floor=1.2, floor_consistent=True)


def _box(d: int) -> Box:
    return Box.from_dict({"low": [-1.0] * d, "high": [1.0] * d})


DOMAIN = BoxDomain(_box(2), _box(2), _box(1), _box(1))


def test_a_metric_grid_that_does_not_apply_is_not_a_skipped_check() -> None:
    rep = decide(_evidence(), CertifyConfig(), 1e-4, True, DOMAIN, metric_grid_applicable=False)
    assert rep.verdict is Verdict.CERTIFIED_ON_SAMPLES and rep.incomplete == ()
    assert NO_CHART_WARNING in rep.warnings
    claim = next(c for c in rep.claims if c.name == "metric_bounds")
    assert claim.checks == ("points",)
    # the same evidence on a plant with a chart: the missing grid is a shortfall
    rep = decide(_evidence(), CertifyConfig(grid=False), 1e-4, True, DOMAIN)
    assert rep.verdict is Verdict.INCOMPLETE and NO_CHART_WARNING not in rep.warnings


def test_c1_gridding_refuses_a_system_without_a_chart() -> None:
    system = LinearSystem([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[0.0], [1.0]],
                          [[1.0, 0.0]], [[0.0]])
    metric = DualMetric(MLPSpec((0, 1), (4,), 2, 2), 2, 10.0).to(torch.float64)
    with pytest.raises(InputError, match="not applicable to system 'linear'"):
        grid_c1(metric, system, 0.5, DOMAIN, progress=False)


def _not_applicable_certificate() -> dict:
    cert, _ = make_certificate()
    cert.update(c1_grid=NO_CHART, metric_grid=NO_CHART, tube=NO_TUBE,
                simulation=NO_TUBE)
    return cert


def test_summary_says_not_applicable_with_the_reason() -> None:
    text = format_summary(_not_applicable_certificate())
    assert text.count("not applicable: the system has no gridding chart") == 2
    assert "not applicable: defined for the quadrotor only" in text


def test_report_renders_not_applicable_stages_without_error() -> None:
    md, html = render_documents(_not_applicable_certificate(), [])
    for text in (md, html):
        assert text.count("not applicable: the system has no gridding chart") == 2
        assert "Tube: not applicable: defined for the quadrotor only" in text
        assert "Simulation: not applicable: defined for the quadrotor only" in text
